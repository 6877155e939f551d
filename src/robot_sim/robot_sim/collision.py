"""Exact swept collision on a grid of blocked cells (ROS-free core of robot_sim).

Geometry conventions (docs/CORES.md): grids are indexed ``[row, col]`` with row 0 at the bottom; cell
``(r, c)`` covers ``x in [ox + c*res, ox + (c+1)*res)``, ``y in [oy + r*res, oy + (r+1)*res)``. Everything
outside the map counts as blocked (the map border is a wall).

Collision semantics
-------------------
Blocked cells are treated as **closed** squares: a segment that runs exactly along the border of a blocked
cell, or only touches one of its corners, hits it. Touching a wall is a crash. To be robust to rounding,
every test grows the squares by ``EPS_CELLS`` of a cell (1e-9), so results near a border are conservative
and deterministic (a pure function of the float64 inputs).

``segment_hits`` is an exact *supercover* traversal: it visits every cell whose closed square meets the
segment. It is written as a sweep over the columns the segment spans (per column the segment covers one
interval of rows, found in closed form) rather than as the classic Amanatides-Woo stepper, because the
stepper's diagonal step through an exact corner skips the two cells that only touch that corner. Per
column one O(1) look-up in a column-wise prefix count of blocked cells answers "any blocked row in this
interval?", so the cost is O(columns spanned), not O(cells). Before that, a summed-area table answers the
whole bounding box in O(1): a step that stays in free cells (the common case) costs a handful of float
operations.

``path_hits`` splits the parabola of one step into ``n`` chords of equal duration ``h`` with
``|a| h^2 / 8 <= PATH_TOL_CELLS * res`` (the sagitta: the largest distance between the curve and the
chord at the same time). Each chord is then traversed exactly against squares grown by that tolerance,
so a curve that touches a blocked cell is always reported (never a missed crash); a reported crash can be
at most ``PATH_TOL_CELLS`` (1e-3) of a cell away from the true parabola.

``CollisionGrid.ray_distance`` (free distance along a ray, the same column sweep visited in travel order)
is what ``mixing_policy.controller`` uses for its braking governor, so both packages share one geometry.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = [
    'EPS_CELLS',
    'PATH_TOL_CELLS',
    'CollisionGrid',
]

EPS_CELLS = 1e-9
"""Growth of blocked squares (in cells) that absorbs float64 rounding at cell borders."""

PATH_TOL_CELLS = 1e-3
"""Largest allowed distance (in cells) between one step's parabola and the chords that replace it."""


