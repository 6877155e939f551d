"""Bad input, ROS-free half: the map loader, parameter tables, fields, starts, dynamics and controller.

Every case must end in the project's own one-line error (MapError, FieldError, EnvError, ValueError)
or a documented clamp, never in a stray exception, a hang or a corrupted state. Explicit cases name
each bad input of issue 7; hypothesis fuzzes the loader, the parameter checks and the step functions.
The count of cases tried and held is printed at the end of the run (``bad input: ...``). The ROS
message handlers (NaN odometry, absurd commands, grids that do not match /map, refused parameter
sets) are tested through the nodes in tests/test_bad_input_ros.py.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from conftest import hnav
from harmonic_field.fields import FieldError, compute_fields
from harmonic_field.maps import MapError, OccupancyMap, load_map
from harmonic_field.params import PARAMS as FIELD_PARAMS
from harmonic_nav.envs import EnvError, custom_environment, load_environment, parse_starts, parse_xy
from harmonic_nav.headless import build_world, check_starts
from mixing_policy.controller import ControllerParams, FieldSampler, MixedController
from mixing_policy.params import PARAMS as POLICY_PARAMS
from robot_sim.dynamics import SimParams
from robot_sim.params import PARAMS as SIM_PARAMS

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,   # one run = one set of cases
                suppress_health_check=[HealthCheck.function_scoped_fixture])
GOOD = {'resolution': 0.05, 'origin': '[0.0, 0.0, 0.0]', 'negate': 0, 'occupied_thresh': 0.65,
        'free_thresh': 0.25}


def one_line(exc: BaseException) -> bool:
    text = str(exc)
    return bool(text.strip()) and '\n' not in text.strip()


def write_map(folder: Path, pixels=None, image='map.pgm', raw_image: bytes | None = None, **keys) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if raw_image is not None:
        (folder / image).write_bytes(raw_image)
    elif pixels is not None:
        Image.fromarray(np.asarray(pixels, np.uint8)).save(folder / image)
    doc = dict(GOOD, image=image)
    doc.update(keys)
    path = folder / 'map.yaml'
    path.write_text(''.join(f'{k}: {v}\n' for k, v in doc.items() if v is not None))
    return path


def room(n=24) -> np.ndarray:
    px = np.full((n, n), 254, np.uint8)
    px[0, :] = px[-1, :] = px[:, 0] = px[:, -1] = 0
    return px


# ------------------------------------------------------------------------------------- map loader
MAP_CASES = {
    'malformed YAML': lambda d: (d / 'map.yaml').write_text('image: [unclosed\nresolution: 0.05\n'),
    'YAML is a list': lambda d: (d / 'map.yaml').write_text('- image\n- 0.05\n'),
    'YAML not UTF-8': lambda d: (d / 'map.yaml').write_bytes(b'image: \xff\xfe map.pgm\n'),
    'empty YAML': lambda d: (d / 'map.yaml').write_text(''),
    'wrong PGM header': lambda d: write_map(d, raw_image=b'P9\n4 4\n255\n' + bytes(16)),
    'truncated PGM': lambda d: write_map(d, raw_image=b'P5\n100 100\n255\n' + bytes(10)),
    'PGM header only': lambda d: write_map(d, raw_image=b'P5\n'),
    'huge dimensions': lambda d: write_map(d, raw_image=b'P5\n200000 200000\n255\n' + bytes(64)),
    'zero dimensions': lambda d: write_map(d, raw_image=b'P5\n0 0\n255\n'),
    'resolution NaN': lambda d: write_map(d, room(), resolution='.nan'),
    'resolution inf': lambda d: write_map(d, room(), resolution='.inf'),
    'resolution negative': lambda d: write_map(d, room(), resolution=-0.05),
    'resolution zero': lambda d: write_map(d, room(), resolution=0),
    'resolution text': lambda d: write_map(d, room(), resolution='fine'),
    'resolution bool': lambda d: write_map(d, room(), resolution='true'),
    'origin of length 2': lambda d: write_map(d, room(), origin='[0.0, 0.0]'),
    'origin of length 4': lambda d: write_map(d, room(), origin='[0.0, 0.0, 0.0, 1.0]'),
    'origin NaN': lambda d: write_map(d, room(), origin='[.nan, 0.0, 0.0]'),
    'origin text': lambda d: write_map(d, room(), origin='here'),
    'origin rotated': lambda d: write_map(d, room(), origin='[0.0, 0.0, 0.5]'),
    'thresholds out of order': lambda d: write_map(d, room(), occupied_thresh=0.2, free_thresh=0.6),
    'thresholds equal': lambda d: write_map(d, room(), occupied_thresh=0.5, free_thresh=0.5),
    'threshold above 1': lambda d: write_map(d, room(), occupied_thresh=1.5),
    'threshold negative': lambda d: write_map(d, room(), free_thresh=-0.1),
    'negate 2': lambda d: write_map(d, room(), negate=2),
    'unknown mode': lambda d: write_map(d, room(), mode='fancy'),
    'missing resolution': lambda d: write_map(d, room(), resolution=None),
    'missing image file': lambda d: write_map(d, None, image='nowhere.pgm'),
    'image is a folder': lambda d: (d / 'dir.pgm').mkdir() or write_map(d, None, image='dir.pgm'),
    'image not an image': lambda d: write_map(d, raw_image=b'hello, world\n' * 10),
    'empty image name': lambda d: write_map(d, None, image="''"),
}


@pytest.mark.parametrize('case', sorted(MAP_CASES))
def test_map_loader_refuses_with_one_line(case, tmp_path, bad_input):
    with bad_input.case(f'map: {case}'):
        MAP_CASES[case](tmp_path)
        with pytest.raises(MapError) as info:
            load_map(tmp_path / 'map.yaml')
        assert one_line(info.value) and 'map.yaml' in str(info.value), str(info.value)


def test_huge_dimensions_fail_before_allocating(tmp_path, bad_input):
    """A 200000 x 200000 header is refused by its size, not by running out of memory."""
    import resource
    with bad_input.case('map: huge dimensions, memory bounded'):
        MAP_CASES['huge dimensions'](tmp_path)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with pytest.raises(MapError):
            load_map(tmp_path / 'map.yaml')
        assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000   # KiB


@FUZZ
@given(st.binary(max_size=600))
def test_fuzz_image_bytes(tmp_path_factory, bad_input, data):
    """Any bytes as the image: a map or a MapError, nothing else."""
    with bad_input.case('fuzz: image bytes'):
        d = tmp_path_factory.mktemp('img')
        path = write_map(d, raw_image=b'P5\n' + data if data[:1] != b'P' else data)
        try:
            omap = load_map(path)
        except MapError as exc:
            assert one_line(exc)
        else:
            assert omap.data.ndim == 2 and omap.data.size > 0
            assert set(np.unique(omap.data)) <= set(range(-1, 101))


YAML_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True),
                        st.text(max_size=8), st.lists(st.floats(allow_nan=True), max_size=5))


@FUZZ
@given(st.dictionaries(st.sampled_from(['image', 'resolution', 'origin', 'negate', 'occupied_thresh',
                                        'free_thresh', 'mode', 'extra']), YAML_VALUES, max_size=8))
def test_fuzz_map_yaml(tmp_path_factory, bad_input, doc):
    """Any YAML mapping of (partly) the right keys: a valid map or one MapError."""
    import yaml
    with bad_input.case('fuzz: map YAML'):
        d = tmp_path_factory.mktemp('yml')
        Image.fromarray(room(8)).save(d / 'map.pgm')
        full = {'image': 'map.pgm', **{k: yaml.safe_load(str(v)) for k, v in GOOD.items()}}
        full.update(doc)
        (d / 'map.yaml').write_text(yaml.safe_dump(full))
        try:
            omap = load_map(d / 'map.yaml')
        except MapError as exc:
            assert one_line(exc)
        else:
            assert math.isfinite(omap.resolution) and omap.resolution > 0
            assert all(math.isfinite(v) for v in omap.origin)


# ---------------------------------------------------------------------------------- parameter tables
ALL_SPECS = [(node, s) for node, specs in (('harmonic_field', FIELD_PARAMS), ('robot_sim', SIM_PARAMS),
                                            ('mixing_policy', POLICY_PARAMS)) for s in specs]


def test_every_default_passes_its_own_check(bad_input):
    for node, spec in ALL_SPECS:
        with bad_input.case(f'param default: {node}.{spec.name}'):
            assert spec.check(spec.default) is None, (node, spec.name)


@pytest.mark.parametrize('node,spec', [(n, s) for n, s in ALL_SPECS if s.range or s.choices],
                         ids=lambda v: getattr(v, 'name', v))
def test_out_of_range_parameters_are_refused_with_a_reason(node, spec, bad_input):
    if spec.choices:
        bad = ['', 'nonsense', spec.choices[0].upper() + '_']
    else:
        lo, hi = spec.range
        bad = [float('nan'), lo - abs(lo) - 1.0, hi + abs(hi) + 1.0, float('inf'), -float('inf')]
        if isinstance(spec.default, list):
            bad = [[v] for v in bad]
    for value in bad:
        with bad_input.case(f'param: {node}.{spec.name} = {value!r}'):
            reason = spec.check(value)
            assert reason and spec.name in reason and '\n' not in reason, (spec.name, value, reason)


@FUZZ
@given(st.sampled_from([s for _, s in ALL_SPECS if s.range]), st.floats(allow_nan=True, allow_infinity=True))
def test_fuzz_range_checks(bad_input, spec, value):
    """check() agrees with the closed range, NaN included, and never raises."""
    with bad_input.case('fuzz: parameter range'):
        lo, hi = spec.range
        reason = spec.check([value] if isinstance(spec.default, list) else value)
        assert (reason is None) == (lo <= value <= hi)


def test_a_node_or_parameter_no_node_has_is_refused_not_ignored(tmp_path, bad_input):
    """ROS ignores an override of a parameter nobody declared: a typo must not silently run the defaults."""
    for overrides, said in (({'mixing_polcy': {'kp': 2.0}}, "unknown node 'mixing_polcy'"),
                            ({'mixing_policy': {'kpp': 2.0}}, "mixing_policy has no parameter 'kpp'"),
                            ({'robot_sim': {'kp': 2.0}}, "robot_sim has no parameter 'kp'")):
        with bad_input.case(f'override: {overrides}'), pytest.raises(EnvError) as err:
            load_environment('two_room', overrides)
        assert said in str(err.value) and one_line(err.value), err.value
    for doc, said in (('/**:\n  ros__parameters:\n    a_max: 1.0\n    bogus: 2\n', "parameter 'bogus' of its /**"),
                      ('harmonic_feld:\n  ros__parameters:\n    solver: direct\n', "unknown node 'harmonic_feld'"),
                      ('mixing_policy:\n  ros__parameters:\n    learner.lamda: 0.5\n', "no parameter 'learner.lamda'")):
        path = tmp_path / 'p.yaml'
        path.write_text(doc)
        with bad_input.case(f'parameters file: {said}'):
            proc = hnav('eval', '--env', 'two_room', '--headless', '--params-file', str(path))
            err = proc.stderr.strip()
            assert proc.returncode == 2 and said in err and str(path) in err and '\n' not in err, proc.stderr
    # what every node has, and a /** parameter some node has, still pass; the latter reaches only those nodes
    env = load_environment('two_room', {'mixing_policy': {'use_sim_time': True, 'kp': 2.0}})
    assert env.params['mixing_policy']['kp'] == 2.0
    from harmonic_nav.cli_common import _file_overrides
    path.write_text('/**:\n  ros__parameters:\n    a_max: 2.0\n')
    assert _file_overrides([str(path)]) == {'robot_sim': {'a_max': 2.0}, 'mixing_policy': {'a_max': 2.0}}


def test_a_parameter_of_the_wrong_type_is_refused_naming_it(bad_input):
    """A value of another type than the parameter's (a typo in -p or a file) is one line naming the node and
    the parameter, before anything starts: not a bare 'could not convert', a traceback, or silence."""
    for node, name, value, said in (
            ('robot_sim', 'a_max', 'abc', 'robot_sim a_max must be a number'),
            ('robot_sim', 'dt', [1, 2], 'robot_sim dt must be a number'),
            ('robot_sim', 'max_steps', 'abc', 'robot_sim max_steps must be an integer'),
            ('mixing_policy', 'trials', 30.5, 'mixing_policy trials must be an integer'),
            ('mixing_policy', 'resume', 'maybe', 'mixing_policy resume must be true or false'),
            ('mixing_policy', 'kp', True, 'mixing_policy kp must be a number'),
            ('mixing_policy', 'starts', [1, 2, 'a', 4], 'mixing_policy starts must be a list of numbers'),
            ('harmonic_field', 'solver', 5, 'harmonic_field solver must be a string')):
        with bad_input.case(f'override of the wrong type: {node}.{name} = {value!r}'), \
                pytest.raises(EnvError) as err:
            load_environment('two_room', {node: {name: value}})
        assert str(err.value).startswith(said) and repr(value) in str(err.value) and one_line(err.value), err.value
    # an integer for a double is that double, for headless and (as an override after the file) for the nodes,
    # whose rclpy refuses an INTEGER for a DOUBLE
    env = load_environment('two_room', {'robot_sim': {'a_max': 1}, 'mixing_policy': {'kp': 8}})
    assert env.params['robot_sim']['a_max'] == 1.0 and isinstance(env.params['robot_sim']['a_max'], float)
    assert isinstance(env.params['mixing_policy']['kp'], float)
    args = env.ros_args()
    assert 'robot_sim:a_max:=1.0' in args and 'mixing_policy:kp:=8.0' in args


def test_a_number_in_exponent_form_is_a_number_as_ros_reads_it(tmp_path, bad_input):
    """rcl reads ``-p name:=1e-3`` and ``margin: 5e-2`` in a parameters file as doubles; PyYAML (YAML 1.1)
    read them as strings, and ``-p mixing_policy:v_max:=1e308`` was refused as "must be a number"."""
    from harmonic_nav.cli_common import _file_overrides, _parse_overrides
    assert _parse_overrides(['mixing_policy:margin:=5e-2', 'robot_sim:a_max:=1E0', 'mixing_policy:kp:=8']) == \
        {'mixing_policy': {'margin': 0.05, 'kp': 8}, 'robot_sim': {'a_max': 1.0}}
    f = tmp_path / 'p.yaml'
    f.write_text('mixing_policy:\n  ros__parameters:\n    margin: 5e-2\n    v_max: 1e308\n')
    assert _file_overrides([str(f)]) == {'mixing_policy': {'margin': 0.05, 'v_max': 1e308}}
    from harmonic_nav.headless import build_world
    with bad_input.case('-p mixing_policy:v_max:=1e308'), pytest.raises(EnvError) as err:   # a number: its range
        build_world(load_environment('two_room', _parse_overrides(['mixing_policy:v_max:=1e308'])))
    assert str(err.value).startswith('mixing_policy: ControllerParams.v_max = 1e+308 is out of range; allowed: '), err.value


@pytest.mark.parametrize('name,value,said', [
    ('goal_radius', 1e308, 'harmonic_field goal_radius = 1e+308 is out of range; allowed: 0.01 <= goal_radius <= 100'),
    ('goal_radius', math.nan, 'harmonic_field goal_radius = nan is out of range'),
    ('robot_radius', 11.0, 'harmonic_field robot_radius = 11.0 is out of range; allowed: 0 <= robot_radius <= 10'),
    ('solver', 'foo', "harmonic_field solver = 'foo' is not one of direct, sor"),
    ('live_goal_solver', 'x', "harmonic_field live_goal_solver = 'x' is not one of capacitance")])
def test_a_field_parameter_out_of_range_is_refused_before_the_solve(name, value, said, bad_input):
    """The harmonic_field parameters are range-checked before the fields are solved, headless and before a
    graph starts, as the sim's and the controller's are: goal_radius 1e308 was an OverflowError, robot_radius
    11 a goal "in an obstacle", and solver 'foo' the solver's own ValueError."""
    from harmonic_nav.headless import build_world
    with bad_input.case(f'harmonic_field {name} = {value!r}'), pytest.raises(EnvError) as err:
        build_world(load_environment('two_room', {'harmonic_field': {name: value}}))
    assert str(err.value).startswith(said) and one_line(err.value), err.value


