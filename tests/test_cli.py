"""The hnav command line: its JSON shapes and its one-line errors on bad input."""
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import hnav, speckled
from harmonic_field.maps import FREE_PIXEL, OCCUPIED_PIXEL, save_map

ROOT = Path(__file__).resolve().parents[1]


def write_map(tmp_path, wall, name='m'):
    """A Nav2 map (PGM + YAML) from a bool wall array with row 0 = bottom, 0.2 m cells."""
    return save_map(tmp_path / f'{name}.yaml', np.where(wall, OCCUPIED_PIXEL, FREE_PIXEL).astype(np.uint8), 0.2)


def box(rows=30, cols=40):
    wall = np.zeros((rows, cols), bool)
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    return wall


def test_hnav_script_runs_from_repo_root(domain_id):
    proc = subprocess.run([str(ROOT / 'hnav'), 'eval', '--env', 'horseshoe', '--policy', 'dirichlet', '--headless',
                           '--json'], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['via'] == 'headless' and out['crashes'] == 0


@pytest.mark.ros
def test_eval_json_shape_via_ros(domain_id):
    proc = hnav('eval', '--env', 'two_room', '--policy', 'neumann', '--json', domain_id=domain_id)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, 'exactly one JSON object on stdout'
    out = json.loads(lines[0])
    assert {'env', 'policy', 'via', 'starts', 'mean_time_to_goal', 'crashes'} <= set(out)
    assert (out['env'], out['policy'], out['via']) == ('two_room', 'neumann', 'ros')
    for s in out['starts']:
        assert set(s) >= {'start', 'outcome', 'time_to_goal', 'steps'}
        assert s['outcome'] in ('goal', 'crash', 'timeout') and len(s['start']) == 2
    times = [s['time_to_goal'] for s in out['starts']]
    assert out['mean_time_to_goal'] == pytest.approx(sum(times) / len(times))


def test_field_json(tmp_path):
    proc = hnav('field', '--env', 'two_room', '--json')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['grid'] == [64, 128]
    assert out['cut_off_cells'] == 0
    assert out['descent_reaches_goal'] == {'dirichlet': 1.0, 'neumann': 1.0}
    assert set(out['solve_seconds']) >= {'dirichlet', 'neumann'}
    assert out['solver'] == 'superlu'          # a small map: SuperLU, whatever is installed
    assert out['min_gradient_norm']['dirichlet'] > 0
    assert out['dead_regions'] == {'regions': 0, 'source_cells': 0, 'rounds': 0}
    side = out['side_by_side']
    assert side['budget_gb'] == 1.0 and 0 < side['needs_gb'] < 1.0 and side['neumann_forked'] is False
    assert side['solved'] is True and side['forked_child_private_bytes'] is None
    proc = hnav('field', '--env', 'two_room', '--json', '-p', 'harmonic_field:parallel_solve_gb:=0')
    assert json.loads(proc.stdout)['side_by_side']['solved'] is False
    assert 'note' not in proc.stderr            # SuperLU: a second thread would gain little, so no hint


def test_custom_map_with_island_warns_and_solves(tmp_path):
    wall = box()
    wall[10:20, 25:35] = True
    wall[13:17, 28:32] = False            # a free island inside a block: cut off from the goal
    path = write_map(tmp_path, wall)
    proc = hnav('field', '--map', str(path), '--goal', '2,2', '--json')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['cut_off_cells'] > 0
    warnings = [l for l in proc.stderr.splitlines() if 'warning' in l]
    assert len(warnings) == 1 and str(out['cut_off_cells']) in warnings[0]


def one_line_error(proc, *words):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [l for l in proc.stderr.strip().splitlines() if l and not l.startswith('hnav: warning:')]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith('hnav: error:'), lines
    for w in words:
        assert w in lines[0], lines[0]
    assert 'Traceback' not in proc.stderr


@pytest.mark.parametrize('args,words', [
    (['eval', '--env', 'nowhere', '--headless'], ['unknown environment', 'nowhere']),
    (['eval', '--env', 'two_room', '--policy', 'mix', '--k', '1.5', '--headless'], ['[0, 1]']),
    (['eval', '--env', 'two_room', '--policy', 'mix', '--k', '-0.1'], ['[0, 1]']),
    (['eval', '--env', 'two_room', '--goal', '0.0,0.0', '--headless'], ['goal']),
    (['eval', '--env', 'two_room', '--goal', '500,3', '--headless'], ['goal', 'outside']),
    (['eval', '--env', 'two_room', '--goal', '1e308,3', '--headless'], ['goal', 'outside']),   # was a traceback
    (['eval', '--env', 'two_room', '--starts', '12.0,4.0', '--headless'], ['start', 'obstacle']),
    (['eval', '--env', 'two_room', '--starts=-3,4', '--headless'], ['start', 'outside']),
    (['eval', '--env', 'two_room', '--starts', '1,2,3', '--headless'], ['X,Y']),
    (['eval', '--map', '/nonexistent/map.yaml', '--goal', '1,1', '--headless'], ['/nonexistent/map.yaml']),
    (['field', '--map', 'README.md'], []),
])
def test_bad_input_is_one_line_error(args, words):
    one_line_error(hnav(*args), *words)


def test_a_ros_domain_beyond_the_dds_ports_is_one_line_error_before_any_graph(bad_input):
    """ROS_DOMAIN_ID 233 and up: rcl takes it and Fast DDS fails with three lines of colour codes."""
    for argv in (('topic', 'list'), ('eval', '--env', 'two_room', '--policy', 'dirichlet', '--starts', '2,2')):
        for domain in (233, 400):
            with bad_input.case(f'hnav {argv[0]} with ROS_DOMAIN_ID={domain}'):
                one_line_error(hnav(*argv, domain_id=domain), f'ROS_DOMAIN_ID must lie in [0, 232], got {domain}')
    headless = hnav('eval', '--env', 'two_room', '--policy', 'dirichlet', '--starts', '2,2', '--headless',
                    domain_id=400)                  # no DDS: the variable is not the run's business
    assert headless.returncode == 0, headless.stderr


def test_malformed_map_yaml_is_one_line_error(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('image: [unclosed\n')
    one_line_error(hnav('field', '--map', str(bad), '--goal', '1,1'), str(bad))
    missing_image = tmp_path / 'noimg.yaml'
    missing_image.write_text('image: nothere.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n'
                             'occupied_thresh: 0.65\nfree_thresh: 0.25\n')
    one_line_error(hnav('field', '--map', str(missing_image), '--goal', '1,1'), 'nothere.pgm')


def test_start_not_connected_to_goal_is_an_error(tmp_path):
    wall = box()
    wall[:, 20] = True                    # a full-height wall splits the box in two
    path = write_map(tmp_path, wall)
    one_line_error(hnav('eval', '--map', str(path), '--goal', '1,1', '--starts', '6,3', '--headless'),
                   'not connected')


# ------------------------------------------------------------------ negative coordinates (issue 13)
TB3 = str(ROOT / 'config' / 'maps' / 'nav2' / 'turtlebot3_world.yaml')    # origin (-10, -10)
TB3_GOAL = '-1.5,0.5'                                                     # free, inside the hexagon
TB3_STARTS = '-1.52,-1.52;-0.52,-1.82'                                    # free cells, both coordinates < 0


def no_usage_error(proc):
    assert 'expected one argument' not in proc.stderr and 'usage:' not in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr


def without_wall(doc):
    """What two runs of one command share: not the times, nor the memory the machine had free."""
    out = {k: v for k, v in doc.items() if k not in ('wall_s', 'solve_seconds')}
    if isinstance(out.get('side_by_side'), dict):
        out['side_by_side'] = {k: v for k, v in out['side_by_side'].items() if k != 'available_gb'}
    return out


def test_negative_goal_works_in_field_as_with_equals():
    """``--goal -1.5,0.5`` (argparse took the value for an option) is ``--goal=-1.5,0.5``."""
    spaced = hnav('field', '--map', TB3, '--goal', TB3_GOAL, '--json')
    joined = hnav('field', '--map', TB3, f'--goal={TB3_GOAL}', '--json')
    no_usage_error(spaced)
    assert spaced.returncode == joined.returncode and spaced.returncode in (0, 1), spaced.stderr
    assert without_wall(json.loads(spaced.stdout)) == without_wall(json.loads(joined.stdout))


def test_negative_goal_and_starts_in_eval_headless():
    spaced = hnav('eval', '--map', TB3, '--goal', TB3_GOAL, '--starts', TB3_STARTS, '--headless', '--json')
    joined = hnav('eval', '--map', TB3, f'--goal={TB3_GOAL}', f'--starts={TB3_STARTS}', '--headless', '--json')
    no_usage_error(spaced)
    assert spaced.returncode == 0, spaced.stderr
    out = json.loads(spaced.stdout)
    assert [s['start'] for s in out['starts']] == [[-1.52, -1.52], [-0.52, -1.82]]
    assert all(s['outcome'] == 'goal' for s in out['starts'])
    assert without_wall(out) == without_wall(json.loads(joined.stdout))
    abbreviated = hnav('eval', '--map', TB3, '--go', TB3_GOAL, '--star', TB3_STARTS, '--headless', '--json')
    assert without_wall(json.loads(abbreviated.stdout)) == without_wall(out), abbreviated.stderr


def test_negative_coordinates_in_headroom_run_and_experiment(tmp_path):
    proc = hnav('headroom', '--map', TB3, '--goal', TB3_GOAL, '--starts', TB3_STARTS, '--json')
    no_usage_error(proc)
    assert proc.returncode == 0, proc.stderr
    assert [s['start'] for s in json.loads(proc.stdout)['stars']] == [[-1.52, -1.52], [-0.52, -1.82]]
    proc = hnav('run', '--headless', '--map', TB3, '--goal', TB3_GOAL, '--starts', TB3_STARTS, '--trials', '1',
                '--out', str(tmp_path / 'run'), '--no-figures', '--rerun', 'off', '--json')
    no_usage_error(proc)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['stars'] == [[-1.52, -1.52], [-0.52, -1.82]]
    # experiment passes the options on to its `hnav run` processes
    proc = hnav('experiment', '--headless', '--map', TB3, '--goal', TB3_GOAL, '--starts', TB3_STARTS,
                '--trials', '1', '--seeds', '0', '--out', str(tmp_path / 'exp'), '--json')
    no_usage_error(proc)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['seeds'] == [0]


@pytest.mark.ros
def test_negative_coordinates_in_eval_via_ros(domain_id):
    proc = hnav('eval', '--map', TB3, '--goal', TB3_GOAL, '--starts', TB3_STARTS, '--json', domain_id=domain_id)
    no_usage_error(proc)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['via'] == 'ros' and [s['start'] for s in out['starts']] == [[-1.52, -1.52], [-0.52, -1.82]]


def test_negative_coordinates_refused_for_the_right_reason():
    """A bad negative value is refused by its own check, not as a missing argument."""
    one_line_error(hnav('field', '--map', TB3, '--goal', '-50,0.5'), 'goal', 'outside')
    one_line_error(hnav('eval', '--map', TB3, '--goal', TB3_GOAL, '--starts', '-1.52,-1.52;-9.9,-9.9',
                        '--headless'), 'start (-9.9, -9.9)')
    one_line_error(hnav('eval', '--map', TB3, '--goal', '-1.5,0.5,2', '--headless'), 'X,Y')


def test_every_coordinate_option_takes_negative_values(capsys):
    """Every option whose help speaks of X,Y is one of COORDINATE_OPTIONS (the ones joined before argparse)."""
    import re
    from harmonic_nav.cli import COORDINATE_OPTIONS, build_parser, join_negative_values
    commands = ('eval', 'headroom', 'field', 'run', 'experiment', 'compare', 'up')
    seen = set()
    for cmd in commands:
        with pytest.raises(SystemExit):
            build_parser().parse_args([cmd, '--help'])
        text = capsys.readouterr().out
        for block in re.split(r'\n(?=  -)', text):
            if 'X,Y' in block:
                seen.update(o for o in re.findall(r'--[a-z-]+', block.split('  ', 2)[1]))
    assert seen and seen <= set(COORDINATE_OPTIONS), seen
    for cmd in commands:
        argv = [cmd, '--env', 'two_room', '--goal', '-1,2'] + (['--starts', '-3,4;5,-6'] if cmd not in
                                                               ('field', 'compare') else [])
        args = build_parser().parse_args(join_negative_values(argv))
        assert args.goal == '-1,2' and getattr(args, 'starts', '-3,4;5,-6') == '-3,4;5,-6'


# ------------------------------------------------------- a failed start is never averaged away (issue 13)
# 6 s: below two_room star 0's lower bound (6.58 s), a sure timeout (the sim and the policy count the same steps)
SHORT = ['-p', 'robot_sim:max_steps:=60', '-p', 'mixing_policy:max_steps:=60']


def test_eval_mean_is_null_when_a_start_fails():
    proc = hnav('eval', '--env', 'two_room', '--headless', '--json', *SHORT)
    assert proc.returncode == 1, proc.stderr                       # not every start arrived
    out = json.loads(proc.stdout)
    outcomes = [s['outcome'] for s in out['starts']]
    reached = outcomes.count('goal')
    assert outcomes[0] == 'timeout' and 0 < reached < len(outcomes)
    assert out['mean_time_to_goal'] is None
    assert (out['reached'], out['timeouts'], out['crashes']) == (reached, outcomes.count('timeout'),
                                                                 outcomes.count('crash'))
    assert out['starts_total'] == len(outcomes) and out['arrived'] == f'{reached} of {len(outcomes)}'
    text = hnav('eval', '--env', 'two_room', '--headless', *SHORT).stdout.strip().splitlines()
    assert text[-1].startswith(f'mean time to goal -: {reached} of {len(outcomes)} arrived, '
                               f'{out["timeouts"]} timeout'), text[-1]


def test_eval_mean_over_a_full_set_says_so():
    proc = hnav('eval', '--env', 'horseshoe', '--headless', '--json')
    out = json.loads(proc.stdout)
    times = [s['time_to_goal'] for s in out['starts']]
    assert out['mean_time_to_goal'] == pytest.approx(sum(times) / len(times))
    assert out['arrived'] == f'{len(times)} of {len(times)}' and out['reached'] == out['starts_total'] == len(times)
    last = hnav('eval', '--env', 'horseshoe', '--headless').stdout.strip().splitlines()[-1]
    assert last == f'mean time to goal {out["mean_time_to_goal"]:.2f} s ({len(times)} of {len(times)} arrived)'


@pytest.mark.ros
def test_eval_mean_is_null_when_a_start_fails_via_ros(domain_id):
    proc = hnav('eval', '--env', 'two_room', '--json', *SHORT, domain_id=domain_id)
    out = json.loads(proc.stdout)
    assert out['via'] == 'ros' and out['starts'][0]['outcome'] == 'timeout'
    assert out['mean_time_to_goal'] is None and out['arrived'] == f'{out["reached"]} of {len(out["starts"])}'


def test_run_and_headroom_tables_say_how_many_arrived(tmp_path):
    """The printed tables of `hnav run` and `hnav headroom` carry "n of m"; the run's means (the session's,
    a failed star counted as the timeout) say so below the table."""
    proc = hnav('run', '--env', 'two_room', '--headless', '--trials', '1', '--out', str(tmp_path / 'run'),
                '--no-figures', '--rerun', 'off', '--quiet', *SHORT)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    res = json.loads((tmp_path / 'run' / 'results.json').read_text())
    n = len(res['stars'])
    counts = [sum(t is not None for t in ts) for ts in (res['pure']['dirichlet_times'], res['pure']['neumann_times'],
                                                        res['learned']['times'])]
    row = next(ln for ln in lines if ln.strip().startswith('arrived'))
    assert row.split()[1:] == ' '.join(f'{c} of {n}' for c in counts).split(), row
    assert any('counts as the timeout, 6 s' in ln for ln in lines), lines
    proc = hnav('headroom', '--env', 'two_room', *SHORT)
    doc = json.loads(hnav('headroom', '--env', 'two_room', '--json', *SHORT).stdout)
    fails = doc['mean']['failures']
    assert f'| arrived | - | {n - fails["dirichlet"]} of {n} | {n - fails["neumann"]} of {n} | ' in proc.stdout
    assert doc['mean']['dirichlet'] is None


def test_experiment_subprocesses_get_the_goal_of_a_shipped_environment_too():
    """hnav experiment/compare --env E --goal X,Y: the seeds' `hnav run` subprocesses run to that goal."""
    import argparse
    from harmonic_nav.cli_common import env_cli_args
    ns = argparse.Namespace(env='two_room', map=None, goal='-1.5,2.0', starts=None, params_file=[], param=[])
    out = env_cli_args(ns)
    assert out[:2] == ['--env', 'two_room'] and '--goal=-1.5,2.0' in out
    ns = argparse.Namespace(env=None, map='m.yaml', goal='1,2', starts=None, params_file=[], param=[])
    assert env_cli_args(ns)[:3] == ['--map', 'm.yaml', '--goal=1,2']


@pytest.mark.parametrize('command', ['experiment', 'compare'])
def test_the_seeds_of_an_experiment_on_a_map_start_from_the_same_stars(tmp_path, command):
    """experiment/compare on a --map without --starts draw the stars once (--seed): every seed's run starts
    from them, so the seeds' curves are averaged over the same trials and against the same pure baseline.
    Each run drew its own from its seed before, and the depot's 5-seed "gain" came out at 19.9%."""
    from harmonic_nav.cli_common import STARS, random_starts
    from harmonic_nav.envs import custom_environment
    from harmonic_nav.headless import build_world
    # compare: one seed's two learners, whose stars are those of --seed 4, not of their seed 0
    extra = (['--seeds', '0,1', '--trials', '2', '--eval-every', '2', '--headless'] if command == 'experiment' else
             ['--seeds', '0', '--harmonic-trials', '2', '--max-primitive-trials', '2', '--primitive-eval-every', '2'])
    proc = hnav(command, '--map', TB3, f'--goal={TB3_GOAL}', '--seed', '4', *extra, '--out', str(tmp_path / 'out'),
                '--json')
    assert proc.returncode == 0, proc.stderr
    drawn = random_starts(build_world(custom_environment(TB3, (-1.5, 0.5), [], {})), STARS, 4)
    runs = sorted((tmp_path / 'out').glob('*/results.json'))
    assert len(runs) == 2
    for path in runs:
        assert json.loads(path.read_text())['stars'] == [list(s) for s in drawn], path


def test_runs_from_other_stars_are_not_averaged():
    from harmonic_nav.experiment import aggregate
    run = {'seed': 0, 'stars': [[1.0, 2.0]], 'trials': 1, 'pure': {'dirichlet': 1.0, 'neumann': 2.0},
           'curve': [{'trials': 0, 'mean_time_to_goal': 1.0}], 'trials_to_beat_both': None,
           'crashes_during_learning': 0, 'wall_s': 1.0}
    assert aggregate('m', [run, dict(run, seed=1)], 'headless')['seeds'] == [0, 1]
    with pytest.raises(ValueError, match='seed 1 starts from other stars than seed 0'):
        aggregate('m', [run, dict(run, seed=1, stars=[[1.0, 2.5]])], 'headless')


@pytest.mark.parametrize('argv, error', [
    (['run', '--env', 'two_room', '--trials', '0'], '--trials must be a positive number of trials, got 0'),
    (['run', '--env', 'two_room', '--robots', '0'], '--robots must be at least 1, got 0'),
    (['experiment', '--env', 'two_room', '--seeds', 'a,b'], '--seeds must be comma-separated integers'),
    (['compare', '--env', 'two_room', '--seeds', '1,1'], '--seeds must be distinct non-negative integers'),
    (['experiment', '--env', 'two_room', '--jobs', '0'], '--jobs must be at least 1, got 0'),
    (['compare', '--env', 'two_room', '--jobs', '-2'], '--jobs must be at least 1, got -2'),
    (['run', '--resume', 'runs/no_such_run_dir'], 'resume directory runs/no_such_run_dir does not exist'),
    (['figures', 'runs/no_such_run_dir'], 'run directory runs/no_such_run_dir does not exist'),
])
def test_a_bad_option_is_refused_before_torch_is_imported(tmp_path, argv, error):
    """The learning commands check their own options first: a mistyped one is an error in about a second,
    not after torch's 2-3 s import. A torch that fails to import stands in for the real one here."""
    import os
    import sys
    fake = tmp_path / 'torch'
    fake.mkdir()
    (fake / '__init__.py').write_text("raise ImportError('torch was imported')\n")
    envvars = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get('PYTHONPATH', '')]))
    proc = subprocess.run([sys.executable, '-m', 'harmonic_nav.cli', *argv], cwd=ROOT, env=envvars,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.startswith(f'hnav: error: {error}'), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    ok = subprocess.run([sys.executable, '-c', 'import torch'], env=envvars, capture_output=True, text=True)
    assert 'torch was imported' in ok.stderr                     # the stand-in is the torch they would get


def test_an_import_that_ctrl_c_broke_is_an_interruption(monkeypatch, capsys):
    """Ctrl-C inside a C extension's import (numpy's multiarray) surfaces as an ImportError, not a
    KeyboardInterrupt: once SIGINT came, any error is the one line of an interruption, exit 130; before it,
    the error is the error."""
    from harmonic_nav import cli

    def broken(argv):
        raise ImportError('PyCapsule_Import could not import module "datetime"')
    monkeypatch.setattr(cli, '_main', broken)
    monkeypatch.setattr(cli, '_interrupted', False)
    with pytest.raises(ImportError):
        cli.main([])
    monkeypatch.setattr(cli, '_interrupted', True)
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 130
    assert capsys.readouterr().err == 'hnav: error: interrupted\n'


@pytest.mark.parametrize('after', [0.0, 0.3, 0.8])
def test_ctrl_c_while_hnav_starts_is_one_line(after):
    """SIGINT once the command's modules load (numpy mapped in: hnav's own imports have begun), then
    ``after`` seconds later (torch and the world still loading): one line on stderr, no traceback, and
    the exit of an interrupted program (130, or death by SIGINT, which a shell shows as 130 too)."""
    import os
    import signal
    import sys
    import time
    # SIGINT as a terminal leaves it: a suite started in the background of a shell ignores it, and so
    # would the child (Python then installs no KeyboardInterrupt handler)
    proc = subprocess.Popen([sys.executable, '-m', 'harmonic_nav.cli', 'headroom', '--env', 'two_room'],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    maps = Path(f'/proc/{proc.pid}/maps')
    while time.monotonic() < deadline and proc.poll() is None and 'numpy' not in maps.read_text():
        time.sleep(0.005)
    time.sleep(after)
    assert proc.poll() is None, 'hnav ended before the interrupt'
    os.kill(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, err)
    assert 'Traceback' not in err and err.strip().splitlines()[-1] == 'hnav: error: interrupted', err
    assert out == ''


def test_the_run_table_says_never_when_the_learner_did_not_beat_both(capsys, tmp_path):
    """`hnav run`'s and `hnav experiment`'s summary lines name the trial that first beat both, or say that
    none did (not 'None')."""
    from types import SimpleNamespace

    from harmonic_nav.cli_learn import _print_run
    env = SimpleNamespace(name='box', starts=[(1.0, 2.0)])
    world = SimpleNamespace(sim_params=SimpleNamespace(max_steps=100, dt=0.1))
    args = SimpleNamespace(learner='harmonic', seed=0, robots=1)
    res = {'trials': 60, 'via': 'headless', 'crashes_during_learning': 0, 'wall_s': 5.0,
           'pure': {'dirichlet_times': [2.0], 'neumann_times': [3.0], 'dirichlet': 2.0, 'neumann': 3.0},
           'learned': {'times': [2.2], 'mean_time_to_goal': 2.2}}
    for beat, said in ((None, 'never beat both within 60 trials'), (17, 'first beat both after 17 trials')):
        _print_run(args, env, world, dict(res, trials_to_beat_both=beat), tmp_path, [])
        line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('learned vs'))
        assert said in line and 'None' not in line, line

    from harmonic_nav.cli_learn import _print_experiment
    from harmonic_nav.experiment import aggregate
    run = {'seed': 0, 'stars': [[1.0, 2.0]], 'trials': 60, 'pure': {'dirichlet': 2.0, 'neumann': 3.0},
           'curve': [{'trials': 60, 'mean_time_to_goal': 2.2, 'outcomes': ['goal']}], 'trials_to_beat_both': None,
           'crashes_during_learning': 0, 'wall_s': 1.0}
    summary = aggregate('box', [run, dict(run, seed=1, trials_to_beat_both=25)], 'headless')
    _print_experiment('box', [0, 1], summary, tmp_path)
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('trials to beat both'))
    assert 'never (of 60); per seed: [never, 25]; gain vs the better pure policy -10.0%' in line, line
    assert 'None' not in line, line


