"""The paper's regime (no speed cap): time-efficient envelopes, the headroom report, its bad inputs.

The efficiency *ratios* against the time-optimal profile are a benchmark (benchmarks/envelope.py);
here: the properties that must hold on every shipped paper environment.
"""
import json
import math

import numpy as np
import pytest
from conftest import hnav
from harmonic_nav.envs import learner_config, load_environment
from harmonic_nav.headless import build_world, evaluate
from harmonic_nav.headroom import lower_bounds
from mixing_policy.profile import field_streamline, optimal_profile_time, path_curvature

CAPS = (2.0, 4.0, 0.0)          # 0 = no cap


@pytest.fixture(scope='module', params=['two_room', 'horseshoe'])
def pure_times(request):
    """Time to goal of pure D and pure N from every star under caps 2, 4 and none (headless)."""
    out = {}
    for cap in CAPS:
        world = build_world(load_environment(request.param, {'mixing_policy': {'v_max': cap}}))
        for k in (0.0, 1.0):
            out[cap, k] = evaluate(world, k)
    return request.param, out, world


def test_pure_controllers_arrive_without_a_crash_at_every_cap(pure_times):
    name, out, _ = pure_times
    for (cap, k), results in out.items():
        assert [r.outcome for r in results] == ['goal'] * len(results), (name, cap, k)


def test_raising_the_cap_never_makes_a_pure_controller_slower(pure_times):
    """Monotone in the cap, star by star: 2% or one control step of slack."""
    name, out, world = pure_times
    dt = world.sim_params.dt
    for k in (0.0, 1.0):
        for lo, hi in ((2.0, 4.0), (4.0, 0.0)):
            for i, (a, b) in enumerate(zip(out[lo, k], out[hi, k])):
                assert b.time_to_goal <= max(1.02 * a.time_to_goal, a.time_to_goal + dt) + 1e-9, \
                    (name, k, f'star {i}', f'cap {lo}: {a.time_to_goal}', f'cap {hi or "none"}: {b.time_to_goal}')


def test_no_controller_beats_the_lower_bound(pure_times):
    name, out, world = pure_times
    lb = lower_bounds(world, world.env.starts)
    for (cap, k), results in out.items():
        if cap == 0.0:
            for b, r in zip(lb, results):
                assert 0 < b < r.time_to_goal, (name, k, b, r.time_to_goal)


def test_streamline_envelope_beats_the_straight_ray_envelope_without_a_cap(pure_times):
    """Against the time-optimal profile along each field's own streamline (no cap), the streamline
    envelope is closer than the straight-ray one on every star mean (measured: benchmarks/envelope.py)."""
    name, out, world = pure_times
    ray = build_world(load_environment(name, {'mixing_policy': {'v_max': 0.0, 'governor': 'directional'}}))
    smp = world.sampler()
    for k in (0.0, 1.0):
        optimal = []
        for s in world.env.starts:
            pts = field_streamline(smp, s, k, world.fields.goal_xy, world.sim_params.goal_radius)
            assert pts is not None, (name, k, s)
            sq, kap = path_curvature(pts, world.omap.resolution)
            optimal.append(optimal_profile_time(sq, kap, world.sim_params.a_max))
        new = np.mean([r.time_to_goal / t for r, t in zip(out[0.0, k], optimal)])
        old_res = evaluate(ray, k)
        old = np.mean([(r.time_to_goal or 1e9) / t for r, t in zip(old_res, optimal)])
        assert new < old, (name, k, new, old)


