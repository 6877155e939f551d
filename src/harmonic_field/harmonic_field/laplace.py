"""Harmonic potentials on occupancy grids: Laplace's equation with the 5-point stencil.

Two boundary-value problems on the free cells of a grid (row 0 at the bottom):

Dirichlet (:func:`solve_dirichlet`)
    Solved for ``p = 1 - phi`` of the design card: ``p = 1`` on the goal cells,
    ``p = 0`` on obstacle cells and outside the map, and on every other free cell
    ``4 p_i - sum_{j in N4(i)} p_j = 0``. Descent of ``phi`` is ascent of ``p``.
Neumann (:func:`solve_neumann`)
    Zero normal derivative at obstacles and at the map border: a neighbour that
    is not free drops out of the stencil, ``sum_{j in N4(i), j free} (phi_j - phi_i) = 0``;
    ``phi = 0`` on the goal and ``phi = 1`` on the source cells.

Precision. Far from the goal, behind doorways and along corridors, ``p`` decays
exponentially (1e-8 on a 64x128 two-room map, 1e-100 and below in long
corridors). The system matrix is a symmetric M-matrix (positive diagonal,
non-positive off-diagonal, diagonally dominant) and the right-hand side is
non-negative. Gaussian elimination with *diagonal* pivots on a symmetric
permutation keeps the signs of every L and U entry (``L`` and ``U`` have
non-positive off-diagonals, ``U`` a positive diagonal), so forward and back
substitution add only non-negative terms: no cancellation, and each ``p_i``
keeps a small *relative* error however small it is (tested down to 1e-229
against the closed form of a corridor). This is why ``method='direct'`` calls
SuperLU with ``diag_pivot_thresh=0`` and ``SymmetricMode``; the solve checks that
the row and column permutations agree (``stats['symmetric_pivots']``). The
default ordering ``MMD_AT_PLUS_A`` was measured against ``COLAMD`` on a
1024 x 1024 two-room grid: 68 M vs 139 M factor entries and about 1.7x faster.
An absolute-residual iteration (SOR to 1e-8) cannot give this: on the horseshoe
test map it returns negative values where p ~ 1e-26 (see benchmarks/solver.py).

The one limit left is the float64 exponent: values below ~1e-300 lose digits
(subnormal) and below ~5e-324 become 0. They are *reported*, never hidden: pass a
``stats`` dict and read ``underflow_cells`` (free cells connected to the goal with
``p < 1e-300``) and ``min_positive``.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import linalg as splinalg

from .grid import FOUR_CONNECTED, geodesic_distance

__all__ = [
    'UNDERFLOW_LEVEL',
    'default_neumann_source',
    'laplacian_residual',
    'optimal_omega',
    'solve_dirichlet',
    'solve_neumann',
]

#: Values below this are reported as underflow (float64 keeps full relative precision above ~2.2e-308).
UNDERFLOW_LEVEL = 1e-300

_METHODS = ('direct', 'sor')
_PERMC = ('MMD_AT_PLUS_A', 'COLAMD', 'MMD_ATA', 'NATURAL')


# ----------------------------------------------------------------------------- validation


def _bool_grid(mask, name, shape=None):
    arr = np.asarray(mask)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f'{name} must be a non-empty 2-D array, got shape {arr.shape}')
    if arr.dtype != bool:
        raise ValueError(f'{name} must be a boolean array, got dtype {arr.dtype}')
    if shape is not None and arr.shape != shape:
        raise ValueError(f'{name} shape {arr.shape} differs from free shape {shape}')
    return arr


def _check_method(method, tol, maxiter, omega):
    if method not in _METHODS:
        raise ValueError(f"method must be 'direct' or 'sor', got {method!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f'tol must be finite and > 0, got {tol}')
    if maxiter is not None and (int(maxiter) != maxiter or maxiter < 1):
        raise ValueError(f'maxiter must be a positive integer, got {maxiter}')
    if omega is not None and not (0.0 < omega < 2.0):
        raise ValueError(f'omega must lie in (0, 2), got {omega}')


# ----------------------------------------------------------------------------- assembly


def _shift(mask, dr, dc):
    """``out[r, c] = mask[r + dr, c + dc]``, False outside the grid."""
    rows, cols = mask.shape
    out = np.zeros_like(mask)
    rs = slice(max(0, -dr), rows - max(0, dr))
    cs = slice(max(0, -dc), cols - max(0, dc))
    rt = slice(max(0, dr), rows - max(0, -dr))
    ct = slice(max(0, dc), cols - max(0, -dc))
    out[rs, cs] = mask[rt, ct]
    return out


_OFFSETS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def _count_neighbours(cells, of):
    """For each cell, how many of its 4 neighbours lie in ``of`` (int)."""
    total = np.zeros(cells.shape, np.int64)
    for dr, dc in _OFFSETS:
        total += _shift(of, dr, dc)
    return np.where(cells, total, 0)


def _assemble(unknown, diag, rhs_count):
    """Sparse system ``A x = b`` over the unknown cells (row-major order).

    ``A`` has ``diag`` on the diagonal and -1 for each pair of 4-adjacent unknowns;
    ``b`` is ``rhs_count`` (neighbours held at value 1).
    """
    rows, cols = unknown.shape
    index = np.full(unknown.shape, -1, np.int64)
    n = int(unknown.sum())
    index[unknown] = np.arange(n)
    pairs_h = unknown[:, :-1] & unknown[:, 1:]
    pairs_v = unknown[:-1, :] & unknown[1:, :]
    a = np.concatenate([index[:, :-1][pairs_h], index[:-1, :][pairs_v]])
    b = np.concatenate([index[:, 1:][pairs_h], index[1:, :][pairs_v]])
    diag_idx = np.arange(n)
    data = np.concatenate([diag[unknown].astype(np.float64), -np.ones(2 * a.size)])
    ri = np.concatenate([diag_idx, a, b])
    ci = np.concatenate([diag_idx, b, a])
    matrix = sparse.csc_matrix((data, (ri, ci)), shape=(n, n))
    rhs = rhs_count[unknown].astype(np.float64)
    return matrix, rhs, index


def _dirichlet_system(free, goal):
    unknown = free & ~goal
    diag = np.where(unknown, 4, 0)
    rhs = _count_neighbours(unknown, goal)
    return unknown, _assemble(unknown, diag, rhs)


def _neumann_system(free, goal, source):
    unknown = free & ~goal & ~source
    diag = _count_neighbours(unknown, free)
    rhs = _count_neighbours(unknown, source)
    return unknown, _assemble(unknown, diag, rhs)


# ----------------------------------------------------------------------------- solvers


def optimal_omega(shape) -> float:
    """SOR relaxation ``2 / (1 + sin(pi / max(rows, cols)))`` (optimal for the bounding square).

    Examples
    --------
    >>> round(optimal_omega((64, 128)), 6)
    1.952093
    """
    n = max(int(shape[0]), int(shape[1]))
    return 2.0 / (1.0 + math.sin(math.pi / max(n, 2)))


def _direct(matrix, rhs, permc_spec, stats):
    if permc_spec not in _PERMC:
        raise ValueError(f'permc_spec must be one of {_PERMC}, got {permc_spec!r}')
    if matrix.shape[0] == 0:
        stats.update(symmetric_pivots=True, factor_nnz=0)
        return np.zeros(0)
    lu = splinalg.splu(matrix, permc_spec=permc_spec, diag_pivot_thresh=0.0,
                       options={'SymmetricMode': True})
    x = lu.solve(rhs)
    stats.update(symmetric_pivots=bool(np.array_equal(lu.perm_r, lu.perm_c)),
                 factor_nnz=int(lu.L.nnz + lu.U.nnz), permc_spec=permc_spec)
    return x


def _sor(matrix, rhs, unknown, x0, tol, maxiter, omega, residuals, stats):
    """Red-black SOR on ``A x = b``; the residual reported is the exact one of each iterate.

    Red cells ((row + col) even) only touch black ones, so after the black half-sweep
    the black residual is exactly ``(1 - omega)`` times its value before it, and the red
    residual computed to start the next sweep is the one of the current iterate.
    """
    rr, cc = np.nonzero(unknown)
    red = ((rr + cc) % 2) == 0
    black = ~red
    d = matrix.diagonal()
    off = (matrix - sparse.diags(d)).tocsr()
    a_rb = off[red][:, black].tocsr()
    a_br = off[black][:, red].tocsr()
    d_r, d_b = d[red], d[black]
    b_r, b_b = rhs[red], rhs[black]
    x_r = np.array(x0[red], dtype=np.float64)
    x_b = np.array(x0[black], dtype=np.float64)
    # residual of the initial black values
    res_b = b_b - d_b * x_b - a_br @ x_r
    converged = False
    iterations = 0
    res_norm = math.inf
    while True:
        res_r = b_r - d_r * x_r - a_rb @ x_b
        res_norm = max(np.max(np.abs(res_r), initial=0.0), np.max(np.abs(res_b), initial=0.0))
        if residuals is not None:
            residuals.append(float(res_norm))
        if res_norm <= tol:
            converged = True
            break
        if iterations >= maxiter:
            break
        x_r += omega * res_r / d_r
        res_b = b_b - d_b * x_b - a_br @ x_r
        x_b += omega * res_b / d_b
        res_b *= (1.0 - omega)
        iterations += 1
    x = np.empty(rhs.shape)
    x[red] = x_r
    x[black] = x_b
    stats.update(iterations=iterations, converged=converged, omega=omega)
    if not converged:
        stats['warning'] = (f'SOR stopped at maxiter={maxiter} with residual {res_norm:.3e} > '
                            f'tol={tol:.1e}')
    return x


def _solve(kind, unknown, system, free, goal, *, fixed_one, method, tol, maxiter, omega,
           residuals, stats, x0, permc_spec):
    matrix, rhs, index = system
    start = time.perf_counter()
    info = {'method': method, 'unknowns': int(matrix.shape[0])}
    if method == 'direct':
        x = _direct(matrix, rhs, permc_spec, info)
        info.update(iterations=0, converged=True)
    else:
        if maxiter is None:
            maxiter = 100 * max(free.shape)
        if omega is None:
            omega = optimal_omega(free.shape)
        start_x = np.zeros(matrix.shape[0]) if x0 is None else np.asarray(x0, np.float64)[unknown]
        x = _sor(matrix, rhs, unknown, start_x, tol, int(maxiter), float(omega), residuals, info)
    info['seconds'] = time.perf_counter() - start
    values = np.zeros(free.shape)
    values[unknown] = x
    values[fixed_one] = 1.0
    # a-posteriori facts about the solution
    fixed = goal | fixed_one
    info['residual'] = laplacian_residual(values, free, fixed, kind)
    reach = _connected_to_any(free, goal)
    inner = unknown & reach
    inner_vals = values[inner]
    positive = inner_vals[inner_vals > 0]
    info['min_positive'] = float(positive.min()) if positive.size else math.nan
    info['min_value'] = float(inner_vals.min()) if inner_vals.size else math.nan
    info['max_value'] = float(inner_vals.max()) if inner_vals.size else math.nan
    if kind == 'dirichlet':
        info['underflow_cells'] = int(np.count_nonzero(inner_vals < UNDERFLOW_LEVEL))
        if info['underflow_cells']:
            info.setdefault('warning', (
                f"{info['underflow_cells']} free cells connected to the goal have p < "
                f'{UNDERFLOW_LEVEL:g} (float64 exponent limit): their directions are unreliable'))
    if stats is not None:
        stats.update(info)
    return values


def _connected_to_any(free, seeds):
    labels, _ = ndimage.label(free, structure=FOUR_CONNECTED)
    hit = np.unique(labels[seeds & free])
    return np.isin(labels, hit[hit > 0])


def solve_dirichlet(free, goal, *, method: str = 'direct', tol: float = 1e-8, maxiter=None,
                    omega=None, residuals=None, stats=None, x0=None,
                    permc_spec: str = 'MMD_AT_PLUS_A') -> np.ndarray:
    """Harmonic potential ``p`` with p = 1 on the goal and p = 0 on obstacles and off the map.

    Parameters
    ----------
    free : numpy.ndarray of bool, shape (rows, cols)
        Free cells; everything else (and the outside of the map) is held at 0.
    goal : numpy.ndarray of bool, shape (rows, cols)
        Goal cells, a non-empty subset of ``free``, held at 1.
    method : {'direct', 'sor'}
        ``'direct'``: sparse LU (SuperLU, diagonal pivots, symmetric ordering) in
        float64. ``'sor'``: red-black successive over-relaxation, the reference.
    tol : float
        SOR only: stop when the max-norm of ``b - A p`` (unscaled 5-point
        system, diagonal 4) is ``<= tol``.
    maxiter : int, optional
        SOR only: iteration cap (default ``100 * max(rows, cols)``). Hitting it is
        reported in ``stats`` (``converged=False`` and ``warning``), not raised.
    omega : float, optional
        SOR only: relaxation factor in (0, 2), default :func:`optimal_omega`.
    residuals : list, optional
        SOR only: the max-norm residual of every iterate is appended (pyamg style).
    stats : dict, optional
        Filled with ``method, unknowns, seconds, iterations, converged, residual``
        (max-norm, :func:`laplacian_residual`), ``min_positive``, ``min_value``,
        ``max_value``, ``underflow_cells`` and, for ``direct``,
        ``symmetric_pivots`` and ``factor_nnz``; ``warning`` when something is off.
    x0 : numpy.ndarray, optional
        SOR only: initial values on the grid (default 0).
    permc_spec : str
        Direct only: SuperLU column ordering, applied symmetrically.

    Returns
    -------
    numpy.ndarray of float64, shape (rows, cols)
        ``p``: 1 on the goal, in (0, 1) on free cells connected to the goal, 0
        elsewhere (free cells not connected to the goal are 0 too).

    Examples
    --------
    A 1-cell-wide corridor along x, goal at the left end (p = 15/56, 4/56, 1/56):

    >>> free = np.ones((1, 4), bool)
    >>> goal = np.zeros_like(free); goal[0, 0] = True
    >>> p = solve_dirichlet(free, goal)
    >>> bool(np.allclose(p, [[1, 15 / 56, 4 / 56, 1 / 56]], rtol=1e-15))
    True
    >>> residuals = []
    >>> p_sor = solve_dirichlet(free, goal, method='sor', tol=1e-12, residuals=residuals)
    >>> bool(np.allclose(p, p_sor, atol=1e-11)), residuals[-1] <= 1e-12
    (True, True)
    """
    free = _bool_grid(free, 'free')
    goal = _bool_grid(goal, 'goal', free.shape)
    _check_method(method, tol, maxiter, omega)
    if not goal.any():
        raise ValueError('goal mask is empty')
    if (goal & ~free).any():
        raise ValueError(f'{int((goal & ~free).sum())} goal cells are not free')
    unknown, system = _dirichlet_system(free, goal)
    return _solve('dirichlet', unknown, system, free, goal, fixed_one=goal, method=method, tol=tol,
                  maxiter=maxiter, omega=omega, residuals=residuals, stats=stats, x0=x0,
                  permc_spec=permc_spec)


def solve_neumann(free, goal, source, *, method: str = 'direct', tol: float = 1e-8, maxiter=None,
                  omega=None, residuals=None, stats=None, x0=None,
                  permc_spec: str = 'MMD_AT_PLUS_A') -> np.ndarray:
    """Harmonic potential ``phi`` with zero normal derivative at obstacles.

    ``phi = 0`` on ``goal``, ``phi = 1`` on ``source``; on every other free cell the
    sum over its *free* 4-neighbours of ``phi_j - phi_i`` is 0 (a blocked or
    off-map neighbour mirrors the cell, so it drops out of the stencil).

    Parameters
    ----------
    free, goal, source : numpy.ndarray of bool, shape (rows, cols)
        ``goal`` and ``source`` are non-empty, disjoint subsets of ``free``.
        Every free cell must be 4-connected to a goal or source cell, otherwise
        the problem is singular there and ``ValueError`` is raised.
    method, tol, maxiter, omega, residuals, stats, x0, permc_spec
        As in :func:`solve_dirichlet` (the SOR residual is of the Neumann system,
        diagonal = number of free neighbours).

    Returns
    -------
    numpy.ndarray of float64, shape (rows, cols)
        ``phi`` in [0, 1] on free cells, 0 outside.

    Examples
    --------
    In a 1-cell-wide corridor the Neumann potential is linear:

    >>> free = np.ones((1, 5), bool)
    >>> goal = np.zeros_like(free); goal[0, 0] = True
    >>> source = np.zeros_like(free); source[0, 4] = True
    >>> solve_neumann(free, goal, source)
    array([[0.  , 0.25, 0.5 , 0.75, 1.  ]])
    """
    free = _bool_grid(free, 'free')
    goal = _bool_grid(goal, 'goal', free.shape)
    source = _bool_grid(source, 'source', free.shape)
    _check_method(method, tol, maxiter, omega)
    if not goal.any():
        raise ValueError('goal mask is empty')
    if not source.any():
        raise ValueError('source mask is empty')
    if (goal & ~free).any():
        raise ValueError(f'{int((goal & ~free).sum())} goal cells are not free')
    if (source & ~free).any():
        raise ValueError(f'{int((source & ~free).sum())} source cells are not free')
    if (goal & source).any():
        raise ValueError(f'{int((goal & source).sum())} cells are both goal and source')
    floating = free & ~_connected_to_any(free, goal | source)
    if floating.any():
        raise ValueError(f'{int(floating.sum())} free cells are not connected to a goal or source '
                         'cell: the Neumann problem is singular there')
    unknown, system = _neumann_system(free, goal, source)
    return _solve('neumann', unknown, system, free, goal, fixed_one=source, method=method, tol=tol,
                  maxiter=maxiter, omega=omega, residuals=residuals, stats=stats, x0=x0,
                  permc_spec=permc_spec)


def default_neumann_source(free, goal) -> np.ndarray:
    """The free cells geodesically farthest from the goal (4-connected path length).

    All cells at the maximum distance are returned (ties included). With
    4-connected breadth-first distances two 4-adjacent cells never tie (the grid
    graph is bipartite), so the source never forms a blob with an interior, and
    every other free cell has a shortest path to the goal that avoids the source
    (a cell whose every path crossed a source cell would be farther than it):
    the discrete descent of the Neumann potential cannot get trapped behind it.
    Free cells not connected to the goal are ignored.

    Examples
    --------
    >>> free = np.ones((3, 3), bool)
    >>> goal = np.zeros_like(free); goal[0, 0] = True
    >>> default_neumann_source(free, goal).astype(int)
    array([[0, 0, 0],
           [0, 0, 0],
           [0, 0, 1]])
    """
    free = _bool_grid(free, 'free')
    goal = _bool_grid(goal, 'goal', free.shape)
    dist = geodesic_distance(free, goal & free, connectivity=4)
    finite = np.isfinite(dist)
    if not finite.any():
        raise ValueError('no goal cell is free')
    far = dist[finite].max()
    if far == 0:
        raise ValueError('every free cell connected to the goal is a goal cell: no room for a source')
    return finite & (dist == far)


def laplacian_residual(values, free, fixed_mask, kind: str) -> float:
    """Max-norm residual of the discrete Laplace equation on ``free & ~fixed_mask``.

    Computed from the grid directly (not from the assembled matrix), so it checks
    the assembly too.

    Parameters
    ----------
    values : numpy.ndarray, shape (rows, cols)
        Grid values; for ``'dirichlet'`` cells outside ``free`` count as 0.
    free, fixed_mask : numpy.ndarray of bool
        ``fixed_mask``: cells whose value is prescribed (goal, source).
    kind : {'dirichlet', 'neumann'}
        ``'dirichlet'``: ``|sum_{N4} v_j - 4 v_i|`` with non-free neighbours 0.
        ``'neumann'``: ``|sum_{N4, free} (v_j - v_i)|``.

    Examples
    --------
    >>> free = np.ones((1, 3), bool); fixed = np.array([[True, False, True]])
    >>> laplacian_residual(np.array([[0.0, 0.5, 1.0]]), free, fixed, 'neumann')
    0.0
    """
    values = np.asarray(values, np.float64)
    free = _bool_grid(free, 'free')
    fixed_mask = _bool_grid(fixed_mask, 'fixed_mask', free.shape)
    if values.shape != free.shape:
        raise ValueError(f'values shape {values.shape} differs from free shape {free.shape}')
    if kind not in ('dirichlet', 'neumann'):
        raise ValueError(f"kind must be 'dirichlet' or 'neumann', got {kind!r}")
    v = np.pad(np.where(free, values, 0.0), 1)
    f = np.pad(free, 1)
    centre = v[1:-1, 1:-1]
    total = np.zeros(free.shape)
    for dr, dc in _OFFSETS:
        nb = v[1 + dr:v.shape[0] - 1 + dr, 1 + dc:v.shape[1] - 1 + dc]
        if kind == 'dirichlet':
            total += nb
        else:
            nf = f[1 + dr:f.shape[0] - 1 + dr, 1 + dc:f.shape[1] - 1 + dc]
            total += np.where(nf, nb - centre, 0.0)
    if kind == 'dirichlet':
        total -= 4.0 * centre
    check = free & ~fixed_mask
    return float(np.max(np.abs(total[check]), initial=0.0))
