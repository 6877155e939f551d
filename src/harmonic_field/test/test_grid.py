"""Configuration space, connectivity, goal regions and geodesic distance."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

try:
    import harmonic_field  # noqa: F401
except ImportError:  # running from a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harmonic_field.grid import connected_to, geodesic_distance, goal_region, inflate
from harmonic_field.maps import OccupancyMap


def brute_inflate(obstacles, radius_cells):
    """Reference: every cell against every obstacle centre, the outside ring included."""
    rows, cols = obstacles.shape
    padded = np.pad(obstacles, 1, constant_values=True)
    orr, occ = np.nonzero(padded)
    orr = orr - 1
    occ = occ - 1
    out = np.zeros_like(obstacles)
    for r in range(rows):
        for c in range(cols):
            d2 = (orr - r) ** 2 + (occ - c) ** 2
            out[r, c] = d2.min() <= radius_cells ** 2 + 1e-12
    return out


def test_inflate_small_exact_case():
    obs = np.zeros((7, 9), bool)
    obs[3, 4] = True
    got = inflate(obs, 0.15, 0.1)  # 1.5 cells: the 8 neighbours are at 1 and 1.414
    expected = np.array([
        [1, 1, 1, 1, 1, 1, 1, 1, 1],
        [1, 0, 0, 0, 0, 0, 0, 0, 1],
        [1, 0, 0, 1, 1, 1, 0, 0, 1],
        [1, 0, 0, 1, 1, 1, 0, 0, 1],
        [1, 0, 0, 1, 1, 1, 0, 0, 1],
        [1, 0, 0, 0, 0, 0, 0, 0, 1],
        [1, 1, 1, 1, 1, 1, 1, 1, 1],
    ], bool)
    # the outside ring blocks only the edge cells (distance 1; the next ones are at 2)
    assert_array_equal(got, expected)


def test_inflate_radius_is_inclusive_despite_rounding():
    inner = np.zeros((21, 30), bool)
    inner[10, 10] = True
    got = inflate(inner, 0.2, 0.05)  # exactly 4 cells
    assert got[10, 14] and got[10, 6] and got[14, 10]
    assert not got[10, 15] and not got[15, 10]


def test_inflate_matches_brute_force_on_random_maps():
    rng = np.random.default_rng(1)
    for radius in (0.0, 0.1, 0.25, 0.35):
        obs = rng.random((13, 17)) < 0.08
        before = obs.copy()
        assert_array_equal(inflate(obs, radius, 0.1), brute_inflate(obs, radius / 0.1))
        assert_array_equal(obs, before)  # inputs untouched


def test_inflate_validates():
    with pytest.raises(ValueError, match='radius_m'):
        inflate(np.zeros((2, 2), bool), -0.1, 0.1)
    with pytest.raises(ValueError, match='resolution'):
        inflate(np.zeros((2, 2), bool), 0.1, 0.0)
    with pytest.raises(ValueError, match='boolean'):
        inflate(np.zeros((2, 2)), 0.1, 0.1)


def test_connected_to_is_four_connected():
    free = np.array([[1, 1, 0, 0],
                     [0, 0, 1, 1],
                     [1, 0, 1, 0]], bool)
    seed = np.zeros_like(free)
    seed[0, 0] = True
    assert_array_equal(connected_to(free, seed), [[1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    seed[2, 2] = True
    assert_array_equal(connected_to(free, seed), [[1, 1, 0, 0], [0, 0, 1, 1], [0, 0, 1, 0]])
    only_blocked = np.zeros_like(free)
    only_blocked[0, 3] = True
    assert not connected_to(free, only_blocked).any()


def test_goal_region():
    data = np.zeros((7, 7), np.int8)
    data[3, 4] = 100
    m = OccupancyMap(data, 0.5, (-1.0, -1.0))
    centre = m.center_of(3, 3)
    region = goal_region(m, centre, 0.5)
    expected = np.zeros((7, 7), bool)
    expected[[2, 3, 4, 3], [3, 2, 3, 3]] = True  # (3, 4) is occupied
    assert_array_equal(region, expected)
    # radius 0 still contains the goal's own cell, even off-centre
    region = goal_region(m, (centre[0] + 0.2, centre[1] - 0.2), 0.0)
    assert region.sum() == 1 and region[3, 3]
    with pytest.raises(ValueError, match='outside the map'):
        goal_region(m, (10.0, 0.0), 0.5)
    # a caller-supplied free mask restricts the region
    free = np.ones((7, 7), bool)
    free[2, 3] = False
    assert not goal_region(m, centre, 0.5, free=free)[2, 3]


def test_geodesic_distance_four_connected():
    free = np.ones((4, 5), bool)
    free[1:3, 2] = False
    free[3, 2] = False
    seed = np.zeros_like(free)
    seed[2, 0] = True
    d = geodesic_distance(free, seed)
    expected = np.array([
        [2, 3, 4, 5, 6],
        [1, 2, np.inf, 6, 7],
        [0, 1, np.inf, 7, 8],
        [1, 2, np.inf, 8, 9],
    ])
    assert_array_equal(d, expected)


def test_geodesic_distance_eight_connected_no_corner_cutting():
    free = np.ones((3, 3), bool)
    seed = np.zeros_like(free)
    seed[0, 0] = True
    d = geodesic_distance(free, seed, connectivity=8)
    assert d[2, 2] == pytest.approx(2 * math.sqrt(2))
    assert d[0, 2] == 2.0
    # a diagonal between two blocked cells is not a passage
    free = np.array([[1, 0], [0, 1]], bool)
    seed = np.zeros_like(free)
    seed[0, 0] = True
    assert np.isinf(geodesic_distance(free, seed, connectivity=8)[1, 1])


def test_geodesic_distance_unreachable_and_validation():
    free = np.array([[1, 0, 1]], bool)
    seed = np.array([[1, 0, 0]], bool)
    assert_array_equal(geodesic_distance(free, seed), [[0, np.inf, np.inf]])
    assert np.isinf(geodesic_distance(free, np.zeros_like(free))).all()
    with pytest.raises(ValueError, match='connectivity'):
        geodesic_distance(free, seed, connectivity=6)


def test_geodesic_distance_large_grid_is_exact():
    free = np.ones((1024, 1024), bool)
    free[100:900, 512] = False  # a wall to walk around
    seed = np.zeros_like(free)
    seed[500, 0] = True
    d = geodesic_distance(free, seed)
    rr, cc = np.mgrid[0:1024, 0:1024]
    left = cc < 512
    assert_array_equal(d[left], (np.abs(rr - 500) + cc)[left])
    # right of the wall: around its lower end (row 99) or its upper end (row 900)
    via_low = np.abs(500 - 99) + 512 + np.abs(rr - 99) + (cc - 512)
    via_high = np.abs(900 - 500) + 512 + np.abs(rr - 900) + (cc - 512)
    right = (cc > 512) & (rr >= 100) & (rr < 900)
    assert_array_equal(d[right], np.minimum(via_low, via_high)[right])


def _adjacency_by_coo(free):
    """The reference: pairs of 4-adjacent free cells as COO triplets, converted and sorted by scipy."""
    from scipy import sparse
    rows, cols = free.shape
    n = rows * cols
    idx = np.arange(n).reshape(rows, cols)
    h = free[:, :-1] & free[:, 1:]
    v = free[:-1, :] & free[1:, :]
    a = np.concatenate([idx[:, :-1][h], idx[:-1, :][v]])
    b = np.concatenate([idx[:, 1:][h], idx[1:, :][v]])
    graph = sparse.csr_matrix((np.ones(2 * a.size, np.int8), (np.concatenate([a, b]), np.concatenate([b, a]))),
                              shape=(n, n))
    graph.sort_indices()
    return graph.indptr, graph.indices


@pytest.mark.parametrize('shape', [(1, 1), (1, 9), (9, 1), (2, 2), (37, 51), (120, 90)])
@pytest.mark.parametrize('density', [0.0, 0.4, 0.9, 1.0])
def test_adjacency_written_directly_equals_scipys_conversion(shape, density):
    """The 4-neighbour CSR of the geodesic distance, written directly: the arrays (and index dtype) of
    the COO -> CSR conversion it replaced, so the distances are unchanged."""
    from harmonic_field import grid
    free = np.random.default_rng([*shape, int(density * 10)]).random(shape) < density
    grid._ADJACENCY_CACHE.clear()
    got, ref = grid._adjacency(free), _adjacency_by_coo(free)
    for g, r in zip(got, ref):
        assert g.dtype == r.dtype
        np.testing.assert_array_equal(g, r)