def test_headroom_json_shape_and_a_failed_trial_is_null(tmp_path):
    res = hnav('headroom', '--env', 'two_room', '--json')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc['env'] == 'two_room' and set(doc['mean']) >= {'lower_bound', 'dirichlet', 'neumann',
                                                             'best_constant', 'learned'}
    assert len(doc['stars']) == 6
    for s in doc['stars']:
        assert set(s) >= {'start', 'lower_bound', 'dirichlet', 'neumann', 'best_constant', 'learned'}
        assert s['learned'] is None and set(s['best_constant']) == {'k', 'time'}
        assert s['lower_bound'] < s['best_constant']['time'] <= min(s['dirichlet'], s['neumann'])
        assert s['best_constant']['k'] in [round(0.1 * i, 1) for i in range(11)]
    m = doc['mean']
    assert m['best_constant']['time'] == pytest.approx(np.mean([s['best_constant']['time'] for s in doc['stars']]))
    # a run whose last evaluation failed from a star: that star is null and the mean is null, not averaged
    run = tmp_path / 'run'
    run.mkdir()
    times = [s['dirichlet'] for s in doc['stars']]
    outcomes = ['goal'] * 6
    times[2], outcomes[2] = None, 'timeout'
    (run / 'results.json').write_text(json.dumps({'learned': {'times': times, 'outcomes': outcomes}}))
    res = hnav('headroom', '--env', 'two_room', '--run', str(run), '--json')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc['stars'][2]['learned'] is None and doc['stars'][0]['learned'] == times[0]
    assert doc['mean']['learned'] is None and doc['mean']['failures']['learned'] == 1


@pytest.mark.parametrize('args, needle', [
    (['-p', 'mixing_policy:v_max:=-1.0'], 'v_max = -1.0'),
    (['-p', 'mixing_policy:v_max:=.nan'], 'v_max = nan'),
    (['-p', 'mixing_policy:v_max:=.inf'], 'v_max = inf'),
    (["-p", "mixing_policy:governor:='off'"], 'needs a speed cap'),
])
def test_bad_speed_cap_is_one_line_and_nothing_starts(args, needle):
    for cmd in (['eval', '--headless'], ['headroom']):
        res = hnav(*cmd, '--env', 'two_room', *args)
        assert res.returncode == 2, res
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and 'allowed' in lines[0], res.stderr
        assert res.stdout == ''


def test_headroom_refuses_a_missing_run_directory(tmp_path):
    res = hnav('headroom', '--env', 'two_room', '--run', str(tmp_path / 'nope'))
    assert res.returncode == 2 and 'does not exist' in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_cruise_parameters_file_reproduces_the_capped_setup():
    """config/cruise/cruise.yaml: the 1 m/s cap and the straight-ray envelope, as before the paper's regime."""
    res = hnav('eval', '--env', 'two_room', '--headless', '--json', '--params-file', 'config/cruise/cruise.yaml')
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    # the capped setup's pure Dirichlet times, to the step, as they were before the paper's regime
    assert [s['time_to_goal'] for s in doc['starts']] == pytest.approx([24.7, 18.4, 19.6, 5.5, 9.1, 9.0])
    assert doc['mean_time_to_goal'] > 1.5 * json.loads(
        hnav('eval', '--env', 'two_room', '--headless', '--json').stdout)['mean_time_to_goal']


def test_short_decisions_parameters_file_sets_the_learner_it_names(tmp_path):
    """config/learner/short_decisions.yaml (the earlier defaults): 0.5 s decisions and lambda 0.7 reach the
    learner (run.json records the hyperparameters the run used); the rest stays at the defaults."""
    from mixing_policy.learner_config import LearnerConfig
    out = tmp_path / 'run'
    res = hnav('run', '--env', 'two_room', '--headless', '--trials', '1', '--no-figures', '--rerun', 'off',
               '--quiet', '--out', str(out), '--params-file', 'config/learner/short_decisions.yaml')
    assert res.returncode == 0, res.stderr
    used = json.loads((out / 'run.json').read_text())['hyperparameters']
    expected = dict(LearnerConfig().as_dict(), decision_steps=5, lam=0.7)
    assert (LearnerConfig().decision_steps, LearnerConfig().lam) != (5, 0.7)
    assert {k: used[k] for k in expected} == expected