def test_a_robot_wider_or_weaker_than_the_fields_and_controller_assume_is_refused(bad_input):
    """The sim's robot_radius above the field's, or its a_max below the controller's, crashes (measured: pure
    Neumann in two_room, 2 and 5 of 6 stars); another dt or max_steps than the controller's and the learner's
    makes its safety check and the curve's times wrong: refused with both parameters named. The conservative
    way round of the first two stays allowed."""
    for overrides, said in (({'robot_sim': {'robot_radius': 0.4}},
                             'robot_sim robot_radius 0.4 m is larger than harmonic_field robot_radius 0.2 m'),
                            ({'robot_sim': {'a_max': 0.5}},
                             'robot_sim a_max 0.5 m/s^2 is smaller than mixing_policy a_max 1 m/s^2'),
                            ({'robot_sim': {'dt': 0.2}}, 'robot_sim dt 0.2 s differs from mixing_policy dt 0.1 s'),
                            ({'mixing_policy': {'max_steps': 500}},
                             'robot_sim max_steps 1500 steps differs from mixing_policy max_steps 500 steps')):
        with bad_input.case(f'mismatched robot: {overrides}'), pytest.raises(EnvError) as err:
            load_environment('two_room', overrides)
        assert str(err.value).startswith(said) and 'set both' in str(err.value) and one_line(err.value), err.value
    env = load_environment('two_room', {'harmonic_field': {'robot_radius': 0.3}, 'mixing_policy': {'a_max': 0.5}})
    assert env.params['harmonic_field']['robot_radius'] == 0.3
    both = load_environment('two_room', {'harmonic_field': {'robot_radius': 0.3}, 'robot_sim': {'robot_radius': 0.3}})
    assert both.params['robot_sim']['robot_radius'] == 0.3


