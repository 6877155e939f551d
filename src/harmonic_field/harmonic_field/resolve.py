"""Fast re-solves of both fields for a new goal on the same map (live goals).

:func:`harmonic_field.fields.compute_fields` factorises the Dirichlet and the Neumann systems of a goal
from scratch. Their matrices are principal submatrices of two goal-independent operators over the free
cells of the map: the goal (and the Neumann source) only decide which cells are held at a value.
:class:`GoalResolver` factorises those operators once per map and imposes each goal by a small
capacitance (Woodbury) system over the held cells that touch the unknowns:

* Dirichlet: ``A = 4 I - adjacency`` over all free cells (a nonsingular M-matrix).
* Neumann: ``L + e_k e_k^T``: the Neumann operator (diagonal = free neighbours) is singular (the
  constants); one cell ``k`` grounded makes it a nonsingular M-matrix, and when ``k`` is an unknown of
  a goal's problem one more capacitance row (``x_k = y_k``) removes the ground again.

With ``C`` the held cells next to an unknown and targets ``t`` (1 on the Dirichlet goal; 0 on the
Neumann goal, 1 on its source), the solution is ``x = A^{-1} E_C y`` with ``S y = t``,
``S = E_C^T A^{-1} E_C`` (|C| x |C|, about 20 cells on the office map): ``(A x)_i = 0`` on every
unknown. ``S`` needs only *forward* solves of unit vectors, whose nonzeros are the ancestors of the
cells in the elimination tree (about 500 of 56,000 on the office map): ``S = W^T D^{-1} W`` with
``W = L^{-1} P E_C`` on that reach (the factor is ``L D L^T``: diagonal pivots on a symmetric
ordering of a symmetric matrix). Then ``x = P^T L^{-T} D^{-1} W y``: with CHOLMOD's factor the backward
half of a solve only, with SuperLU's (which solves only in full) one full solve. For the Dirichlet field ``y >= 0``
(the flux out of the goal), so ``x`` is a sum of non-negative terms computed without cancellation
and keeps componentwise relative accuracy however small ``p`` is, as the direct solve does.

Every re-solve is *verified*, not trusted: the residual ``r`` of the goal's own system is evaluated
cell by cell on the grid (with the rounding of that evaluation added, ``gamma_5 (|A| |x| + |b|)``),
and ``|x - x_true| = |A_UU^{-1} r| <= A_UU^{-1} |r|`` (``A_UU^{-1} >= 0``, an M-matrix), which is
one more capacitance solve (first tried as just ``A^{-1} |r|``, an upper bound of it when every
capacitance charge is <= 0, which saves a full solve where that bound suffices: Dirichlet, most goals). The componentwise relative bound must stay below ``tol`` (1e-9) on every
unknown cell, and the discrete descent of both potentials must reach the goal from every free cell
(:func:`harmonic_field.checks.descent_outcome`); otherwise, or when the goal's free cells differ from
the factorised map's (a goal inside a pruned spur or another component), the direct solve runs
instead and ``stats['resolve']`` says ``{'method': 'direct', 'fallback': reason}``.

The first solve of a map stays :func:`compute_fields` (bit-identical results for learning runs);
the resolver is for goal changes on a live graph.
"""
from __future__ import annotations

import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from .checks import descent_outcome, head_on_cells, obstacle_normals
from .fields import (FieldError, HarmonicFields, _clearance, blocked_goal_error, check_goal, compute_fields,
                     descent_directions, finish_fields, goal_domain, prune_dead_ends, repair_stagnation,
                     stagnation_candidate)
from .grid import connected_to, four_neighbours, inflate, shifted
from .laplace import CHOLMOD_OPTIONS_LOCK, UNDERFLOW_LEVEL, _assemble, _cholmod_lower, _cvxopt_cholmod
from .maps import OccupancyMap, obstacle_mask

__all__ = ['GoalResolver', 'CapacitanceOperator', 'RESOLVE_TOL', 'CHOLMOD_MAX_CELLS', 'operator_backend']

#: Componentwise relative error bound a re-solve must certify on every unknown cell.
RESOLVE_TOL = 1e-9
#: the residual is evaluated in extended precision (x86: 64-bit mantissa), so that its own rounding,
#: ``gamma_5 (|A| |x| + |b|)``, stays far below what the bound certifies
_WIDE = np.longdouble
_EPS = float(np.finfo(_WIDE).eps)
_GAMMA5 = 5 * _EPS / (1 - 5 * _EPS)     # rounding of a 5-term stencil sum