def test_the_primitive_learner_keeps_its_own_step_and_trace_defaults():
    """The harmonic learner's 2 s decisions and lambda 1 do not reach the primitive baseline of `hnav
    compare`: it acts every control step with lambda 0.7 unless a parameter says otherwise."""
    env = load_environment('two_room')
    harmonic, primitive = learner_config(env), learner_config(env, 'primitive')
    assert (harmonic.decision_steps, harmonic.lam) == (20, 1.0)
    assert (primitive.decision_steps, primitive.lam) == (1, 0.7)
    assert {k: v for k, v in primitive.as_dict().items() if k not in ('decision_steps', 'lam')} == \
        {k: v for k, v in harmonic.as_dict().items() if k not in ('decision_steps', 'lam')}
    # what the environment file or an override names wins, for both learners
    told = load_environment('two_room', {'mixing_policy': {'learner.decision_steps': 3}})
    assert learner_config(told, 'primitive').decision_steps == learner_config(told).decision_steps == 3
    assert learner_config(told, 'primitive').lam == 0.7


# ------------------------------------------------------------------ the best k schedule (headroom --schedules)
@pytest.fixture(scope='module')
def two_room_world():
    return build_world(load_environment('two_room'))


def test_a_constant_schedule_is_the_constant_mix_bit_for_bit(two_room_world):
    from harmonic_nav.headless import run_episode
    from mixing_policy.agent import ScheduleAgent
    w = two_room_world
    start = w.env.starts[3]
    for k in (0.0, 0.3, 1.0):
        fixed = evaluate(w, k, [start], record=True)[0]
        sched = run_episode(w.sim(), ScheduleAgent(w.controller(), (k,), hold=5), start, record=True)
        assert (sched.outcome, sched.time_to_goal, sched.trajectory) == (fixed.outcome, fixed.time_to_goal,
                                                                          fixed.trajectory)
        assert sched.ks == fixed.ks and len(sched.ks) == sched.steps == len(sched.trajectory) - 1


def test_a_schedule_holds_each_entry_for_its_steps_and_the_last_after(two_room_world):
    from mixing_policy.agent import ScheduleAgent
    agent = ScheduleAgent(two_room_world.controller(), (0.0, 1.0, 0.5), hold=3)
    agent.begin_trial(None, None)
    pos, vel = np.array(two_room_world.env.starts[0]), np.zeros(2)
    used = [agent.act(pos, vel)[1] for _ in range(12)]
    assert used == [0.0] * 3 + [1.0] * 3 + [0.5] * 6
    agent.begin_trial(None, None)
    assert agent.act(pos, vel)[1] == 0.0
    for ks, hold in (((), 1), ((0.2, 1.2), 1), ((float('nan'),), 1), ((0.2,), 0)):
        with pytest.raises(ValueError):
            ScheduleAgent(two_room_world.controller(), ks, hold=hold)


def test_best_schedule_is_a_replayable_witness_never_slower_than_the_best_constant(two_room_world):
    """The search keeps its incumbent, so it ends at or below the best constant; its schedule, replayed,
    takes exactly the time it reports; one seed gives one result."""
    from harmonic_nav.headless import run_episode
    from harmonic_nav.headroom import best_schedule
    from mixing_policy.agent import ScheduleAgent
    w = two_room_world
    start = (16.0, 2.0)                                   # a short trial: 60 rollouts in about a second
    k0, t0 = 0.2, evaluate(w, 0.2, [start])[0].time_to_goal
    res = best_schedule(w, start, k0, t0, hold=5, iters=2, seed=3)
    assert set(res) == {'time', 'k', 'hold_s', 'rollouts'} and res['rollouts'] == 1 + 2 * 59
    assert res['time'] <= t0 and res['hold_s'] == pytest.approx(0.5)
    assert all(0.0 <= k <= 1.0 for k in res['k'])
    assert len(res['k']) == math.ceil(round(res['time'] / w.sim_params.dt) / 5)
    replay = run_episode(w.sim(), ScheduleAgent(w.controller(), tuple(res['k']), hold=5), start)
    assert replay.outcome == 'goal' and replay.time_to_goal == res['time']
    assert best_schedule(w, start, k0, t0, hold=5, iters=2, seed=3) == res