# ------------------------------------------------------------------------------- goals, starts, fields
@pytest.fixture(scope='module')
def two_room():
    return build_world(load_environment('two_room'))


def test_goal_in_a_wall_or_off_the_map_is_refused(two_room, bad_input):
    omap = two_room.omap
    x0, y0 = omap.origin
    w, h = omap.shape[1] * omap.resolution, omap.shape[0] * omap.resolution
    for what, goal in (('off the map', (x0 - 5.0, y0)), ('far off', (1e9, 1e9)), ('in a wall', (x0 + 0.01, y0 + 0.01)),
                       ('NaN', (float('nan'), 1.0)), ('inf', (float('inf'), 1.0)),
                       ('top right corner', (x0 + w - 0.01, y0 + h - 0.01))):
        with bad_input.case(f'goal: {what}'):
            with pytest.raises(FieldError) as info:
                compute_fields(omap, goal)
            assert one_line(info.value)
    for what, kw in (('NaN goal radius', {'goal_radius': float('nan')}), ('negative robot radius', {'robot_radius': -1.0})):
        with bad_input.case(f'fields: {what}'):
            with pytest.raises(FieldError):
                compute_fields(omap, two_room.env.goal, **kw)


def test_start_in_a_wall_off_the_map_or_cut_off_is_refused(two_room, bad_input, tmp_path):
    omap = two_room.omap
    x0, y0 = omap.origin
    for what, start in (('off the map', (x0 - 1.0, y0 + 1.0)), ('in a wall', (x0 + 0.01, y0 + 0.01))):
        with bad_input.case(f'start: {what}'):
            with pytest.raises(EnvError) as info:
                check_starts(two_room, [start])
            assert one_line(info.value)
    # disconnected free space: two rooms with no door; the goal in the left one
    px = room(40)
    px[:, 20] = 0
    path = write_map(tmp_path, px, resolution=0.1)
    with bad_input.case('start: disconnected free space'):
        env = custom_environment(path, (1.0, 2.0), [(3.0, 2.0)])
        world = build_world(env)
        assert world.fields.cut_off_cells > 0
        with pytest.raises(EnvError, match='not connected'):
            check_starts(world, [(3.0, 2.0)])
    for text in ('1,', 'a,b', 'nan,1', '1,inf', '', '1,2,3'):
        with bad_input.case(f'parse --goal {text!r}'):
            with pytest.raises(EnvError):
                parse_xy(text, '--goal')
    for text in ('1,2;3', '1;2', 'x'):
        with bad_input.case(f'parse --starts {text!r}'):
            with pytest.raises(EnvError):
                parse_starts(text)


