"""Harmonic navigation fields on an occupancy map: the two potentials and their unit directions.

:func:`compute_fields` builds the configuration space, solves the Dirichlet and
Neumann problems (:mod:`harmonic_field.laplace`) and converts them into the
canonical float32 grids the field node publishes and the headless trainer uses:
unit *descent* directions ``(rows, cols, 2)`` (``[..., 0]`` = x along columns,
``[..., 1]`` = y along rows, row 0 at the bottom) and the clearance in metres.

Directions come from central differences:

* Dirichlet: ascent of ``p = 1 - phi``; a blocked neighbour holds its boundary
  value 0. The differences are divided by the cell's own ``p`` before
  normalising (the gradient of ``log p``, the same direction), so cells where
  ``p`` is 1e-200 get as exact a direction as cells next to the goal.
* Neumann: descent of ``phi``; a blocked neighbour mirrors the cell's own value
  (zero normal derivative).
* Then (``wall_slip=True``, the default) a component pointing into a blocked
  4-neighbour is removed and the vector renormalised: no penetration at the
  wall face. The mirrored difference of a wall-adjacent Neumann cell can point
  into the wall (its sign follows the curvature along the wall); following it
  crashed 7% of the streamlines of the two-room test map (2% on the horseshoe),
  and 0% with the projection. Dirichlet directions never needed it.

The acceptance checks of the fields (discrete descent on the potentials, streamlines of the
direction grids, head-on cells) are in :mod:`harmonic_field.checks`.
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .checks import descent_reached, head_on_cells, trace_streamlines
from .forked import ForkedCall
from .grid import (FOUR_CONNECTED, central_differences, connected_to, four_neighbours, geodesic_distance,
                   goal_region, inflate, shifted)
from .laplace import (PERMC_SPECS, CholmodAnalysis, available_memory_bytes, default_neumann_source,
                      direct_solver, grid_nested_dissection, solve_dirichlet, solve_memory_bytes, solve_neumann)
from .maps import OccupancyMap, obstacle_mask

__all__ = [
    'FieldError',
    'HarmonicFields',
    'side_by_side',
    'side_by_side_hint',
    'compute_fields',
    'dead_region_sources',
    'descent_directions',
    'absorb_goal_pockets',
    'neumann_streamline_warning',
    'repair_stagnation',
    'stagnation_candidate',
]

_KINDS = ('dirichlet', 'neumann')

#: The two fields are factorised side by side only when their estimated peaks together stay below this
#: (the default of :func:`compute_fields`' ``parallel_bytes`` and of the field node's ``parallel_solve_gb``).
PARALLEL_SOLVE_BYTES = 1_000_000_000

#: The forked CHOLMOD Neumann solve is given up (killed, and solved in the process) after five times the
#: Dirichlet solve's time, and never sooner than this.
NEUMANN_CHILD_TIMEOUT_MIN_S = 30.0


@dataclass(frozen=True, eq=False)
class HarmonicFields:
    """Both harmonic fields of one map and goal (see docs/CORES.md).

    Attributes
    ----------
    omap : OccupancyMap
    free : numpy.ndarray of bool
        Configuration-space free cells 4-connected to the goal region.
    goal : numpy.ndarray of bool
        Goal cells (free cells within ``goal_radius`` of the goal, plus its own cell).
    cut_off_cells : int
        Configuration-space free cells not connected to the goal (treated as obstacles).
    dead_end_cells : int
        Free cells removed as one-cell-wide dead-end spurs (see :func:`prune_dead_ends`);
        treated as obstacles by the fields, like cut-off cells.
    p_dirichlet, phi_neumann : numpy.ndarray of float64
        ``p = 1 - phi_D`` (1 on the goal, 0 on obstacles) and ``phi_N`` (0 on the
        goal, 1 on the source); 0 outside ``free``.
    dir_dirichlet, dir_neumann : numpy.ndarray of float32, shape (rows, cols, 2)
        Unit descent directions; zero outside ``free``, inside the goal, and where
        no direction could be computed (counted in ``stats``).
    clearance : numpy.ndarray of float32
        Metres from each free cell centre to the nearest blocked cell centre
        (cells outside the map count as blocked); 0 outside ``free``.
    solve_seconds : dict
        ``{'dirichlet': s, 'neumann': s, 'both_wall': s}``: each field's solve
        and the wall time of both (less than the sum when solved in parallel);
        with ``permc_spec='GRID_ND'`` also ``'ordering'``, the shared nested
        dissection, which ``both_wall`` includes.
    goal_xy : tuple of float
    goal_radius : float
    source : numpy.ndarray of bool
        The Neumann source cells (phi = 1).
    stats : dict
        Solver statistics per field (``stats['dirichlet']``, ``stats['neumann']``,
        see :func:`harmonic_field.laplace.solve_dirichlet`) plus direction facts:
        ``zero_direction_cells`` (free non-goal cells whose direction is 0) and
        ``min_gradient_norm`` (smallest raw central-difference gradient norm).
    """

    omap: OccupancyMap
    free: np.ndarray
    goal: np.ndarray
    cut_off_cells: int
    p_dirichlet: np.ndarray
    phi_neumann: np.ndarray
    dir_dirichlet: np.ndarray
    dir_neumann: np.ndarray
    clearance: np.ndarray
    solve_seconds: dict
    goal_xy: tuple
    goal_radius: float
    source: np.ndarray = None
    stats: dict = field(default_factory=dict)
    dead_end_cells: int = 0

    def potential(self, which: str) -> np.ndarray:
        """``p_dirichlet`` or ``phi_neumann``."""
        return self.p_dirichlet if _kind(which) == 'dirichlet' else self.phi_neumann

    def directions(self, which: str) -> np.ndarray:
        """``dir_dirichlet`` or ``dir_neumann``."""
        return self.dir_dirichlet if _kind(which) == 'dirichlet' else self.dir_neumann


def _kind(which):
    if which not in _KINDS:
        raise ValueError(f"which must be 'dirichlet' or 'neumann', got {which!r}")
    return which



def descent_directions(values, free, goal, kind: str, *, wall_slip: bool = True,
                       info=None) -> np.ndarray:
    """Unit descent directions of a potential from central differences (float32).

    Parameters
    ----------
    values : numpy.ndarray of float64, shape (rows, cols)
        ``p`` (``kind='dirichlet'``, ascended) or ``phi`` (``kind='neumann'``, descended).
    free, goal : numpy.ndarray of bool
    kind : {'dirichlet', 'neumann'}
        How a blocked (or off-map) neighbour is treated: value 0 for Dirichlet,
        the cell's own value (mirror) for Neumann.
    wall_slip : bool
        Remove the component of the direction that points into a blocked
        4-neighbour (then renormalise): the no-penetration condition at the wall
        face. The mirrored central difference of a wall-adjacent Neumann cell can
        point into the wall (its sign follows the curvature along the wall), and
        a streamline that follows it crashes; see :func:`harmonic_field.checks.streamline_outcome`.
        Dirichlet directions never point into a wall (p = 0 there), so for them
        this changes nothing in practice. ``info['wall_slip_cells']`` counts the
        cells changed.
    info : dict, optional
        Filled with ``zero_direction_cells`` (free non-goal cells without a
        direction: zero gradient, or ``p`` underflowed to 0) and
        ``min_gradient_norm`` (smallest norm of the raw central-difference
        gradient ``(dv/dx, dv/dy)`` in value per cell over free non-goal cells).

    Returns
    -------
    numpy.ndarray of float32, shape (rows, cols, 2)
        ``[..., 0]`` along columns (x), ``[..., 1]`` along rows (y); zero outside
        ``free`` and on ``goal``.

    Examples
    --------
    >>> free = np.ones((1, 3), bool); goal = np.array([[True, False, False]])
    >>> p = np.array([[1.0, 0.3, 0.1]])
    >>> descent_directions(p, free, goal, 'dirichlet')[0, 1:]
    array([[-1.,  0.],
           [-1.,  0.]], dtype=float32)
    """
    kind = _kind(kind)
    values = np.asarray(values, np.float64)
    free = np.asarray(free, bool)
    goal = np.asarray(goal, bool)
    if values.shape != free.shape or goal.shape != free.shape:
        raise ValueError('values, free and goal must have the same shape')
    active = free & ~goal
    centre = np.where(free, values, 0.0)
    pfree = np.pad(free, 1)
    gx, gy = central_differences(values, free, mirror=kind == 'neumann')
    raw_norm = np.hypot(gx, gy)
    if kind == 'dirichlet':
        with np.errstate(divide='ignore', invalid='ignore'):
            ok = active & (centre > 0)
            sx = np.where(ok, gx / np.where(ok, centre, 1.0), 0.0)  # gradient of log p
            sy = np.where(ok, gy / np.where(ok, centre, 1.0), 0.0)
    else:
        ok = active
        sx, sy = -gx, -gy
    slipped = np.zeros(free.shape, bool)
    if wall_slip:
        # no penetration: drop a component that points into a blocked 4-neighbour
        for comp, (dr, dc), sign in ((0, (0, 1), 1), (0, (0, -1), -1), (1, (1, 0), 1),
                                     (1, (-1, 0), -1)):
            wall = ~shifted(pfree, dr, dc)
            if comp == 0:
                into = ok & wall & (sign * sx > 0)
                sx = np.where(into, 0.0, sx)
            else:
                into = ok & wall & (sign * sy > 0)
                sy = np.where(into, 0.0, sy)
            slipped |= into
    norm = np.hypot(sx, sy)
    ok = ok & (norm > 0) & np.isfinite(norm)
    out = np.zeros(free.shape + (2,), np.float32)
    safe = np.where(ok, norm, 1.0)
    out[..., 0] = np.where(ok, sx / safe, 0.0)
    out[..., 1] = np.where(ok, sy / safe, 0.0)
    if info is not None:
        info['zero_direction_cells'] = int(np.count_nonzero(active & ~ok))
        info['wall_slip_cells'] = int(np.count_nonzero(slipped))
        norms = raw_norm[active]
        info['min_gradient_norm'] = float(norms.min()) if norms.size else math.nan
    return out


def _clearance(free, resolution):
    padded = np.pad(free, 1, constant_values=False)
    dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    return np.where(free, dist * resolution, 0.0).astype(np.float32)


class FieldError(ValueError):
    """The fields cannot be computed for this goal (off the map, inside an obstacle, ...)."""


def compute_fields(omap: OccupancyMap, goal_xy, *, goal_radius: float = 0.4,
                   robot_radius: float = 0.2, neumann_source=None,
                   method: str = 'direct', wall_slip: bool = True,
                   parallel: bool = True, permc_spec: str = 'MMD_AT_PLUS_A',
                   stagnation_repair: bool = True, solver: str = 'auto',
                   parallel_bytes: float = PARALLEL_SOLVE_BYTES) -> HarmonicFields:
    """Solve both harmonic fields for a goal on a map.

    Parameters
    ----------
    omap : OccupancyMap
    goal_xy : (float, float)
        Goal in the map frame, metres.
    goal_radius : float
        Cells whose centres lie within this distance of the goal form the goal region.
    robot_radius : float
        Obstacles are inflated by this radius (configuration space, the map border
        is a wall).
    neumann_source : numpy.ndarray of bool, optional
        Cells held at phi = 1 in the Neumann problem; cells of it that are not
        free or lie in the goal are dropped. Default:
        :func:`harmonic_field.laplace.default_neumann_source`.
    method : {'direct', 'sor'}
    wall_slip : bool
        Passed to :func:`descent_directions` (default True: directions never
        point into a blocked 4-neighbour).
    parallel : bool
        Solve the two fields side by side when more than one CPU is available and the estimated
        peaks of both fit in ``parallel_bytes`` and in the memory available: SuperLU's in two threads
        (it releases the GIL), CHOLMOD's (which holds it) with the Neumann solve in a child process
        forked once the Dirichlet analysis, which it shares, is done (:class:`ForkedCall`). The results
        are identical either way.
    permc_spec : str
        ``method='direct'`` only: the symmetric ordering (see
        :func:`harmonic_field.laplace.solve_dirichlet`; ``'GRID_ND'`` is the
        nested dissection of :func:`harmonic_field.laplace.grid_nested_dissection`).
    stagnation_repair : bool
        Give the Neumann directions a way round the front stagnation points of
        free-standing obstacles (:func:`repair_stagnation`; default True).
    solver : {'auto', 'superlu', 'cholmod'}
        ``method='direct'`` only: the factorisation
        (:func:`harmonic_field.laplace.direct_solver`; ``'auto'``: CHOLMOD for large maps when cvxopt
        is installed, SuperLU otherwise).
    parallel_bytes : float
        The most memory (bytes, the estimate of :func:`harmonic_field.laplace.solve_memory_bytes` for
        each field) that solving side by side may take; default :data:`PARALLEL_SOLVE_BYTES`. Side by
        side trades memory for time: on the Nav2 warehouse, both fields in 4.2-4.9 s instead of 5.1-5.5 s,
        at a peak of 2.2 GB for both processes instead of 1.3 GB (its estimate: 3.8 GB).

    Returns
    -------
    HarmonicFields

    Raises
    ------
    FieldError
        When the goal is off the map or inside a (c-space) obstacle, or the
        requested source has no usable cell.

    Examples
    --------
    >>> data = np.zeros((10, 20), np.int8); data[:, 10] = 100; data[4:6, 10] = 0  # a door
    >>> m = OccupancyMap(data, 0.1, (0.0, 0.0))
    >>> f = compute_fields(m, (1.55, 0.55), goal_radius=0.1, robot_radius=0.0)
    >>> f.cut_off_cells, int(f.goal.sum()), f.dir_dirichlet.dtype
    (0, 5, dtype('float32'))
    >>> from harmonic_field.checks import descent_reaches_goal
    >>> descent_reaches_goal(f, 'dirichlet'), descent_reaches_goal(f, 'neumann')
    (1.0, 1.0)
    >>> compute_fields(m, (1.05, 0.05))
    Traceback (most recent call last):
    ...
    harmonic_field.fields.FieldError: goal (1.05, 0.05) lies in an obstacle of the configuration space (robot_radius 0.2 m): in an occupied cell (100); the nearest free cell is (0.75, 0.25)
    """
    gx, gy, goal_radius, robot_radius = check_goal(omap, goal_xy, goal_radius, robot_radius)
    if permc_spec not in PERMC_SPECS:
        raise FieldError(f'permc_spec must be one of {PERMC_SPECS}, got {permc_spec!r}')
    if method == 'direct':
        try:
            direct_solver(solver, 0, permc_spec)
        except ValueError as exc:
            raise FieldError(str(exc)) from None
    gx, gy, free, goal, source, cut_off, dead_ends, pockets, dist = goal_domain(
        omap, (gx, gy), goal_radius, robot_radius, neumann_source)

    stats = {'dirichlet': {}, 'neumann': {}}
    seconds = {}
    if method == 'direct':
        # both factorisations side by side only when both fit; one that does not fit is refused
        # before it is allocated (a raw MemoryError from splu, or the machine swapping, otherwise)
        n_free = int(free.sum())
        need = solve_memory_bytes(n_free)
        avail = available_memory_bytes()
        stats['memory'] = {'estimated_bytes_per_field': need, 'available_bytes': avail}
        if need > avail:
            raise FieldError(
                f'the fields of this map need about {need / 1e9:.1f} GB to solve ({n_free:,} free '
                f'cells of {free.size:,}) and {avail / 1e9:.1f} GB is available: use a coarser map (a larger '
                f'resolution; doubling it needs a quarter), crop the map to the area the robot uses, or free memory')
        # decided once here and passed to both solves, so that they and stats['solver'] agree (each
        # solve's own count of unknowns, a goal region smaller, could fall on the other side of the rule)
        stats['solver'] = direct_solver(solver, n_free, permc_spec)
        # side by side costs a second factorisation's memory: SuperLU's second thread (the Nav2 warehouse
        # in 16 s instead of 19 s, a peak of 2.9 GB) or CHOLMOD's Neumann solve in a forked child (4.2-4.9 s
        # instead of 5.1-5.5 s, 2.2 GB for both processes instead of 1.3 GB); within parallel_bytes only
        parallel = parallel and 2 * need <= min(avail, parallel_bytes)
        stats['memory']['parallel'] = bool(parallel)
        stats['memory']['parallel_bytes'] = parallel_bytes

    order = None
    if method == 'direct' and permc_spec == 'GRID_ND':
        start = time.perf_counter()
        order = grid_nested_dissection(free)      # one ordering for both fields
        seconds['ordering'] = time.perf_counter() - start

    # CHOLMOD holds the GIL (a second thread would only wait) and factorises on one core whatever the BLAS
    # threads: the Neumann solve reuses the Dirichlet analysis, in a child forked once that analysis is done
    # where both fit (ForkedCall), one after the other otherwise
    use = stats.get('solver', solver)
    analysis = CholmodAnalysis() if use == 'cholmod' else None

    def timed(kind, solve, *masks):
        start = time.perf_counter()
        out = solve(*masks, method=method, stats=stats[kind], permc_spec=permc_spec, order=order,
                    solver=use, analysis=analysis)
        seconds[kind] = time.perf_counter() - start
        return out

    start = time.perf_counter() - seconds.get('ordering', 0.0)
    cpus = os.cpu_count() or 1
    if parallel and analysis is None and cpus > 1:
        # SuperLU releases the GIL: the two factorisations run side by side
        with ThreadPoolExecutor(max_workers=2) as pool:
            p_job = pool.submit(timed, 'dirichlet', solve_dirichlet, free, goal)
            phi_job = pool.submit(timed, 'neumann', solve_neumann, free, goal, source)
            p, phi = p_job.result(), phi_job.result()
    elif parallel and stats.get('solver') == 'cholmod' and cpus > 1 and ForkedCall.available():
        def neumann_in_child():
            return timed('neumann', solve_neumann, free, goal, source), stats['neumann'], seconds['neumann']

        with ForkedCall(neumann_in_child) as child:
            analysis.on_analysed = child.start
            p = timed('dirichlet', solve_dirichlet, free, goal)
            analysis.on_analysed = None
            # a child that hangs (a lock some other thread held at the fork, say) is killed: it does about
            # the work of the Dirichlet solve, so five times that, and at least 30 s, is long past due
            got = child.result(timeout=max(NEUMANN_CHILD_TIMEOUT_MIN_S, 5.0 * seconds['dirichlet']))
        if got is None:                       # the child died (killed, out of memory): solved here instead
            phi = timed('neumann', solve_neumann, free, goal, source)
        else:
            phi, stats['neumann'], seconds['neumann'] = got
        stats['neumann']['forked'] = got is not None
        stats['memory']['forked_child_private_bytes'] = child.child_private_bytes
        if child.failure:
            stats['neumann']['fork_failure'] = child.failure
    else:
        p = timed('dirichlet', solve_dirichlet, free, goal)
        phi = timed('neumann', solve_neumann, free, goal, source)
    seconds['both_wall'] = time.perf_counter() - start
    if neumann_source is None and method == 'direct':
        start = time.perf_counter()
        phi, source = _source_dead_regions(phi, free, goal, source, dist, stats['neumann'], timed)
        if stats['neumann']['dead_regions']['rounds']:
            seconds['dead_regions'] = time.perf_counter() - start
    analysis = None                               # its factor: the memory goes before the repair
    return finish_fields(omap, free, goal, source, p, phi, stats, seconds, (gx, gy), goal_radius, cut_off,
                         dead_ends, pockets, wall_slip=wall_slip, stagnation_repair=stagnation_repair, dist=dist)


def side_by_side(f) -> dict | None:
    """How the two fields were solved (None for SOR): side by side or not, the Neumann solve forked
    (CHOLMOD) and that child's own memory, the estimate that side by side needs and the budget
    (the field node's ``parallel_solve_gb``), in GB."""
    memory = f.stats.get('memory')
    if memory is None:
        return None
    return {'solved': bool(memory['parallel']), 'neumann_forked': bool(f.stats['neumann'].get('forked', False)),
            'forked_child_private_bytes': memory.get('forked_child_private_bytes'),
            'needs_gb': round(_side_by_side_bytes(f) / 1e9, 2), 'budget_gb': memory['parallel_bytes'] / 1e9,
            'available_gb': round(memory['available_bytes'] / 1e9, 2)}


def _side_by_side_bytes(f) -> int:
    """The budget that solving ``f``'s two fields side by side needs: the estimate for each, twice."""
    return 2 * f.stats['memory']['estimated_bytes_per_field']


def side_by_side_hint(f) -> str | None:
    """One line when CHOLMOD solved the fields one after the other on a machine with the CPUs and the
    memory to solve them side by side (the budget held them back): the parameter that would."""
    s = side_by_side(f)
    if (s is None or s['solved'] or f.stats.get('solver') != 'cholmod' or (os.cpu_count() or 1) < 2
            or s['needs_gb'] > s['available_gb']):
        return None
    gb = math.ceil(_side_by_side_bytes(f) / 1e8) / 10                     # rounded up to 0.1 GB
    return (f'the two fields were solved one after the other (they need {s["needs_gb"]:g} GB side by side, the '
            f'budget is {s["budget_gb"]:g} GB): -p harmonic_field:parallel_solve_gb:={gb:g} solves them side by side, '
            'faster, with a second factorisation in memory')


#: At most this many re-solves of :func:`_source_dead_regions`.
DEAD_REGION_ROUNDS = 4


def dead_region_sources(phi: np.ndarray, free: np.ndarray, goal: np.ndarray, source: np.ndarray,
                        dist: np.ndarray) -> tuple[np.ndarray, int]:
    """``(cells, regions)``: one more Neumann source per region where the flow of ``phi`` stands still.

    A region of the configuration space that reaches the goal only through one cell (a room behind a
    one-cell gap; SLAM speckle makes them) holds no source, so no flux leaves it: ``phi`` is constant
    there, exactly in the discrete problem, and its descent stops (rounding decides where). Behind a
    narrow neck the flux is not zero but can fall below the solve's accuracy, with the same result.
    The regions are the 4-connected components of the free cells outside the goal and the sources
    from which the discrete descent of ``phi`` does not reach the goal
    (:func:`harmonic_field.checks.descent_reached`); each gets its cells geodesically farthest from
    the goal (``dist``; ties included, as :func:`harmonic_field.laplace.default_neumann_source`).
    No cell outside a region is behind its new source: such a cell's every way out passes it, so its
    descent stops in the region too. Empty where the descent reaches the goal from every cell.
    """
    stuck = free & ~goal & ~source & ~descent_reached(phi, free, goal, 'neumann')
    if not stuck.any():
        return np.zeros_like(free), 0
    labels, n = ndimage.label(stuck, structure=FOUR_CONNECTED)
    far = np.asarray(ndimage.maximum(np.where(stuck, dist, -np.inf), labels, np.arange(1, n + 1)))
    return stuck & (dist == np.concatenate([[np.inf], far])[labels]), n


def _source_dead_regions(phi, free, goal, source, dist, stats, solve):
    """``(phi, source)`` after giving each region of :func:`dead_region_sources` its source and solving
    again (``solve('neumann', solve_neumann, free, goal, source)``), at most
    :data:`DEAD_REGION_ROUNDS` times; ``stats['dead_regions']`` says how many regions and cells (the
    check and the re-solves take ``solve_seconds['dead_regions']``; ``['neumann']`` is then the last solve)."""
    added = np.zeros_like(free)
    regions = rounds = 0
    for _ in range(DEAD_REGION_ROUNDS):
        cells, n = dead_region_sources(phi, free, goal, source, dist)
        if not n:
            break
        added |= cells
        regions += n
        rounds += 1
        source = source | cells
        phi = solve('neumann', solve_neumann, free, goal, source)
    stats['dead_regions'] = {'regions': regions, 'source_cells': int(added.sum()), 'rounds': rounds}
    return phi, source


def check_goal(omap: OccupancyMap, goal_xy, goal_radius, robot_radius):
    """``(gx, gy, goal_radius, robot_radius)`` as floats, checked as :func:`compute_fields` checks them."""
    if not isinstance(omap, OccupancyMap):
        raise TypeError(f'omap must be an OccupancyMap, got {type(omap).__name__}')
    try:
        gx, gy = (float(v) for v in goal_xy)
    except (TypeError, ValueError) as exc:
        raise FieldError(f'goal must be two numbers (x, y), got {goal_xy!r}') from exc
    if not (math.isfinite(gx) and math.isfinite(gy)):
        raise FieldError(f'goal ({gx}, {gy}) is not a finite point')
    goal_radius = float(goal_radius)
    robot_radius = float(robot_radius)
    if not (math.isfinite(goal_radius) and goal_radius >= 0):
        raise FieldError(f'goal_radius must be finite and >= 0, got {goal_radius}')
    if not (math.isfinite(robot_radius) and robot_radius >= 0):
        raise FieldError(f'robot_radius must be finite and >= 0, got {robot_radius}')
    if not omap.contains(gx, gy):
        x0, y0 = omap.origin[0], omap.origin[1]    # the bounds to 6 digits: float32 metadata reads 9.2000003
        raise FieldError(f'goal ({gx}, {gy}) lies outside the map (x in [{x0:.6g}, {x0 + omap.width_m:.6g}), '
                         f'y in [{y0:.6g}, {y0 + omap.height_m:.6g}))')
    return gx, gy, goal_radius, robot_radius


def blocked_point_text(what: str, omap: OccupancyMap, blocked: np.ndarray, x: float, y: float,
                       robot_radius: float) -> str:
    """Why the point ``what`` (``'goal'``, ``'start'``) at (x, y) on the map is refused for lying in an
    obstacle of the configuration space (``blocked``: the inflated obstacles): what the map holds there
    (unknown space, an occupied cell, or a free cell within the robot radius of an obstacle) and the
    nearest free cell of the configuration space, for a point clicked a little off.

    >>> m = OccupancyMap(np.array([[0, 0, 0, 100], [-1, 0, 0, 0]], np.int8), 1.0, (0.0, 0.0))
    >>> print(blocked_point_text('goal', m, obstacle_mask(m), 0.5, 1.5, 0.2))
    goal (0.5, 1.5) lies in an obstacle of the configuration space (robot_radius 0.2 m): in unknown space (unknown cells are obstacles); the nearest free cell is (0.5, 0.5)
    """
    r, c = omap.cell_of(x, y)
    value = int(omap.data[r, c])
    where = ('in unknown space (unknown cells are obstacles)' if value == -1 else
             f'in an occupied cell ({value})' if obstacle_mask(omap)[r, c] else
             f'in a free cell within {robot_radius:g} m of an obstacle')
    text = (f'{what} ({x}, {y}) lies in an obstacle of the configuration space (robot_radius {robot_radius:g} m): '
            f'{where}')
    if not blocked.all():
        rows, cols = ndimage.distance_transform_edt(blocked, return_distances=False, return_indices=True)
        nx, ny = omap.center_of(int(rows[r, c]), int(cols[r, c]))
        text += f'; the nearest free cell is ({nx:.6g}, {ny:.6g})'
    return text


def blocked_goal_error(omap: OccupancyMap, blocked: np.ndarray, gx: float, gy: float,
                       robot_radius: float) -> FieldError:
    """The FieldError of a goal in an obstacle of the configuration space (:func:`blocked_point_text`)."""
    return FieldError(blocked_point_text('goal', omap, blocked, gx, gy, robot_radius))


def goal_domain(omap: OccupancyMap, goal_xy, goal_radius: float, robot_radius: float, neumann_source=None, *,
                blocked=None, component=None):
    """The cells of the two problems for a goal (the first steps of :func:`compute_fields`):
    ``(gx, gy, free, goal, source, cut_off, dead_ends, pockets, dist)`` (``dist``: the 4-connected
    geodesic distance to the goal, in cells). Raises :class:`FieldError`. ``blocked`` (the inflated
    obstacles of this map and robot radius) and ``component`` (one 4-connected component of the free
    cells) may be given when known: the component is used when it holds the goal's cell."""
    gx, gy = goal_xy
    if blocked is None:
        blocked = inflate(obstacle_mask(omap), robot_radius, omap.resolution)
    cspace_free = ~blocked
    cell = omap.cell_of(gx, gy)
    if blocked[cell]:
        raise blocked_goal_error(omap, blocked, gx, gy, robot_radius)
    if component is not None and component[cell]:
        free = component.copy()
    else:
        seed = np.zeros(omap.shape, bool)
        seed[cell] = True
        free = connected_to(cspace_free, seed)
    cut_off = int(cspace_free.sum() - free.sum())
    goal = goal_region(omap, (gx, gy), goal_radius, free=free)
    free, dead_ends = prune_dead_ends(free, goal)
    goal, pockets = absorb_goal_pockets(free, goal)

    # the 4-connected distance to the goal: the default source, and the streamline step limit of the repair
    dist = geodesic_distance(free, goal)
    if neumann_source is None:
        source = default_neumann_source(free, goal, dist=dist) if (free & ~goal).any() else None
    else:
        source = np.asarray(neumann_source)
        if source.shape != omap.shape or source.dtype != bool:
            raise FieldError(f'neumann_source must be a boolean array of shape {omap.shape}')
        source = source & free & ~goal
        if not source.any():
            raise FieldError('neumann_source has no free cell outside the goal region')
    if source is None:
        raise FieldError(f'goal ({gx}, {gy}): every reachable free cell is a goal cell')

    return gx, gy, free, goal, source, cut_off, dead_ends, pockets, dist


def finish_fields(omap, free, goal, source, p, phi, stats, seconds, goal_xy, goal_radius, cut_off, dead_ends,
                  pockets, *, wall_slip=True, stagnation_repair=True, clearance=None, dist=None,
                  directions=None) -> HarmonicFields:
    """The last steps of :func:`compute_fields` on solved potentials: directions, the stagnation repair,
    the clearance (``clearance``: the grid of this ``free``, computed here when None) and the dataclass.
    ``directions``: ``{kind: (grid, info)}``, :func:`descent_directions` of both potentials computed
    already (with this ``wall_slip``), else computed here."""
    gx, gy = goal_xy
    if directions is None:
        directions = {}
        for kind, values in (('dirichlet', p), ('neumann', phi)):
            info = {}
            directions[kind] = (descent_directions(values, free, goal, kind, wall_slip=wall_slip, info=info),
                                info)
    dir_d, dir_n = directions['dirichlet'][0], directions['neumann'][0]
    dir_info = {kind: directions[kind][1] for kind in _KINDS}
    for kind in _KINDS:
        stats[kind].update(dir_info[kind])
    stats['goal_pocket_cells'] = pockets
    if stagnation_repair:
        start = time.perf_counter()
        dir_n, repair = repair_stagnation(dir_n, dir_d, free, goal, phi, dist=dist)
        stats['neumann'].update(repair)
        seconds['stagnation_repair'] = time.perf_counter() - start
    if clearance is None:
        clearance = _clearance(free, omap.resolution)
    for array in (free, goal, source, p, phi, dir_d, dir_n, clearance):
        array.flags.writeable = False  # the dataclass is frozen; so are its grids
    return HarmonicFields(
        omap=omap, free=free, goal=goal, cut_off_cells=cut_off, p_dirichlet=p, phi_neumann=phi,
        dir_dirichlet=dir_d, dir_neumann=dir_n, clearance=clearance,
        solve_seconds=seconds, goal_xy=(gx, gy),
        goal_radius=goal_radius, source=source, stats=stats, dead_end_cells=dead_ends)


def absorb_goal_pockets(free: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, int]:
    """Add to the goal the free cells whose every free 4-neighbour is a goal cell (repeatedly).

    Such a cell (a notch between the goal disc and a wall) has the goal's own value in the Neumann
    problem, 0 exactly (it is the mean of its free neighbours, the blocked ones mirrored), so no
    descent leaves it; it touches the goal anyway. Returns the new goal and the number of cells added.

    >>> f = np.ones((3, 3), bool); f[1, 2] = f[2, 1] = False
    >>> g = np.zeros_like(f); g[:2, :2] = True
    >>> new, n = absorb_goal_pockets(f, g)
    >>> n, bool(new[2, 2]), bool(new[0, 2])
    (2, False, True)
    """
    goal = goal.copy()
    added = 0
    n_free = four_neighbours(free)
    while True:
        pocket = free & ~goal & (n_free > 0) & (four_neighbours(goal) == n_free)
        n = int(pocket.sum())
        if n == 0:
            return goal, added
        goal |= pocket
        added += n



def repair_stagnation(dir_n: np.ndarray, dir_d: np.ndarray, free: np.ndarray, goal: np.ndarray,
                      phi_n: np.ndarray, *, radii=(4, 6, 8, 12, 16),
                      exact_cells: int = 20000, dist=None) -> tuple[np.ndarray, dict]:
    """Neumann directions with a way round the front stagnation points of free-standing obstacles.

    Potential flow round an obstacle has a stagnation point in front of it, where the streamline
    that divides the flow meets the obstacle head-on and grad phi_N vanishes: the streamlines near
    it, and a robot that follows them, run into the obstacle or stop there (TurtleBot3 world: 0.2%
    of the free cells). This is physics, not noise, and every field that is tangent to the obstacle
    has it. The Dirichlet field has no such point there: it points away from every obstacle and
    round it towards the goal. So within ``radius`` cells of every cell where the flow meets an
    obstacle head-on (:func:`harmonic_field.checks.head_on_cells`), and of the end of every failing streamline, the
    direction becomes the normalised sum of the two unit directions (the Neumann flow's
    wall-parallel part plus the Dirichlet field's way round; the Dirichlet direction alone where the
    sum vanishes); the streamlines are traced again, with the next radius while some still fail.
    Elsewhere the Neumann directions are untouched, and so is phi_N (the descent check and
    Appendix B are unchanged). The streamlines are those of :func:`harmonic_field.checks.streamline_outcome`
    (linked); on
    maps of at most ``exact_cells`` free cells the exact ones (``link_tol=0``) must reach the goal too.

    Returns the directions and ``{'stagnation_repair_cells', 'stagnation_points', 'stagnation_radius',
    'streamline_reaches_goal'}``: cells changed, distinct repaired places, the radius used (None
    when nothing needed it) and the fraction of free cells whose streamline of the returned directions
    reaches the goal (the linked one, and on a map of at most ``exact_cells`` the exact one as well); with ``'stagnation_radii_tried'`` once a repair was tried. When some
    streamlines fail at every radius (many free-standing obstacles close together: the blend is not a
    gradient field, and the edges of a wide zone make sinks of their own), the candidate with the fewest
    failing cells is returned, the unrepaired directions among them (then the radius is None and no cell
    changed): a wider zone is not always better.
    """
    n_free = int(free.sum())
    exact = n_free <= exact_cells
    if dist is None:
        dist = geodesic_distance(free, goal)
    max_steps = int(math.ceil(4.0 * dist[np.isfinite(dist)].max() / 0.5)) + 100   # trace_streamlines' default

    def trace(dirs):
        """Failing cells, where their streamlines ended, and the fraction of free cells that reach the goal:
        the linked check, and on a small map the exact one as well (it also sees the rare corner that a
        linked neighbour stepped past); a cell fails if either check fails."""
        out, end = trace_streamlines(dirs, free, goal, max_steps=max_steps)
        failed = free & (out != 1)
        if exact:
            out0, end0 = trace_streamlines(dirs, free, goal, link_tol=0.0, max_steps=max_steps)
            failed0 = free & (out0 != 1)
            end = np.where(failed0 & ~failed, end0, end)
            failed |= failed0
        return failed, end, 1.0 - float(failed.sum()) / n_free

    info = {'stagnation_repair_cells': 0, 'stagnation_points': 0, 'stagnation_radius': None}
    seeds = head_on_cells(phi_n, free, goal)
    raw = None                                  # (failing cells, fraction) of the unrepaired directions
    if not seeds.any():
        failed, end, frac = trace(dir_n)
        info['streamline_reaches_goal'] = frac
        if not failed.any():
            return dir_n, info
        raw = (int(failed.sum()), frac)
    else:
        failed = np.zeros(free.shape, bool)
    blend = _stagnation_blend(dir_n, dir_d)
    best = None                                 # (failing cells, radius, directions, zone cells, fraction)
    tried = info['stagnation_radii_tried'] = []
    for radius in radii:
        tried.append(int(radius))
        if failed.any():
            e = end[failed]
            seeds.ravel()[e[e >= 0]] = True
        zone = ndimage.binary_dilation(seeds, FOUR_CONNECTED, iterations=int(radius)) & free & ~goal
        repaired = np.where(zone[..., None], blend, dir_n)
        failed, end, frac = trace(repaired)
        n_failed = int(failed.sum())
        if best is None or n_failed < best[0]:
            best = (n_failed, int(radius), repaired, int(zone.sum()), frac)
        if not n_failed:
            break
    info['stagnation_points'] = int(ndimage.label(seeds, np.ones((3, 3), bool))[1])
    if best is None or best[0]:                 # every radius left some failing: is no repair better still?
        if raw is None:
            failed, _, frac = trace(dir_n)
            raw = (int(failed.sum()), frac)
        if best is None or raw[0] < best[0]:
            info['stagnation_points'] = 0
            info['streamline_reaches_goal'] = raw[1]
            return dir_n, info
    _, info['stagnation_radius'], repaired, info['stagnation_repair_cells'], info['streamline_reaches_goal'] = best
    repaired.flags.writeable = False
    return repaired, info


def neumann_streamline_warning(fields: HarmonicFields) -> str | None:
    """A one-line warning when some Neumann streamlines do not reach the goal after the repair, else None.

    :func:`repair_stagnation` reports the fraction of free cells whose streamline reaches the goal; below 1
    (many free-standing obstacles close together, SLAM speckle) a robot on pure Neumann (k = 1) started
    there may stall and time out. Every k is still safe (the safety filter); ``hnav field`` shows the check.
    None as well when the check has not run (``stagnation_repair=False``, a live goal's first candidate).
    """
    info = fields.stats.get('neumann', {})
    frac = info.get('streamline_reaches_goal')
    if frac is None or frac >= 1.0:
        return None
    n_free = int(fields.free.sum())
    failing = round((1.0 - frac) * n_free)
    radius = info.get('stagnation_radius')
    how = (f'after the stagnation repair (radius {radius} cells)' if radius is not None else
           'with no stagnation repair (every repair tried left more failing)' if info.get('stagnation_radii_tried')
           else 'with no stagnation repair')
    return (f'the pure Neumann field\'s streamlines from {failing} of {n_free} free cells '
            f'({100.0 * (1.0 - frac):.2f}%) do not reach the goal {how}: a trial on pure Neumann (k = 1) from '
            'there may stall and time out (many free-standing obstacles close together?)')


def _stagnation_blend(dir_n, dir_d):
    """The repaired direction: the normalised sum of the two unit directions (Dirichlet where it vanishes)."""
    blend = dir_n.astype(np.float64) + dir_d.astype(np.float64)
    norm = np.hypot(blend[..., 0], blend[..., 1])
    tiny = norm < 1e-3
    return np.where(tiny[..., None], dir_d, blend / np.where(tiny, 1.0, norm)[..., None]).astype(np.float32)


def stagnation_candidate(dir_n: np.ndarray, dir_d: np.ndarray, free: np.ndarray, goal: np.ndarray,
                         phi_n: np.ndarray, *, radius: int = 4, seeds: np.ndarray | None = None) -> np.ndarray:
    """What :func:`repair_stagnation` returns when the streamlines of its first candidate all reach the
    goal, without tracing them: ``dir_n`` itself when no cell meets an obstacle head-on, else the blend
    within ``radius`` (its first radius) of those cells. The live-goal path publishes it at once and runs
    :func:`repair_stagnation` after (see :meth:`harmonic_field.resolve.GoalResolver.solve_deferred`).
    ``seeds``: ``head_on_cells(phi_n, free, goal)`` when computed already."""
    if seeds is None:
        seeds = head_on_cells(phi_n, free, goal)
    if not seeds.any():
        return dir_n
    zone = ndimage.binary_dilation(seeds, FOUR_CONNECTED, iterations=int(radius)) & free & ~goal
    out = np.where(zone[..., None], _stagnation_blend(dir_n, dir_d), dir_n)
    out.flags.writeable = False
    return out


def prune_dead_ends(free: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, int]:
    """Remove one-cell-wide dead-end spurs: free non-goal cells with at most one free 4-neighbour.

    In such a cell the Neumann problem has an exact tie (zero flux on three sides makes the
    cell equal to its only neighbour), so no descent direction exists there; the same holds,
    cell by cell, all along a one-cell-wide spur. Real scanned maps have such spurs after
    inflation (jagged walls). They are removed repeatedly until none is left, and counted;
    the robot cannot turn in them anyway. Goal cells are never removed.

    >>> f = np.zeros((4, 6), bool); f[1:3, :] = True; f[0, 2] = True   # a corridor with a 1-cell spur
    >>> g = np.zeros_like(f); g[1:3, 5] = True
    >>> pruned, n = prune_dead_ends(f, g)
    >>> n, bool(pruned[0].any()), bool(pruned[1:3].all())
    (1, False, True)
    """
    free = free.copy()
    removed = 0
    while True:
        leaves = free & ~goal & (four_neighbours(free) <= 1)
        n = int(leaves.sum())
        if n == 0:
            return free, removed
        free &= ~leaves
        removed += n