@pytest.mark.ros
def test_up_learning_on_a_nav2_map_draws_its_stars(domain_id):
    """`hnav up --map --mode learn` without --starts draws the stars as `hnav run` does (it used to stop with
    a traceback: the policy's refusal, then its half-built node's teardown), and says when it is done."""
    proc = hnav('up', '--map', TB3, '--goal', TB3_GOAL, '--mode', 'learn', '-p', 'mixing_policy:trials:=4', '-p',
                'mixing_policy:eval_every:=2', '--duration', '8', domain_id=domain_id)
    assert proc.returncode == 0 and 'graph up' in proc.stderr and 'Traceback' not in proc.stderr, proc.stderr
    # `up` prints no table: the policy logs the end of its session, with the last evaluation.
    # 5 stars x (dirichlet, neumann, 3 evaluations: after 0, 2 and 4 trials) + 4 learning trials
    line = next((ln for ln in proc.stderr.splitlines() if 'session done' in ln), '')
    assert 'session done: 29 trials; the last greedy evaluation, after 4 learning trials: ' in line, proc.stderr
    assert line.endswith(' s from the stars, 0 crashes during learning'), line


@pytest.mark.ros
@pytest.mark.parametrize('processes', [False, True], ids=['in-process', 'processes'])
def test_a_node_that_refuses_its_parameters_says_why_and_is_not_restarted(processes, domain_id):
    proc = hnav('up', '--env', 'two_room', '-p', 'mixing_policy:resume:=true', '--duration', '3',
                *(['--processes'] if processes else []), domain_id=domain_id)
    assert proc.returncode != 0 and 'resume needs a checkpoint file' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr and 'restarting' not in proc.stderr, proc.stderr
    if not processes:
        one_line_error(proc, 'resume needs a checkpoint file')