PILLAR_RADIUS = {'harmonic_field': {'robot_radius': 0.05}, 'robot_sim': {'robot_radius': 0.05}}
"""The robot of the pillar map (issue 13): a 5 cm radius on 5 cm cells."""


def pillar_map(folder: Path) -> Path:
    """A 5 m x 3 m room at 5 cm with a 0.4 m pillar, x in [3.0, 3.4), y in [0.8, 1.2): a start at (3.0, 1.0)
    lies in the free cell left of the pillar (the map's float32 resolution puts x = 3.0 a hair inside it)
    but on the border of the inflated pillar."""
    wall = np.zeros((60, 100), bool)                 # row 0 = bottom
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    wall[16:24, 60:68] = True
    return write_map(folder, np.where(wall, 0, 254).astype(np.uint8)[::-1])


def test_start_touching_an_inflated_obstacle_is_refused(tmp_path, bad_input):
    """A start whose cell is free but which touches the inflated pillar crashed at step 1 (issue 13): it is
    refused by the simulator's own contact test, with a one-line error naming it."""
    env = custom_environment(pillar_map(tmp_path), (1.0, 1.5), [(3.0, 1.0)], PILLAR_RADIUS)
    world = build_world(env)
    r, c = world.omap.cell_of(3.0, 1.0)
    assert world.fields.free[r, c] and not world.blocked[r, c]          # its cell is free ...
    sim = world.sim()
    assert sim.grid.path_hits((3.0, 1.0), (0.0, 0.0), (0.0, 0.0), sim.params.dt)   # ... yet step 1 crashes
    assert sim.grid.in_contact((3.0, 1.0))
    with bad_input.case('start: touching an inflated obstacle, sim reset (as /initialpose does)'):
        with pytest.raises(ValueError, match='first step would be a crash'):
            sim.reset((3.0, 1.0))
    with bad_input.case('start: touching an inflated obstacle (pillar, robot radius 0.05 m)'):
        with pytest.raises(EnvError, match='touches an obstacle') as info:
            check_starts(world, [(3.0, 1.0)])
        assert one_line(info.value) and '(3.0, 1.0)' in str(info.value), str(info.value)
    with bad_input.case('start: touching an inflated obstacle, evaluated'):
        from harmonic_nav.headless import evaluate
        with pytest.raises(EnvError, match='touches an obstacle'):
            evaluate(world, 0.0, [(2.0, 1.0), (3.0, 1.0)])
    for ok in ((2.975, 1.0), (2.9, 1.0), (3.2, 0.7)):                  # free and clear of it: accepted
        check_starts(world, [ok])
    assert [e.outcome for e in evaluate(world, 0.0, [(2.9, 1.0)])] == ['goal']


