"""Laplace solvers: dense gold references, maximum principle, SOR, relative precision."""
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

from harmonic_field.laplace import (UNDERFLOW_LEVEL, _cvxopt_cholmod, default_neumann_source,
                                    laplacian_residual, solve_dirichlet, solve_neumann)

NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def small_map():
    """7 x 9 room with an L-shaped obstacle; goal two cells at the right."""
    free = np.ones((7, 9), bool)
    free[2:5, 3] = False
    free[4, 3:6] = False
    goal = np.zeros_like(free)
    goal[3, 7] = goal[3, 8] = True
    return free, goal


def dense_reference(free, goal, source=None):
    """Gold reference: assemble cell by cell with Python loops, solve with numpy.linalg.solve."""
    rows, cols = free.shape
    fixed = goal.copy() if source is None else goal | source
    cells = [(r, c) for r in range(rows) for c in range(cols) if free[r, c] and not fixed[r, c]]
    index = {cell: k for k, cell in enumerate(cells)}
    a = np.zeros((len(cells), len(cells)))
    b = np.zeros(len(cells))
    for k, (r, c) in enumerate(cells):
        for dr, dc in NEIGHBOURS:
            rn, cn = r + dr, c + dc
            inside = 0 <= rn < rows and 0 <= cn < cols
            if source is None:  # Dirichlet on p: every neighbour counts, blocked/outside = 0
                a[k, k] += 1
                if inside and (rn, cn) in index:
                    a[k, index[(rn, cn)]] -= 1
                elif inside and goal[rn, cn]:
                    b[k] += 1
            else:  # Neumann: only free neighbours
                if not inside or not free[rn, cn]:
                    continue
                a[k, k] += 1
                if (rn, cn) in index:
                    a[k, index[(rn, cn)]] -= 1
                elif source[rn, cn]:
                    b[k] += 1
    x = np.linalg.solve(a, b)
    out = np.zeros(free.shape)
    for (r, c), v in zip(cells, x):
        out[r, c] = v
    out[goal] = 0.0 if source is not None else 1.0
    if source is not None:
        out[source] = 1.0
    return out


def neighbour_values(values, free, r, c, kind):
    rows, cols = free.shape
    out = []
    for dr, dc in NEIGHBOURS:
        rn, cn = r + dr, c + dc
        if 0 <= rn < rows and 0 <= cn < cols and free[rn, cn]:
            out.append(values[rn, cn])
        elif kind == 'dirichlet':
            out.append(0.0)
    return out


# ----------------------------------------------------------------------------- gold references


def test_dirichlet_matches_dense_solve():
    free, goal = small_map()
    stats = {}
    p = solve_dirichlet(free, goal, stats=stats)
    assert_allclose(p, dense_reference(free, goal), rtol=1e-12, atol=0)
    assert stats['symmetric_pivots'] is True
    assert stats['residual'] < 1e-14
    assert stats['underflow_cells'] == 0