def speckled_turtlebot3(tmp_path, n: int = 15, seed: int = 1):
    """The TurtleBot3 world with ``n`` free pixels turned occupied (SLAM speckle; tests/test_nav2_maps.py:
    with 15 of seed 1 no stagnation repair makes every Neumann streamline reach the goal (-1.5, 0.5); 80 of
    seed 0 leave a room of 930 free cells behind a one-cell gap)."""
    from harmonic_field.maps import trinary_pixels
    m = speckled(ROOT / 'config' / 'maps' / 'nav2' / 'turtlebot3_world.yaml', n, seed)
    return save_map(tmp_path / 'speckled.yaml', trinary_pixels(m), m.resolution, m.origin,
                    free_thresh=0.196)                  # as the original


def test_field_passes_on_a_speckled_map_with_a_room_behind_one_cell(tmp_path):
    """hnav field's descent check failed on a quarter of this map (exit 1): the room had no Neumann flux."""
    path = speckled_turtlebot3(tmp_path, 80, 0)
    proc = hnav('field', '--map', str(path), '--goal=-1.5,0.5', '--json')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['descent_reaches_goal'] == {'dirichlet': 1.0, 'neumann': 1.0}
    assert out['streamline_reaches_goal'] == {'dirichlet': 1.0, 'neumann': 1.0}
    assert out['dead_regions']['regions'] >= 1 and out['dead_regions']['source_cells'] >= 1
    assert 'pure Neumann field' not in proc.stderr, proc.stderr