PILLAR_CLI = {
    'eval --headless': ['eval', '--headless'],
    'eval (ROS graph)': pytest.param(['eval'], marks=pytest.mark.ros),
    'headroom': ['headroom'],
    'run --headless': ['run', '--headless', '--trials', '1', '--no-figures', '--rerun', 'off', '--out', '{out}'],
    'run (ROS graph)': pytest.param(['run', '--trials', '1', '--no-figures', '--rerun', 'off', '--out', '{out}'],
                                    marks=pytest.mark.ros),
    'experiment --headless': ['experiment', '--headless', '--trials', '1', '--seeds', '0', '--out', '{out}'],
    'up (ROS graph)': pytest.param(['up', '--duration', '1'], marks=pytest.mark.ros),
}


@pytest.mark.parametrize('command', list(PILLAR_CLI), ids=list(PILLAR_CLI))
def test_cli_refuses_a_start_touching_an_obstacle_before_anything_starts(command, tmp_path, bad_input):
    """Through the command line, headless and through the ROS graph alike: one line on stderr, exit 2,
    nothing written (no run directory) and no graph started."""
    case = PILLAR_CLI[command]
    argv = case.values[0] if hasattr(case, 'values') else case
    path = pillar_map(tmp_path / 'map')
    out = tmp_path / 'out'
    radius = [a for node in PILLAR_RADIUS for a in ('-p', f'{node}:robot_radius:=0.05')]
    with bad_input.case(f'hnav {command}: start touching an inflated obstacle'):
        proc = hnav(*[a.replace('{out}', str(out)) for a in argv], '--map', str(path), '--goal', '1,1.5',
                        '--starts', '2.0,1.0;3.0,1.0', *radius)
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln and not ln.startswith('hnav: warning:')]
        assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
        assert len(lines) == 1 and lines[0].startswith('hnav: error: start (3.0, 1.0) touches an obstacle'), \
            proc.stderr
        assert 'Traceback' not in proc.stderr and not out.exists()


