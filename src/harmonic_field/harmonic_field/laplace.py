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

``permc_spec='GRID_ND'`` is a nested-dissection ordering of our own
(:func:`grid_nested_dissection`: recursive bisection of the cells by grid lines,
preferring lines that cross few free cells, i.e. walls and doorways); the matrix is
permuted symmetrically with it and SuperLU is called with ``NATURAL``, so the pivots
stay diagonal and the precision argument above is unchanged. It is not the default:
in ``benchmarks/scaling.py`` (README, "Large maps") it was faster than
``MMD_AT_PLUS_A`` at some sizes and slower at others (more fill, 96 M vs 66 M
entries at 1024 x 1024), within the noise of this shared machine.

Free cells not 4-connected to the goal (islands) are not solved for in the Dirichlet
problem: their exact value is 0 (no path to a cell held at 1), so they are set to 0
and left out of the system.

Large solves (estimated above ``LARGE_SOLVE_BYTES``, about 390,000 unknowns) factor with CHOLMOD's
supernodal Cholesky ``P A P^T = L L^T`` through cvxopt when it is installed (``solver='auto'``, the
default; :func:`direct_solver`): both fields of the Nav2 warehouse solve 1.5-2.4x faster than with
SuperLU (benchmarks/large_maps.py), an open 2048 x 2048 floor 2.9x (benchmarks/scaling.py). The precision
argument is the same (``L`` has non-positive off-diagonals under any symmetric ordering). Smaller solves
keep SuperLU, so the fields of smaller maps stay the same to the bit; ``solver='superlu'`` or
``'cholmod'`` chooses one at any size. The two fields of a map share one CHOLMOD analysis
(:class:`CholmodAnalysis`). cvxopt is GPL-3.0 licensed (this project is Apache-2.0): it is
an optional dependency, and without it every solve takes SuperLU.

The one limit left is the float64 exponent: values below ~1e-300 lose digits
(subnormal) and below ~5e-324 become 0. They are *reported*, never hidden: pass a
``stats`` dict and read ``underflow_cells`` (free cells connected to the goal with
``p < 1e-300``) and ``min_positive``.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import linalg as splinalg

from .grid import FOUR_CONNECTED, geodesic_distance

__all__ = [
    'CholmodAnalysis',
    'PERMC_SPECS',
    'SOLVERS',
    'UNDERFLOW_LEVEL',
    'default_neumann_source',
    'direct_solver',
    'dirichlet_system',
    'grid_nested_dissection',
    'laplacian_residual',
    'neumann_system',
    'neumann_system_on',
    'optimal_omega',
    'solve_dirichlet',
    'solve_neumann',
]

#: Values below this are reported as underflow (float64 keeps full relative precision above ~2.2e-308).
UNDERFLOW_LEVEL = 1e-300

_METHODS = ('direct', 'sor')
_PERMC = ('MMD_AT_PLUS_A', 'COLAMD', 'MMD_ATA', 'NATURAL', 'GRID_ND')
#: The orderings ``permc_spec`` accepts (direct method).
PERMC_SPECS = _PERMC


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


