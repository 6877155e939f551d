"""Fields on maps built here: directions, clearance, descent and streamlines, precision."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

try:
    import harmonic_field  # noqa: F401
except ImportError:  # running from a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harmonic_field.checks import (descent_outcome, descent_reaches_goal, streamline_outcome,
                                   streamline_reaches_goal)
from harmonic_field.fields import FieldError, compute_fields, descent_directions
from harmonic_field.laplace import _cvxopt_cholmod, laplacian_residual
from harmonic_field.layouts import horseshoe_occupancy, two_room_occupancy
from harmonic_field.maps import OccupancyMap

RES = 0.2  # m per cell; robot_radius 0.2 m inflates by exactly one cell


def two_room_map():
    """Two rooms of 64 x 64 cells side by side, a 2-cell wall with an 8-cell doorway in the middle."""
    return OccupancyMap(two_room_occupancy(64, 128), RES, (-1.0, -2.0))


def horseshoe_map():
    """A U-shaped corridor 14 cells wide: two arms along x joined at the right end."""
    return OccupancyMap(horseshoe_occupancy(64, 128, 14), RES, (0.0, 0.0))


TWO_ROOM_GOAL = (-1.0 + 100.5 * RES, -2.0 + 32.5 * RES)   # right room
HORSESHOE_GOAL = (8.5 * RES, 55.5 * RES)                    # end of the upper arm


@pytest.fixture(scope='module')
def two_room():
    return compute_fields(two_room_map(), TWO_ROOM_GOAL)


@pytest.fixture(scope='module')
def horseshoe():
    return compute_fields(horseshoe_map(), HORSESHOE_GOAL)


def fields_of(name, two_room, horseshoe):
    return {'two_room': two_room, 'horseshoe': horseshoe}[name]


# ----------------------------------------------------------------------------- structure


def test_fields_structure(two_room):
    f = two_room
    rows, cols = f.omap.shape
    assert f.dir_dirichlet.shape == f.dir_neumann.shape == (rows, cols, 2)
    assert f.dir_dirichlet.dtype == f.dir_neumann.dtype == np.float32
    assert f.clearance.dtype == np.float32 and f.clearance.shape == (rows, cols)
    assert f.p_dirichlet.dtype == f.phi_neumann.dtype == np.float64
    assert set(f.solve_seconds) == {'dirichlet', 'neumann', 'both_wall', 'stagnation_repair'}
    assert all(s > 0 for s in f.solve_seconds.values())
    assert f.cut_off_cells == 0
    active = f.free & ~f.goal
    for d in (f.dir_dirichlet, f.dir_neumann):
        norms = np.hypot(d[..., 0], d[..., 1])
        assert_allclose(norms[active], 1.0, atol=1e-6)
        assert np.all(d[~f.free] == 0) and np.all(d[f.goal] == 0)
    # goal: centres within 0.4 m (2 cells) of the goal at a cell centre -> 13 cells
    assert f.goal.sum() == 13
    assert f.goal[f.omap.cell_of(*TWO_ROOM_GOAL)]
    # boundary values
    assert np.all(f.p_dirichlet[f.goal] == 1) and np.all(f.phi_neumann[f.goal] == 0)
    assert np.all(f.phi_neumann[f.source] == 1)
    assert np.all(f.p_dirichlet[~f.free] == 0) and np.all(f.phi_neumann[~f.free] == 0)
    assert f.stats['dirichlet']['zero_direction_cells'] == 0
    assert f.stats['neumann']['zero_direction_cells'] == 0


def test_configuration_space_and_clearance(two_room):
    f = two_room
    data = f.omap.data
    # inflated by one cell: the row next to the outer wall is blocked, the next one free
    assert not f.free[1, 10] and f.free[2, 10]
    # the doorway (8 cells) keeps 6 cells of c-space
    mid = f.omap.shape[1] // 2
    assert f.free[:, mid].sum() == 6
    assert (data[~f.free] >= 0).all()
    # clearance: metres from the cell centre to the nearest blocked centre
    assert f.clearance[2, 10] == pytest.approx(RES)
    assert f.clearance[5, 10] == pytest.approx(4 * RES)
    assert np.all(f.clearance[~f.free] == 0)
    assert f.clearance.max() == pytest.approx(30 * RES, rel=1e-6)


def test_cut_off_cells_are_counted_and_blocked():
    omap = two_room_map()
    data = omap.data.copy()
    data[10:20, 10:20] = 100
    data[12:18, 12:18] = 0  # a sealed 6 x 6 pocket: 4 x 4 free after inflation
    f = compute_fields(OccupancyMap(data, RES, omap.origin), TWO_ROOM_GOAL)
    assert f.cut_off_cells == 16
    assert not f.free[12:18, 12:18].any()
    assert np.all(f.dir_dirichlet[12:18, 12:18] == 0)


def test_goal_errors_name_the_goal():
    omap = two_room_map()
    with pytest.raises(FieldError, match=r'goal \(100.0, 0.0\) lies outside the map'):
        compute_fields(omap, (100.0, 0.0))
    for bad in ((float('nan'), 3.0), (3.0, float('inf'))):      # a /goal_pose with NaN: not "outside the map"
        with pytest.raises(FieldError, match=r'is not a finite point$'):
            compute_fields(omap, bad)
    # in the wall itself
    wall_xy = omap.center_of(10, 63)
    with pytest.raises(FieldError, match=r'lies in an obstacle'):
        compute_fields(omap, wall_xy)
    # free on the map but inside the inflated band next to the wall
    near_xy = omap.center_of(10, 62)
    assert omap.data[10, 62] == 0
    with pytest.raises(FieldError, match=rf'goal \({near_xy[0]}, {near_xy[1]}\) lies in an obstacle'):
        compute_fields(omap, near_xy)
    with pytest.raises(FieldError, match='neumann_source'):
        compute_fields(omap, TWO_ROOM_GOAL, neumann_source=np.zeros(omap.shape, bool))


@pytest.mark.parametrize('goal, where', [((0.0, 0.0), 'in unknown space'), ((5.0, 5.0), 'in unknown space'),
                                         ((-2.55, 0.5), 'in a free cell within 0.2 m of an obstacle')])
def test_a_goal_in_an_obstacle_says_what_is_there_and_the_nearest_free_cell(goal, where):
    """On the Nav2 turtlebot3_world (a pillar's unknown core, the unknown outside, the band along a wall):
    the error says what the map holds at the goal and names the nearest free cell of the configuration
    space, which is a valid goal, for both the direct solve and the re-solver of live goals."""
    import re
    from pathlib import Path

    from harmonic_field.grid import inflate
    from harmonic_field.maps import load_map, obstacle_mask
    from harmonic_field.resolve import GoalResolver
    omap = load_map(Path(__file__).resolve().parents[3] / 'config' / 'maps' / 'nav2' / 'turtlebot3_world.yaml')
    for solve in (lambda g: compute_fields(omap, g, robot_radius=0.2),
                  lambda g: GoalResolver(omap, g, robot_radius=0.2)):
        with pytest.raises(FieldError) as info:
            solve(goal)
        text = str(info.value)
        assert f'lies in an obstacle of the configuration space (robot_radius 0.2 m): {where}' in text, text
        x, y = map(float, re.search(r'the nearest free cell is \((\S+), (\S+)\)$', text).groups())
        free_rc = np.argwhere(~inflate(obstacle_mask(omap), 0.2, omap.resolution))
        centres = np.array(omap.origin[:2]) + (free_rc[:, ::-1] + 0.5) * omap.resolution
        nearest = np.hypot(*(centres - goal).T).min()
        # no free cell lies nearer (measured from the goal's cell, printed to 6 digits: a cell of slack)
        assert np.hypot(x - goal[0], y - goal[1]) <= nearest + omap.resolution
        assert compute_fields(omap, (x, y), robot_radius=0.2).free.any()      # a goal that solves


def test_custom_neumann_source(two_room):
    omap = two_room.omap
    source = np.zeros(omap.shape, bool)
    source[30:34, 5] = True
    f = compute_fields(omap, TWO_ROOM_GOAL, neumann_source=source)
    assert_array_equal(f.source, source)
    assert np.all(f.phi_neumann[source] == 1)
    assert descent_reaches_goal(f, 'neumann') == 1.0


def side_room_map():
    """A corridor 10 cells high and 40 long, the goal at its left end, and above its left part a room of
    9 x 16 cells that opens onto it through a one-cell gap (column 8). The corridor's far end lies farther
    from the goal than any cell of the room, so the default Neumann source is there, not in the room."""
    data = np.zeros((20, 40), np.int8)
    data[10, :] = 100
    data[10, 8] = 0                      # the gap
    data[10:, 16:] = 100
    return OccupancyMap(data, 0.1, (0.0, 0.0))


def test_a_room_behind_a_one_cell_gap_gets_its_own_neumann_source():
    """No Neumann flux leaves a room that reaches the goal through one cell, so phi is constant there and
    its descent stops; the room's farthest cells become a source, and every cell reaches the goal."""
    from harmonic_field.fields import goal_domain
    omap, goal = side_room_map(), (0.15, 0.15)
    default = goal_domain(omap, goal, 0.1, 0.0)[4]
    room = np.zeros(omap.shape, bool)
    room[11:, :16] = True
    assert not (default & room).any()
    # the default source alone (given explicitly, nothing is added): the room stands still
    alone = compute_fields(omap, goal, goal_radius=0.1, robot_radius=0.0, neumann_source=default)
    assert 'dead_regions' not in alone.stats['neumann']
    stuck = alone.free & ~descent_outcome(alone, 'neumann')
    assert np.ptp(alone.phi_neumann[room]) < 1e-12              # flat: rounding decides where it stops
    assert stuck[room].any() and not stuck[~room].any()
    f = compute_fields(omap, goal, goal_radius=0.1, robot_radius=0.0)
    info = f.stats['neumann']['dead_regions']
    added = f.source & ~default
    # the stuck cells are scattered over the room (4-connected groups of them): one source each
    assert info['rounds'] == 1 and info['regions'] >= 1 and info['source_cells'] == added.sum() >= 1
    assert not added[~room].any()
    from scipy import ndimage
    from harmonic_field.grid import FOUR_CONNECTED, geodesic_distance
    dist = geodesic_distance(f.free, f.goal)
    labels, n = ndimage.label(stuck, structure=FOUR_CONNECTED)
    assert n == info['regions']
    for i in range(1, n + 1):                               # each group's cells farthest from the goal
        group = labels == i
        assert_array_equal(added & group, group & (dist == dist[group].max()))
    assert_array_equal(f.source, default | added)
    assert descent_reaches_goal(f, 'neumann') == 1.0
    assert streamline_reaches_goal(f, 'neumann') == 1.0
    assert np.ptp(f.phi_neumann[room]) > 0.1               # the room drains through the gap
    assert descent_reaches_goal(f, 'dirichlet') == 1.0
    assert_array_equal(f.p_dirichlet, alone.p_dirichlet)   # the Dirichlet field is not touched


def test_fields_without_a_dead_region_are_untouched(two_room):
    """Where the descent reaches the goal from every cell, the default source is the only one and the
    fields are those of that source given explicitly, bit for bit."""
    assert two_room.stats['neumann']['dead_regions'] == {'regions': 0, 'source_cells': 0, 'rounds': 0}
    f = compute_fields(two_room.omap, TWO_ROOM_GOAL, neumann_source=two_room.source)
    assert_array_equal(f.phi_neumann, two_room.phi_neumann)
    assert_array_equal(f.dir_neumann, two_room.dir_neumann)


def test_deterministic_and_parallel_equals_serial(two_room):
    for parallel in (True, False):
        again = compute_fields(two_room.omap, TWO_ROOM_GOAL, parallel=parallel)
        assert_array_equal(again.p_dirichlet, two_room.p_dirichlet)
        assert_array_equal(again.phi_neumann, two_room.phi_neumann)
        assert_array_equal(again.dir_dirichlet, two_room.dir_dirichlet)
        assert_array_equal(again.dir_neumann, two_room.dir_neumann)


def test_sor_method_gives_the_same_directions_on_the_two_room_map(two_room):
    # p >= 2e-7 everywhere on this map, so SOR to 1e-8 still orders the cells correctly
    f = compute_fields(two_room.omap, TWO_ROOM_GOAL, method='sor')
    assert f.stats['dirichlet']['converged'] and f.stats['neumann']['converged']
    assert_allclose(f.p_dirichlet, two_room.p_dirichlet, atol=1e-7)
    cos = (f.dir_neumann * two_room.dir_neumann).sum(axis=-1)
    assert np.all(cos[two_room.free & ~two_room.goal] > 0.99)


# ----------------------------------------------------------------------------- boundary behaviour


def test_neumann_condition_at_walls(two_room):
    f = two_room
    phi = f.phi_neumann
    fixed = f.goal | f.source
    # the discrete Neumann condition holds in every free cell, wall-adjacent ones included
    assert laplacian_residual(phi, f.free, fixed, 'neumann') < 1e-13
    # cells along the bottom wall of the left room: the blocked neighbour below mirrors the
    # cell, so the y-difference is the one-sided (phi_c - phi_up) / 2 (wall_slip off)
    raw = descent_directions(phi, f.free, f.goal, 'neumann', wall_slip=False)
    r = 2
    cols = np.arange(10, 50)
    assert not f.free[r - 1, cols].any() and f.free[r + 1, cols].all()
    gx = 0.5 * (phi[r, cols + 1] - phi[r, cols - 1])
    gy = 0.5 * (phi[r + 1, cols] - phi[r, cols])
    expected = -np.stack([gx, gy], axis=-1) / np.hypot(gx, gy)[:, None]
    assert_allclose(raw[r, cols], expected, atol=1e-6)
    # that one-sided difference is O(cell) small compared with the along-wall one
    assert np.all(np.abs(gy) < np.abs(gx))


def test_directions_never_point_into_a_blocked_neighbour(two_room, horseshoe):
    for f in (two_room, horseshoe):
        fp = np.pad(f.free, 1)
        for d in (f.dir_dirichlet, f.dir_neumann):
            assert not ((d[..., 0] > 0) & ~fp[1:-1, 2:]).any()
            assert not ((d[..., 0] < 0) & ~fp[1:-1, :-2]).any()
            assert not ((d[..., 1] > 0) & ~fp[2:, 1:-1]).any()
            assert not ((d[..., 1] < 0) & ~fp[:-2, 1:-1]).any()


def test_dirichlet_points_away_from_straight_walls(two_room):
    f = two_room
    # bottom wall (outward normal (0, -1)) and top wall (0, +1) of the right room, away from corners
    cols = np.arange(72, 120)
    bottom = f.dir_dirichlet[2, cols]
    top = f.dir_dirichlet[61, cols]
    assert np.all(bottom[:, 1] > 0.0)   # direction . (0, -1) < 0
    assert np.all(top[:, 1] < 0.0)
    # the left wall of the left room (outward normal (-1, 0))
    rows = np.arange(6, 58)
    assert np.all(f.dir_dirichlet[rows, 2, 0] > 0.0)
    # ... even with the no-penetration projection off: it never needed it
    raw = descent_directions(f.p_dirichlet, f.free, f.goal, 'dirichlet', wall_slip=False)
    assert_array_equal(raw, f.dir_dirichlet)


# ----------------------------------------------------------------------------- acceptance


@pytest.mark.parametrize('name', ['two_room', 'horseshoe'])
@pytest.mark.parametrize('which', ['dirichlet', 'neumann'])
def test_descent_reaches_goal_from_every_free_cell(name, which, two_room, horseshoe):
    f = fields_of(name, two_room, horseshoe)
    reached = descent_outcome(f, which)
    assert reached[f.free].all(), np.argwhere(f.free & ~reached)[:5]
    assert descent_reaches_goal(f, which) == 1.0


@pytest.mark.parametrize('name', ['two_room', 'horseshoe'])
@pytest.mark.parametrize('which', ['dirichlet', 'neumann'])
def test_streamlines_reach_goal_from_every_free_cell(name, which, two_room, horseshoe):
    f = fields_of(name, two_room, horseshoe)
    outcome = streamline_outcome(f, which)
    assert np.all(outcome[f.free] == 1), {v: int((outcome[f.free] == v).sum()) for v in (-2, -1, 0)}
    assert streamline_reaches_goal(f, which) == 1.0


def _descent_outcome_reference(values, free, goal, which):
    """The descent check as first written: one ``np.where`` per move (the reference of the in-place one)."""
    from harmonic_field.checks import _MOVES
    from harmonic_field.grid import shifted
    rows, cols = free.shape
    score = np.where(free, values if which == 'dirichlet' else -values, -np.inf)
    sp, fp = np.pad(score, 1, constant_values=-np.inf), np.pad(free, 1)
    flat = np.arange(rows * cols).reshape(rows, cols)
    best, nxt = score.copy(), flat.copy()
    for dr, dc in _MOVES:
        cand = shifted(sp, dr, dc)
        if dr and dc:
            cand = np.where(shifted(fp, dr, 0) & shifted(fp, 0, dc), cand, -np.inf)
        better = cand > best
        best = np.where(better, cand, best)
        nxt = np.where(better, flat + dr * cols + dc, nxt)
    nxt = np.where(free & ~goal, nxt, flat).ravel()
    while not np.array_equal(nxt[nxt], nxt):
        nxt = nxt[nxt]
    return free & goal.ravel()[nxt].reshape(rows, cols)


def test_descent_outcome_equals_the_per_move_reference(two_room):
    """Random potentials on random walls, with ties between neighbours (values on a coarse lattice) and
    plateaus, both kinds: the same cells reach the goal as with the reference loop."""
    import dataclasses
    rng = np.random.default_rng(11)
    for trial in range(40):
        shape = (int(rng.integers(3, 30)), int(rng.integers(3, 30)))
        free = rng.random(shape) > 0.25
        goal = free & (rng.random(shape) > 0.9)
        values = np.round(rng.random(shape) * rng.choice([3, 20, 1000]), 0) / 7.0
        values[goal] = 1.0 if trial % 2 else 0.0
        which = 'dirichlet' if trial % 2 else 'neumann'
        f = dataclasses.replace(two_room, free=free, goal=goal, p_dirichlet=values, phi_neumann=values)
        got = descent_outcome(f, which)
        assert_array_equal(got, _descent_outcome_reference(values, free, goal, which))
    for which in ('dirichlet', 'neumann'):
        assert_array_equal(descent_outcome(two_room, which),
                           _descent_outcome_reference(two_room.potential(which), two_room.free, two_room.goal, which))


def test_descent_detects_a_broken_field(two_room):
    """The acceptance checks can fail: a potential with a plateau traps the descent."""
    import dataclasses
    f = two_room
    p = f.p_dirichlet.copy()
    p[10:20, 10:20] = p[10:20, 10:20].max()  # a flat plateau in the left room
    broken = dataclasses.replace(f, p_dirichlet=p)
    assert descent_reaches_goal(broken, 'dirichlet') < 1.0
    d = f.dir_dirichlet.copy()
    d[f.free] = (1.0, 0.0)  # everything eastwards: streamlines hit the walls
    assert streamline_reaches_goal(dataclasses.replace(f, dir_dirichlet=d), 'dirichlet') < 0.2


def test_field_facts_on_the_two_maps(two_room, horseshoe):
    """Precision facts the design relies on (also reported by the benchmark)."""
    assert 1e-8 < two_room.stats['dirichlet']['min_positive'] < 1e-6
    assert horseshoe.stats['dirichlet']['min_positive'] < 1e-25
    for f in (two_room, horseshoe):
        assert f.stats['dirichlet']['underflow_cells'] == 0
        assert f.stats['dirichlet']['symmetric_pivots'] and f.stats['neumann']['symmetric_pivots']


# ----------------------------------------------------------------------------- precision


def corridor_map(width=8, length=720):
    """A straight corridor of `width` free c-space cells and `length` cells, walls one cell thick."""
    data = np.full((width + 4, length + 4), 100, np.int8)
    data[1:width + 3, 1:length + 3] = 0  # robot_radius = 1 cell eats one row on each side
    return OccupancyMap(data, RES, (0.0, 0.0))


def test_long_corridor_directions_correct_below_1e_100():
    width, length = 8, 860
    omap = corridor_map(width, length)
    # the goal sits on the corridor axis (a row boundary), so the goal region is symmetric
    goal_xy = (omap.center_of(0, 5)[0], (2 + width // 2) * RES)
    f = compute_fields(omap, goal_xy)
    assert f.free.sum() == width * length
    p = f.p_dirichlet
    active = f.free & ~f.goal
    assert p[active].min() < 1e-100
    assert f.stats['dirichlet']['underflow_cells'] == 0
    assert f.stats['dirichlet']['min_gradient_norm'] < 1e-100
    # every free non-goal cell has a strictly better 4-neighbour (discrete max principle holds
    # numerically everywhere, far end included)
    padded = np.pad(np.where(f.free, p, -1.0), 1, constant_values=-1.0)
    best = np.max([padded[2:, 1:-1], padded[:-2, 1:-1], padded[1:-1, 2:], padded[1:-1, :-2]], axis=0)
    assert np.all(best[active] > p[active])
    # beyond the goal region every direction points back along the corridor (-x), and the
    # field is mirror-symmetric across the corridor axis
    goal_col = omap.cell_of(*goal_xy)[1]
    far = active & (np.arange(omap.shape[1])[None, :] > goal_col + 3)
    assert np.all(f.dir_dirichlet[far][:, 0] < 0)
    rows = np.nonzero(f.free.any(axis=1))[0]
    d = f.dir_dirichlet[rows][:, goal_col + 4:length + 2]
    assert_allclose(d[:, :, 0], d[::-1, :, 0], atol=1e-6)
    assert_allclose(d[:, :, 1], -d[::-1, :, 1], atol=1e-6)
    # away from the goal and the far end the fundamental mode p ~ sin(pi j / 9) exp(-t1 c) is all
    # that is left (the next symmetric mode has decayed by 1e-20 after 80 cells), so
    # p(c + 1) / p(c) = exp(-t1) with cosh t1 = 2 - cos(pi / 9), and the central-difference
    # direction is that of (-sinh t1, sin(pi / 9) cot(pi j / 9)), j = 1..8 across the corridor
    t1 = math.acosh(2.0 - math.cos(math.pi / (width + 1)))
    cols = np.arange(goal_col + 80, length + 2 - 120)
    assert p[rows][:, cols].max() < 1e-10 and p[rows][:, cols].min() < 1e-100
    ratio = p[rows][:, cols + 1] / p[rows][:, cols]
    assert_allclose(ratio, math.exp(-t1), rtol=1e-9)
    j = np.arange(1, width + 1)
    ex = np.full(width, -math.sinh(t1))
    ey = math.sin(math.pi / (width + 1)) / np.tan(math.pi * j / (width + 1))
    expected = np.stack([ex, ey], axis=-1) / np.hypot(ex, ey)[:, None]
    got = f.dir_dirichlet[rows][:, cols]
    assert_allclose(got, np.broadcast_to(expected[:, None, :], got.shape), atol=2e-6)
    assert descent_reaches_goal(f, 'dirichlet') == 1.0
    assert streamline_reaches_goal(f, 'dirichlet') == 1.0


def test_underflow_in_fields_is_reported():
    data = np.full((5, 707), 100, np.int8)
    data[2, 1:702] = 0      # a 1-cell-wide corridor, 701 cells long ...
    data[1:4, 702:706] = 0  # ... into a small room (so it is no dead-end spur)
    omap = OccupancyMap(data, RES, (0.0, 0.0))
    f = compute_fields(omap, omap.center_of(2, 1), goal_radius=0.0, robot_radius=0.0)
    assert f.dead_end_cells == 0
    stats = f.stats['dirichlet']
    assert stats['underflow_cells'] > 100
    assert 'float64 exponent limit' in stats['warning']
    # cells whose p became exactly 0 have no direction, and that is counted
    zero = f.free & ~f.goal & (f.p_dirichlet == 0)
    assert zero.any()
    assert stats['zero_direction_cells'] == int(zero.sum())
    assert np.all(f.dir_dirichlet[zero] == 0)
    assert descent_reaches_goal(f, 'dirichlet') < 1.0


def test_a_map_too_big_for_memory_is_refused_before_the_solve(monkeypatch):
    """The solve's memory is estimated first; more than is available gives a one-line FieldError naming
    the need, what is available and what to do, and below twice the need the fields solve one at a time."""
    import harmonic_field.fields as fields_mod
    from harmonic_field.laplace import solve_memory_bytes
    data = np.zeros((40, 60), np.int8)
    data[[0, -1], :] = data[:, [0, -1]] = 100
    omap = OccupancyMap(data, 0.1, (-3.0, -2.0))
    n = int((data == 0).sum())
    monkeypatch.setattr(fields_mod, 'available_memory_bytes', lambda: solve_memory_bytes(n) // 2)
    with pytest.raises(FieldError) as err:
        compute_fields(omap, (0.0, 0.0), robot_radius=0.0)
    msg = str(err.value)
    assert '\n' not in msg and 'GB to solve' in msg and 'GB is available' in msg and 'coarser map' in msg
    monkeypatch.setattr(fields_mod, 'available_memory_bytes', lambda: int(1.5 * solve_memory_bytes(n)))
    f = compute_fields(omap, (0.0, 0.0), robot_radius=0.0)
    assert f.stats['memory']['parallel'] is False
    assert descent_reaches_goal(f, 'neumann') == 1.0


def test_solve_memory_estimate_bounds_the_measured_warehouse_peak():
    """The estimate is an upper one: the Nav2 warehouse (1,312,018 unknowns) peaked at 1.35 GB per field."""
    from harmonic_field.laplace import solve_memory_bytes
    assert 1.35e9 < solve_memory_bytes(1_312_018) < 2.5e9
    assert solve_memory_bytes(4 * 10**6) > 3 * solve_memory_bytes(10**6)


# -- the CHOLMOD Neumann solve in a forked child -------------------------------------------------------------

needs_cvxopt = pytest.mark.skipif(
    _cvxopt_cholmod() is None,
    reason='cvxopt (CHOLMOD) is not installed: every solve takes SuperLU')


def _without_seconds(stats):
    return {k: _without_seconds(v) if isinstance(v, dict) else v for k, v in stats.items()
            if 'seconds' not in k and k not in ('forked', 'available_bytes', 'forked_child_private_bytes')}


@needs_cvxopt
def test_the_forked_cholmod_neumann_solve_equals_the_sequential_one(two_room):
    """With CHOLMOD the Neumann solve runs in a child forked after the shared analysis: the same fields
    to the bit, and the same statistics (times aside) as one solve after the other."""
    forked = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod')
    serial = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod', parallel=False)
    assert forked.stats['neumann']['forked'] is True and 'forked' not in serial.stats['neumann']
    assert forked.stats['neumann']['analysis_reused'] is True
    assert forked.stats['memory']['parallel'] is True and serial.stats['memory']['parallel'] is False
    for name in ('p_dirichlet', 'phi_neumann', 'dir_dirichlet', 'dir_neumann'):
        assert_array_equal(getattr(forked, name), getattr(serial, name))
    a, b = _without_seconds(forked.stats), _without_seconds(serial.stats)
    a['memory'].pop('parallel'), b['memory'].pop('parallel')
    assert a == b


@needs_cvxopt
def test_a_forked_neumann_solve_that_dies_is_solved_again_in_the_process(two_room, monkeypatch):
    """A child killed on its way (the kernel's OOM killer, say) costs time, not the fields: the Neumann
    field is solved in the process, and the stats say why."""
    import os
    import signal
    import harmonic_field.fields as fields_mod
    parent, solve = os.getpid(), fields_mod.solve_neumann

    def dies_in_the_child(*args, **kwargs):
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return solve(*args, **kwargs)

    monkeypatch.setattr(fields_mod, 'solve_neumann', dies_in_the_child)
    f = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod')
    serial = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod', parallel=False)
    assert f.stats['neumann']['forked'] is False
    assert 'signal 9 (SIGKILL)' in f.stats['neumann']['fork_failure']
    assert_array_equal(f.phi_neumann, serial.phi_neumann)
    assert_array_equal(f.dir_neumann, serial.dir_neumann)


@pytest.mark.parametrize('solver', ['superlu', pytest.param('cholmod', marks=needs_cvxopt)])
def test_side_by_side_only_within_the_memory_budget(two_room, solver):
    """parallel_bytes bounds what the two solves side by side may take (the estimate of both): below it
    they run one after the other, with the same fields to the bit."""
    from harmonic_field.laplace import solve_memory_bytes
    both = 2 * solve_memory_bytes(int(two_room.free.sum()))
    inside = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver=solver, parallel_bytes=both)
    below = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver=solver, parallel_bytes=both - 1)
    never = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver=solver, parallel_bytes=0)
    assert inside.stats['memory']['parallel'] is True
    assert below.stats['memory']['parallel'] is False and never.stats['memory']['parallel'] is False
    assert inside.stats['neumann'].get('forked') is (True if solver == 'cholmod' else None)
    assert 'forked' not in below.stats['neumann'] and 'forked' not in never.stats['neumann']
    for f in (below, never):
        assert_array_equal(f.phi_neumann, inside.phi_neumann)
        assert_array_equal(f.dir_dirichlet, inside.dir_dirichlet)


@needs_cvxopt
def test_the_hint_names_the_budget_that_solves_cholmods_fields_side_by_side(two_room, monkeypatch):
    """Where CHOLMOD solved the fields one after the other with memory and CPUs to spare, the hint (which
    `hnav field` and the field node print) names a parallel_solve_gb that solves them side by side."""
    import os
    from harmonic_field.fields import side_by_side, side_by_side_hint
    monkeypatch.setattr(os, 'cpu_count', lambda: 2)
    held = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod', parallel_bytes=0)
    hint = side_by_side_hint(held)
    gb = float(hint.split('parallel_solve_gb:=')[1].split()[0])
    assert hint.startswith('the two fields were solved one after the other') and '\n' not in hint
    assert side_by_side(held)['needs_gb'] <= gb
    again = compute_fields(two_room.omap, TWO_ROOM_GOAL, solver='cholmod', parallel_bytes=gb * 1e9)
    assert side_by_side(again)['solved'] and side_by_side(again)['neumann_forked']
    assert side_by_side_hint(again) is None
    assert side_by_side_hint(compute_fields(two_room.omap, TWO_ROOM_GOAL, parallel_bytes=0)) is None   # SuperLU
    monkeypatch.setattr(os, 'cpu_count', lambda: 1)
    assert side_by_side_hint(held) is None                  # one CPU: nothing to gain