@pytest.mark.parametrize('policy, arrived_without_creep', [('dirichlet', 0), ('neumann', 1)])
def test_the_creep_takes_both_pure_controllers_into_the_room_behind_a_one_cell_gap(tmp_path, policy,
                                                                                  arrived_without_creep):
    """Eighty speckles (seed 0) leave a room behind a one-cell staircase gap (its own Neumann sources make
    the fields reach the goal from it). At the 0.1 m margin the gap's corner stopped pure Dirichlet from
    every star and pure Neumann from four of five; near rest the creep margin takes both through from
    all five, without a crash."""
    path = speckled_turtlebot3(tmp_path, 80, 0)
    args = ('eval', '--map', str(path), '--goal=-1.5,0.5', '--policy', policy, '--json', '--headless')
    creeps = hnav(*args)
    assert creeps.returncode == 0, creeps.stderr
    out = json.loads(creeps.stdout)
    assert out['reached'] == out['starts_total'] == 5 and out['crashes'] == 0, out
    off = hnav(*args, '-p', 'mixing_policy:creep_margin:=0.1')
    out = json.loads(off.stdout)
    assert out['reached'] == arrived_without_creep and out['stalled'] == 5 - arrived_without_creep, out
    assert out['crashes'] == 0


@pytest.mark.parametrize('via', ['headless', pytest.param('ros', marks=pytest.mark.ros)])
def test_a_timeout_that_stood_still_says_where_and_names_the_margin(tmp_path, domain_id, via):
    """Eighty speckles (seed 0) leave a one-cell staircase gap on pure Dirichlet's way from (-0.525, -1.775),
    not from (-1.0, -0.5). Keeping its 0.1 m margin the controller finds no safe speed in front of it;
    without the creep (creep_margin = margin) it stands there until the timeout, and hnav eval says where,
    and why. With the default creep margin (0.02 m near rest) every star arrives, without a crash."""
    path = speckled_turtlebot3(tmp_path, 80, 0)
    starts = '--starts=-0.525,-1.775;-1.0,-0.5'
    proc = hnav('eval', '--map', str(path), '--goal=-1.5,0.5', '--policy', 'dirichlet', starts, '--json',
                '-p', 'mixing_policy:creep_margin:=0.1', *(['--headless'] if via == 'headless' else []),
                domain_id=domain_id)
    assert proc.returncode == 1, proc.stderr
    out = json.loads(proc.stdout)
    stalled, arrived = out['starts']
    assert stalled['outcome'] == 'timeout' and stalled['stalled'] and stalled['end_speed'] < 1e-6
    assert arrived['outcome'] == 'goal' and not arrived['stalled'] and arrived['end_speed'] > 0.1
    assert out['stalled'] == 1 and out['crashes'] == 0
    ours = [ln for ln in proc.stderr.splitlines() if 'stood still' in ln]
    assert len(ours) == 1 and '(%.2f, %.2f)' % tuple(stalled['end']) in ours[0], proc.stderr
    assert 'mixing_policy margin 0.1 m, creep_margin 0.1 m' in ours[0] and 'mixing_policy:creep_margin:=' in ours[0]
    creeps = hnav('eval', '--map', str(path), '--goal=-1.5,0.5', '--policy', 'dirichlet', '--json',
                  *(['--headless'] if via == 'headless' else []), domain_id=domain_id)
    assert creeps.returncode == 0, creeps.stderr
    out = json.loads(creeps.stdout)
    assert out['reached'] == out['starts_total'] == 5 and out['crashes'] == 0 and out['stalled'] == 0
    assert 'stood still' not in creeps.stderr
    if via == 'ros':                    # the creep through the graph: the headless run's trials exactly
        headless = hnav('eval', '--map', str(path), '--goal=-1.5,0.5', '--policy', 'dirichlet', '--json',
                        '--headless')
        assert out['starts'] == json.loads(headless.stdout)['starts']


