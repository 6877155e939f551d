"""Learning k(s) online: through the ROS graph and headless (same curve), checkpoint, kill and resume."""
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import HNAV, hnav, read_rrd, rows
from harmonic_nav.figures import load_trials
from harmonic_nav.envs import load_environment
from harmonic_nav.headless import build_session, build_world
from harmonic_nav.training import train
from mixing_policy.session import SessionConfig

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.ros


def learn_records(results_dir: Path) -> list[dict]:
    state = torch.load(results_dir / 'checkpoint.pt', weights_only=False)
    return state['records']


def test_short_learning_session_through_ros_equals_headless(tmp_path, domain_id):
    env = load_environment('two_room')
    cfg = SessionConfig(trials=12, eval_every=6, seed=3)
    ros = train(env, tmp_path / 'ros', cfg, quiet=True, domain_id=domain_id)
    headless = train(env, tmp_path / 'headless', cfg, headless=True, quiet=True)
    assert ros['via'] == 'ros' and headless['via'] == 'headless'
    assert [p['trials'] for p in ros['curve']] == [0, 6, 12]
    assert ros['curve'] == headless['curve'], 'one seed must give one curve through ROS and headless'
    assert ros['pure'] == headless['pure']
    assert learn_records(tmp_path / 'ros') == learn_records(tmp_path / 'headless')
    assert ros['crashes_during_learning'] == 0
    # the files of a run: results.json (with the zero-velocity k map), run.json, a loadable checkpoint
    saved = json.loads((tmp_path / 'ros' / 'results.json').read_text())
    assert saved['curve'] == ros['curve'] and len(saved['k_map']) == 64 and len(saved['k_map'][0]) == 128
    ks = [v for row in saved['k_map'] for v in row if v is not None]
    assert len(ks) > 5000 and all(0.0 <= v <= 1.0 for v in ks)
    session = build_session(build_world(env), cfg)
    session.load_state_dict(torch.load(tmp_path / 'ros' / 'checkpoint.pt', weights_only=False))
    assert session.learn_done == 12 and session.done


