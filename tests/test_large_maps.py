"""Large maps (issue part 1): the warehouse floor plan, fields on it, and the GRID_ND ordering.

The full-size warehouse (1000 x 1700 cells) is only generated here (0.1 s), never solved: the
fields are solved on the same layout at scale 0.25 (250 x 425 cells at 0.12 m). The solve times
of the large maps are measured by benchmarks/scaling.py, not asserted here.
"""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy import ndimage

from harmonic_field.checks import descent_outcome
from harmonic_field.fields import FieldError, compute_fields
from harmonic_field.grid import inflate
from harmonic_field.laplace import (_cvxopt_cholmod, default_neumann_source, grid_nested_dissection,
                                    solve_dirichlet, solve_neumann)
from harmonic_field.maps import load_map, obstacle_mask
from harmonic_nav.warehouse import (FULL_RESOLUTION, FULL_SHAPE, GOAL_XY, ISLANDS_MIN,
                                    warehouse_grid, warehouse_map, write_warehouse)

ROOT = Path(__file__).resolve().parents[1]

SCALE = 0.25
ROBOT_RADIUS = 0.2


def islands(omap, robot_radius=0.0):
    """Number of 4-connected free regions (c-space) other than the one holding the goal."""
    free = ~inflate(obstacle_mask(omap), robot_radius, omap.resolution)
    labels, count = ndimage.label(free)
    return count - 1, labels, labels[omap.cell_of(*GOAL_XY)]


@pytest.fixture(scope='module')
def small_yaml(tmp_path_factory):
    return write_warehouse(tmp_path_factory.mktemp('warehouse'), SCALE)


@pytest.fixture(scope='module')
def small_fields(small_yaml):
    return compute_fields(load_map(small_yaml), GOAL_XY, robot_radius=ROBOT_RADIUS)


# ----------------------------------------------------------------------------- the generator


def test_full_warehouse_shape_resolution_and_islands():
    omap = warehouse_map()
    assert omap.shape == FULL_SHAPE == (1000, 1700)
    assert omap.resolution == pytest.approx(FULL_RESOLUTION, rel=1e-7)
    assert omap.shape[0] * omap.shape[1] == 1_700_000
    count, labels, main = islands(omap)
    assert count >= ISLANDS_MIN >= 200
    sizes = np.bincount(labels.ravel())
    others = np.delete(sizes, [0, main])
    assert sizes[main] > 10 * others.max()          # one main floor, the rest small enclosures
    assert obstacle_mask(omap)[[0, -1], :].all() and obstacle_mask(omap)[:, [0, -1]].all()


def test_warehouse_is_deterministic_and_keeps_its_layout_at_reduced_scale():
    a, b = warehouse_grid(SCALE), warehouse_grid(SCALE)
    assert_array_equal(a, b)
    assert a.shape == (250, 425)
    assert set(np.unique(a).tolist()) == {0, 205, 254}
    full, small = warehouse_map(), warehouse_map(SCALE)
    assert small.width_m == pytest.approx(full.width_m, rel=1e-6)
    assert islands(small)[0] == islands(full)[0]      # same rooms, racks and enclosures
    # the enclosures stay islands in the configuration space of a 0.2 m robot
    assert islands(small, ROBOT_RADIUS)[0] >= ISLANDS_MIN
    with pytest.raises(ValueError, match='scale'):
        warehouse_grid(0.0)
    with pytest.raises(ValueError, match='scale'):
        warehouse_grid(1.5)


def test_warehouse_nav2_round_trip(small_yaml):
    omap = load_map(small_yaml)
    ref = warehouse_map(SCALE)
    assert_array_equal(omap.data, ref.data)
    assert omap.resolution == ref.resolution
    assert omap.origin == (0.0, 0.0)
    pgm = small_yaml.with_suffix('.pgm').read_bytes()
    assert pgm.startswith(b'P5\n# CREATOR: harmonic_nav warehouse.py')
    assert len(pgm) > 250 * 425


# ----------------------------------------------------------------------------- fields on it


