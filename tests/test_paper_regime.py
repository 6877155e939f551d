"""The paper's regime (no speed cap): time-efficient envelopes, the headroom report, its bad inputs.

The efficiency *ratios* against the time-optimal profile are a benchmark (benchmarks/envelope.py);
here: the properties that must hold on every shipped paper environment.
"""
import json
import math

import numpy as np
import pytest
from conftest import hnav
from harmonic_nav.envs import load_environment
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