def _assemble(unknown, diag, rhs_count, held=None):
    """Sparse system ``A x = b`` over the unknown cells (row-major order).

    ``A`` has ``diag`` on the diagonal and -1 for each pair of 4-adjacent unknowns (an explicit 0
    where either of the pair lies in ``held``, a mask of cells posed as identity rows);
    ``b`` is ``rhs_count`` (neighbours held at value 1).

    The CSC arrays are written directly: in row-major numbering the entries of column ``i`` lie in
    rows below (r-1), left (c-1), ``i``, right (c+1), above (r+1), already in increasing order, so no
    sort is needed (a COO -> CSC conversion took 0.7 s of 0.9 s on the Nav2 warehouse). The arrays
    are those scipy's conversion gives, to the bit (tested).
    """
    rows, cols = unknown.shape
    width = cols + 2
    n = int(unknown.sum())
    # flat gathers over the padded grid (2-D fancy indexing took 0.5 s of 0.8 s on the Nav2 warehouse)
    # and no (n, 5) float or int64 temporaries: on a fresh process every new page costs (docs/PERFORMANCE.md)
    idx = np.int32 if 5 * n < np.iinfo(np.int32).max else np.int64
    padded = np.zeros((rows + 2, width), bool)
    padded[1:-1, 1:-1] = unknown
    at = np.flatnonzero(padded)                # row-major: the order of the unknowns
    del padded
    index = np.full((rows + 2) * width, -1, idx)
    index[at] = np.arange(n, dtype=idx)
    entries = np.empty((n, 5), idx)
    for k, step in enumerate((-width, -1, 0, 1, width)):
        np.take(index, at + step, out=entries[:, k])
    del at
    present = entries >= 0
    per_column = present.sum(axis=1)
    indptr = np.zeros(n + 1, idx)
    np.cumsum(per_column, out=indptr[1:])
    del per_column
    data = np.full(int(indptr[-1]), -1.0)
    data[indptr[:-1] + present[:, 0] + present[:, 1]] = diag[unknown]
    if held is not None:
        mine = held[unknown]
        cut = mine[np.maximum(entries, 0)]
        cut |= mine[:, None]
        cut[:, 2] = False
        data[cut[present]] = 0.0
        del mine, cut
    indices = entries[present]
    del entries, present
    if idx is np.int64 and max(n, data.size) < np.iinfo(np.int32).max:   # scipy's choice of index dtype
        indices, indptr = indices.astype(np.int32), indptr.astype(np.int32)
    matrix = sparse.csc_matrix((data, indices, indptr), shape=(n, n))
    matrix.has_sorted_indices = True
    rhs = rhs_count[unknown].astype(np.float64)
    index = index.reshape(rows + 2, width)[1:-1, 1:-1].astype(np.int64)
    return matrix, rhs, index


def dirichlet_system(free, goal):
    """``(unknown, (matrix, rhs, index))``: the cells solved for and the sparse 5-point system of the
    Dirichlet problem (what :func:`solve_dirichlet` factorises; benchmarks time its parts)."""
    # islands (free cells with no 4-path to the goal) are exactly 0: not unknowns
    unknown = free & ~goal & _connected_to_any(free, goal)
    diag = np.where(unknown, 4, 0)
    rhs = _count_neighbours(unknown, goal)
    return unknown, _assemble(unknown, diag, rhs)


def neumann_system(free, goal, source):
    """``(unknown, (matrix, rhs, index))``: the cells solved for and the sparse system of the Neumann
    problem, held at 0 on ``goal`` and 1 on ``source`` (what :func:`solve_neumann` factorises)."""
    unknown = free & ~goal & ~source
    diag = _count_neighbours(unknown, free)
    rhs = _count_neighbours(unknown, source)
    return unknown, _assemble(unknown, diag, rhs)


def neumann_system_on(free, goal, source):
    """The Neumann system of :func:`neumann_system` posed on every free non-goal cell, the source cells
    among them as identity rows (``phi_s = 1``; their couplings to the other cells kept as explicit
    zeros, their pull moved into the right-hand side): the same solution, and the sparsity pattern of
    :func:`dirichlet_system` on a map whose free cells all reach the goal, so that one CHOLMOD analysis
    serves both (:class:`CholmodAnalysis`). Still a symmetric M-matrix with a non-negative right-hand
    side."""
    unknown = free & ~goal
    held = source & unknown
    diag = np.where(held, 1, _count_neighbours(unknown, free))
    rhs = np.where(held, 1, _count_neighbours(unknown & ~source, source))
    return unknown, _assemble(unknown, diag, rhs, held=held)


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


def _check_permc(permc_spec):
    if permc_spec not in _PERMC:
        raise ValueError(f'permc_spec must be one of {_PERMC}, got {permc_spec!r}')


def _restrict_order(order, free, unknown):
    """An order of the ``free`` cells (row-major numbering) restricted to ``unknown`` cells."""
    order = np.asarray(order)
    n_free = int(free.sum())
    if (order.shape != (n_free,) or not np.issubdtype(order.dtype, np.integer)
            or (n_free and (order.min() < 0 or order.max() >= n_free
                            or not (np.bincount(order, minlength=n_free) == 1).all()))):
        raise ValueError(f'order must be a permutation of the {n_free} free cells '
                         '(grid_nested_dissection(free))')
    cells = np.flatnonzero(free.ravel())[order]          # flat grid indices, elimination order
    index = np.full(free.size, -1, np.int64)
    index[unknown.ravel()] = np.arange(int(unknown.sum()))
    mapped = index[cells]
    return mapped[mapped >= 0]


