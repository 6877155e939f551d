"""Several robots feeding one learner (ROS-free): rounds, the evaluation barrier, determinism, checkpoints."""
import numpy as np
import pytest
import torch
from harmonic_nav.envs import load_environment
from harmonic_nav.headless import build_session, build_world, run_session
from mixing_policy.session import SessionConfig


@pytest.fixture(scope='module')
def world():
    torch.set_num_threads(1)
    return build_world(load_environment('two_room'))


CFG = SessionConfig(trials=8, eval_every=4, seed=2)


def test_one_robot_in_rounds_is_the_plain_session(world):
    """The driver's rounds with one robot on two_room equal one robot written out by hand: trial after
    trial, act and step until its end (the loop the headless trainer was before the driver)."""
    plain = build_session(world, CFG)
    sim = world.sim()
    while (trial := plain.next_trial()) is not None:
        sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
        while (r := sim.step(plain.act(sim.pos, sim.vel)[0])).event is None:
            pass
        plain.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
    rounds = build_session(world, CFG, robots=1)
    run_session(world, rounds)
    assert rounds.records == plain.records
    assert rounds.results()['curve'] == plain.results()['curve']
    assert torch.equal(rounds.learner.net.weight, plain.learner.net.weight)


def check_schedule(session, cfg):
    """Every learning trial once, evaluations never overlapping learning, and the curve complete."""
    recs = session.records
    learn = [r['index'] for r in recs if r['kind'] == 'learn']
    assert sorted(learn) == list(range(cfg.trials))
    assert session.learn_done == cfg.trials and session.done
    points = [p['trials'] for p in session.curve]
    assert points == list(range(0, cfg.trials + 1, cfg.eval_every))
    # the barrier: between the first and the last record of an evaluation point no learning trial ends, and
    # every learning trial of a block ends before the evaluation after it starts (its records follow them)
    kinds = [r['kind'] for r in recs]
    for point in range(len(points)):
        idx = [i for i, r in enumerate(recs) if r['kind'] == 'eval' and r['index'] == point]
        assert len(idx) == len(session.stars)
        assert all(kinds[i] == 'eval' for i in range(idx[0], idx[-1] + 1))
        done_before = sum(1 for r in recs[:idx[0]] if r['kind'] == 'learn')
        assert done_before == points[point]
    # each evaluation's times are in star order whichever robot ran them
    for p in session.curve:
        by_star = sorted((r for r in recs if r['kind'] == 'eval' and r['index'] == session.curve.index(p)),
                         key=lambda r: r['star'])
        assert p['times'] == [r['time_to_goal'] for r in by_star]


@pytest.mark.parametrize('robots', [2, 3])
def test_several_robots_share_the_work_and_one_seed_gives_one_run(world, robots):
    a = build_session(world, CFG, robots=robots)
    run_session(world, a)
    b = build_session(world, CFG, robots=robots)
    run_session(world, b)
    assert a.records == b.records and torch.equal(a.learner.net.weight, b.learner.net.weight)
    check_schedule(a, CFG)
    used = {r['robot'] for r in a.records}
    assert used == set(range(robots)), 'every robot ran trials'
    assert a.results()['robots'] == robots
    # star trials are shared out between the robots, and the pure baselines do not depend on who ran them
    one = build_session(world, CFG)
    run_session(world, one)
    assert a.results()['pure'] == one.results()['pure']
    assert a.results()['curve'][0] == one.results()['curve'][0]     # before learning: the same greedy policy


def test_each_robot_has_its_own_trace(world):
    s = build_session(world, CFG, robots=2)
    lrn = s.learner
    pos, vel = np.array([3.0, 3.0]), np.zeros(2)
    lrn.begin_trial(0)
    lrn.begin_trial(1)
    lrn.update(pos, vel, 0.5, -0.1, 0.1, -5.0, False, lane=0)
    assert lrn.traces[0].any() and not lrn.traces[1].any()
    lrn.update(pos, vel, 0.5, -0.1, 0.1, None, False, lane=1)     # terminal: lane 1's trace is cut, not 0's
    assert lrn.traces[0].any() and not lrn.traces[1].any()


def test_checkpoint_when_all_robots_are_idle_resumes_exactly(world):
    cfg = SessionConfig(trials=8, eval_every=4, seed=5)
    full = build_session(world, cfg, robots=2)
    run_session(world, full)
    part = build_session(world, cfg, robots=2)
    # stop at the first moment all robots are idle after 20 finished trials (an evaluation barrier)
    run_session(world, part, stop_after=20)
    assert not part.running()
    state = part.state_dict()
    with pytest.raises(ValueError, match='2 robots, not 3'):
        build_session(world, cfg, robots=3).load_state_dict(state)
    resumed = build_session(world, cfg, robots=2)
    resumed.load_state_dict(state)
    run_session(world, resumed)
    assert resumed.records == full.records
    assert torch.equal(resumed.learner.net.weight, full.learner.net.weight)


def test_checkpoint_refused_while_a_robot_runs(world):
    s = build_session(world, CFG, robots=2)
    s.next_trial(0)
    with pytest.raises(RuntimeError, match='all are idle'):
        s.state_dict()


def test_bad_robot_counts(world, bad_input):
    for what, n in (('zero robots', 0), ('negative robots', -1), ('a bool', True), ('a float', 2.0)):
        with bad_input.case(f'robots: {what}'):
            with pytest.raises(ValueError, match='robots must be an integer >= 1'):
                build_session(world, CFG, robots=n)
    with bad_input.case('more robots than free start cells'):
        with pytest.raises(ValueError, match='free start cells'):
            build_session(world, CFG, robots=10**6)
    s = build_session(world, CFG, robots=2)
    with bad_input.case('a robot index out of range'):
        with pytest.raises(ValueError, match='out of range'):
            s.next_trial(2)