def test_neumann_matches_dense_solve():
    free, goal = small_map()
    source = np.zeros_like(free)
    source[0, 0] = True
    phi = solve_neumann(free, goal, source)
    assert_allclose(phi, dense_reference(free, goal, source), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize('kind', ['dirichlet', 'neumann'])
def test_sor_agrees_with_direct(kind):
    free, goal = small_map()
    source = np.zeros_like(free)
    source[6, 0] = True
    residuals = []
    stats = {}
    if kind == 'dirichlet':
        direct = solve_dirichlet(free, goal)
        sor = solve_dirichlet(free, goal, method='sor', tol=1e-10, residuals=residuals, stats=stats)
    else:
        direct = solve_neumann(free, goal, source)
        sor = solve_neumann(free, goal, source, method='sor', tol=1e-10, residuals=residuals,
                            stats=stats)
    assert stats['converged'] and stats['iterations'] > 5
    assert len(residuals) == stats['iterations'] + 1
    assert residuals[-1] <= 1e-10 < residuals[0]
    # the residual recorded by the SOR loop is the true one of the returned values
    fixed = goal if kind == 'dirichlet' else goal | source
    assert laplacian_residual(sor, free, fixed, kind) == pytest.approx(residuals[-1], rel=1e-3,
                                                                      abs=1e-14)
    assert_allclose(sor, direct, atol=1e-6, rtol=0)


def test_sor_iteration_cap_is_reported():
    free, goal = small_map()
    stats = {}
    residuals = []
    solve_dirichlet(free, goal, method='sor', tol=1e-14, maxiter=3, stats=stats, residuals=residuals)
    assert stats['converged'] is False and stats['iterations'] == 3
    assert 'maxiter=3' in stats['warning']
    assert len(residuals) == 4


def test_sor_gauss_seidel_and_custom_omega_converge():
    free, goal = small_map()
    direct = solve_dirichlet(free, goal)
    for omega in (1.0, 1.5):
        p = solve_dirichlet(free, goal, method='sor', omega=omega, tol=1e-11)
        assert_allclose(p, direct, atol=1e-8)


# ----------------------------------------------------------------------------- properties


def random_room(seed, shape=(24, 31)):
    rng = np.random.default_rng(seed)
    free = rng.random(shape) > 0.2
    goal = np.zeros(shape, bool)
    goal[shape[0] // 2, shape[1] // 2] = True
    free[goal] = True
    return free, goal


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_dirichlet_discrete_maximum_principle_and_boundary_values(seed):
    free, goal = random_room(seed)
    p = solve_dirichlet(free, goal)
    assert np.all(p[goal] == 1.0)
    assert np.all(p[~free] == 0.0)
    assert p.min() >= 0.0 and p.max() <= 1.0
    from harmonic_field.grid import connected_to
    reach = connected_to(free, goal)
    assert np.all(p[free & ~reach] == 0.0)  # pockets without the goal are 0
    for r, c in zip(*np.nonzero(reach & ~goal)):
        nb = neighbour_values(p, free, r, c, 'dirichlet')
        assert min(nb) < p[r, c] < max(nb), (r, c)
        assert p[r, c] == pytest.approx(sum(nb) / 4, rel=1e-12)


@pytest.mark.parametrize('seed', [0, 1])
def test_neumann_discrete_maximum_principle_and_boundary_values(seed):
    free, goal = random_room(seed)
    from harmonic_field.grid import connected_to
    free = connected_to(free, goal)
    source = default_neumann_source(free, goal)
    phi = solve_neumann(free, goal, source)
    assert np.all(phi[goal] == 0.0) and np.all(phi[source] == 1.0)
    assert np.all(phi[~free] == 0.0)
    flat = 0
    for r, c in zip(*np.nonzero(free & ~goal & ~source)):
        nb = neighbour_values(phi, free, r, c, 'neumann')
        assert phi[r, c] == pytest.approx(sum(nb) / len(nb), rel=1e-12)
        if max(nb) - min(nb) > 1e-14:
            assert min(nb) < phi[r, c] < max(nb), (r, c)
        else:  # a dead end (one free neighbour, or a 1-wide spur): exactly flat, zero flux
            flat += 1
            assert phi[r, c] == pytest.approx(min(nb), abs=1e-14)
    assert flat < free.sum() // 4
    assert laplacian_residual(phi, free, goal | source, 'neumann') < 1e-14


def test_laplacian_residual_detects_a_perturbation():
    free, goal = small_map()
    p = solve_dirichlet(free, goal)
    assert laplacian_residual(p, free, goal, 'dirichlet') < 1e-14
    p[1, 1] += 1e-6
    assert laplacian_residual(p, free, goal, 'dirichlet') == pytest.approx(4e-6, rel=1e-6)
    with pytest.raises(ValueError, match='kind'):
        laplacian_residual(p, free, goal, 'robin')


def test_default_neumann_source_ties_and_no_adjacent_pair():
    free = np.ones((9, 9), bool)
    goal = np.zeros_like(free)
    goal[4, 0] = True
    src = default_neumann_source(free, goal)
    assert_array_equal(np.argwhere(src), [[0, 8], [8, 8]])  # both far corners (distance 12)
    # large room: many ties, never two 4-adjacent source cells
    free = np.ones((31, 41), bool)
    goal = np.zeros_like(free)
    goal[15, 20] = True
    src = default_neumann_source(free, goal)
    assert_array_equal(np.argwhere(src), [[0, 0], [0, 40], [30, 0], [30, 40]])
    rng = np.random.default_rng(3)
    free = rng.random((40, 40)) > 0.3
    free[20, 20] = True
    goal = np.zeros_like(free)
    goal[20, 20] = True
    src = default_neumann_source(free, goal)
    assert not (src[:, 1:] & src[:, :-1]).any() and not (src[1:, :] & src[:-1, :]).any()
    with pytest.raises(ValueError, match='no room'):
        default_neumann_source(goal.copy(), goal)


# ----------------------------------------------------------------------------- validation


def test_input_validation():
    free, goal = small_map()
    with pytest.raises(ValueError, match='not free'):
        bad = goal.copy()
        bad[2, 3] = True
        solve_dirichlet(free, bad)
    with pytest.raises(ValueError, match='empty'):
        solve_dirichlet(free, np.zeros_like(goal))
    with pytest.raises(ValueError, match='method'):
        solve_dirichlet(free, goal, method='cg')
    with pytest.raises(ValueError, match='omega'):
        solve_dirichlet(free, goal, method='sor', omega=2.0)
    with pytest.raises(ValueError, match='shape'):
        solve_dirichlet(free, goal[:, :-1])
    with pytest.raises(ValueError, match='both goal and source'):
        solve_neumann(free, goal, goal)
    # a free pocket with neither goal nor source makes the Neumann problem singular
    pocket = free.copy()
    pocket[0, 4:] = True
    pocket[1, 4:] = False
    pocket[0, 3] = False
    source = np.zeros_like(free)
    source[6, 0] = True
    with pytest.raises(ValueError, match='singular'):
        solve_neumann(pocket, goal, source)


# ----------------------------------------------------------------------------- precision


def log_sinh(x):
    """log(sinh(x)) for x > 0 without overflow, to full relative precision."""
    return x + np.log1p(-np.exp(-2.0 * x)) - math.log(2.0)


def corridor_exact(width, length):
    """Closed form of p in a corridor of `width` rows and `length` unknown columns.

    Goal: the whole column 0 (p = 1); walls on both sides and at the far end (p = 0).
    Separable: p(i, j) = sum_k c_k sin(k pi j / (w + 1)) sinh((n + 1 - i) t_k) / sinh((n + 1) t_k)
    with cosh t_k = 2 - cos(k pi / (w + 1)); each term evaluated in log space.
    """
    w, n = width, length
    j = np.arange(1, w + 1)[:, None]
    i = np.arange(0, n + 1)[None, :]
    p = np.zeros((w, n + 1))
    for k in range(1, w + 1):
        s = np.sin(k * np.pi * j / (w + 1))
        c_k = 2.0 / (w + 1) * np.sin(k * np.pi * np.arange(1, w + 1) / (w + 1)).sum()
        if abs(c_k) < 1e-14:
            continue
        t = math.acosh(2.0 - math.cos(k * math.pi / (w + 1)))
        with np.errstate(divide='ignore'):
            ratio = np.where(i <= n, np.exp(log_sinh(np.maximum((n + 1 - i) * t, 1e-300))
                                            - log_sinh((n + 1) * t)), 0.0)
        p += c_k * s * ratio
    return p


needs_cvxopt = pytest.mark.skipif(
    _cvxopt_cholmod() is None, reason='cvxopt (CHOLMOD) is not installed: every solve takes SuperLU')


@pytest.mark.parametrize('solver', ['superlu', pytest.param('cholmod', marks=needs_cvxopt)])
@pytest.mark.parametrize('permc_spec', ['MMD_AT_PLUS_A', 'GRID_ND'])
@pytest.mark.parametrize('width, length', [(1, 400), (3, 300), (8, 720)])
def test_dirichlet_keeps_relative_accuracy_in_long_corridors(width, length, permc_spec, solver):
    """The default ordering and the grid nested dissection both keep p relatively exact, with SuperLU
    and with CHOLMOD's Cholesky (its own AMD ordering, or ours), down to 1e-229."""
    free = np.ones((width, length + 1), bool)
    goal = np.zeros_like(free)
    goal[:, 0] = True
    stats = {}
    p = solve_dirichlet(free, goal, stats=stats, permc_spec=permc_spec, solver=solver)
    assert stats['solver'] == solver and stats['symmetric_pivots'] is True
    exact = corridor_exact(width, length)
    assert exact.min() < 1e-96  # the decay spans ~100 orders of magnitude or more
    rel = np.abs(p - exact) / exact
    assert rel.max() < 1e-11, rel.max()
    assert stats['underflow_cells'] == 0
    assert stats['min_positive'] == pytest.approx(exact.min(), rel=1e-11)
    if permc_spec == 'GRID_ND':
        assert stats['symmetric_pivots']
        assert_allclose(p, solve_dirichlet(free, goal), rtol=1e-11, atol=0)


def test_underflow_is_reported_not_hidden():
    free = np.ones((1, 700), bool)  # p ~ (2 - sqrt 3)^i reaches 1e-300 near i = 524
    goal = np.zeros_like(free)
    goal[0, 0] = True
    stats = {}
    p = solve_dirichlet(free, goal, stats=stats)
    expected = int(np.count_nonzero(corridor_exact(1, 699)[0, 1:] < UNDERFLOW_LEVEL))
    assert 150 < expected < 200
    assert abs(stats['underflow_cells'] - expected) <= 1
    assert 'float64 exponent limit' in stats['warning']
    above = p[0] >= 1e-290
    assert_allclose(p[0][above], corridor_exact(1, 699)[0][above], rtol=1e-11)


def test_large_solves_use_the_small_panel_and_keep_the_solution(monkeypatch):
    """Above LARGE_SOLVE_BYTES SuperLU factors with LARGE_SOLVE_PANEL columns a panel: the same
    solution to rounding; below it, SuperLU's default (so small maps stay the same to the bit)."""
    from harmonic_field import laplace
    rng = np.random.default_rng(3)
    free = rng.random((60, 80)) > 0.2
    goal = np.zeros_like(free)
    goal[30, 40] = True
    free[30, 40] = True
    small_stats, large_stats = {}, {}
    p_default = solve_dirichlet(free, goal, stats=small_stats)
    assert small_stats['panel_size'] is None and small_stats['solver'] == 'superlu'
    monkeypatch.setattr(laplace, 'LARGE_SOLVE_BYTES', 0)
    p_panel = solve_dirichlet(free, goal, stats=large_stats, solver='superlu')
    assert large_stats['panel_size'] == laplace.LARGE_SOLVE_PANEL
    assert large_stats['symmetric_pivots'] is True
    reach = p_default > 0
    assert_allclose(p_panel[reach], p_default[reach], rtol=1e-12, atol=0)
    assert_array_equal(p_panel[~reach], p_default[~reach])


# ----------------------------------------------------------------------------- assembly and CHOLMOD


def _assemble_by_coo(unknown, diag, rhs_count):
    """The reference assembly: pairs of 4-adjacent unknowns as COO triplets, converted by scipy."""
    from scipy import sparse
    n = int(unknown.sum())
    index = np.full(unknown.shape, -1, np.int64)
    index[unknown] = np.arange(n)
    pairs_h = unknown[:, :-1] & unknown[:, 1:]
    pairs_v = unknown[:-1, :] & unknown[1:, :]
    a = np.concatenate([index[:, :-1][pairs_h], index[:-1, :][pairs_v]])
    b = np.concatenate([index[:, 1:][pairs_h], index[1:, :][pairs_v]])
    d = np.arange(n)
    data = np.concatenate([diag[unknown].astype(np.float64), -np.ones(2 * a.size)])
    matrix = sparse.csc_matrix((data, (np.concatenate([d, a, b]), np.concatenate([d, b, a]))), shape=(n, n))
    return matrix, rhs_count[unknown].astype(np.float64), index


@pytest.mark.parametrize('shape', [(1, 1), (1, 9), (9, 1), (2, 2), (31, 47), (120, 90)])
@pytest.mark.parametrize('density', [0.3, 0.8, 1.0])
def test_direct_csc_assembly_equals_scipys_conversion_to_the_bit(shape, density):
    """_assemble writes the CSC arrays directly: the same indptr, indices (and dtype), data and rhs
    as the COO -> CSC conversion it replaced, so SuperLU sees the same matrix (and small maps keep
    their fields to the bit)."""
    from harmonic_field import laplace
    rng = np.random.default_rng([*shape, int(density * 10)])
    unknown = rng.random(shape) < density
    diag = rng.integers(1, 5, shape) * unknown
    rhs = rng.integers(0, 3, shape)
    ref, ref_rhs, ref_index = _assemble_by_coo(unknown, diag, rhs)
    got, got_rhs, got_index = laplace._assemble(unknown, diag, rhs)
    assert got.shape == ref.shape and got.has_sorted_indices
    for name in ('indptr', 'indices', 'data'):
        assert getattr(got, name).dtype == getattr(ref, name).dtype, name
        assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert_array_equal(got_rhs, ref_rhs)
    assert_array_equal(got_index, ref_index)


@needs_cvxopt
def test_cholmod_reports_underflow_as_superlu_does():
    free = np.ones((1, 700), bool)
    goal = np.zeros_like(free)
    goal[0, 0] = True
    ref, got = {}, {}
    p_ref = solve_dirichlet(free, goal, stats=ref, solver='superlu')
    p = solve_dirichlet(free, goal, stats=got, solver='cholmod')
    assert got['underflow_cells'] == ref['underflow_cells'] > 100
    above = p_ref[0] >= 1e-290
    assert_allclose(p[0][above], p_ref[0][above], rtol=1e-11)


@needs_cvxopt
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_cholmod_equals_superlu_on_random_rooms(seed):
    rng = np.random.default_rng(seed)
    free = rng.random((50, 64)) > 0.25
    goal = np.zeros_like(free)
    goal[25, 30] = free[25, 30] = True
    from scipy import ndimage
    labels = ndimage.label(free)[0]
    reach = labels == labels[25, 30]
    source = default_neumann_source(reach, goal)
    for spec in ('MMD_AT_PLUS_A', 'GRID_ND'):
        assert_allclose(solve_dirichlet(free, goal, solver='cholmod', permc_spec=spec),
                        solve_dirichlet(free, goal, solver='superlu'), rtol=1e-11, atol=0)
        assert_allclose(solve_neumann(reach, goal, source, solver='cholmod', permc_spec=spec),
                        solve_neumann(reach, goal, source, solver='superlu'), rtol=1e-9, atol=1e-300)


def test_auto_solver_takes_cholmod_for_large_solves_only(monkeypatch):
    """'auto': CHOLMOD above LARGE_SOLVE_BYTES with the default ordering when cvxopt is installed;
    SuperLU below it, with another ordering, or without cvxopt."""
    from harmonic_field import laplace
    have = laplace._cvxopt_cholmod() is not None
    big = 2_000_000
    assert laplace.solve_memory_bytes(big) > laplace.LARGE_SOLVE_BYTES
    assert laplace.direct_solver('auto', 1000) == 'superlu'
    assert laplace.direct_solver('auto', big) == ('cholmod' if have else 'superlu')
    assert laplace.direct_solver('auto', big, 'GRID_ND') == 'superlu'
    assert laplace.direct_solver('superlu', big) == 'superlu'
    monkeypatch.setattr(laplace, '_cvxopt_cholmod', lambda: None)
    assert laplace.direct_solver('auto', big) == 'superlu'
    free = np.ones((6, 9), bool)
    goal = np.zeros_like(free)
    goal[3, 0] = True
    with pytest.raises(ValueError, match=r'needs cvxopt \(pip install cvxopt==1.3.3\)'):
        solve_dirichlet(free, goal, solver='cholmod')
    stats = {}
    monkeypatch.setattr(laplace, 'LARGE_SOLVE_BYTES', 0)
    solve_dirichlet(free, goal, stats=stats)          # large by the rule, no cvxopt: SuperLU
    assert stats['solver'] == 'superlu' and stats['panel_size'] == laplace.LARGE_SOLVE_PANEL


def test_solver_bad_input_is_refused_before_the_solve():
    free = np.ones((6, 9), bool)
    goal = np.zeros_like(free)
    goal[3, 0] = True
    source = np.zeros_like(free)
    source[3, 8] = True
    for call in (lambda **k: solve_dirichlet(free, goal, **k), lambda **k: solve_neumann(free, goal, source, **k)):
        with pytest.raises(ValueError, match=r"solver must be one of \('auto', 'superlu', 'cholmod'\), got 'umfpack'"):
            call(solver='umfpack')
        with pytest.raises(ValueError, match="'COLAMD' is a SuperLU ordering"):
            call(solver='cholmod', permc_spec='COLAMD')
    from harmonic_field.fields import FieldError, compute_fields
    from harmonic_field.maps import OccupancyMap
    m = OccupancyMap(np.zeros((10, 20), np.int8), 0.1, (0.0, 0.0))
    with pytest.raises(FieldError, match='solver must be one of'):
        compute_fields(m, (1.0, 0.5), robot_radius=0.0, solver='pardiso')


def _room_with_source(seed, shape=(40, 56)):
    from scipy import ndimage
    rng = np.random.default_rng(seed)
    free = rng.random(shape) > 0.25
    r, c = shape[0] // 2, shape[1] // 2
    free[r, c] = True
    labels = ndimage.label(free)[0]
    free = labels == labels[r, c]                      # one component: every free cell reaches the goal
    goal = np.zeros_like(free)
    goal[r, c] = True
    return free, goal, default_neumann_source(free, goal)


@pytest.mark.parametrize('seed', [0, 1])
def test_neumann_on_the_dirichlet_cells_is_the_same_problem(seed):
    """neumann_system_on (source cells as identity rows) has the pattern of the Dirichlet system and the
    solution of the Neumann system: phi = 1 exactly on the source, the same phi elsewhere to rounding."""
    from scipy.sparse import linalg as spla
    from harmonic_field.laplace import dirichlet_system, neumann_system, neumann_system_on
    free, goal, source = _room_with_source(seed)
    _, (dm, _, _) = dirichlet_system(free, goal)
    unknown, (m, b, _) = neumann_system_on(free, goal, source)
    assert_array_equal(m.indptr, dm.indptr)
    assert_array_equal(m.indices, dm.indices)
    assert (m.data[m.indices == np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))] > 0).all()
    assert (m.data[m.indices != np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))] <= 0).all()
    x = spla.spsolve(m.tocsc(), b)
    phi = np.zeros(free.shape)
    phi[unknown] = x
    assert_array_equal(phi[source], 1.0)
    ref_unknown, (rm, rb, _) = neumann_system(free, goal, source)
    ref = np.zeros(free.shape)
    ref[ref_unknown] = spla.spsolve(rm.tocsc(), rb)
    ref[source] = 1.0
    assert_allclose(phi, ref, rtol=1e-12, atol=1e-15)