#: The factorisations ``solver`` accepts (direct method); see :func:`direct_solver`.
SOLVERS = ('auto', 'superlu', 'cholmod')


#: held while a call reads cvxopt's module-wide ``cholmod.options`` (a symbolic analysis): the live-goal
#: re-solver asks for a simplicial factor there, the direct solves for CHOLMOD's default
CHOLMOD_OPTIONS_LOCK = threading.Lock()


def _cvxopt_cholmod():
    """cvxopt's CHOLMOD bindings ``(cholmod, matrix, spmatrix)``, or None where cvxopt is not installed."""
    try:
        from cvxopt import cholmod, matrix, spmatrix
    except ImportError:
        return None
    return cholmod, matrix, spmatrix


def direct_solver(solver: str, unknowns: int, permc_spec: str = 'MMD_AT_PLUS_A') -> str:
    """The factorisation a direct solve of ``unknowns`` cells uses: ``'superlu'`` or ``'cholmod'``.

    ``'auto'`` (the default of the solvers) takes CHOLMOD's supernodal Cholesky (through cvxopt) for a
    large solve (estimated above :data:`LARGE_SOLVE_BYTES`, about 390,000 unknowns) with the default
    ordering, when cvxopt is installed; SuperLU otherwise, so that maps below that size keep their
    fields to the bit. ``'cholmod'`` without cvxopt raises ``ValueError``.
    """
    if solver not in SOLVERS:
        raise ValueError(f'solver must be one of {SOLVERS}, got {solver!r}')
    if solver == 'cholmod':
        if permc_spec not in ('MMD_AT_PLUS_A', 'GRID_ND'):
            raise ValueError(f"permc_spec {permc_spec!r} is a SuperLU ordering: solver='cholmod' orders "
                             "with its own AMD (the default permc_spec) or takes 'GRID_ND'")
        if _cvxopt_cholmod() is None:
            raise ValueError("solver='cholmod' needs cvxopt (pip install cvxopt==1.3.3), which is not installed")
        return 'cholmod'
    if (solver == 'auto' and permc_spec == 'MMD_AT_PLUS_A'
            and solve_memory_bytes(unknowns) > LARGE_SOLVE_BYTES and _cvxopt_cholmod() is not None):
        return 'cholmod'
    return 'superlu'


class CholmodAnalysis:
    """CHOLMOD's symbolic analysis (AMD ordering, elimination tree, supernodes) shared by the solves of
    one map: a solve whose matrix has the sparsity pattern of the last one analysed factorises into the
    same factor object instead of analysing again (1.1 s of 4 s per field on the Nav2 warehouse), and
    writes its values into the same cvxopt matrix instead of converting the lower triangle again.
    :func:`compute_fields` passes one to both fields: the Neumann system is then posed on the Dirichlet
    unknowns, its source cells as identity rows (:func:`neumann_system_on`), so the two patterns agree.
    Holds the last factor until it is dropped."""

    def __init__(self):
        self.unknown = None          # the cells of the last Dirichlet system (the pattern to pose Neumann on)
        self._pattern = None         # (indptr, indices, lower-triangle mask) of the matrix analysed
        self._lower = None           # that matrix's lower triangle, as CHOLMOD gets it
        self._factor = None
        self.reused = 0              # solves that took the factor of an earlier one
        #: called with no argument once a new analysis is done, before its numeric factorisation (what
        #: :func:`harmonic_field.fields.compute_fields` forks the Neumann solve at)
        self.on_analysed = None

    def prepare(self, matrix, analyse):
        """``(lower, factor, reused)`` for ``matrix``: its lower triangle as a cvxopt matrix and the
        symbolic factor, those of the last matrix (its values replaced) when the pattern is the same,
        else new ones (``analyse(lower)``)."""
        cmatrix = _cvxopt_cholmod()[1]
        pattern = self._pattern
        if (pattern is not None and np.array_equal(pattern[0], matrix.indptr)
                and np.array_equal(pattern[1], matrix.indices)):
            self.reused += 1
            self._lower.V = cmatrix(matrix.data[pattern[2]])
            return self._lower, self._factor, True
        self._lower, keep = _cholmod_lower(matrix)
        self._factor = analyse(self._lower)
        self._pattern = (matrix.indptr, matrix.indices, keep)
        if self.on_analysed is not None:
            self.on_analysed()
        return self._lower, self._factor, False