def test_fields_on_the_warehouse(small_fields):
    f = small_fields
    count, labels, main = islands(f.omap, ROBOT_RADIUS)
    cspace = labels > 0
    assert f.cut_off_cells == int((cspace & (labels != main)).sum()) > 0
    cut = cspace & ~f.free & (labels != main)
    assert cut.sum() == f.cut_off_cells
    # islands: potentials 0 (phi 0 outside free), no direction, no error
    for grid in (f.p_dirichlet, f.phi_neumann, f.dir_dirichlet, f.dir_neumann):
        assert not grid[cut].any()
    # every free cell connected to the goal descends to it, in both fields
    for which in ('dirichlet', 'neumann'):
        assert descent_outcome(f, which)[f.free].all(), which
        assert f.stats[which]['zero_direction_cells'] == 0
        norms = np.hypot(*np.moveaxis(f.directions(which)[f.free & ~f.goal], -1, 0))
        assert_allclose(norms, 1.0, rtol=1e-6)
    assert f.stats['dirichlet']['underflow_cells'] == 0
    assert 0 < f.p_dirichlet[f.free].min() < 1e-20  # far aisles: tiny but resolved
    assert f.stats['dirichlet']['symmetric_pivots'] and f.stats['neumann']['symmetric_pivots']


def test_grid_nd_fields_equal_the_default_on_the_warehouse(small_fields, small_yaml):
    g = compute_fields(load_map(small_yaml), GOAL_XY, robot_radius=ROBOT_RADIUS,
                       permc_spec='GRID_ND')
    f = small_fields
    assert_array_equal(g.free, f.free)
    assert g.stats['dirichlet']['permc_spec'] == 'GRID_ND'
    assert g.stats['dirichlet']['symmetric_pivots'] and g.stats['neumann']['symmetric_pivots']
    assert_allclose(g.p_dirichlet, f.p_dirichlet, rtol=1e-11, atol=0)     # p down to ~1e-38
    # phi is O(1) but the Neumann system is worse conditioned (measured 1.2e-11 apart)
    assert_allclose(g.phi_neumann, f.phi_neumann, rtol=1e-9, atol=1e-300)
    for which in ('dirichlet', 'neumann'):
        assert descent_outcome(g, which)[g.free].all()
    with pytest.raises(FieldError, match='permc_spec'):
        compute_fields(f.omap, GOAL_XY, permc_spec='METIS')


@pytest.mark.skipif(_cvxopt_cholmod() is None,
                    reason='cvxopt (CHOLMOD) is not installed')
def test_cholmod_fields_equal_superlus_on_the_warehouse(small_fields, small_yaml):
    """CHOLMOD (what the full warehouse takes by default) against SuperLU (what this scaled one takes):
    the same potentials to rounding, down to p ~ 1e-38, and descent from every free cell."""
    f = small_fields
    assert f.stats['dirichlet']['solver'] == 'superlu' and f.stats['solver'] == 'superlu'
    g = compute_fields(load_map(small_yaml), GOAL_XY, robot_radius=ROBOT_RADIUS, solver='cholmod')
    assert g.stats['dirichlet']['solver'] == g.stats['neumann']['solver'] == g.stats['solver'] == 'cholmod'
    assert g.stats['neumann']['analysis_reused'] is True      # one analysis for both fields
    assert_array_equal(g.free, f.free)
    assert_allclose(g.p_dirichlet, f.p_dirichlet, rtol=1e-11, atol=0)
    assert_allclose(g.phi_neumann, f.phi_neumann, rtol=1e-9, atol=1e-300)
    for which in ('dirichlet', 'neumann'):
        assert descent_outcome(g, which)[g.free].all()


# ----------------------------------------------------------------------------- GRID_ND solver
# (its relative accuracy in long corridors, against the closed form: src/harmonic_field/test/test_laplace.py)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_grid_nd_equals_the_default_on_random_rooms(seed):
    rng = np.random.default_rng(seed)
    free = rng.random((40, 57)) > 0.25
    goal = np.zeros_like(free)
    goal[20, 28] = free[20, 28] = True
    ref = solve_dirichlet(free, goal)
    got = solve_dirichlet(free, goal, permc_spec='GRID_ND')
    assert_allclose(got, ref, rtol=1e-11, atol=0)
    reach = ndimage.label(free)[0]
    reach = reach == reach[20, 28]
    source = default_neumann_source(reach, goal)
    assert_allclose(solve_neumann(reach, goal, source, permc_spec='GRID_ND'),
                    solve_neumann(reach, goal, source), rtol=1e-9, atol=1e-300)