#: The operators factorise with CHOLMOD's simplicial ``L D L^T`` (cvxopt) up to this many cells, when
#: cvxopt is installed: its solve takes about half of SuperLU's (office map: 5.1 vs 9.2 ms), and the
#: solve of held charges is its backward half only. cvxopt holds the GIL while it factorises (office:
#: 0.2 s for both operators, on the thread that prepares the resolver); above this size SuperLU, which
#: releases it, factorises instead (CHOLMOD would stall the process for seconds).
CHOLMOD_MAX_CELLS = 100_000
BACKENDS = ('auto', 'cholmod', 'superlu')
_UNSET = object()                 # an option cvxopt's cholmod.options did not hold


def operator_backend(backend: str, n: int) -> str:
    """The factorisation of an operator of ``n`` cells: ``'cholmod'`` or ``'superlu'`` (see
    :data:`CHOLMOD_MAX_CELLS`); ``'cholmod'`` without cvxopt raises ``ValueError``."""
    if backend not in BACKENDS:
        raise ValueError(f'backend must be one of {BACKENDS}, got {backend!r}')
    have = _cvxopt_cholmod() is not None
    if backend == 'cholmod' and not have:
        raise ValueError("backend='cholmod' needs cvxopt (pip install cvxopt==1.3.3), which is not installed")
    if backend == 'auto':
        return 'cholmod' if have and n <= CHOLMOD_MAX_CELLS else 'superlu'
    return backend