def _cholmod_lower(matrix):
    """``(lower, keep)``: the lower triangle of a CSC ``matrix`` in canonical format (sorted indices, no
    duplicates) as a cvxopt sparse matrix, and the mask of ``matrix.data`` it holds. cvxopt sorts the
    triplets of each column by row and keeps explicit zeros, so ``lower.V`` is ``matrix.data[keep]`` in
    this order (what :class:`CholmodAnalysis` relies on to put the next matrix's values in place;
    tested). The triplets are written straight into cvxopt's arrays: on a fresh process every new page
    costs (docs/PERFORMANCE.md), and the conversion of numpy copies doubled them."""
    if not matrix.has_canonical_format:
        raise ValueError('CHOLMOD: the matrix must have sorted indices and no duplicate entries')
    _, cmatrix, spmatrix = _cvxopt_cholmod()
    n = matrix.shape[0]
    cols = np.repeat(np.arange(n, dtype=matrix.indices.dtype), np.diff(matrix.indptr))
    keep = matrix.indices >= cols
    size = (int(np.count_nonzero(keep)), 1)
    rows_c, cols_c, values_c = cmatrix(0, size, 'i'), cmatrix(0, size, 'i'), cmatrix(0.0, size, 'd')
    np.asarray(rows_c).reshape(-1)[:] = matrix.indices[keep]
    np.asarray(cols_c).reshape(-1)[:] = cols[keep]
    del cols
    np.compress(keep, matrix.data, out=np.asarray(values_c).reshape(-1))
    return spmatrix(values_c, rows_c, cols_c, matrix.shape), keep


def _cholmod_solve(matrix, rhs, perm, stats, analysis=None):
    """``matrix x = rhs`` by CHOLMOD's Cholesky factorisation ``P A P^T = L L^T`` (``perm``: ``P``, or
    None for CHOLMOD's AMD; ``analysis``: a :class:`CholmodAnalysis` to take the symbolic factor from).
    The precision argument of the module holds: ``L`` of a symmetric M-matrix has non-positive
    off-diagonals under any symmetric ordering, so both triangular solves add non-negative terms only
    (tested against the closed form of a corridor, as SuperLU is)."""
    cholmod, cmatrix, _ = _cvxopt_cholmod()
    start = time.perf_counter()

    def analyse(lower):
        with CHOLMOD_OPTIONS_LOCK:
            return (cholmod.symbolic(lower) if perm is None
                    else cholmod.symbolic(lower, p=cmatrix(np.asarray(perm, np.int64))))

    if analysis is not None and perm is None:
        a, factor, stats['analysis_reused'] = analysis.prepare(matrix, analyse)
    else:
        a = _cholmod_lower(matrix)[0]
        factor = analyse(a)
    stats['analysis_seconds'] = time.perf_counter() - start
    try:
        cholmod.numeric(a, factor)
    except ArithmeticError as exc:      # cannot happen for these systems: reported, never hidden
        raise ValueError(f'CHOLMOD: the system is not positive definite ({exc})') from exc
    a = None                            # the lower triangle: no longer needed here
    x = cmatrix(np.asarray(rhs, np.float64))
    cholmod.solve(factor, x)
    return np.asarray(x).ravel()