def test_grid_nested_dissection_is_a_fill_reducing_permutation():
    cells = np.ones((48, 96), bool)
    cells[:, 47:49] = False
    cells[20:24, 47:49] = True                        # a 2-cell wall with a doorway
    perm = grid_nested_dissection(cells)
    assert_array_equal(np.sort(perm), np.arange(cells.sum()))
    goal = np.zeros_like(cells)
    goal[22, 80] = True
    nnz = {}
    for spec in ('NATURAL', 'GRID_ND'):
        stats = {}
        solve_dirichlet(cells, goal, permc_spec=spec, stats=stats)
        nnz[spec] = stats['factor_nnz']
    assert nnz['GRID_ND'] < 0.6 * nnz['NATURAL']
    # the first separator is the doorway (the line with the fewest cells): eliminated last
    index = np.full(cells.shape, -1)
    index[cells] = np.arange(cells.sum())
    door = index[20:24, 47]
    assert set(perm[-door.size:].tolist()) == set(door.tolist())
    for bad in ({'leaf': 0}, {'leaf': 2.5}, {'band': 0.5}, {'band': -0.1}):
        with pytest.raises(ValueError):
            grid_nested_dissection(cells, **bad)
    with pytest.raises(ValueError, match='permc_spec'):
        solve_dirichlet(cells, goal, permc_spec='METIS')


def test_islands_are_left_out_of_the_dirichlet_system():
    free = np.zeros((12, 30), bool)
    free[1:11, 1:14] = True                           # the goal's room
    free[1:11, 16:29] = True                          # a closed room: an island
    goal = np.zeros_like(free)
    goal[5, 5] = True
    for spec in ('MMD_AT_PLUS_A', 'GRID_ND'):
        stats = {}
        p = solve_dirichlet(free, goal, stats=stats, permc_spec=spec)
        assert stats['unknowns'] == 10 * 13 - 1
        assert not p[:, 15:].any()
        alone = free.copy()
        alone[:, 15:] = False
        assert_allclose(p, solve_dirichlet(alone, goal), rtol=1e-14, atol=0)
    sor = solve_dirichlet(free, goal, method='sor', tol=1e-12)
    assert not sor[:, 15:].any()


# ----------------------------------------------------------------------------- the benchmark's helpers


def test_scaling_benchmark_fit_and_layout():
    spec = importlib.util.spec_from_file_location('scaling', ROOT / 'benchmarks' / 'scaling.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    cells = [1e4, 4e4, 1.6e5, 6.4e5]
    assert mod.fit_exponent(cells, [3e-6 * c ** 1.25 for c in cells]) == pytest.approx(1.25)
    assert mod.fit_exponent([1e4], [1.0]) is None
    data = mod.two_room_occupancy(128, 128)
    assert data.shape == (128, 128) and (data == 0).sum() > 0.9 * 126 * 126


def test_a_shared_order_gives_the_same_fields():
    rng = np.random.default_rng(7)
    free = rng.random((30, 45)) > 0.2
    goal = np.zeros_like(free)
    goal[15, 20] = free[15, 20] = True
    reach = ndimage.label(free)[0]
    free = reach == reach[15, 20]
    source = default_neumann_source(free, goal)
    order = grid_nested_dissection(free)
    for solve, masks in ((solve_dirichlet, (free, goal)), (solve_neumann, (free, goal, source))):
        own = solve(*masks, permc_spec='GRID_ND')
        shared = solve(*masks, permc_spec='GRID_ND', order=order)
        assert_allclose(shared, own, rtol=1e-11, atol=1e-300)
        with pytest.raises(ValueError, match='permutation'):
            solve(*masks, permc_spec='GRID_ND', order=order[:-1])
        with pytest.raises(ValueError, match='permutation'):
            solve(*masks, permc_spec='GRID_ND', order=np.zeros_like(order))
        with pytest.raises(ValueError, match='GRID_ND'):
            solve(*masks, order=order)