@needs_cvxopt
@pytest.mark.parametrize('seed', [0, 1])
def test_cholmods_lower_triangle_is_stored_in_the_order_of_the_csc_matrix(seed):
    """_cholmod_lower hands CHOLMOD the lower triangle with its explicit zeros (the source couplings of
    neumann_system_on), and cvxopt stores it in scipy's CSC order: lower.V == matrix.data[keep], what a
    shared analysis relies on when it writes the next matrix's values in place. A matrix that is not in
    canonical format is refused."""
    from scipy import sparse
    from harmonic_field.laplace import _cholmod_lower, neumann_system_on
    free, goal, source = _room_with_source(seed)
    _, (m, _, _) = neumann_system_on(free, goal, source)
    assert (m.data == 0).any()                                     # explicit zeros present
    lower, keep = _cholmod_lower(m)
    ref = sparse.tril(m, format='csc')
    ref.sort_indices()
    colptr, rowind, values = (np.asarray(a).ravel() for a in lower.CCS)
    assert_array_equal(colptr, ref.indptr)
    assert_array_equal(rowind, ref.indices)
    assert_array_equal(values, ref.data)
    assert_array_equal(values, m.data[keep])
    shuffled = sparse.csc_matrix((m.data, m.indices, m.indptr), shape=m.shape)
    j = int(np.flatnonzero(np.diff(m.indptr) >= 2)[0])             # reverse one column's entries
    col = slice(shuffled.indptr[j], shuffled.indptr[j + 1])
    shuffled.indices[col] = shuffled.indices[col][::-1].copy()
    shuffled.data[col] = shuffled.data[col][::-1].copy()
    with pytest.raises(ValueError, match='sorted indices'):
        _cholmod_lower(shuffled)