def _direct(matrix, rhs, permc_spec, stats, unknown, free, order, solver='auto', analysis=None):
    _check_permc(permc_spec)
    if order is not None and permc_spec != 'GRID_ND':
        raise ValueError("order is used with permc_spec='GRID_ND' only")
    use = direct_solver(solver, matrix.shape[0], permc_spec)
    if matrix.shape[0] == 0:
        stats.update(symmetric_pivots=True, factor_nnz=0, permc_spec=permc_spec, solver=use)
        return np.zeros(0)
    perm = None
    if permc_spec == 'GRID_ND':
        start = time.perf_counter()
        if order is None:
            perm = grid_nested_dissection(unknown)
        else:
            perm = _restrict_order(order, free, unknown)
        stats['ordering_seconds'] = time.perf_counter() - start
    if use == 'cholmod':
        # Cholesky pivots on the diagonal by construction; CHOLMOD's factor size is not exposed by cvxopt
        stats.update(symmetric_pivots=True, factor_nnz=None, permc_spec=permc_spec, panel_size=None,
                     solver='cholmod')
        return _cholmod_solve(matrix, rhs, perm, stats, analysis)
    stats['solver'] = 'superlu'
    if perm is not None:
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(perm.size)
        coo = matrix.tocoo()
        matrix = sparse.csc_matrix((coo.data, (inverse[coo.row], inverse[coo.col])),
                                   shape=matrix.shape)
        rhs = rhs[perm]
    panel_size = LARGE_SOLVE_PANEL if solve_memory_bytes(matrix.shape[0]) > LARGE_SOLVE_BYTES else None
    lu = splinalg.splu(matrix, permc_spec='NATURAL' if perm is not None else permc_spec,
                       diag_pivot_thresh=0.0, options={'SymmetricMode': True}, panel_size=panel_size)
    y = lu.solve(rhs)
    # lu.nnz counts the entries of L and U as SuperLU stores them; building lu.L and lu.U to
    # count them would copy both factors (a quarter of the solve time at 512 x 512)
    stats.update(symmetric_pivots=bool(np.array_equal(lu.perm_r, lu.perm_c)),
                 factor_nnz=int(lu.nnz), permc_spec=permc_spec, panel_size=panel_size)
    del lu
    if perm is None:
        return y
    x = np.empty_like(y)
    x[perm] = y
    return x