@pytest.mark.parametrize('via', ['headless', pytest.param('ros', marks=pytest.mark.ros)])
def test_neumann_streamlines_that_miss_the_goal_are_a_warning_before_the_trials(tmp_path, domain_id, via):
    path = speckled_turtlebot3(tmp_path)
    proc = hnav('eval', '--map', str(path), '--goal=-1.5,0.5', '--policy', 'dirichlet', '--json',
                *(['--headless'] if via == 'headless' else []), domain_id=domain_id)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['crashes'] == 0
    ours = [ln for ln in proc.stderr.splitlines() if ln.startswith('hnav: warning: the pure Neumann field')]
    assert len(ours) == 1 and 'do not reach the goal' in ours[0] and 'k = 1' in ours[0], proc.stderr
    if via == 'ros':        # the field node, which solves the fields the graph drives on, says it too
        assert any('[harmonic_field]' in ln and 'pure Neumann field' in ln for ln in proc.stderr.splitlines()), \
            proc.stderr


@pytest.mark.parametrize('command', ['eval', 'run'])
def test_a_start_inside_the_goal_region_is_a_warning_and_its_trial_one_step(tmp_path, command):
    """two_room's goal is (21.0, 3.0), goal_radius 0.4 m: a star 0.3 m from it arrives at its first step."""
    argv = (['eval', '--policy', 'dirichlet', '--json'] if command == 'eval' else
            ['run', '--trials', '2', '--eval-every', '1', '--out', str(tmp_path / 'r'), '--json', '--quiet',
             '--no-figures', '--rerun', 'off'])
    proc = hnav(*argv, '--env', 'two_room', '--starts', '2,2;21.3,3', '--headless')
    assert proc.returncode == 0, proc.stderr
    ours = [ln for ln in proc.stderr.splitlines() if 'goal region' in ln]
    assert ours == ['hnav: warning: start (21.3, 3) lies in the goal region (0.30 m from the goal, goal_radius '
                    '0.4 m): its trial ends at the first step'], proc.stderr
    out = json.loads(proc.stdout)
    if command == 'eval':
        assert [s['steps'] for s in out['starts']][1] == 1 and out['starts'][0]['steps'] > 1
    far = hnav('eval', '--env', 'two_room', '--starts', '21.5,3', '--policy', 'dirichlet', '--headless')
    assert far.returncode == 0 and 'goal region' not in far.stderr, far.stderr      # 0.5 m: outside the disc