def test_a_map_with_no_free_cell_is_refused(tmp_path, bad_input):
    with bad_input.case('fields: map without free space'):
        path = write_map(tmp_path, np.zeros((10, 10), np.uint8))
        with pytest.raises(FieldError):
            compute_fields(load_map(path), (0.2, 0.2))


# -------------------------------------------------------------------------------- dynamics, control
def test_sim_refuses_non_finite_commands_and_clamps_absurd_ones(two_room, bad_input):
    sim = two_room.sim()
    start = two_room.env.starts[0]
    sim.reset(start)
    for bad in ([float('nan'), 0.0], [0.0, float('inf')], [-float('inf'), float('nan')], 'ab', [1.0], [[1.0, 2.0]]):
        with bad_input.case(f'sim command {bad!r}'):
            with pytest.raises(ValueError):
                sim.step(bad)
            assert sim.steps == 0 and np.array_equal(sim.pos, start) and sim.event is None   # state untouched
    a_max = two_room.sim_params.a_max
    with bad_input.case('sim command 1e300 (clamped to a_max)'):
        v0 = np.array(sim.vel)
        sim.step([1e300, -1e300])
        assert np.linalg.norm((np.array(sim.vel) - v0) / two_room.sim_params.dt) <= a_max * (1 + 1e-9)
    for bad in ({'dt': 0.0}, {'dt': float('nan')}, {'a_max': -1.0}, {'max_steps': 0}, {'max_steps': 1.5},
                {'goal_radius': float('inf')}):
        with bad_input.case(f'SimParams {bad}'):
            with pytest.raises(ValueError):
                SimParams(**bad)