def test_headroom_schedules_json_and_its_bad_input(tmp_path, bad_input):
    png = tmp_path / 'schedules.png'
    res = hnav('headroom', '--env', 'two_room', '--starts', '16,2;24,11', '--schedules', '--schedule-iters', '1',
               '--json', '--plot', str(png))
    assert res.returncode == 0, res.stderr
    head = png.read_bytes()[:24]
    assert head[:8] == b'\x89PNG\r\n\x1a\n'
    from harmonic_nav.figures import expected_size
    w, h = expected_size('trajectories')
    assert (int.from_bytes(head[16:20], 'big'), int.from_bytes(head[20:24], 'big')) == (w * 3 // 4, h * 3 // 4)
    doc = json.loads(res.stdout)
    for s in doc['stars']:
        b = s['best_schedule']
        assert set(b) >= {'time', 'k', 'hold_s', 'rollouts'}
        assert b['time'] <= s['best_constant']['time'] and b['rollouts'] == 60
    assert doc['mean']['best_schedule']['time'] == pytest.approx(
        np.mean([s['best_schedule']['time'] for s in doc['stars']]))
    assert doc['mean']['failures']['best_schedule'] == 0
    table = hnav('headroom', '--env', 'two_room', '--starts', '16,2', '--schedules', '--schedule-iters', '1')
    assert table.returncode == 0 and '| best k schedule found |' in table.stdout, table.stderr
    for args, needle in ((['--schedule-iters', '5'], '--schedule-iters needs --schedules'),
                         (['--schedules', '--schedule-iters', '0'], 'must lie in [1, 1000], got 0'),
                         (['--schedules', '--schedule-iters', '1001'], 'must lie in [1, 1000], got 1001'),
                         (['--plot', str(tmp_path / 'a.png')], '--plot needs --schedules'),
                         (['--schedules', '--plot', str(tmp_path / 'a.svg')], 'does not end in .png'),
                         (['--schedules', '--plot', str(tmp_path / 'no' / 'a.png')], 'does not exist')):
        with bad_input.case(f'hnav headroom {" ".join(args)}'):
            res = hnav('headroom', '--env', 'two_room', *args)
            lines = res.stderr.strip().splitlines()
            assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr
            assert res.stdout == ''


@pytest.mark.parametrize('env, star', [('two_room', (2.0, 2.0)), ('horseshoe', (12.8, 11.0))])
def test_the_graded_turn_brake_keeps_neumann_on_its_curve_into_the_goal(env, star):
    """Where the PD's whole turn is not safe, the filter tries half and a quarter of it before braking
    straight. Braking straight gave up the last curve into the goal: pure Neumann missed the goal disc
    and came back to it (benchmarks/envelope.py, turn_brake_tries 1: 1.39 and 1.46 of the optimal
    profile's time from these stars). With the graded turn_brake it stays within 15% of that time."""
    times = {}
    for tries in (1, 3):
        world = build_world(load_environment(env, {'mixing_policy': {'turn_brake_tries': tries}}))
        result, = evaluate(world, 1.0, [star])
        assert result.outcome == 'goal', (tries, result)
        times[tries] = result.time_to_goal
    pts = field_streamline(world.sampler(), star, 1.0, world.fields.goal_xy, world.sim_params.goal_radius)
    s, kap = path_curvature(pts, world.omap.resolution)
    optimal = optimal_profile_time(s, kap, world.sim_params.a_max)
    assert times[3] <= 1.15 * optimal < 1.3 * optimal < times[1], (times, optimal)