@pytest.fixture(scope='module')
def learned_run(tmp_path_factory):
    """A short headless run of two_room (30 trials, an evaluation every 10): its directory and results."""
    out = tmp_path_factory.mktemp('learned') / 'run'
    proc = hnav('run', '--env', 'two_room', '--headless', '--trials', '30', '--eval-every', '10', '--out', str(out),
                '--quiet', '--no-figures', '--rerun', 'off')
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / 'results.json').read_text())


@pytest.mark.parametrize('via', ['headless', pytest.param('ros', marks=pytest.mark.ros)])
def test_eval_of_a_learned_policy_drives_the_runs_k_of_s(learned_run, domain_id, via):
    """`hnav eval --policy learned --run DIR` drives the greedy k(s) of the run's checkpoint, in the run's own
    environment: from its stars it is the run's last greedy evaluation, to the bit, headless and through the
    graph; from starts of one's own, the graph and the headless loop agree."""
    run_dir, res = learned_run
    mode = ['--headless'] if via == 'headless' else []
    proc = hnav('eval', '--policy', 'learned', '--run', str(run_dir), '--json', *mode, domain_id=domain_id)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out['policy'] == 'learned' and out['run'] == str(run_dir) and out['k'] is None and out['via'] == via
    assert [s['time_to_goal'] for s in out['starts']] == res['learned']['times']
    assert out['mean_time_to_goal'] == res['learned']['mean_time_to_goal']
    assert out['crashes'] == 0 and 'warning' not in proc.stderr, proc.stderr
    own = hnav('eval', '--policy', 'learned', '--run', str(run_dir), '--starts', '5,5;20,8', '--json', *mode,
               domain_id=domain_id)
    assert own.returncode == 0, own.stderr
    headless = hnav('eval', '--policy', 'learned', '--run', str(run_dir), '--starts', '5,5;20,8', '--json',
                    '--headless')
    assert json.loads(own.stdout)['starts'] == json.loads(headless.stdout)['starts']


