"""Resuming a run: what ``hnav run --resume RUN_DIR`` takes from RUN_DIR/run.json
(:func:`harmonic_nav.training.resume_settings`), what it refuses (:func:`check_resume`), and the CLI's
defaults, which come from the node parameter tables."""
import argparse
import json

import pytest
from harmonic_nav.envs import load_environment
from harmonic_nav.training import (ResumeSettings, RunDirError, check_resume, learner_config, resume_settings,
                                   run_spec)
from mixing_policy.params import PARAMS as POLICY
from mixing_policy.session import SessionConfig

SPEC = {s.name: s for s in POLICY}


def write_run(run_dir, cfg=SessionConfig(trials=40, eval_every=10, seed=3), learner='harmonic', robots=2,
              checkpoint=True, env=None):
    env = env or load_environment('two_room')
    spec = run_spec(env, cfg, learner_config(env, learner), 'headless', learner, robots)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'run.json').write_text(json.dumps(spec, indent=1))
    if checkpoint:
        (run_dir / 'checkpoint.pt').write_bytes(b'')
    return spec


def resume_alone(run_dir) -> argparse.Namespace:
    """The arguments of ``hnav run --resume RUN_DIR`` with nothing else given, after take_resumed_settings."""
    from harmonic_nav.cli_common import DEFAULT_TRIALS
    from harmonic_nav.cli_learn import take_resumed_settings
    a = argparse.Namespace(resume=str(run_dir), env=None, map=None, goal=None, starts=None,
                           learner='harmonic', trials=DEFAULT_TRIALS, seed=0, eval_every=25, robots=1,
                           params_file=None, param=None)
    take_resumed_settings(a)
    return a


def test_a_run_json_gives_the_settings_of_its_run(tmp_path):
    write_run(tmp_path / 'run', learner='primitive')
    got = resume_settings(tmp_path / 'run')
    env = load_environment('two_room')
    assert got == ResumeSettings(env='two_room', learner='primitive', trials=40, seed=3, eval_every=10, robots=2,
                                 goal=tuple(env.goal), stars=[tuple(s) for s in env.starts])


def test_trials_asked_for_win_over_the_runs_own(tmp_path):
    write_run(tmp_path / 'run')
    assert resume_settings(tmp_path / 'run', trials=100).trials == 100
    assert resume_settings(tmp_path / 'run', trials=None).trials == 40


def test_an_older_run_json_without_learner_or_robots(tmp_path):
    (tmp_path / 'run.json').write_text(json.dumps({'env': 'horseshoe',
                                                   'session': {'trials': 5, 'seed': 1, 'eval_every': 2}}))
    got = resume_settings(tmp_path, robots=3)
    assert (got.env, got.learner, got.robots) == ('horseshoe', 'harmonic', 3)


def test_no_run_json_is_none_and_check_resume_says_why(tmp_path):
    assert resume_settings(tmp_path / 'nowhere') is None
    assert resume_settings(tmp_path) is None
    spec = write_run(tmp_path / 'other', checkpoint=False)
    with pytest.raises(RunDirError, match='does not exist'):
        check_resume(tmp_path / 'nowhere', spec)
    with pytest.raises(RunDirError, match='holds no run.json and checkpoint.pt'):
        check_resume(tmp_path / 'other', spec)


@pytest.mark.parametrize('text, why', [('{not json', 'Expecting property name'),
                                       ('{"env": "two_room"}', '"session"'),
                                       ('[1, 2]', 'not a JSON object'),
                                       ('{"session": [1]}', 'not a JSON object'),
                                       ('{"session": {"trials": 1, "seed": 0}}', "'eval_every'"),
                                       ('{"session": {"trials": 1, "seed": 0, "eval_every": 1}, "robots": "x"}',
                                        'invalid literal')])
def test_an_unreadable_run_json_is_a_one_line_run_dir_error(tmp_path, text, why):
    (tmp_path / 'run.json').write_text(text)
    with pytest.raises(RunDirError) as info:
        resume_settings(tmp_path)
    msg = str(info.value)
    assert msg.startswith(f'{tmp_path / "run.json"} is unreadable: ') and why in msg and '\n' not in msg


def test_trials_are_not_read_when_asked_for(tmp_path):
    (tmp_path / 'run.json').write_text(json.dumps({'session': {'seed': 0, 'eval_every': 1}}))
    assert resume_settings(tmp_path, trials=9).trials == 9
    with pytest.raises(RunDirError, match="'trials'"):
        resume_settings(tmp_path)