@FUZZ
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=2, max_size=2))
def test_fuzz_sim_step(two_room, bad_input, acc):
    """Any command: a refusal (state untouched) or a step of at most a_max, never a crash through a wall."""
    with bad_input.case('fuzz: sim command'):
        sim = two_room.sim()
        sim.reset(two_room.env.starts[0])
        if not all(math.isfinite(a) for a in acc):
            with pytest.raises(ValueError):
                sim.step(acc)
            assert sim.steps == 0
        else:
            sim.step(acc)
            assert np.all(np.isfinite(sim.pos)) and np.all(np.isfinite(sim.vel))


def test_controller_refuses_nan_state_and_bad_k(two_room, bad_input):
    ctl = two_room.controller()
    x, y = two_room.env.starts[0]
    for what, args in (('NaN position', ([float('nan'), y], [0, 0], 0.5)), ('inf velocity', ([x, y], [float('inf'), 0], 0.5)),
                       ('k NaN', ([x, y], [0, 0], float('nan'))), ('k above 1', ([x, y], [0, 0], 1.5)),
                       ('k negative', ([x, y], [0, 0], -0.1)), ('position of length 3', ([x, y, 0], [0, 0], 0.5))):
        with bad_input.case(f'controller: {what}'):
            with pytest.raises(ValueError) as info:
                ctl.command(*args)
            assert one_line(info.value)
    with bad_input.case('controller: far off the map (no field): a bounded command'):
        acc, _ = ctl.command([1e6, -1e6], [0.0, 0.0], 0.5)
        assert np.all(np.isfinite(acc)) and np.linalg.norm(acc) <= two_room.controller_params.a_max + 1e-12


def test_field_sampler_refuses_grids_that_do_not_agree(two_room, bad_input):
    f = two_room.fields
    res, origin = two_room.omap.resolution, two_room.omap.origin
    for what, args in (('shapes differ', (f.dir_dirichlet[:-1], f.dir_neumann, f.clearance, res, origin)),
                       ('NaN in a grid', (np.where(f.free[..., None], np.nan, f.dir_dirichlet), f.dir_neumann,
                                          f.clearance, res, origin)),
                       ('2-D descent grid', (f.dir_dirichlet[..., 0], f.dir_neumann, f.clearance, res, origin)),
                       ('resolution 0', (f.dir_dirichlet, f.dir_neumann, f.clearance, 0.0, origin)),
                       ('origin NaN', (f.dir_dirichlet, f.dir_neumann, f.clearance, res, (float('nan'), 0.0)))):
        with bad_input.case(f'sampler: {what}'):
            with pytest.raises(ValueError):
                FieldSampler(*args)
    with bad_input.case('controller params out of range'):
        for bad in ({'kp': 0.0}, {'v_max': float('nan')}, {'governor': 'fast'}, {'brake_fraction': 2.0}):
            with pytest.raises(ValueError):
                ControllerParams(**bad)
    assert isinstance(MixedController(two_room.sampler()), MixedController)