def test_eval_of_a_learned_policy_elsewhere_warns_and_bad_input_is_one_line(learned_run, tmp_path, bad_input):
    run_dir, _ = learned_run
    other = hnav('eval', '--policy', 'learned', '--run', str(run_dir), '--env', 'horseshoe', '--headless', '--json')
    assert other.returncode in (0, 1), other.stderr          # safe there; some stars may not arrive
    assert json.loads(other.stdout)['crashes'] == 0
    assert 'learned its k(s) in two_room' in other.stderr and 'not in horseshoe' in other.stderr
    margin = hnav('eval', '--policy', 'learned', '--run', str(run_dir), '--headless', '--json',
                  '-p', 'mixing_policy:margin:=0.05')
    assert 'other controller settings: margin 0.1 (now 0.05)' in margin.stderr, margin.stderr
    empty = tmp_path / 'empty'
    empty.mkdir()
    for name, argv, words in (
            ('no --run', ['--policy', 'learned'], '--policy learned needs --run DIR'),
            ('--run with a fixed policy', ['--policy', 'dirichlet', '--run', str(run_dir)], '--run goes with'),
            ('--run that does not exist', ['--policy', 'learned', '--run', str(tmp_path / 'nope')], 'does not exist'),
            ('--run without a checkpoint', ['--policy', 'learned', '--run', str(empty)], 'holds no checkpoint.pt'),
            ('--k with learned', ['--policy', 'learned', '--run', str(run_dir), '--k', '0.5'], '--k goes with')):
        with bad_input.case(f'hnav eval --policy learned: {name}'):
            one_line_error(hnav('eval', *argv, '--headless'), words)
    torn = tmp_path / 'torn'                    # a checkpoint cut short (a disk that filled up, a copy that broke)
    shutil.copytree(run_dir, torn)
    whole = (torn / 'checkpoint.pt').read_bytes()
    (torn / 'checkpoint.pt').write_bytes(whole[:len(whole) // 3])
    with bad_input.case('hnav eval --policy learned: a torn checkpoint'):
        one_line_error(hnav('eval', '--policy', 'learned', '--run', str(torn), '--headless'), 'cannot read', 'checkpoint.pt')
    garbage = tmp_path / 'garbage'             # not a torch file at all: pickle's own error, not torch's
    shutil.copytree(run_dir, garbage)
    (garbage / 'checkpoint.pt').write_bytes(bytes(range(256)) * 4)
    with bad_input.case('hnav eval --policy learned: a checkpoint that is no torch file'):
        one_line_error(hnav('eval', '--policy', 'learned', '--run', str(garbage), '--headless'), 'cannot read')
    with bad_input.case('hnav run --resume: a torn checkpoint'):
        one_line_error(hnav('run', '--resume', str(torn), '--headless', '--no-figures', '--rerun', 'off'),
                       'cannot be resumed', 'cannot read')
    assert (torn / 'checkpoint.pt').read_bytes() == whole[:len(whole) // 3]      # left as it was


def test_an_interrupted_experiment_kills_a_seed_that_does_not_stop(monkeypatch, capsys):
    """stop_children (Ctrl-C or SIGTERM to experiment/compare): a seed's process that ignores its SIGTERM is
    killed after the grace period, with a warning naming it, so the command's exit never waits on it; one
    that stops on SIGTERM is not warned about."""
    import sys
    import threading
    import time
    from harmonic_nav import cli_common
    monkeypatch.setattr(cli_common, '_CHILDREN', set())
    monkeypatch.setattr(cli_common, '_STOPPING', threading.Event())
    ignores = 'import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print("up", flush=True); time.sleep(60)'
    stops = 'import time; print("up", flush=True); time.sleep(60)'
    done = {}

    def child(name, code):
        done[name] = cli_common.run_child([sys.executable, '-c', code, '--seed', name])
    threads = [threading.Thread(target=child, args=(name, code)) for name, code in (('7', ignores), ('8', stops))]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 30
    while len(cli_common._CHILDREN) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(1.0)                                     # both have installed what they do on SIGTERM
    t0 = time.monotonic()
    cli_common.stop_children(grace_s=1.0)
    took = time.monotonic() - t0
    for t in threads:
        t.join(10)
    err = capsys.readouterr().err
    assert done['7'].returncode == -9 and done['8'].returncode == -15, done
    assert 'hnav run --seed 7 (pid ' in err and 'did not stop within 1 s of SIGTERM; killed' in err, err
    assert '--seed 8' not in err
    assert 1.0 <= took < 5.0
    try:
        cli_common.run_child([sys.executable, '-c', 'pass'])
    except RuntimeError as exc:                         # and no new seed starts once stopping
        assert str(exc) == 'interrupted'
    else:
        raise AssertionError('a child started after stop_children')


def test_an_experiment_directory_given_for_a_run_names_one_of_its_runs(tmp_path, bad_input):
    """`hnav eval --policy learned`, `headroom --run` and `run --resume` take one run's directory; given an
    experiment's (or compare's) they say so and name a run in it, and replay says that a directory is not an
    MCAP file (it said the directory "does not exist")."""
    exp = tmp_path / 'exp'
    for seed in (0, 1, 10):
        (exp / f'seed_{seed}').mkdir(parents=True)
        (exp / f'seed_{seed}' / 'run.json').write_text('{}')
    (exp / 'experiment.json').write_text('{}')
    cmp_dir = tmp_path / 'cmp'
    (cmp_dir / 'harmonic_seed0').mkdir(parents=True)
    (cmp_dir / 'harmonic_seed0' / 'run.json').write_text('{}')
    (cmp_dir / 'compare.json').write_text('{}')
    hint = f'it is an hnav experiment directory: give one of its 3 runs, e.g. {exp / "seed_0"}'
    for argv, words in (
            (['eval', '--env', 'two_room', '--policy', 'learned', '--run', str(exp), '--headless'],
             ['holds no checkpoint.pt', hint]),
            (['headroom', '--env', 'two_room', '--run', str(exp)], ['holds no results.json', hint]),
            (['run', '--resume', str(exp), '--headless'], ['holds no run.json and checkpoint.pt', hint]),
            (['headroom', '--env', 'two_room', '--run', str(cmp_dir)],
             [f'it is an hnav compare directory: give its run, {cmp_dir / "harmonic_seed0"}']),
            (['replay', str(exp)], [f'{exp} is a directory, not an MCAP file'])):
        with bad_input.case(' '.join(argv[:2])):
            one_line_error(hnav(*argv), *words)
    with bad_input.case('headroom --run of an empty directory'):
        proc = hnav('headroom', '--env', 'two_room', '--run', str(tmp_path / 'exp' / 'seed_0'))
        one_line_error(proc, 'holds no results.json')
        assert 'it is' not in proc.stderr


@pytest.mark.parametrize('argv,option', [
    (['eval', '--map', '', '--goal', '1,1', '--headless'], '--map'),       # ran two_room with goal (1, 1)
    (['eval', '--env', '', '--headless'], '--env'),                        # ran two_room
    (['eval', '--env', 'two_room', '--goal', ' ', '--headless'], '--goal'),  # ran the environment's goal
    (['eval', '--env', 'two_room', '--starts', '', '--headless'], '--starts'),
    (['experiment', '--env', 'two_room', '--seeds', '', '--headless'], '--seeds'),
    (['run', '--resume', ''], '--resume'),
    (['eval', '--policy', 'learned', '--run', '', '--headless'], '--run')])
def test_an_empty_option_value_is_refused_not_read_as_absent(argv, option, bad_input):
    """`--map "$MAP"` with MAP unset: an empty value was read as no option, and the command ran on
    something else without a word."""
    with bad_input.case(f'{argv[0]} {option} ""'):
        one_line_error(hnav(*argv), f'{option} is empty')


def test_the_seeds_of_two_experiments_never_share_a_ros_domain(tmp_path, monkeypatch):
    """reserved_domain: a domain held (by this process or another) is skipped, ROS_DOMAIN_ID's own too, and a
    released one is free again."""
    import subprocess
    import sys
    from harmonic_nav import cli_common
    monkeypatch.setattr(cli_common, 'DOMAIN_LOCKS', tmp_path)
    monkeypatch.setenv('ROS_DOMAIN_ID', '8')
    with cli_common.reserved_domain(7) as a, cli_common.reserved_domain(7) as b:
        assert (a, b) == (7, 9)                                  # 8 is the user's own
    with cli_common.reserved_domain(7) as again:
        assert again == 7                                        # released at the end of the block
    holder = subprocess.Popen([sys.executable, '-c', (
        'import fcntl, os, sys, time\n'
        f'fd = os.open({str(tmp_path / "hnav-domain-230.lock")!r}, os.O_RDWR | os.O_CREAT)\n'
        'fcntl.flock(fd, fcntl.LOCK_EX); print("held", flush=True); time.sleep(60)')],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        with cli_common.reserved_domain(230) as other:
            assert other == 1                                    # another process's seed: skipped, round to 1
    finally:
        holder.kill()
        holder.wait()
    with cli_common.reserved_domain(230) as freed:
        assert freed == 230                                      # a dead holder's lock is gone with it
