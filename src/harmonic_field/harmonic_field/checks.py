"""Acceptance checks of the harmonic fields: does every free cell get to the goal?

Two measures, both over all free cells at once:

* :func:`descent_outcome` / :func:`descent_reaches_goal`: discrete steepest descent over
  8-neighbours on the float64 potentials (no corner cutting).
* :func:`streamline_outcome` / :func:`streamline_reaches_goal`: integration of the float32
  direction grids the field node publishes (:func:`trace_streamlines` on raw grids).

And :func:`head_on_cells`, the cells where the Neumann flow meets an obstacle head-on (its front
stagnation points). :func:`harmonic_field.fields.repair_stagnation` starts from those cells and
traces the streamlines of its candidate directions with :func:`trace_streamlines`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .grid import central_differences, geodesic_distance, shifted

if TYPE_CHECKING:
    from .fields import HarmonicFields

__all__ = [
    'descent_outcome',
    'descent_reached',
    'descent_reaches_goal',
    'head_on_cells',
    'streamline_outcome',
    'streamline_reaches_goal',
    'trace_streamlines',
]

# 8-neighbour offsets (dr, dc); diagonals need both orthogonal cells free (no corner cutting)
_MOVES = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def obstacle_normals(free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(nx, ny, norm)``: per cell, the sum of the offsets from its blocked (or off-map) 8-neighbours,
    pointing away from them, and its length: the outward normal of the obstacle :func:`head_on_cells`
    compares the flow with (it depends on ``free`` only)."""
    pf = np.pad(free, 1, constant_values=False)
    nx = np.zeros(free.shape)
    ny = np.zeros(free.shape)
    for dr, dc in _MOVES:
        blocked = ~shifted(pf, dr, dc)
        nx -= dc * blocked        # away from the blocked neighbour
        ny -= dr * blocked
    return nx, ny, np.hypot(nx, ny)


def head_on_cells(phi: np.ndarray, free: np.ndarray, goal: np.ndarray, cos_min: float = 0.9, *,
                  normals=None) -> np.ndarray:
    """Free cells next to an obstacle where the Neumann flow meets it head-on (front stagnation points).

    The raw descent direction of ``phi`` (central differences, blocked neighbours mirrored, before
    the wall slip) is compared with the outward normal of the obstacle (the sum of the offsets from
    the cell's blocked 8-neighbours, normalised): a cell where the flow points into the obstacle
    within ``acos(cos_min)`` of the normal is head-on. Along a wall the flow is parallel (cosine 0).
    ``normals``: ``obstacle_normals(free)`` when computed already (a re-solver keeps its map's).
    """
    gx, gy = central_differences(phi, free, mirror=True)
    ux, uy = -gx, -gy
    nx, ny, nn = obstacle_normals(free) if normals is None else normals
    un = np.hypot(ux, uy)
    ok = free & ~goal & (un > 0) & (nn > 0)
    with np.errstate(invalid='ignore', divide='ignore'):
        into = -(ux * nx + uy * ny) / (un * nn)
    return ok & (into >= cos_min)


def descent_outcome(fields: HarmonicFields, which: str) -> np.ndarray:
    """Boolean grid: free cells from which the discrete steepest descent reaches the goal.

    From each free cell the descent moves to the free 8-neighbour with the best
    potential (highest ``p`` for Dirichlet, lowest ``phi`` for Neumann), provided
    that strictly improves it; a diagonal move needs both orthogonal cells it
    passes to be free. It succeeds on entering a goal cell and fails where no
    neighbour is strictly better. Since every move strictly improves the
    potential there are no cycles; all chains are resolved at once by pointer
    jumping (``next = next[next]``, about log2(cells) rounds), unless no cell
    outside the goal is a sink: then every chain ends in the goal.
    """
    values = fields.potential(which)            # refuses a ``which`` other than the two kinds
    return descent_reached(values, fields.free, fields.goal, which)