class CapacitanceOperator:
    """One goal-independent symmetric M-matrix over a set of cells, factorised once as
    ``P A P^T = L D L^T`` (``L`` unit lower triangular, ``D`` diagonal).

    ``matrix`` (CSC, cells numbered row-major over ``cells``) is factorised by CHOLMOD's simplicial
    ``L D L^T`` or by SuperLU with diagonal pivots on the symmetric ``MMD_AT_PLUS_A`` ordering, as the
    direct solves are (``backend``, :func:`operator_backend`). Either way ``low`` is ``L`` (CSC, its unit
    diagonal stored first in each column), ``diag`` is ``D`` and cell ``i`` sits at position ``perm[i]``.
    ``L`` of a symmetric M-matrix has non-positive off-diagonals under any symmetric ordering, so
    ``L^{-1}``, ``L^{-T}`` and ``D^{-1}`` are non-negative.
    """

    def __init__(self, matrix, pin: int | None = None, backend: str = 'auto'):
        self.n = matrix.shape[0]
        self.pin = pin
        self.backend = operator_backend(backend, self.n)
        self.lu = self.factor = None
        if self.backend == 'cholmod':
            low, self.diag, self.perm = self._cholmod(matrix)
        else:
            lu = splinalg.splu(matrix, permc_spec='MMD_AT_PLUS_A', diag_pivot_thresh=0.0,
                               options={'SymmetricMode': True})
            if not np.array_equal(lu.perm_r, lu.perm_c):
                raise FieldError('capacitance operator: SuperLU did not keep the pivots on the diagonal')
            self.lu = lu
            self.perm = lu.perm_c                  # cell i sits at position perm[i] of the factor
            low = lu.L.tocsc()
            low.sort_indices()
            self.diag = lu.U.diagonal()
        self.low = low
        ptr, ind = low.indptr, low.indices
        if not np.array_equal(ind[ptr[:-1]], np.arange(self.n)):
            raise FieldError('capacitance operator: L does not store its diagonal first')
        has = np.diff(ptr) > 1
        self.parent = np.where(has, ind[np.minimum(ptr[:-1] + 1, ind.size - 1)], -1)   # elimination tree

    def _cholmod(self, matrix):
        """``(L, D, perm)`` of CHOLMOD's simplicial factorisation; ``self.factor`` keeps it for solves."""
        cholmod, cmatrix, _ = _cvxopt_cholmod()
        if not matrix.has_canonical_format:
            matrix = matrix.copy()
            matrix.sum_duplicates()
        lower = _cholmod_lower(matrix)[0]
        with CHOLMOD_OPTIONS_LOCK:
            had = cholmod.options.get('supernodal', _UNSET)
            cholmod.options['supernodal'] = 0      # simplicial: L D L^T, whose solves are the fastest here
            try:
                factor = cholmod.symbolic(lower)
            finally:
                if had is _UNSET:
                    del cholmod.options['supernodal']
                else:
                    cholmod.options['supernodal'] = had
        try:
            cholmod.numeric(lower, factor)
            # getfactor hands L out and leaves the factor symbolic: a second numeric factorisation makes
            # it ready to solve again (cheaper than a second analysis)
            packed = cholmod.getfactor(factor)
            cholmod.numeric(lower, factor)
        except ArithmeticError as exc:      # cannot happen for these operators: reported, never hidden
            raise FieldError(f'capacitance operator: CHOLMOD found the matrix not positive definite ({exc})') \
                from exc
        rows = np.asarray(packed.I).ravel()
        cols = np.asarray(packed.J).ravel()
        values = np.asarray(packed.V).ravel()
        low = sparse.csc_matrix((values, (rows, cols)), shape=(self.n, self.n))
        low.sort_indices()
        diag = low.diagonal().copy()       # the simplicial factor stores D on L's diagonal
        low.setdiag(1.0)
        if not (diag > 0).all():
            raise FieldError('capacitance operator: CHOLMOD returned a non-positive pivot')
        # P x = x[order] (CHOLMOD's permutation, read back from the factor): cell order[j] sits at j
        order = cmatrix(np.arange(self.n, dtype=np.float64))
        cholmod.solve(factor, order, sys=7)
        order = np.asarray(order).ravel().astype(np.int64)
        perm = np.empty(self.n, np.int64)
        perm[order] = np.arange(self.n)
        self.factor = factor
        return low, diag, perm

    def reach_solve(self, cells: np.ndarray):
        """``(reach, W)``: ``W = L^{-1} P E`` for the given cell indices, on the positions it can be nonzero
        on (the ancestors of the cells in the elimination tree, ``reach``), from forward solves there."""
        pos = self.perm[cells]
        mark = np.zeros(self.n, bool)
        parent = self.parent
        for c in pos.tolist():
            while c >= 0 and not mark[c]:
                mark[c] = True
                c = parent[c]
        reach = np.flatnonzero(mark)
        sub = sparse.csr_matrix(self.low[:, reach][reach, :])
        unit = np.zeros((reach.size, pos.size))
        unit[np.searchsorted(reach, pos), np.arange(pos.size)] = 1.0
        w = splinalg.spsolve_triangular(sub, unit, lower=True, unit_diagonal=True)
        if w.ndim == 1:
            w = w[:, None]
        return reach, w

    def capacitance(self, cells: np.ndarray) -> np.ndarray:
        """``S = E^T A^{-1} E`` for the given cell indices, from forward solves on their reach only."""
        return self.gram(*self.reach_solve(cells))

    def gram(self, reach: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``W^T D^{-1} W`` for :meth:`reach_solve`'s ``(reach, W)``: the capacitance matrix."""
        return w.T @ (w / self.diag[reach][:, None])

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``A^{-1} rhs``."""
        if self.factor is None:
            return self.lu.solve(rhs)
        cholmod, cmatrix, _ = _cvxopt_cholmod()
        x = cmatrix(np.asarray(rhs, np.float64))
        cholmod.solve(self.factor, x)
        return np.asarray(x).ravel()

    def solve_charges(self, reach: np.ndarray, w: np.ndarray, cells: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``A^{-1} E y`` for charges ``y`` on ``cells``, whose ``(reach, W)`` are :meth:`reach_solve`'s:
        ``P^T L^{-T} D^{-1} W y``, the backward half of a solve only (CHOLMOD); SuperLU cannot solve by
        halves, and solves in full. Every term is non-negative when ``y`` is."""
        if self.factor is None:
            b = np.zeros(self.n)
            b[cells] = y
            return self.lu.solve(b)
        cholmod, cmatrix, _ = _cvxopt_cholmod()
        u = np.zeros(self.n)
        u[reach] = (w @ y) / self.diag[reach]
        x = cmatrix(u)
        cholmod.solve(self.factor, x, sys=5)       # L^T x = u
        return np.asarray(x).ravel()[self.perm]   # P^T: cell i from position perm[i]


_BLAS = {'lock': threading.Lock(), 'depth': 0, 'limiter': None}


def _blas_controller():
    """threadpoolctl's controller of the BLAS libraries loaded now (None without threadpoolctl)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:                      # optional: without it the BLAS keeps its own threads
        return None
    return ThreadpoolController()


@contextmanager
def one_blas_thread(controller):
    """The BLAS libraries of ``controller`` run one thread inside (process-wide; nested and concurrent
    uses share one limit, restored when the last leaves). A re-solve's products are small (about
    1,000 x 20): OpenBLAS splits them over both cores anyway, and its threads then spin for a while
    after each call, taking the core from the other field's thread (office map: 110 -> 94 ms a goal,
    CPU 185 -> 115 ms)."""
    if controller is None:
        yield
        return
    state = _BLAS
    with state['lock']:
        if state['depth'] == 0:
            state['limiter'] = controller.limit(limits=1, user_api='blas')
        state['depth'] += 1
    try:
        yield
    finally:
        with state['lock']:
            state['depth'] -= 1
            if state['depth'] == 0:
                state['limiter'].restore_original_limits()
                state['limiter'] = None


class _Problem:
    """One goal's system on one operator: the held cells next to unknowns and the capacitance matrix."""

    def __init__(self, op: CapacitanceOperator, unknown_idx: np.ndarray, held_idx: np.ndarray,
                 targets: np.ndarray):
        self.op = op
        pin = op.pin
        self.pin_row = None
        cells = held_idx
        if pin is not None and np.isin(pin, unknown_idx):
            cells = np.concatenate([held_idx, [pin]])
            self.pin_row = cells.size - 1
        self.cells = cells
        self.targets = targets
        self.reach, self.w = op.reach_solve(cells)
        m = op.gram(self.reach, self.w)
        if self.pin_row is not None:
            m[self.pin_row, self.pin_row] -= 1.0
        self.m = m

    def solve(self, rhs: np.ndarray | None, targets: np.ndarray, *, upper_bound: bool = False) -> np.ndarray:
        """``x`` over all cells with ``(A x)_i = rhs_i`` on unknowns (the pin's ground removed) and
        ``x = targets`` on the held cells (``rhs`` None: zero). ``upper_bound`` (``rhs >= 0``, zero
        targets): an entrywise upper bound of ``x`` is enough; when every capacitance charge is <= 0
        that is ``A^{-1} rhs`` itself (``A^{-1} >= 0``), and the second full solve is skipped."""
        op = self.op
        n_held = self.cells.size - (self.pin_row is not None)
        if rhs is None:
            v_c = np.zeros(self.cells.size)
            v = None
        else:
            v = op.solve(rhs)
            v_c = v[self.cells]
        want = np.zeros(self.cells.size)
        want[:n_held] = targets - v_c[:n_held]
        if self.pin_row is not None:
            want[self.pin_row] = -v_c[self.pin_row]
        y = np.linalg.solve(self.m, want)
        # one step of refinement of the small system (cheap; the big solve is done once)
        y += np.linalg.solve(self.m, want - self.m @ y)
        self.loose = upper_bound and v is not None and bool((y <= 0).all())
        if self.loose:
            return v                # the charges that pull the held cells down to 0 are all <= 0
        x = op.solve_charges(self.reach, self.w, self.cells, y)
        return x if v is None else x + v