@needs_cvxopt
@pytest.mark.parametrize('seed', [0, 1])
def test_a_shared_cholmod_analysis_serves_both_fields(seed):
    """Dirichlet then Neumann with one CholmodAnalysis: the Neumann solve reuses the analysis and gives
    the fields of separate analyses (and of SuperLU) to rounding; after a Dirichlet solve on other cells
    (another goal) it analyses its own; a SuperLU solve ignores it."""
    from harmonic_field.laplace import CholmodAnalysis
    free, goal, source = _room_with_source(seed)
    shared, st_d, st_n = CholmodAnalysis(), {}, {}
    p = solve_dirichlet(free, goal, solver='cholmod', analysis=shared, stats=st_d)
    phi = solve_neumann(free, goal, source, solver='cholmod', analysis=shared, stats=st_n)
    assert st_d['analysis_reused'] is False and st_n['analysis_reused'] is True and shared.reused == 1
    assert_array_equal(p, solve_dirichlet(free, goal, solver='cholmod'))
    assert_allclose(phi, solve_neumann(free, goal, source, solver='cholmod'), rtol=1e-10, atol=1e-300)
    assert_allclose(phi, solve_neumann(free, goal, source, solver='superlu'), rtol=1e-10, atol=1e-300)
    assert_array_equal(phi[source], 1.0)
    other, st_other = CholmodAnalysis(), {}
    goal2 = np.zeros_like(goal)
    goal2[tuple(np.argwhere(free & ~goal & ~source)[0])] = True      # another goal: other cells
    solve_dirichlet(free, goal2, solver='cholmod', analysis=other)
    phi2 = solve_neumann(free, goal, source, solver='cholmod', analysis=other, stats=st_other)
    assert 'analysis_reused' not in st_other and other.reused == 0     # its own cells, its own analysis
    assert_allclose(phi2, solve_neumann(free, goal, source, solver='superlu'), rtol=1e-10, atol=1e-300)
    p2 = solve_dirichlet(free, goal, solver='superlu', analysis=CholmodAnalysis())   # SuperLU: ignored
    assert_array_equal(p2, solve_dirichlet(free, goal, solver='superlu'))