def test_killed_run_resumes_without_losing_or_repeating_a_trial(tmp_path, domain_id, segments_of_the_killed):
    run_dir = tmp_path / 'run'
    envvars = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    args = ['run', '--env', 'two_room', '--trials', '16', '--eval-every', '8', '--seed', '1', '--quiet', '--no-k-map']
    proc = subprocess.Popen([*HNAV, *args, '--out', str(run_dir)], cwd=ROOT,
                            env=envvars, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = run_dir / 'checkpoint.pt'
    deadline = time.monotonic() + 120
    done_before_kill = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if ckpt.exists():
                done_before_kill = torch.load(ckpt, weights_only=False)['learn_done']
                if done_before_kill >= 5:
                    break
            time.sleep(0.2)
        assert proc.poll() is None, 'the run finished before it could be killed'
        assert 5 <= done_before_kill < 16
    finally:
        proc.send_signal(signal.SIGKILL)     # the policy node dies mid-trial, with the whole process
        proc.wait()
    first = len(learn_records(run_dir))     # trials (learning and evaluation) the checkpoint holds
    resumed = hnav('run', '--resume', str(run_dir), '--quiet', '--json', '--no-k-map', domain_id=domain_id, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert 'hnav: error' not in resumed.stderr, resumed.stderr
    res = json.loads(resumed.stdout)
    assert res['resumed'] and res['trials'] == 16
    ref = train(load_environment('two_room'), tmp_path / 'ref', SessionConfig(trials=16, eval_every=8, seed=1),
                headless=True, quiet=True, k_map=False, rerun='rrd')
    assert res['curve'] == ref['curve'], 'the resumed curve must equal an uninterrupted run'
    learn = [r['index'] for r in learn_records(run_dir) if r['kind'] == 'learn']
    assert learn == list(range(16)), 'every learning trial exactly once'
    # the resumed run's own recording holds every trial after the checkpoint, as the uninterrupted run drove it
    assert res['recordings'] == ['recording.1.rrd', 'recording.rrd'], res['recordings']
    whole, tail = load_trials([tmp_path / 'ref' / 'recording.rrd']), load_trials([run_dir / 'recording.1.rrd'])
    assert 0 < first < len(whole) and len(tail) == len(whole) - first, (first, len(whole), len(tail))
    for a, b in zip(whole[first:], tail):
        assert (a['type'], a['outcome']) == (b['type'], b['outcome'])
        assert np.array_equal(a['px'], b['px'])
    # its learning curve has both pure lines, though the baselines ran before the kill
    e = read_rrd(run_dir / 'recording.1.rrd')
    assert rows(e, '/learning/dirichlet') >= 1 and rows(e, '/learning/neumann') >= 1


def test_bad_learning_input_is_a_one_line_error_and_overwrites_nothing(tmp_path):
    for args in (['run', '--env', 'two_room', '--trials', '0'], ['run', '--env', 'two_room', '--trials', '-5'],
                 ['experiment', '--env', 'two_room', '--seeds', 'a,b'], ['experiment', '--env', 'two_room', '--seeds', ''],
                 ['run', '--resume', str(tmp_path / 'missing')]):
        proc = hnav(*args, timeout=120)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = [l for l in proc.stderr.splitlines() if l.strip() and 'warning' not in l]
        assert len(lines) == 1 and lines[0].startswith('hnav: error:'), (args, proc.stderr)
    # a run of one environment cannot be resumed as another
    run_dir = tmp_path / 'run'
    train(load_environment('horseshoe'), run_dir, SessionConfig(trials=1, eval_every=1, seed=0), headless=True,
          quiet=True, k_map=False)
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    proc = hnav('run', '--env', 'two_room', '--resume', str(run_dir), '--headless', timeout=120)
    assert proc.returncode == 2 and 'horseshoe' in proc.stderr, proc.stderr
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before, 'nothing may be overwritten'
    # and a finished run directory is not silently reused
    proc = hnav('run', '--env', 'horseshoe', '--out', str(run_dir), '--headless', '--trials', '1', timeout=120)
    assert proc.returncode == 2 and 'already holds a run' in proc.stderr, proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize('env_name', ['two_room', 'horseshoe'])
def test_paper_reproduction_five_seeds(env_name, tmp_path):
    """The full multi-seed reproduction (make test-all): prints the measured numbers, asserts the targets."""
    proc = hnav('experiment', '--env', env_name, '--trials', '300', '--seeds', '0,1,2,3,4', '--headless', '--json',
                '--out', str(tmp_path / 'exp'), timeout=3600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    print(json.dumps({k: s[k] for k in ('pure', 'final', 'trials_to_beat_both_ci', 'crashes_during_learning')}))
    assert s['crashes_during_learning'] == 0
    assert s['trials_to_beat_both_ci'] is not None and s['trials_to_beat_both_ci'] <= 300


def test_experiment_through_ros_aggregates_seeds(tmp_path):
    proc = hnav('experiment', '--env', 'horseshoe', '--trials', '3', '--eval-every', '3', '--seeds', '0,1', '--json',
                '--out', str(tmp_path / 'exp'), timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s['via'] == 'ros' and s['seeds'] == [0, 1]
    assert [p['trials'] for p in s['curve']] == [0, 3]
    assert s['pure']['dirichlet'] < s['pure']['neumann']
    for p in s['curve']:
        assert len(p['per_seed']) == 2 and p['ci95'][0] <= p['mean'] <= p['ci95'][1]
    assert s['curve'][0]['per_seed'][0] == s['curve'][0]['per_seed'][1], 'before learning every seed is greedy on V0'
    assert (tmp_path / 'exp' / 'experiment.json').is_file()
    assert s['crashes_during_learning'] == 0


def test_compare_json_shape_on_a_tiny_budget(tmp_path):
    proc = hnav('compare', '--env', 'two_room', '--harmonic-trials', '4', '--max-primitive-trials', '6',
                '--primitive-eval-every', '3', '--seeds', '0', '--json', '--out', str(tmp_path / 'cmp'), timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    for key in ('primitive_trials_to_match', 'primitive_crashes', 'harmonic_crashes', 'asymptotic_gain_pct'):
        assert key in s
    assert [p['trials'] for p in s['harmonic']['curve']] == [0, 1, 2, 3, 4]
    assert [p['trials'] for p in s['primitive']['curve']] == [0, 3, 6]
    prim = s['primitive']['curve']
    assert prim[0]['cumulative_crashes'] == [0] and prim[-1]['cumulative_crashes'] == [s['primitive_crashes']]
    assert s['harmonic_crashes'] == 0
    md = (tmp_path / 'cmp' / 'compare.md').read_text()
    assert md.count('|') > 20 and '(1 seed, headless' in md and 'None' not in md, md


@pytest.mark.parametrize('args', [['--max-primitive-trials', '0'], ['--harmonic-trials', '-1'],
                                  ['--seeds', 'x']])
def test_compare_bad_budget_is_a_one_line_error(args):
    proc = hnav('compare', '--env', 'two_room', *args, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith('hnav: error:'), proc.stderr


def test_unknown_learner_is_a_one_line_error():
    proc = hnav('run', '--env', 'two_room', '--learner', 'tabular', '--headless', timeout=120)
    assert proc.returncode == 2 and 'unknown learner' in proc.stderr, proc.stderr


def test_primitive_learner_through_ros_equals_headless(tmp_path, domain_id):
    env = load_environment('horseshoe')
    cfg = SessionConfig(trials=6, eval_every=3, seed=2)
    ros = train(env, tmp_path / 'ros', cfg, quiet=True, domain_id=domain_id, learner='primitive')
    headless = train(env, tmp_path / 'hl', cfg, headless=True, quiet=True, learner='primitive')
    assert ros['learner'] == 'primitive' and ros['curve'] == headless['curve']
    assert learn_records(tmp_path / 'ros') == learn_records(tmp_path / 'hl')


def test_the_progress_bar_never_moves_back_when_reports_arrive_out_of_order():
    """Several robots: a report held until its checkpoint is on disk can arrive after the reports of a later
    round (seen in a 2-robot run: 191, 194, 193, 195). The bar shows the most trials any report carried."""
    from harmonic_nav.training import advance_bar

    class Bar:
        def __init__(self):
            self.n, self.shown, self.postfix = 0, [], None

        def set_postfix(self, refresh=True, **kw):
            self.postfix = kw

        def refresh(self):
            self.shown.append(self.n)

    def report(trial, kind='learn', last_eval=None):
        return {'kind': kind, 'trial': trial, 'crashes': 0, 'last_eval': last_eval}

    bar = Bar()
    for batch in ([report(0, 'dirichlet')], [report(191)], [report(194, last_eval=7.5)], [report(193)],
                  [report(195), report(196, 'eval')], [report(197), report(196)]):
        advance_bar(bar, batch)
    assert bar.shown == [191, 194, 195, 197]
    assert bar.postfix == {'eval': '7.50s', 'crashes': 0}
    # the evaluation after the last learning trial arrives in eval reports: the bar shows it
    bar = Bar()
    advance_bar(bar, [{**report(300, last_eval=7.4), 'eval_points': 12}])
    advance_bar(bar, [{**report(300, 'eval', last_eval=7.4), 'eval_points': 12}])
    assert bar.shown == [300] and bar.postfix == {'eval': '7.40s', 'crashes': 0}
    advance_bar(bar, [{**report(300, 'eval', last_eval=7.1), 'eval_points': 13},
                      {**report(299, last_eval=7.4), 'eval_points': 12}])          # a late report: not back
    assert bar.shown == [300, 300] and bar.postfix == {'eval': '7.10s', 'crashes': 0}