def descent_reached(values: np.ndarray, free: np.ndarray, goal: np.ndarray, which: str) -> np.ndarray:
    """:func:`descent_outcome` on a potential grid ``values`` (``p`` for ``which='dirichlet'``, ``phi``
    for ``'neumann'``) over ``free`` with ``goal``, before a :class:`HarmonicFields` exists."""
    if which not in ('dirichlet', 'neumann'):
        raise ValueError(f"which must be 'dirichlet' or 'neumann', got {which!r}")
    rows, cols = free.shape
    score = np.where(free, values if which == 'dirichlet' else -values, -np.inf)
    sp = np.pad(score, 1, constant_values=-np.inf)
    fp = np.pad(free, 1)
    n = rows * cols
    flat = np.arange(n).reshape(rows, cols)
    best = score.copy()
    move = np.zeros((rows, cols), np.int8)          # 0: stay; m: the m-th move of _MOVES
    better = np.empty((rows, cols), bool)
    # in place, the same comparisons in the same order as best = where(cand > best, cand, best) per move
    for m, (dr, dc) in enumerate(_MOVES, start=1):
        cand = shifted(sp, dr, dc)
        np.greater(cand, best, out=better)
        if dr and dc:
            better &= shifted(fp, dr, 0)
            better &= shifted(fp, 0, dc)
        np.copyto(best, cand, where=better)
        np.copyto(move, m, where=better)
    inner = free & ~goal
    if not (inner & (move == 0)).any():
        return free.copy()              # no sink outside the goal: every chain ends there
    offsets = np.array([0] + [dr * cols + dc for dr, dc in _MOVES])
    nxt = np.where(inner, flat + offsets[move], flat).ravel()
    while True:
        jumped = nxt[nxt]
        if np.array_equal(jumped, nxt):
            break
        nxt = jumped
    return free & goal.ravel()[nxt].reshape(rows, cols)


def descent_reaches_goal(fields: HarmonicFields, which: str) -> float:
    """Fraction of free cells (goal cells included) whose discrete descent reaches the goal.

    See :func:`descent_outcome`. Runs on the float64 potentials.

    Examples
    --------
    >>> from harmonic_field.fields import compute_fields
    >>> from harmonic_field.maps import OccupancyMap
    >>> data = np.zeros((6, 12), np.int8); data[2:4, 3:9] = 100  # a pillar
    >>> f = compute_fields(OccupancyMap(data, 0.1, (0, 0)), (1.05, 0.35), robot_radius=0.0,
    ...                    goal_radius=0.1)
    >>> descent_reaches_goal(f, 'dirichlet'), descent_reaches_goal(f, 'neumann')
    (1.0, 1.0)
    """
    reached = descent_outcome(fields, which)
    return float(reached.sum() / fields.free.sum())


def streamline_outcome(fields: HarmonicFields, which: str, *, step: float = 0.5,
                       max_steps=None, link_tol: float = 0.05) -> np.ndarray:
    """Integer grid of streamline outcomes from every free cell centre.

    The float32 unit directions are sampled bilinearly between cell centres
    (corners that are not free are left out and the weights renormalised), the
    sample is normalised, and the point moves ``step`` cells along it (explicit
    Euler, all start points at once). Each segment is checked exactly against
    the grid: it may cross into at most three cells, visited in order. Outcome
    codes: 1 reached a goal cell, -1 entered a blocked or off-map cell, -2 the
    sampled direction vanished, 0 still travelling after ``max_steps`` (default
    ``4 * (largest geodesic distance to the goal) / step + 100``) or caught in a
    loop, ``-9`` outside ``free`` (not started).

    ``link_tol`` (cells): a streamline whose segment passes within ``link_tol``
    of another free cell's centre stops there and takes that cell's outcome (it
    joins the streamline through that centre, offset by at most ``link_tol``
    across it); the links are resolved at the end by pointer jumping. Every
    streamline then travels a few dozen cells instead of all the way, which
    makes the check linear in the map (1.4M cells in seconds, not hours). The
    offset it adds is of the order of the Euler step's own error;
    ``link_tol=0`` integrates every streamline to its end (exact, slow), and
    ``tests/test_nav2_maps.py`` compares the two cell by cell.
    """
    outcome, _ = trace_streamlines(fields.directions(which), fields.free, fields.goal, step=step,
                                   max_steps=max_steps, link_tol=link_tol)
    return outcome


#: trace_streamlines takes FIRST_STEPS steps at a time in chunks of CHUNK streamlines while more than
#: CHUNK_WHILE_LIVE of them travel
FIRST_STEPS = 24
CHUNK = 16384
CHUNK_WHILE_LIVE = 16384