@pytest.mark.parametrize('change, why', [
    ({'env': 'horseshoe'}, "environment 'two_room', not 'horseshoe'"),
    ({'robots': 1}, 'a run of 2 robots, not 1'),
    ({'learner': 'primitive'}, 'the harmonic learner, not primitive'),
    ({'hyperparameters': {}}, r'other learner hyperparameters: alpha 0.5 \(now unset\), '),
    (lambda spec: {'controller': dict(spec['controller'], kp=4.0)},
     r'other controller settings: kp 8.0 \(now 4.0\); resume with the same settings'),
    (lambda spec: {'world': dict(spec['world'], **{'robot_sim.max_steps': 500})},
     r'other field and sim settings: robot_sim.max_steps 1500 \(now 500\)'),
    ({'session': {'trials': 40, 'eval_every': 10, 'seed': 4}}, 'seed 3 and eval_every 10'),
    ({'session': {'trials': 40, 'eval_every': 5, 'seed': 3}}, 'seed 3 and eval_every 10'),
])
def test_check_resume_refuses_a_run_that_does_not_match(tmp_path, change, why):
    spec = write_run(tmp_path / 'run')
    if callable(change):                # a change of one setting within a section of the run's own spec
        change = change(spec)
    check_resume(tmp_path / 'run', spec)
    check_resume(tmp_path / 'run', dict(spec, session=dict(spec['session'], trials=400)))   # more trials: fine
    with pytest.raises(RunDirError, match=why):
        check_resume(tmp_path / 'run', dict(spec, **change))


def test_a_run_json_from_before_the_world_settings_still_resumes(tmp_path):
    """run.json files written before 'world' (the field's and sim's parameters) was recorded resume as before."""
    spec = write_run(tmp_path / 'run')
    saved = json.loads((tmp_path / 'run' / 'run.json').read_text())
    del saved['world']
    (tmp_path / 'run' / 'run.json').write_text(json.dumps(saved))
    check_resume(tmp_path / 'run', spec)
    assert set(spec['world']) == {'harmonic_field.robot_radius', 'harmonic_field.goal_radius', 'robot_sim.dt',
                                  'robot_sim.a_max', 'robot_sim.robot_radius', 'robot_sim.goal_radius',
                                  'robot_sim.max_steps'}


@pytest.mark.parametrize('gone,before,why', [
    (('creep_margin',), lambda c: {'creep_margin': c['margin']}, r'creep_margin 0.1 \(now 0.02\)'),
    (('feedforward', 'turn_brake_tries'), lambda c: {'feedforward': 0.0, 'turn_brake_tries': 1},
     r'feedforward 0.0 \(now 1.0\), turn_brake_tries 1 \(now 3\)'),
])
def test_a_run_json_from_before_a_controller_setting_is_a_run_without_it(tmp_path, gone, before, why):
    """A run.json written before creep_margin (or feedforward and turn_brake_tries) were settings came from a
    controller that never crept (had the plain PD law and one turn_brake): it is compared as creep_margin =
    its margin (feedforward 0, turn_brake_tries 1), so it resumes with those and names them if not."""
    spec = write_run(tmp_path / 'run')
    saved = json.loads((tmp_path / 'run' / 'run.json').read_text())
    for name in gone:
        del saved['controller'][name]
    (tmp_path / 'run' / 'run.json').write_text(json.dumps(saved))
    off = dict(spec, controller=dict(spec['controller'], **before(spec['controller'])))
    check_resume(tmp_path / 'run', off)
    with pytest.raises(RunDirError, match=r'other controller settings: ' + why):
        check_resume(tmp_path / 'run', spec)


def test_the_cli_takes_the_runs_settings_unless_given(tmp_path):
    from harmonic_nav.cli_common import DEFAULT_TRIALS
    from harmonic_nav.cli_learn import take_resumed_settings
    write_run(tmp_path / 'run')

    def args(**kw):
        base = dict(resume=str(tmp_path / 'run'), env=None, map=None, learner='harmonic', trials=DEFAULT_TRIALS,
                    seed=0, eval_every=25, robots=1)
        return argparse.Namespace(**dict(base, **kw))
    a = args()
    take_resumed_settings(a)
    assert (a.env, a.trials, a.seed, a.eval_every, a.robots) == ('two_room', 40, 3, 10, 2)
    a = args(trials=7)
    take_resumed_settings(a)
    assert a.trials == 7
    a = args(env='two_room')                      # an environment given: nothing is read
    take_resumed_settings(a)
    assert (a.trials, a.seed, a.robots) == (DEFAULT_TRIALS, 0, 1)