def _check_real(owner, name, value, ok, allowed):
    """Raise a one-line ValueError unless ``value`` is a finite real number with ``ok(value)``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or not ok(value):
        raise ValueError(f'{owner}.{name} = {value!r} is out of range; allowed: {allowed}')


def _as_vec2(x, name):
    """``x`` as a new float64 array of shape (2,), or a ValueError naming ``name``."""
    try:
        a = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a 2-vector of numbers, got {x!r}') from exc
    if a.shape != (2,):
        raise ValueError(f'{name} must have shape (2,), got shape {a.shape}')
    return a


def _finite_vec2(x, name):
    a = _as_vec2(x, name)
    if not (math.isfinite(a[0]) and math.isfinite(a[1])):
        raise ValueError(f'{name} = {a.tolist()} is not finite')
    return a


class CollisionGrid:
    """Blocked cells of a configuration-space grid, with exact swept-path tests.

    Parameters
    ----------
    blocked : array_like of bool, shape (rows, cols)
        True where the (inflated) map is an obstacle. Copied; outside the map counts as blocked.
    resolution : float
        Cell side in metres, ``> 0``.
    origin : (float, float)
        World (x, y) of the lower-left corner of cell (0, 0).

    Examples
    --------
    >>> g = CollisionGrid([[False, False, True]], 1.0, (0.0, 0.0))
    >>> g.segment_hits([0.5, 0.5], [1.5, 0.5]), g.segment_hits([0.5, 0.5], [2.0, 0.5])
    (False, True)
    """

    def __init__(self, blocked, resolution, origin):
        b = np.asarray(blocked)
        if b.ndim != 2 or b.shape[0] < 1 or b.shape[1] < 1:
            raise ValueError(f'blocked must be a non-empty 2-D array, got shape {b.shape}')
        if b.dtype != np.bool_:
            raise ValueError(f'blocked must be a bool array, got dtype {b.dtype}')
        _check_real('CollisionGrid', 'resolution', resolution, lambda v: v > 0, 'resolution > 0')
        o = _finite_vec2(origin, 'origin')
        self._blocked = np.array(b, dtype=np.bool_, copy=True)
        self._blocked.setflags(write=False)
        self._rows, self._cols = self._blocked.shape
        self._res = float(resolution)
        self._inv_res = 1.0 / self._res
        self._ox, self._oy = float(o[0]), float(o[1])
        counts = self._blocked.astype(np.int64)
        # colcum[r, c]: blocked cells among rows [0, r) of column c.
        self._colcum = np.zeros((self._rows + 1, self._cols), dtype=np.int64)
        np.cumsum(counts, axis=0, out=self._colcum[1:])
        # sat[r, c]: blocked cells among rows [0, r) x cols [0, c) (summed-area table).
        self._sat = np.zeros((self._rows + 1, self._cols + 1), dtype=np.int64)
        np.cumsum(self._colcum[1:], axis=1, out=self._sat[1:, 1:])

    # ----------------------------------------------------------------- properties
    @property
    def blocked(self):
        """Read-only bool array (rows, cols)."""
        return self._blocked

    @property
    def resolution(self):
        return self._res

    @property
    def origin(self):
        return (self._ox, self._oy)

    @property
    def shape(self):
        return (self._rows, self._cols)

    # ----------------------------------------------------------------- public tests
    def point_blocked(self, p):
        """True if ``p`` lies in (or on the border of) a blocked cell, or off the map."""
        q = _finite_vec2(p, 'p')
        u = (float(q[0]) - self._ox) * self._inv_res
        w = (float(q[1]) - self._oy) * self._inv_res
        return self._box_touch(u, u, w, w, EPS_CELLS) != 0

    def in_contact(self, p):
        """True if a step from ``p`` is a crash whatever its command: the contact test of :meth:`path_hits`.

        :meth:`path_hits` (and so :meth:`PointMassSim.step`) tests against blocked squares grown by
        ``PATH_TOL_CELLS + EPS_CELLS``; the first point of every step is ``p`` itself, so a point within
        that tolerance of a blocked cell (or of the map's edge) crashes at the first step from it, at rest
        or not. This is the test a start position must pass; :meth:`point_blocked` (what
        :meth:`PointMassSim.reset` refuses) only grows the squares by ``EPS_CELLS``.

        Examples
        --------
        >>> g = CollisionGrid([[False, True]], 1.0, (0.0, 0.0))
        >>> g.in_contact([0.5, 0.5]), g.in_contact([1.0 - 1e-6, 0.5]), g.point_blocked([1.0 - 1e-6, 0.5])
        (False, True, False)
        """
        q = _finite_vec2(p, 'p')
        u = (float(q[0]) - self._ox) * self._inv_res
        w = (float(q[1]) - self._oy) * self._inv_res
        return self._box_touch(u, u, w, w, PATH_TOL_CELLS + EPS_CELLS) != 0

    def segment_hits(self, p0, p1):
        """True if the closed segment ``p0 -> p1`` touches any blocked cell or leaves the map.

        Exact supercover traversal (see the module notes): borders and corners count as contact.
        """
        a = _finite_vec2(p0, 'p0')
        b = _finite_vec2(p1, 'p1')
        r = self._inv_res
        return self._seg_hits(
            (float(a[0]) - self._ox) * r, (float(a[1]) - self._oy) * r,
            (float(b[0]) - self._ox) * r, (float(b[1]) - self._oy) * r, EPS_CELLS)

    def path_hits(self, pos, vel, acc, dt):
        """True if the parabola of one constant-acceleration step touches a blocked cell.

        The curve ``p + v t + a t^2 / 2``, ``t in [0, dt]``, is replaced by chords that stay within
        ``PATH_TOL_CELLS`` of a cell of it, each tested exactly against cells grown by that tolerance:
        never misses a contact, and reports one at most 1e-3 cell early.
        """
        p = _finite_vec2(pos, 'pos')
        v = _finite_vec2(vel, 'vel')
        a = _finite_vec2(acc, 'acc')
        _check_real('path_hits', 'dt', dt, lambda x: x >= 0, 'dt >= 0')
        return self._path_hits_xy(float(p[0]), float(p[1]), float(v[0]), float(v[1]),
                                  float(a[0]), float(a[1]), float(dt))

    def ray_distance(self, p, direction, max_dist):
        """Distance from ``p`` along ``direction`` to the first blocked (closed) cell, capped at ``max_dist``.

        Parameters
        ----------
        p : array_like, shape (2,)
            Start point; 0 is returned if it is blocked or off the map.
        direction : array_like, shape (2,)
            Non-zero direction (normalised here).
        max_dist : float
            Cap in metres, ``>= 0``.
        """
        q = _finite_vec2(p, 'p')
        d = _finite_vec2(direction, 'direction')
        n = math.hypot(d[0], d[1])
        if n == 0.0:
            raise ValueError('direction must be non-zero')
        _check_real('ray_distance', 'max_dist', max_dist, lambda x: x >= 0, 'max_dist >= 0')
        return self._ray_xy(float(q[0]), float(q[1]), float(d[0]) / n, float(d[1]) / n, float(max_dist))

    # ----------------------------------------------------------------- kernels (grid units)
    def _box_touch(self, umin, umax, wmin, wmax, g):
        """Blocked cells whose squares grown by g meet the box; -1 if it touches outside the map."""
        c0 = math.ceil(umin - 1.0 - g)
        c1 = math.floor(umax + g)
        r0 = math.ceil(wmin - 1.0 - g)
        r1 = math.floor(wmax + g)
        if c0 < 0 or r0 < 0 or c1 >= self._cols or r1 >= self._rows:
            return -1
        s = self._sat
        return s.item(r1 + 1, c1 + 1) - s.item(r0, c1 + 1) - s.item(r1 + 1, c0) + s.item(r0, c0)

    def _seg_hits(self, u0, w0, u1, w1, g):
        """Supercover test of the segment (u0, w0) -> (u1, w1) in grid units, cells grown by g."""
        if u0 <= u1:
            umin, umax = u0, u1
        else:
            umin, umax = u1, u0
        if w0 <= w1:
            wmin, wmax = w0, w1
        else:
            wmin, wmax = w1, w0
        n = self._box_touch(umin, umax, wmin, wmax, g)
        if n == 0:
            return False
        c0 = math.ceil(umin - 1.0 - g)
        c1 = math.floor(umax + g)
        r0 = math.ceil(wmin - 1.0 - g)
        r1 = math.floor(wmax + g)
        if n > 0 and (c0 == c1 or r0 == r1):
            return True  # a one-column (one-row) box: the segment spans all of its rows (columns)
        du = u1 - u0
        dw = w1 - w0
        length = math.hypot(du, dw)
        if length == 0.0:
            return n != 0  # a point touches every cell of its (grown) box
        dx = du / length
        dy = dw / length
        rows, cols = self._rows, self._cols
        cc = self._colcum
        for c in range(c0, c1 + 1):
            if c < 0 or c >= cols:
                return True  # the segment spans this column's x range, which lies off the map
            # Parameter interval (arc length in cells) inside the grown column, clipped to the segment.
            if dx != 0.0:
                sa = (c - g - u0) / dx
                sb = (c + 1.0 + g - u0) / dx
                if sa > sb:
                    sa, sb = sb, sa
                if sa < 0.0:
                    sa = 0.0
                if sb > length:
                    sb = length
                if sa > sb:
                    continue
                wa = w0 + sa * dy
                wb = w0 + sb * dy
                if wa > wb:
                    wa, wb = wb, wa
                # clamp to the segment's own range, then pad by the rounding of s * dy
                pad = 4e-16 * (abs(w0) + length + 1.0)
                wa = max(wa, wmin) - pad
                wb = min(wb, wmax) + pad
            else:
                wa, wb = wmin, wmax
            ra = math.ceil(wa - 1.0 - g)
            rb = math.floor(wb + g)
            if ra < 0 or rb >= rows:
                return True
            if cc.item(rb + 1, c) - cc.item(ra, c) > 0:
                return True
        return False

    def _ray_xy(self, px, py, dx, dy, max_dist, g=EPS_CELLS):
        """Distance (m) along the unit (dx, dy) from (px, py) to the first blocked cell grown by g cells.

        ``g = PATH_TOL_CELLS + EPS_CELLS`` gives the geometry :meth:`path_hits` tests against, so that a
        straight path shorter than the returned distance is certain to pass that test.
        """
        return self._ray_hit(px, py, dx, dy, max_dist, g)[0]

    def _ray_hit(self, px, py, dx, dy, max_dist, g=EPS_CELLS):
        """Like :meth:`_ray_xy`, and which face the ray hits: 0 = a vertical face (normal along x),
        1 = a horizontal face (normal along y), -1 = nothing within ``max_dist``."""
        inv = self._inv_res
        u0 = (px - self._ox) * inv
        w0 = (py - self._oy) * inv
        smax = max_dist * inv
        u1 = u0 + smax * dx
        w1 = w0 + smax * dy
        umin, umax = (u0, u1) if u0 <= u1 else (u1, u0)
        wmin, wmax = (w0, w1) if w0 <= w1 else (w1, w0)
        if self._box_touch(umin, umax, wmin, wmax, g) == 0:
            return max_dist, -1
        c0 = math.ceil(umin - 1.0 - g)
        c1 = math.floor(umax + g)
        cols_iter = range(c0, c1 + 1) if dx >= 0.0 else range(c1, c0 - 1, -1)
        rows, cols = self._rows, self._cols
        cc = self._colcum
        blk = self._blocked
        best = math.inf
        face = -1
        for c in cols_iter:
            if dx != 0.0:
                sa = (c - g - u0) / dx
                sb = (c + 1.0 + g - u0) / dx
                if sa > sb:
                    sa, sb = sb, sa
                if sa < 0.0:
                    sa = 0.0
                if sb > smax:
                    sb = smax
                if sa > sb:
                    continue
            else:
                sa, sb = 0.0, smax
            if sa >= best:
                break  # columns are visited in travel order: nothing later can come first
            if c < 0 or c >= cols:
                best = sa
                face = 0
                break
            wa = w0 + sa * dy
            wb = w0 + sb * dy
            pad = 4e-16 * (abs(w0) + smax + 1.0)
            if wa > wb:
                wa, wb = wb, wa
            wa -= pad
            wb += pad
            ra = math.ceil(wa - 1.0 - g)
            rb = math.floor(wb + g)
            if ra >= 0 and rb < rows and cc.item(rb + 1, c) - cc.item(ra, c) == 0:
                continue
            rows_iter = range(ra, rb + 1) if dy >= 0.0 else range(rb, ra - 1, -1)
            for r in rows_iter:
                if r < 0 or r >= rows or blk.item(r, c):
                    if dy > 0.0:
                        sr = (r - g - w0) / dy
                    elif dy < 0.0:
                        sr = (r + 1.0 + g - w0) / dy
                    else:
                        sr = 0.0
                    s_hit = max(sa, sr, 0.0)
                    if s_hit < best:
                        best = s_hit
                        face = 0 if sa >= sr else 1
                    break
        if best == math.inf or best * self._res >= max_dist:
            return max_dist, -1
        return best * self._res, face

    def _chord_count(self, a_norm, dt):
        """Chords needed so that each stays within PATH_TOL_CELLS of the parabola (sagitta a h^2 / 8)."""
        if a_norm == 0.0 or dt == 0.0:
            return 1
        tol = PATH_TOL_CELLS * self._res
        return max(1, math.ceil(dt * math.sqrt(a_norm / (8.0 * tol))))

    def _path_bbox(self, px, py, vx, vy, ax, ay, dt, qx, qy):
        """Exact bounding box of the parabola from (px, py) to (qx, qy)."""
        xmin, xmax = (px, qx) if px <= qx else (qx, px)
        ymin, ymax = (py, qy) if py <= qy else (qy, py)
        if ax != 0.0:
            t = -vx / ax
            if 0.0 < t < dt:
                x = px + vx * t + 0.5 * ax * t * t
                xmin = min(xmin, x)
                xmax = max(xmax, x)
        if ay != 0.0:
            t = -vy / ay
            if 0.0 < t < dt:
                y = py + vy * t + 0.5 * ay * t * t
                ymin = min(ymin, y)
                ymax = max(ymax, y)
        return xmin, xmax, ymin, ymax

    def _path_hits_xy(self, px, py, vx, vy, ax, ay, dt, qx=None, qy=None):
        if qx is None:
            qx = px + vx * dt + 0.5 * ax * dt * dt
            qy = py + vy * dt + 0.5 * ay * dt * dt
        inv = self._inv_res
        ox, oy = self._ox, self._oy
        xmin, xmax, ymin, ymax = self._path_bbox(px, py, vx, vy, ax, ay, dt, qx, qy)
        g = PATH_TOL_CELLS + EPS_CELLS
        n_box = self._box_touch((xmin - ox) * inv, (xmax - ox) * inv, (ymin - oy) * inv,
                                (ymax - oy) * inv, g)
        if n_box == 0:
            return False
        n = self._chord_count(math.hypot(ax, ay), dt)
        h = dt / n
        u_prev = (px - ox) * inv
        w_prev = (py - oy) * inv
        for i in range(1, n + 1):
            if i == n:
                x, y = qx, qy
            else:
                t = i * h
                x = px + vx * t + 0.5 * ax * t * t
                y = py + vy * t + 0.5 * ay * t * t
            u = (x - ox) * inv
            w = (y - oy) * inv
            if self._seg_hits(u_prev, w_prev, u, w, g):
                return True
            u_prev, w_prev = u, w
        return False