def trace_streamlines(dirs, free, goal, *, step: float = 0.5, max_steps=None,
                      link_tol: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The streamlines of :func:`streamline_outcome` on raw grids: ``(outcome, end)``.

    ``end`` (int64, flat cell index) is, for every free cell, the cell where its streamline ended
    (the free cell it was in when it hit, stalled or timed out; for a linked streamline, the end of
    the streamline it joined; its own index for goal cells), -1 outside ``free``.
    """
    step = float(step)
    if not (math.isfinite(step) and 0 < step <= 1.0):
        raise ValueError(f'step must lie in (0, 1] cell, got {step}')
    link_tol = float(link_tol)
    if not (math.isfinite(link_tol) and 0 <= link_tol < 0.5):
        raise ValueError(f'link_tol must lie in [0, 0.5) cell, got {link_tol}')
    free = np.asarray(free, bool)
    goal = np.asarray(goal, bool)
    rows, cols = free.shape
    if max_steps is None:
        dist = geodesic_distance(free, goal)
        max_steps = int(math.ceil(4.0 * dist[np.isfinite(dist)].max() / step)) + 100
    outcome = np.full(free.shape, -9, np.int8)
    outcome[free] = 0
    outcome[goal] = 1
    start_r, start_c = np.nonzero(free & ~goal)
    ids = start_r * cols + start_c
    x = start_c + 0.5
    y = start_r + 0.5
    flat_out = outcome.ravel()
    link = np.arange(rows * cols)              # link[i] = j: cell i takes the outcome of cell j
    end_at = np.where(free.ravel(), np.arange(rows * cols), -1)
    tol2 = link_tol * link_tol
    # Grids padded by one cell and flattened: a point of a live streamline lies in a free cell, its
    # step ends within one cell of it, so every lookup below is in range without a bounds test.
    # Directions of non-free cells are zeroed (they get weight zero), the weight sum
    # only counts free corners; the cell state is -1 blocked or off the map, 1 goal, 0 free.
    wp = cols + 2
    valid = np.pad(free, 1).astype(np.float64).ravel()
    dpad = np.pad(np.where(free[..., None], dirs, 0).astype(np.float64), ((1, 1), (1, 1), (0, 0)))
    dxp, dyp = dpad[..., 0].ravel(), dpad[..., 1].ravel()
    state = np.pad(np.where(free, np.where(goal, 1, 0), -1).astype(np.int8), 1, constant_values=-1).ravel()

    def near_centre(k, r, c, x0, y0, ux, uy):
        """Flat (unpadded) index of cell (r, c) -- padded index ``k`` -- where the segment from (x0, y0)
        along (ux, uy) * step passes within link_tol of its centre and the cell is free, else -1."""
        cx, cy = c + 0.5 - x0, r + 0.5 - y0
        t = np.clip(cx * ux + cy * uy, 0.0, step)
        ex, ey = cx - t * ux, cy - t * uy
        j = r * cols + c
        hit = (ex * ex + ey * ey <= tol2) & (state[k] == 0)
        return np.where(hit, j, -1)

    def advance(ids, x, y, steps):
        """Every streamline of ``ids`` (at ``x, y``) up to ``steps`` steps; returns those still travelling.
        The intermediate-cell and second link tests run on the segments that cross two grid lines only
        (the same operations on each of them as on all, so the same outcome)."""
        for _ in range(int(steps)):
            if ids.size == 0:
                break
            # bilinear sample over the four centres around (x, y), the free ones only, weights renormalised
            u, v = x - 0.5, y - 0.5
            cc, rr = np.floor(u), np.floor(v)
            fx, fy = u - cc, v - rr
            k00 = (rr.astype(np.int64) + 1) * wp + cc.astype(np.int64) + 1
            k01, k10 = k00 + 1, k00 + wp
            k11 = k10 + 1
            gx = 1 - fx
            gy = 1 - fy
            w00, w01, w10, w11 = gx * gy, fx * gy, gx * fy, fx * fy
            wsum = w00 * valid[k00] + w01 * valid[k01] + w10 * valid[k10] + w11 * valid[k11]
            ax = (w00 * dxp[k00] + w01 * dxp[k01] + w10 * dxp[k10] + w11 * dxp[k11]) / wsum
            ay = (w00 * dyp[k00] + w01 * dyp[k01] + w10 * dyp[k10] + w11 * dyp[k11]) / wsum
            norm = np.hypot(ax, ay)
            stuck = ~(norm > 1e-6)
            safe = np.where(stuck, 1.0, norm)
            ux, uy = ax / safe, ay / safe
            nx = x + step * ux
            ny = y + step * uy
            c0, r0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
            c1, r1 = np.floor(nx).astype(np.int64), np.floor(ny).astype(np.int64)
            k_end = (r1 + 1) * wp + c1 + 1
            result = state[k_end]
            # the intermediate cell when the segment crosses a vertical and a horizontal grid line
            both = np.flatnonzero((c1 != c0) & (r1 != r0))
            if both.size:
                xb, yb, nxb, nyb = x[both], y[both], nx[both], ny[both]
                c0b, r0b, c1b, r1b = c0[both], r0[both], c1[both], r1[both]
                with np.errstate(divide='ignore', invalid='ignore'):
                    tx = (np.where(c1b > c0b, c0b + 1, c0b) - xb) / (nxb - xb)
                    ty = (np.where(r1b > r0b, r0b + 1, r0b) - yb) / (nyb - yb)
                mid_r = np.where(tx < ty, r0b, r1b)  # x-line first: column changes first
                mid_c = np.where(tx < ty, c1b, c0b)
                k_mid = (mid_r + 1) * wp + mid_c + 1
                mid_state = state[k_mid]
                result[both] = np.where(mid_state != 0, mid_state, result[both])
            result[stuck] = -2
            done = result != 0
            flat_out[ids[done]] = result[done]
            end_at[ids[done]] = (r0 * cols + c0)[done]
            keep = ~done
            if link_tol > 0:
                # a free, non-goal cell passed (the segment stays in free cells here): join its streamline
                j = near_centre(k_end, r1, c1, x, y, ux, uy)
                if both.size:
                    jb = j[both]
                    miss = jb < 0
                    sel = both[miss]
                    jb[miss] = near_centre(k_mid[miss], mid_r[miss], mid_c[miss], x[sel], y[sel], ux[sel], uy[sel])
                    j[both] = jb
                j[j == ids] = -1
                joined = keep & (j >= 0)
                link[ids[joined]] = j[joined]
                keep &= ~joined
            ids, x, y = ids[keep], nx[keep], ny[keep]
        return ids, x, y

    # Each streamline's steps depend on its own position only, so they may be taken in any grouping:
    # FIRST_STEPS at a time in chunks of CHUNK streamlines (whose arrays stay in the cache) while more
    # than CHUNK_WHILE_LIVE of them travel, then the rest together. The same outcome, faster.
    left = int(max_steps)
    while ids.size > CHUNK_WHILE_LIVE and left > 0 and FIRST_STEPS > 0:
        steps = min(left, FIRST_STEPS)
        parts = [advance(ids[i:i + CHUNK], x[i:i + CHUNK], y[i:i + CHUNK], steps)
                 for i in range(0, ids.size, CHUNK)]
        ids, x, y = (np.concatenate([p[n] for p in parts]) for n in range(3))
        left -= steps
    ids, x, y = advance(ids, x, y, left)
    if ids.size:   # out of steps
        end_at[ids] = np.floor(y).astype(np.int64) * cols + np.floor(x).astype(np.int64)
    if link_tol > 0:
        # resolve the links: every chain ends at a cell with its own outcome (or in a loop: 0)
        chain = link.copy()
        for _ in range(64):
            jumped = chain[chain]
            if np.array_equal(jumped, chain):
                break
            chain = jumped
        linked = chain != np.arange(chain.size)
        looped = chain[chain] != chain
        res = flat_out[chain]
        flat_out[linked] = np.where(looped[linked], 0, res[linked])
        end_at[linked] = end_at[chain[linked]]
    return outcome, end_at.reshape(rows, cols)


def streamline_reaches_goal(fields: HarmonicFields, which: str, *, step: float = 0.5,
                            max_steps=None, link_tol: float = 0.05) -> float:
    """Fraction of free cells (goal cells included) whose streamline reaches the goal.

    See :func:`streamline_outcome`; a streamline fails if it enters a blocked
    cell, leaves the map, stalls, or runs out of steps.

    Examples
    --------
    >>> from harmonic_field.fields import compute_fields
    >>> from harmonic_field.maps import OccupancyMap
    >>> data = np.zeros((6, 12), np.int8); data[2:4, 3:9] = 100
    >>> f = compute_fields(OccupancyMap(data, 0.1, (0, 0)), (1.05, 0.35), robot_radius=0.0,
    ...                    goal_radius=0.1)
    >>> streamline_reaches_goal(f, 'dirichlet')
    1.0
    """
    outcome = streamline_outcome(fields, which, step=step, max_steps=max_steps, link_tol=link_tol)
    return float(np.count_nonzero(outcome == 1) / fields.free.sum())