def grid_nested_dissection(cells, *, leaf: int = 16, band: float = 0.3) -> np.ndarray:
    """Nested-dissection order of the ``True`` cells of a grid (4-neighbour graph).

    The cells are numbered row-major (as the assembled systems number them). Each
    set is split by one grid line across the longer side of its bounding box; among
    the lines in the middle ``1 - 2 * band`` of that side the one holding the fewest
    cells is taken (a wall or a doorway when there is one; ties go to the middle).
    The cells on the line form the separator and are ordered after both halves;
    each half is split again until at most ``leaf`` cells are left. Every
    4-neighbour of a set lies in it or in a separator of an ancestor, which is what
    bounds the fill of the factors. (Any symmetric order keeps the pivots diagonal
    and positive: the systems are symmetric positive definite.) All sets of one
    level are split at once (vectorised), so the cost is O(cells x levels).

    Parameters
    ----------
    cells : numpy.ndarray of bool, shape (rows, cols)
    leaf : int
        Sets of at most this many cells are not split (kept in row-major order); >= 1.
    band : float
        In [0, 0.5): how far from the middle of the side a separator line may lie.

    Returns
    -------
    numpy.ndarray of int64
        ``perm``: position k of the new order holds the row-major index ``perm[k]``.

    Examples
    --------
    A 1 x 7 corridor: the middle cell is eliminated last, then the middle of each half.

    >>> grid_nested_dissection(np.ones((1, 7), bool), leaf=1)
    array([0, 2, 1, 4, 6, 5, 3])
    """
    cells = _bool_grid(cells, 'cells')
    if int(leaf) != leaf or leaf < 1:
        raise ValueError(f'leaf must be a positive integer, got {leaf}')
    if not (0.0 <= band < 0.5):
        raise ValueError(f'band must lie in [0, 0.5), got {band}')
    rr, cc = (v.astype(np.int32) for v in np.nonzero(cells))
    n = rr.size
    start = np.zeros(n, np.int64)      # first position of the range owned by each cell's set
    active = np.arange(n)
    node = np.zeros(n, np.int64)       # set of each active cell, 0..sets-1 at this level
    sets = 1 if n else 0
    big = np.iinfo(np.int32).max
    while active.size:
        r, c = rr[active], cc[active]
        count = np.bincount(node, minlength=sets)
        rmin = np.full(sets, big, np.int32)
        rmax = np.full(sets, -1, np.int32)
        cmin = np.full(sets, big, np.int32)
        cmax = np.full(sets, -1, np.int32)
        np.minimum.at(rmin, node, r)
        np.maximum.at(rmax, node, r)
        np.minimum.at(cmin, node, c)
        np.maximum.at(cmax, node, c)
        by_row = (rmax - rmin) >= (cmax - cmin)     # cut across the longer side
        length = np.where(by_row, rmax - rmin, cmax - cmin) + 1
        coord = np.where(by_row[node], r - rmin[node], c - cmin[node])
        offset = np.concatenate(([0], np.cumsum(length)[:-1]))
        total = int(length.sum())
        on_line = np.bincount(offset[node] + coord, minlength=total)   # cells per line
        owner = np.repeat(np.arange(sets), length)
        pos = np.arange(total) - offset[owner]
        span = length[owner] - 1
        allowed = (pos >= np.floor(band * span)) & (pos <= np.ceil((1.0 - band) * span))
        score = np.where(allowed, on_line * (2.0 * total + 2.0) + np.abs(pos - span / 2.0), np.inf)
        best = np.minimum.reduceat(score, offset)
        hit = np.flatnonzero(score == best[owner])
        first_owner, first = np.unique(owner[hit], return_index=True)
        line = np.zeros(sets, np.int64)
        line[first_owner] = pos[hit[first]]
        side = np.where(coord < line[node], 0, np.where(coord > line[node], 1, 2))
        side[(count <= leaf)[node]] = 2                      # a leaf: done as a whole
        n_low = np.bincount(node[side == 0], minlength=sets)
        n_high = np.bincount(node[side == 1], minlength=sets)
        start[active] += np.where(side == 1, n_low[node],
                                  np.where(side == 2, n_low[node] + n_high[node], 0))
        more = side < 2
        child = 2 * node[more] + side[more]
        present = np.zeros(2 * sets, bool)
        present[child] = True
        node = (np.cumsum(present) - 1)[child]
        sets = int(present.sum())
        active = active[more]
    return np.argsort(start, kind='stable')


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
           residuals, stats, x0, permc_spec, order=None, solver='auto', analysis=None):
    matrix, rhs, index = system
    start = time.perf_counter()
    info = {'method': method, 'unknowns': int(matrix.shape[0])}
    if method == 'direct':
        x = _direct(matrix, rhs, permc_spec, info, unknown, free, order, solver, analysis)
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
                    permc_spec: str = 'MMD_AT_PLUS_A', order=None, solver: str = 'auto',
                    analysis: 'CholmodAnalysis | None' = None) -> np.ndarray:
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
        ``max_value``, ``underflow_cells`` and, for ``direct``, ``solver``,
        ``symmetric_pivots`` and ``factor_nnz`` (None for CHOLMOD); ``warning`` when something is off.
    x0 : numpy.ndarray, optional
        SOR only: initial values on the grid (default 0).
    permc_spec : str
        Direct only: SuperLU column ordering, applied symmetrically: one of
        ``MMD_AT_PLUS_A`` (default), ``COLAMD``, ``MMD_ATA``, ``NATURAL``, or
        ``GRID_ND`` (:func:`grid_nested_dissection`, then ``NATURAL``).
    order : numpy.ndarray, optional
        ``GRID_ND`` only: ``grid_nested_dissection(free)`` computed beforehand, so
        that both fields of one map share it (restricted to each system's unknowns,
        an order stays a valid nested dissection). Default: computed here.
    solver : {'auto', 'superlu', 'cholmod'}
        Direct only: the factorisation (:func:`direct_solver`). ``'auto'``: CHOLMOD's supernodal
        Cholesky for large solves when cvxopt is installed (the Nav2 warehouse: 1.5-2.4x faster
        than SuperLU, benchmarks/large_maps.py), SuperLU's LU with diagonal pivots otherwise.
    analysis : CholmodAnalysis, optional
        CHOLMOD only: shared with the Neumann solve of the same map, which then reuses this solve's
        symbolic analysis (:class:`CholmodAnalysis`; :func:`compute_fields` passes one).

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
    if method == 'direct':
        direct_solver(solver, 0, permc_spec)   # a bad solver fails before the system is built
    if not goal.any():
        raise ValueError('goal mask is empty')
    if (goal & ~free).any():
        raise ValueError(f'{int((goal & ~free).sum())} goal cells are not free')
    unknown, system = dirichlet_system(free, goal)
    if analysis is not None:
        analysis.unknown = unknown
    return _solve('dirichlet', unknown, system, free, goal, fixed_one=goal, method=method, tol=tol,
                  maxiter=maxiter, omega=omega, residuals=residuals, stats=stats, x0=x0,
                  permc_spec=permc_spec, order=order, solver=solver, analysis=analysis)