@needs_cvxopt
def test_compute_fields_solves_both_fields_with_the_solver_it_reports(monkeypatch):
    """compute_fields decides the factorisation from its free cells and passes it down: with the rule's
    bound between its free-cell count and a solve's unknowns (the goal cells fewer), both fields still
    take the solver that stats['solver'] names."""
    from harmonic_field import laplace
    from harmonic_field.fields import compute_fields
    from harmonic_field.maps import OccupancyMap
    m = OccupancyMap(np.zeros((30, 40), np.int8), 0.1, (0.0, 0.0))
    ref = compute_fields(m, (2.0, 1.5), robot_radius=0.0, goal_radius=0.3, stagnation_repair=False)
    n_free, unknowns = int(ref.free.sum()), ref.stats['dirichlet']['unknowns']
    assert unknowns < n_free
    monkeypatch.setattr(laplace, 'LARGE_SOLVE_BYTES', laplace.solve_memory_bytes(unknowns))
    f = compute_fields(m, (2.0, 1.5), robot_radius=0.0, goal_radius=0.3, stagnation_repair=False)
    assert f.stats['solver'] == f.stats['dirichlet']['solver'] == f.stats['neumann']['solver'] == 'cholmod'
    assert_allclose(f.p_dirichlet, ref.p_dirichlet, rtol=1e-11, atol=0)