def test_occupancy_map_refuses_bad_arrays(bad_input):
    for what, args in (('3-D data', (np.zeros((2, 2, 2), np.int8), 0.1, (0.0, 0.0))),
                       ('values above 100', (np.full((2, 2), 101, np.int16), 0.1, (0.0, 0.0))),
                       ('resolution NaN', (np.zeros((2, 2), np.int8), float('nan'), (0.0, 0.0))),
                       ('origin of length 3', (np.zeros((2, 2), np.int8), 0.1, (0.0, 0.0, 0.0)))):
        with bad_input.case(f'OccupancyMap: {what}'):
            with pytest.raises((MapError, ValueError)):
                OccupancyMap(*args)


# ------------------------------------------------------------------------------------- checkpoints
def test_a_failed_checkpoint_write_leaves_the_last_good_one(tmp_path, bad_input, monkeypatch):
    """Write, then rename: a write that dies half way never replaces (or tears) the checkpoint on disk."""
    import torch
    from mixing_policy import session as session_mod
    path = tmp_path / 'checkpoint.pt'
    session_mod.atomic_save({'learn_done': 5}, str(path))
    good = path.read_bytes()

    def torn(obj, fh):
        fh.write(b'PK\x03\x04 half a checkpoint')
        raise OSError('disk full')
    monkeypatch.setattr(session_mod.torch, 'save', torn)
    with bad_input.case('checkpoint: write dies half way'):
        with pytest.raises(OSError):
            session_mod.atomic_save({'learn_done': 6}, str(path))
        assert path.read_bytes() == good and not (tmp_path / 'checkpoint.pt.tmp').exists()
    monkeypatch.undo()
    assert torch.load(path, weights_only=False) == {'learn_done': 5}


def test_a_torn_or_foreign_checkpoint_is_refused_on_resume(tmp_path, two_room, bad_input):
    """Resuming from a truncated file, or one of another seed or format, is a one-line error."""
    import torch
    from harmonic_nav.headless import build_session
    from mixing_policy.session import SessionConfig, atomic_save
    s = build_session(two_room, SessionConfig(trials=2, eval_every=1, seed=0))
    path = tmp_path / 'checkpoint.pt'
    atomic_save(s.state_dict(), str(path))
    state = torch.load(path, weights_only=False)
    path.write_bytes(path.read_bytes()[:200])
    with bad_input.case('checkpoint: truncated'):
        with pytest.raises(Exception) as info:
            torch.load(path, weights_only=False)
        assert str(info.value).strip()
    for what, bad in (('format', {**state, 'format_version': -1}),
                      ('seed', {**state, 'session': {**state['session'], 'seed': 99}}),
                      ('stars', {**state, 'stars': [[0.0, 0.0]]})):
        with bad_input.case(f'checkpoint: other {what}'):
            fresh = build_session(two_room, SessionConfig(trials=2, eval_every=1, seed=0))
            with pytest.raises(ValueError) as info:
                fresh.load_state_dict(bad)
            assert one_line(info.value)


@pytest.mark.parametrize('values,said', [
    ({'n_x': 100_000}, 'n_x * n_y * n_v^2 = 100000 * 6 * 5^2 state features = 15,000,000 is above the limit of 100,000'),
    ({'n_x': 60, 'n_y': 60, 'n_k': 400}, '90000 state features * n_k 400 weights = 36,000,000 is above the limit'),
    ({'dense_k': 2_000_000}, 'dense_k * n_k = 2000000 * 9 dense-grid features = 18,000,000 is above the limit'),
    ({'inversion_iters': 1_000_000}, 'evaluations a decision = 45,000,000 is above the limit of 1,000,000')])
def test_a_learner_too_large_to_run_is_refused(values, said, bad_input):
    """Each count has a range of its own (up to 10,000,000); together they can make a network or an inversion
    that cannot run: `-p mixing_policy:learner.n_x:=100000` (a typo for 10) built a 1 GB network and the run
    sat at its first trial. Refused in one line, naming the product and the limit; the largest the limits
    admit still builds."""
    from mixing_policy.learner_config import LearnerConfig
    with bad_input.case(f'learner {values}'), pytest.raises(ValueError) as err:
        LearnerConfig(**values)
    assert said in str(err.value) and one_line(err.value), err.value
    LearnerConfig(n_x=100, n_y=40, n_v=5, n_k=99, dense_k=1000, inversion_starts=50, inversion_iters=200)