def solve_neumann(free, goal, source, *, method: str = 'direct', tol: float = 1e-8, maxiter=None,
                  omega=None, residuals=None, stats=None, x0=None,
                  permc_spec: str = 'MMD_AT_PLUS_A', order=None, solver: str = 'auto',
                  analysis: 'CholmodAnalysis | None' = None) -> np.ndarray:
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
    method, tol, maxiter, omega, residuals, stats, x0, permc_spec, order, solver, analysis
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
    if method == 'direct':
        direct_solver(solver, 0, permc_spec)   # a bad solver fails before the system is built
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
    shared = analysis is not None and analysis.unknown is not None and method == 'direct'
    if shared:
        shared = (permc_spec == 'MMD_AT_PLUS_A' and np.array_equal(analysis.unknown, free & ~goal)
                  and direct_solver(solver, int(analysis.unknown.sum()), permc_spec) == 'cholmod')
    unknown, system = neumann_system_on(free, goal, source) if shared else neumann_system(free, goal, source)
    return _solve('neumann', unknown, system, free, goal, fixed_one=source, method=method, tol=tol,
                  maxiter=maxiter, omega=omega, residuals=residuals, stats=stats, x0=x0,
                  permc_spec=permc_spec, order=order, solver=solver, analysis=analysis if shared else None)


#: Peak bytes of one direct solve per ``n log2 n`` unknowns (n = free cells): SuperLU's L and U with
#: their indices and its working storage, measured with SuperLU's default panel on open square floors
#: (the worst case of fill; 1024 x 1024: 1.51 GB for the whole process, 64 B) and on the Nav2 warehouse
#: (1.3M unknowns: 1.35 GB, 51 B). An upper estimate, with a margin for the rest of the process; large
#: solves factor with the smaller LARGE_SOLVE_PANEL and stay further below it (1024 x 1024: 1.23 GB).
SOLVE_BYTES_PER_NLOGN = 72.0

#: Solves estimated above this many bytes factor with SuperLU panels of ``LARGE_SOLVE_PANEL`` columns
#: instead of its default: less working storage, the same factor. Nav2 warehouse, both fields one
#: after the other: peak RSS 1.24 GB instead of 1.52, and no slower (benchmarks/large_maps.py). Smaller
#: maps keep SuperLU's default, so their fields stay the same to the bit (a different panel changes the
#: order of the sums, hence the last bits of the potentials).
LARGE_SOLVE_BYTES = 500_000_000
LARGE_SOLVE_PANEL = 6


def solve_memory_bytes(unknowns: int) -> int:
    """Estimated peak memory (bytes) of one direct field solve with ``unknowns`` free cells.

    >>> round(solve_memory_bytes(1_312_018) / 1e9, 1)
    1.9
    """
    n = max(int(unknowns), 2)
    return int(SOLVE_BYTES_PER_NLOGN * n * math.log2(n))


def available_memory_bytes() -> int:
    """Memory this process can still allocate: the kernel's MemAvailable, and under an address-space
    limit (``ulimit -v``, RLIMIT_AS) what is left of it; a large number where neither is known."""
    avail = 1 << 62
    try:
        with open('/proc/meminfo') as fh:
            for line in fh:
                if line.startswith('MemAvailable:'):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            used = 0
            with open('/proc/self/status') as fh:
                for line in fh:
                    if line.startswith('VmSize:'):
                        used = int(line.split()[1]) * 1024
                        break
            avail = min(avail, max(soft - used, 0))
    except (OSError, ValueError, ImportError):
        pass
    return avail


def default_neumann_source(free, goal, *, dist=None) -> np.ndarray:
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
    if dist is None:       # (a caller may pass geodesic_distance(free, goal) computed beforehand)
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