def test_cli_defaults_are_the_parameter_tables_and_the_session_config():
    from harmonic_nav.cli import build_parser
    parser = build_parser()
    run = parser.parse_args(['run'])
    assert (run.trials, run.eval_every, run.seed, run.learner, run.robots) == \
        tuple(SPEC[n].default for n in ('trials', 'eval_every', 'seed', 'learner', 'robots'))
    cfg = SessionConfig()
    assert (run.trials, run.eval_every, run.seed) == (cfg.trials, cfg.eval_every, cfg.seed)
    assert parser.parse_args(['experiment']).trials == SPEC['trials'].default
    up = next(a for a in parser._subparsers._group_actions[0].choices['up']._actions if a.dest == 'mode')
    assert set(up.choices) == set(SPEC['mode'].choices)
    helps = {a.dest: a.help for a in parser._subparsers._group_actions[0].choices['run']._actions}
    assert f'{SPEC["learner"].default} (default)' in helps['learner']
    assert f'(default {SPEC["trials"].default})' in helps['trials']


def test_a_map_run_resumes_from_its_directory_alone(tmp_path):
    """``hnav run --resume RUN_DIR`` of a --map run (the command its interruption message prints): the map,
    goal and stars come from run.json, so the resumed run's spec is the saved one and check_resume passes."""
    from pathlib import Path

    from harmonic_nav.cli_common import environment
    from harmonic_nav.envs import custom_environment
    tb3 = Path(__file__).resolve().parents[1] / 'config' / 'maps' / 'nav2' / 'turtlebot3_world.yaml'
    stars = [(-1.4249998763203621, -1.4249998688697815), (0.1 + 0.2, -0.575)]     # floats as drawn: repr round-trips
    env = custom_environment(tb3, (-1.5, 0.5), stars, {})
    cfg = SessionConfig(trials=40, eval_every=10, seed=3)
    write_run(tmp_path / 'run', cfg, robots=1, env=env)
    got = resume_settings(tmp_path / 'run')
    assert (got.env, got.map_yaml, got.goal, got.stars) == ('turtlebot3_world', str(tb3), (-1.5, 0.5), stars)
    a = resume_alone(tmp_path / 'run')
    assert (a.env, a.map, a.trials, a.seed) == (None, str(tb3), 40, 3)
    resumed = environment(a)
    assert resumed.starts == stars and tuple(resumed.goal) == (-1.5, 0.5)
    check_resume(tmp_path / 'run', run_spec(resumed, cfg, learner_config(resumed, 'harmonic'), 'headless',
                                            'harmonic', 1))
    assert resume_settings(tmp_path / 'run').map_yaml is not None
    write_run(tmp_path / 'shipped')                                   # a shipped environment: no map file
    assert resume_settings(tmp_path / 'shipped').map_yaml is None


def test_a_shipped_environment_resumes_with_its_own_goal_and_stars(tmp_path):
    """`hnav run --env two_room --goal 20,10 --starts ...` resumes from its directory alone, to that goal."""
    from harmonic_nav.cli_common import environment
    env = load_environment('two_room').with_overrides('harmonic_field', goal=[20.0, 10.0]) \
        .with_overrides('mixing_policy', starts=[2.0, 2.0, 6.0, 10.5])
    cfg = SessionConfig(trials=40, eval_every=10, seed=3)
    write_run(tmp_path / 'run', cfg, robots=1, env=env)
    a = resume_alone(tmp_path / 'run')
    resumed = environment(a)
    assert (a.env, tuple(resumed.goal), resumed.starts) == ('two_room', (20.0, 10.0), [(2.0, 2.0), (6.0, 10.5)])
    check_resume(tmp_path / 'run', run_spec(resumed, cfg, learner_config(resumed, 'harmonic'), 'headless',
                                            'harmonic', 1))


def test_a_resume_goes_on_to_the_trials_last_asked_for_and_never_below_those_done(tmp_path):
    """Run 4 trials, resume to 6: run.json then says 6, so ``--resume DIR`` alone continues to 6 (it asked
    for 4, the first run's count, and silently learned nothing). Fewer trials than the checkpoint holds is a
    one-line error naming both counts, and the run directory is left as it was."""
    from harmonic_nav.training import train
    env = load_environment('two_room')
    run = tmp_path / 'run'
    train(env, run, SessionConfig(trials=4, eval_every=4, seed=0), headless=True, quiet=True, k_map=False)
    train(env, run, SessionConfig(trials=6, eval_every=4, seed=0), headless=True, quiet=True, k_map=False,
          resume=True)
    assert json.loads((run / 'run.json').read_text())['session']['trials'] == 6
    assert resume_settings(run).trials == 6
    assert json.loads((run / 'results.json').read_text())['trials'] == 6
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(RunDirError, match=r'already holds 6 learning trials, more than --trials 5: resume with '
                                          r'--trials 6 or more$'):
        train(env, run, SessionConfig(trials=5, eval_every=4, seed=0), headless=True, quiet=True, resume=True)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