class GoalResolver:
    """Re-solves both fields of one map for new goals (see the module docstring).

    Built from the map and the field parameters (the same as :func:`compute_fields` gets); the two
    operators are factorised in the constructor (SuperLU: in two threads), about one direct solve's time;
    ``backend`` chooses their factorisation (:func:`operator_backend`; ``self.backend`` says which).
    :meth:`solve` returns a :class:`HarmonicFields` like :func:`compute_fields` (``solve_seconds['method']``
    ``stats['resolve']``: ``{'method': 'capacitance' | 'direct', 'fallback': None | reason, ...}``).
    """

    def __init__(self, omap: OccupancyMap, goal_xy, *, goal_radius: float = 0.4, robot_radius: float = 0.2,
                 tol: float = RESOLVE_TOL, wall_slip: bool = True, stagnation_repair: bool = True,
                 parallel: bool = True, backend: str = 'auto'):
        gx, gy, goal_radius, robot_radius = check_goal(omap, goal_xy, goal_radius, robot_radius)
        self.omap = omap
        self.goal_radius, self.robot_radius, self.tol = goal_radius, robot_radius, float(tol)
        self.wall_slip, self.stagnation_repair, self.parallel = wall_slip, stagnation_repair, parallel
        start = time.perf_counter()
        blocked = inflate(obstacle_mask(omap), robot_radius, omap.resolution)
        cell = omap.cell_of(gx, gy)
        if blocked[cell]:
            raise blocked_goal_error(omap, blocked, gx, gy, robot_radius)
        seed = np.zeros(omap.shape, bool)
        seed[cell] = True
        # the goal-independent free cells: the component, with every dead-end spur pruned
        self.blocked = blocked
        self.component = connected_to(~blocked, seed)
        for array in (self.blocked, self.component):
            array.flags.writeable = False
        base, _ = prune_dead_ends(self.component, np.zeros(omap.shape, bool))
        base.flags.writeable = False
        self.free = base
        self.n = int(base.sum())
        self.index = np.full(base.shape, -1, np.int64)
        self.index[base] = np.arange(self.n)
        n_free = four_neighbours(base).astype(np.int64)
        zeros = np.zeros(base.shape)
        matrix_d, _, _ = _assemble(base, np.where(base, 4, 0), zeros)
        matrix_n, _, _ = _assemble(base, n_free, zeros)
        # each cell's 4 neighbours (below, above, right, left: the residual's sum, in this order) as cell
        # indices, n where the neighbour is not a cell
        ext = np.pad(self.index, 1, constant_values=-1)
        nbr = np.stack([shifted(ext, dr, dc)[base] for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))])
        nbr[nbr < 0] = self.n
        self._stencil_cells = nbr
        self._diag_wide = {'dirichlet': np.full(self.n, 4, _WIDE), 'neumann': n_free[base].astype(_WIDE)}
        pin = 0
        matrix_n = (matrix_n + sparse.csc_matrix(([1.0], ([pin], [pin])), shape=matrix_n.shape)).tocsc()
        self.backend = operator_backend(backend, self.n)
        if parallel and self.backend == 'superlu':     # SuperLU releases the GIL, cvxopt does not
            with ThreadPoolExecutor(max_workers=2) as pool:
                jd = pool.submit(CapacitanceOperator, matrix_d, None, self.backend)
                jn = pool.submit(CapacitanceOperator, matrix_n, pin, self.backend)
                self.op_d, self.op_n = jd.result(), jn.result()
        else:
            self.op_d = CapacitanceOperator(matrix_d, None, self.backend)
            self.op_n = CapacitanceOperator(matrix_n, pin, self.backend)
        self.clearance = _clearance(base, omap.resolution)
        self.clearance.flags.writeable = False
        self._normals = obstacle_normals(base)     # the stagnation candidate's, goal-independent
        for array in self._normals:
            array.flags.writeable = False
        self._blas = _blas_controller()          # after the factorisations: every BLAS is loaded
        self.setup_seconds = time.perf_counter() - start

    # ------------------------------------------------------------------ one field
    def _field(self, kind, goal, source):
        """``(values, stats, certify)`` for one field: the potential grid, its stats, and the check of its
        componentwise error bound (``certify()`` adds ``error_bound`` to the stats or raises _Fallback)."""
        free, idx = self.free, self.index
        if kind == 'dirichlet':
            unknown = free & ~goal
            held_one, held_zero = goal, np.zeros_like(goal)
            op = self.op_d
        else:
            unknown = free & ~goal & ~source
            held_one, held_zero = source, goal
            op = self.op_n
        touch = four_neighbours(unknown) > 0
        ring_one = held_one & touch
        ring_zero = held_zero & touch
        held = np.concatenate([idx[ring_one], idx[ring_zero]])
        targets = np.concatenate([np.ones(int(ring_one.sum())), np.zeros(int(ring_zero.sum()))])
        u_idx = idx[unknown]
        prob = _Problem(op, u_idx, held, targets)
        x = prob.solve(None, targets)
        values = np.zeros(free.shape)
        values[unknown] = x[u_idx]
        values[held_one] = 1.0
        xu = values[unknown]
        if not (np.all(np.isfinite(xu)) and xu.min(initial=1.0) > UNDERFLOW_LEVEL):
            raise _Fallback(f'{kind}: non-positive or underflowing values')
        stats = {'method': 'capacitance', 'unknowns': int(u_idx.size), 'capacitance_cells': int(prob.cells.size),
                 'iterations': 0, 'converged': True,
                 'min_positive': float(xu.min()) if xu.size else math.nan,     # every one is > 0 (above)
                 'min_value': float(xu.min()) if xu.size else math.nan,
                 'max_value': float(xu.max()) if xu.size else math.nan}
        if kind == 'dirichlet':
            stats['underflow_cells'] = 0

        def certify():
            # |x - x*| <= A_UU^{-1} (|r| + gamma5 (|A||x| + |b|)), A_UU^{-1} >= 0: one more capacitance solve;
            # evaluated over the cells, numbered as the operator's
            wide = np.zeros(self.n + 1, _WIDE)
            wide[:-1] = values[free]
            nbr = self._stencil_cells
            nb = wide[nbr[0]] + wide[nbr[1]] + wide[nbr[2]] + wide[nbr[3]]
            centre = self._diag_wide[kind] * wide[:-1]
            resid = np.abs(centre - nb)
            on = unknown[free]
            rhs = (np.where(on, resid + _GAMMA5 * (centre + nb), 0).astype(np.float64)
                   * (1 + 4 * np.finfo(np.float64).eps))
            resid = resid[on]
            z = prob.solve(rhs, np.zeros(held.size), upper_bound=True)
            worst = float((1.01 * np.abs(z[u_idx]) / xu).max(initial=0.0))
            if not worst <= self.tol and prob.loose:        # too loose (a goal in a doorway): the exact one
                z = prob.solve(rhs, np.zeros(held.size))
                worst = float((1.01 * np.abs(z[u_idx]) / xu).max(initial=0.0))
            stats.update(error_bound=worst, residual=float(resid.max(initial=0)))
            if not worst <= self.tol:
                raise _Fallback(f'{kind}: certified relative error {worst:.1e} > {self.tol:.0e}')
            return worst

        return values, stats, certify

    # ------------------------------------------------------------------ both
    def solve(self, goal_xy, *, neumann_source=None) -> HarmonicFields:
        """Both fields for ``goal_xy``: the capacitance re-solve, verified, else :func:`compute_fields`."""
        fields, finish = self.solve_deferred(goal_xy, neumann_source=neumann_source)
        return fields if finish is None else finish()

    def solve_deferred(self, goal_xy, *, neumann_source=None):
        """``(fields, finish)``: the re-solved fields with the stagnation repair's *first candidate* as
        the Neumann directions (:func:`harmonic_field.fields.stagnation_candidate`: no streamline traced
        yet), and ``finish()``, which runs :func:`repair_stagnation` itself (the streamline trace, most of
        a re-solve's time) and returns the final fields, ``stats['resolve']['streamlines'] = 'verified'``
        and ``'candidate_kept'``: whether the final Neumann directions equal the candidate (the usual case:
        the first radius suffices). The potentials are certified and their descent checked *before*
        this returns. ``finish`` is None when there is nothing to finish (no repair, or the direct solve).
        """
        t0 = time.perf_counter()
        gx, gy, _, _ = check_goal(self.omap, goal_xy, self.goal_radius, self.robot_radius)
        gx, gy, free, goal, source, cut_off, dead_ends, pockets, dist = goal_domain(
            self.omap, (gx, gy), self.goal_radius, self.robot_radius, neumann_source, blocked=self.blocked,
            component=self.component)
        t_domain = time.perf_counter() - t0
        reason = None
        if free.shape != self.free.shape or not np.array_equal(free, self.free):
            reason = 'the free cells differ from the factorised map (another component or a spur)'
        else:
            try:
                with one_blas_thread(self._blas):
                    out = self._fast(free, goal, source, cut_off, dead_ends, pockets, dist, (gx, gy), t0,
                                     t_domain)
                if out is not None:
                    return out
                reason = 'the discrete descent does not reach the goal from every free cell'
            except _Fallback as exc:
                reason = str(exc)
        fields = compute_fields(self.omap, (gx, gy), goal_radius=self.goal_radius, robot_radius=self.robot_radius,
                                neumann_source=neumann_source, wall_slip=self.wall_slip,
                                stagnation_repair=self.stagnation_repair)
        fields.stats['resolve'] = {'method': 'direct', 'fallback': reason}
        fields.solve_seconds['total'] = time.perf_counter() - t0
        return fields, None

    def _fast(self, free, goal, source, cut_off, dead_ends, pockets, dist, goal_xy, t0, t_domain):
        seconds = {'domain': t_domain}
        stats = {'dirichlet': {}, 'neumann': {}}
        free = self.free

        def reaches(values, which):
            view = SimpleNamespace(free=free, goal=goal, potential=lambda _: values)
            return bool(np.array_equal(descent_outcome(view, which), free))

        def one(kind, src):
            """One field, in its own thread: the potential, its certificate, its descent check, and its
            descent directions (and the Neumann flow's head-on cells), so that both threads share the work."""
            start = time.perf_counter()
            values, info, certify = self._field(kind, goal, src)
            seconds[kind] = time.perf_counter() - start
            bound = certify()                   # raises _Fallback
            ok = reaches(values, kind)
            seconds[f'{kind}_checks'] = time.perf_counter() - start - seconds[kind]
            if not ok:
                return values, info, bound, ok, None, None
            dir_info = {}
            direction = descent_directions(values, free, goal, kind, wall_slip=self.wall_slip, info=dir_info)
            seeds = (head_on_cells(values, free, goal, normals=self._normals)
                     if kind == 'neumann' and self.stagnation_repair else None)
            return values, info, bound, ok, (direction, dir_info), seeds

        start = time.perf_counter()
        if self.parallel:
            with ThreadPoolExecutor(max_workers=2) as pool:
                jd = pool.submit(one, 'dirichlet', None)
                jn = pool.submit(one, 'neumann', source)
                (p, sd, bound_d, ok_d, dirs_d, _), (phi, sn, bound_n, ok_n, dirs_n, seeds) = jd.result(), jn.result()
        else:
            p, sd, bound_d, ok_d, dirs_d, _ = one('dirichlet', None)
            phi, sn, bound_n, ok_n, dirs_n, seeds = one('neumann', source)
        seconds['both_wall'] = time.perf_counter() - start
        if not (ok_d and ok_n):
            return None
        start = time.perf_counter()
        stats['dirichlet'].update(sd)
        stats['neumann'].update(sn)
        fields = finish_fields(self.omap, free, goal, source, p, phi, stats, seconds, goal_xy,
                               self.goal_radius, cut_off, dead_ends, pockets, wall_slip=self.wall_slip,
                               stagnation_repair=False, clearance=self.clearance, dist=dist,
                               directions={'dirichlet': dirs_d, 'neumann': dirs_n})
        raw_n = fields.dir_neumann
        if self.stagnation_repair:
            fields = replace(fields, dir_neumann=stagnation_candidate(raw_n, fields.dir_dirichlet, free, goal, phi,
                                                                      seeds=seeds))
        seconds['finish'] = time.perf_counter() - start
        stats['resolve'] = {'method': 'capacitance', 'fallback': None, 'error_bound': max(bound_d, bound_n)}
        seconds['total'] = time.perf_counter() - t0
        if not self.stagnation_repair:
            return fields, None
        stats['resolve']['streamlines'] = 'pending'

        def finish() -> HarmonicFields:
            start = time.perf_counter()
            dir_n, repair = repair_stagnation(raw_n, fields.dir_dirichlet, free, goal, phi, dist=dist)
            final_stats = {k: dict(v) if isinstance(v, dict) else v for k, v in stats.items()}
            final_stats['neumann'].update(repair)
            final_stats['resolve'].update(streamlines='verified',
                                          candidate_kept=bool(np.array_equal(dir_n, fields.dir_neumann)))
            final_seconds = dict(seconds, stagnation_repair=time.perf_counter() - start)
            final_seconds['total'] = seconds['total'] + final_seconds['stagnation_repair']
            return replace(fields, dir_neumann=dir_n, stats=final_stats, solve_seconds=final_seconds)

        return fields, finish


class _Fallback(Exception):
    pass
