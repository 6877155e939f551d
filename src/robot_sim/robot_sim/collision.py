"""Exact swept collision on a grid of blocked cells (ROS-free core of robot_sim).

Frames and units
----------------
Every method takes positions in the **map frame**, in metres, velocities in m/s, accelerations in m/s^2
and durations in seconds; the grid's own unit, the cell, appears only in the tolerances
(``EPS_CELLS``, ``PATH_TOL_CELLS``, the ``growth`` arguments). Grids are indexed ``[row, col]`` with row
0 at the bottom (docs/CORES.md); cell ``(r, c)`` covers ``x in [ox + c*res, ox + (c+1)*res)``,
``y in [oy + r*res, oy + (r+1)*res)``, ``(ox, oy)`` the origin. Everything outside the map counts as
blocked (the map border is a wall).

What a hit means
----------------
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
chord at the same time). Each chord is then traversed exactly against squares grown by that tolerance
(``PATH_GROWTH_CELLS`` in all), so a curve that touches a blocked cell is always reported (never a missed
crash); a reported crash can be at most ``PATH_TOL_CELLS`` (1e-3) of a cell away from the true parabola.

``ray_distance`` (free distance along a ray: the same column sweep, visited in travel order) is what
``mixing_policy.controller`` uses for its braking governor and safety filter, so the simulator and the
controller share one geometry.

Checked and fast forms
----------------------
``point_blocked``, ``in_contact``, ``segment_hits``, ``path_hits`` and ``ray_distance`` take array-likes
and refuse bad input with a ValueError. ``path_hits_xy``, ``ray_hit_xy`` and ``ray_distance_xy`` are the
same tests on plain, finite Python floats with no checks, for the per-step loops of the simulator and the
controller; on the same numbers both forms give the same answer.
"""

from __future__ import annotations

import math
from operator import attrgetter

import numpy as np

from hnav_ros.params import check_real

__all__ = [
    'EPS_CELLS',
    'PATH_TOL_CELLS',
    'PATH_GROWTH_CELLS',
    'NO_HIT',
    'FACE_X',
    'FACE_Y',
    'CollisionGrid',
    'as_vec2',
    'finite_vec2',
    'finite_xy',
    'parabola_bbox',
    'parabola_chords',
]

EPS_CELLS = 1e-9
"""Growth of blocked squares (in cells) that absorbs float64 rounding at cell borders."""

PATH_TOL_CELLS = 1e-3
"""Largest allowed distance (in cells) between one step's parabola and the chords that replace it."""

PATH_GROWTH_CELLS = PATH_TOL_CELLS + EPS_CELLS
"""Growth of blocked squares (in cells) in the swept-path test :meth:`CollisionGrid.path_hits`."""

NO_HIT = -1
"""Face code of :meth:`CollisionGrid.ray_hit_xy`: no blocked cell within the distance asked."""
FACE_X = 0
"""Face code: the ray meets a face normal to x (the left or right side of a cell, or the map's)."""
FACE_Y = 1
"""Face code: the ray meets a face normal to y (the bottom or top side of a cell, or the map's)."""


def as_vec2(x, name):
    """``x`` as a new float64 array of shape (2,), or a one-line ValueError naming ``name``."""
    try:
        a = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a 2-vector of numbers, got {x!r}') from exc
    if a.shape != (2,):
        raise ValueError(f'{name} must have shape (2,), got shape {a.shape}')
    return a


def finite_vec2(x, name):
    """:func:`as_vec2`, refusing NaN and infinity too."""
    a = as_vec2(x, name)
    if not (math.isfinite(a[0]) and math.isfinite(a[1])):
        raise ValueError(f'{name} = {a.tolist()} is not finite')
    return a


def finite_xy(x, name):
    """:func:`finite_vec2` as two Python floats ``(x, y)``: the arguments of the fast ``_xy`` forms.

    >>> finite_xy([1, 2.5], 'pos')
    (1.0, 2.5)
    """
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (2,):   # the usual case, quickly
        a, b = x.tolist()
        if math.isfinite(a) and math.isfinite(b):
            return a, b
    a = finite_vec2(x, name)
    return float(a[0]), float(a[1])


def parabola_bbox(px, py, vx, vy, ax, ay, dt, qx, qy):
    """Exact bounding box ``(xmin, xmax, ymin, ymax)`` (m) of one constant-acceleration step.

    The curve is ``p + v t + a t^2 / 2`` for ``t in [0, dt]``, from ``(px, py)`` to its end ``(qx, qy)``
    (as the caller's integrator computed it); the turning points inside the step are included.

    >>> parabola_bbox(0.0, 0.0, 1.0, 0.0, -2.0, 0.0, 1.0, 0.0, 0.0)
    (0.0, 0.25, 0.0, 0.0)
    """
    return _axis_range(px, vx, ax, dt, qx) + _axis_range(py, vy, ay, dt, qy)


def _axis_range(p, v, a, dt, q):
    """``(min, max)`` of one coordinate ``p + v t + a t^2 / 2`` over ``t in [0, dt]``, ending at ``q``."""
    lo, hi = (p, q) if p <= q else (q, p)
    if a != 0.0:
        t = -v / a
        if 0.0 < t < dt:       # the turning point lies inside the step
            x = p + v * t + 0.5 * a * t * t
            lo = min(lo, x)
            hi = max(hi, x)
    return lo, hi


def parabola_chords(px, py, vx, vy, ax, ay, dt, qx, qy, n):
    """The ends (m) of the ``n`` chords of equal duration that replace one step's parabola.

    Yields ``p + v t + a t^2 / 2`` at ``t = i dt / n`` for ``i = 1 .. n - 1``, then ``(qx, qy)`` itself,
    so the last chord ends exactly where the step does. The first chord starts at ``(px, py)``.

    >>> list(parabola_chords(0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 1.0, 1.0, 1.0, 2))
    [(0.5, 0.25), (1.0, 1.0)]
    """
    h = dt / n
    for i in range(1, n):
        t = i * h
        yield px + vx * t + 0.5 * ax * t * t, py + vy * t + 0.5 * ay * t * t
    yield qx, qy


def _column_span(c, u0, dx, g, smax):
    """Arc lengths ``(sa, sb)`` (cells) where the line ``u0 + s dx`` (``dx != 0``) lies in column ``c``
    grown by ``g``, clipped to ``[0, smax]``; the column is missed where ``sa > sb``."""
    sa = (c - g - u0) / dx
    sb = (c + 1.0 + g - u0) / dx
    if sa > sb:
        sa, sb = sb, sa
    if sa < 0.0:
        sa = 0.0
    if sb > smax:
        sb = smax
    return sa, sb


def _row_span(w0, dy, sa, sb, wmin, wmax, pad, g):
    """Rows ``(ra, rb)`` whose squares grown by ``g`` the line ``w0 + s dy`` meets for ``s in [sa, sb]``:
    its y range clamped to ``[wmin, wmax]`` (the segment's own) and padded by ``pad`` (the rounding of
    ``s dy``)."""
    wa = w0 + sa * dy
    wb = w0 + sb * dy
    if wa > wb:
        wa, wb = wb, wa
    wa = max(wa, wmin) - pad
    wb = min(wb, wmax) + pad
    return math.ceil(wa - 1.0 - g), math.floor(wb + g)


#: Grid coordinates (in cells) beyond which a point is far off any map: its cell index is not a usable int.
FAR_CELLS = 1e15


def _beyond_cells(umin, umax, wmin, wmax) -> bool:
    """The box [umin, umax] x [wmin, wmax] (grid units) reaches beyond :data:`FAR_CELLS` (or is NaN)."""
    return not (-FAR_CELLS < umin <= umax < FAR_CELLS and -FAR_CELLS < wmin <= wmax < FAR_CELLS)


class CollisionGrid:
    """Blocked cells of a configuration-space grid, with exact swept-path tests (see the module notes).

    Parameters
    ----------
    blocked : array_like of bool, shape (rows, cols)
        True where the (inflated) map is an obstacle. Copied; outside the map counts as blocked.
    resolution : float
        Cell side in metres, ``> 0``.
    origin : (float, float)
        Map-frame (x, y) in metres of the lower-left corner of cell (0, 0).

    Examples
    --------
    >>> g = CollisionGrid([[False, False, True]], 1.0, (0.0, 0.0))
    >>> g.segment_hits([0.5, 0.5], [1.5, 0.5]), g.segment_hits([0.5, 0.5], [2.0, 0.5])
    (False, True)
    >>> dist, face = g.ray_hit_xy(0.5, 0.5, 1.0, 0.0, 10.0)   # the blocked cell's left side, at x = 2
    >>> round(dist, 6), face == FACE_X
    (1.5, True)
    """

    def __init__(self, blocked, resolution, origin):
        b = np.asarray(blocked)
        if b.ndim != 2 or b.shape[0] < 1 or b.shape[1] < 1:
            raise ValueError(f'blocked must be a non-empty 2-D array, got shape {b.shape}')
        if b.dtype != np.bool_:
            raise ValueError(f'blocked must be a bool array, got dtype {b.dtype}')
        check_real('CollisionGrid', 'resolution', resolution, lambda v: v > 0, 'resolution > 0')
        ox, oy = finite_xy(origin, 'origin')
        self._blocked = np.array(b, dtype=np.bool_, copy=True)
        self._blocked.setflags(write=False)
        self._rows, self._cols = self._blocked.shape
        self._res = float(resolution)
        self._inv_res = 1.0 / self._res
        self._ox, self._oy = ox, oy
        counts = self._blocked.astype(np.int64)
        # colcum[r, c]: blocked cells among rows [0, r) of column c.
        self._colcum = np.zeros((self._rows + 1, self._cols), dtype=np.int64)
        np.cumsum(counts, axis=0, out=self._colcum[1:])
        # sat[r, c]: blocked cells among rows [0, r) x cols [0, c) (summed-area table).
        self._sat = np.zeros((self._rows + 1, self._cols + 1), dtype=np.int64)
        np.cumsum(self._colcum[1:], axis=1, out=self._sat[1:, 1:])

    # ----------------------------------------------------------------- read-only views
    blocked = property(attrgetter('_blocked'), doc='Read-only bool array (rows, cols).')
    resolution = property(attrgetter('_res'), doc='Cell side (m).')
    origin = property(lambda self: (self._ox, self._oy), doc='Map-frame (x, y) (m) of the corner of cell (0, 0).')
    shape = property(lambda self: (self._rows, self._cols), doc='(rows, cols).')

    # ----------------------------------------------------------------- checked tests
    def point_blocked(self, p):
        """True if ``p`` lies in (or on the border of) a blocked cell, or off the map."""
        x, y = finite_xy(p, 'p')
        u = (x - self._ox) * self._inv_res
        w = (y - self._oy) * self._inv_res
        return self._box_touch(u, u, w, w, EPS_CELLS) != 0

    def in_contact(self, p):
        """True if a step from ``p`` is a crash whatever its command: the contact test of :meth:`path_hits`.

        :meth:`path_hits` (and so :meth:`PointMassSim.step`) tests against blocked squares grown by
        ``PATH_GROWTH_CELLS``; the first point of every step is ``p`` itself, so a point within that
        tolerance of a blocked cell (or of the map's edge) crashes at the first step from it, at rest or
        not. This is the test a start position must pass (:meth:`PointMassSim.reset` refuses such a
        start); :meth:`point_blocked` only grows the squares by ``EPS_CELLS``.

        Examples
        --------
        >>> g = CollisionGrid([[False, True]], 1.0, (0.0, 0.0))
        >>> g.in_contact([0.5, 0.5]), g.in_contact([1.0 - 1e-6, 0.5]), g.point_blocked([1.0 - 1e-6, 0.5])
        (False, True, False)
        """
        x, y = finite_xy(p, 'p')
        u = (x - self._ox) * self._inv_res
        w = (y - self._oy) * self._inv_res
        return self._box_touch(u, u, w, w, PATH_GROWTH_CELLS) != 0

    def segment_hits(self, p0, p1):
        """True if the closed segment ``p0 -> p1`` (m) touches any blocked cell or leaves the map.

        Exact supercover traversal (see the module notes): borders and corners count as contact.
        """
        x0, y0 = finite_xy(p0, 'p0')
        x1, y1 = finite_xy(p1, 'p1')
        r = self._inv_res
        return self._seg_hits((x0 - self._ox) * r, (y0 - self._oy) * r,
                              (x1 - self._ox) * r, (y1 - self._oy) * r, EPS_CELLS)

    def path_hits(self, pos, vel, acc, dt):
        """True if the parabola of one constant-acceleration step touches a blocked cell.

        The curve ``p + v t + a t^2 / 2``, ``t in [0, dt]`` (``pos`` in m, ``vel`` in m/s, ``acc`` in m/s^2,
        ``dt >= 0`` in s), is replaced by chords that stay within ``PATH_TOL_CELLS`` of a cell of it, each
        tested exactly against cells grown by ``PATH_GROWTH_CELLS``: never misses a contact, and reports
        one at most 1e-3 cell early. The checked form of :meth:`path_hits_xy`.
        """
        px, py = finite_xy(pos, 'pos')
        vx, vy = finite_xy(vel, 'vel')
        ax, ay = finite_xy(acc, 'acc')
        check_real('path_hits', 'dt', dt, lambda x: x >= 0, 'dt >= 0')
        return self.path_hits_xy(px, py, vx, vy, ax, ay, float(dt))

    def ray_distance(self, p, direction, max_dist):
        """Distance (m) from ``p`` along ``direction`` to the first blocked (closed) cell, capped at ``max_dist``.

        Parameters
        ----------
        p : array_like, shape (2,)
            Start point (m); 0 is returned if it is blocked or off the map.
        direction : array_like, shape (2,)
            Non-zero direction (normalised here).
        max_dist : float
            Cap in metres, ``>= 0``.
        """
        px, py = finite_xy(p, 'p')
        dx, dy = finite_xy(direction, 'direction')
        n = math.hypot(dx, dy)
        if n == 0.0:
            raise ValueError('direction must be non-zero')
        check_real('ray_distance', 'max_dist', max_dist, lambda x: x >= 0, 'max_dist >= 0')
        return self.ray_distance_xy(px, py, dx / n, dy / n, float(max_dist))

    # ----------------------------------------------------------------- fast forms (floats, no checks)
    def ray_distance_xy(self, px, py, dx, dy, max_dist, growth=EPS_CELLS):
        """Distance (m) along the unit ``(dx, dy)`` from ``(px, py)`` (m) to the first blocked cell grown by
        ``growth`` cells (or the map's edge), capped at ``max_dist`` (m, returned when nothing is nearer).

        ``growth=PATH_GROWTH_CELLS`` gives the geometry :meth:`path_hits` tests against, so that a
        straight path shorter than the returned distance is certain to pass that test.
        """
        return self.ray_hit_xy(px, py, dx, dy, max_dist, growth)[0]

    def ray_hit_xy(self, px, py, dx, dy, max_dist, growth=EPS_CELLS):
        """:meth:`ray_distance_xy` and the face the ray meets there: ``(distance, face)``.

        ``face`` is ``FACE_X`` (a face normal to x), ``FACE_Y`` (normal to y) or ``NO_HIT`` (nothing
        within ``max_dist``; the distance is then ``max_dist``). Where the ray meets a corner, ``FACE_X``.
        """
        g = growth
        inv = self._inv_res
        u0 = (px - self._ox) * inv
        w0 = (py - self._oy) * inv
        smax = max_dist * inv
        u1 = u0 + smax * dx
        w1 = w0 + smax * dy
        umin, umax = (u0, u1) if u0 <= u1 else (u1, u0)
        wmin, wmax = (w0, w1) if w0 <= w1 else (w1, w0)
        if self._box_touch(umin, umax, wmin, wmax, g) == 0:
            return max_dist, NO_HIT
        if _beyond_cells(umin, umax, wmin, wmax):
            if _beyond_cells(u0, u0, w0, w0):
                return 0.0, FACE_X          # from a point far off the map: blocked at once
            # a ray longer than floats count cells in leaves the map within rows + cols cells: as long as that
            return self.ray_hit_xy(px, py, dx, dy, (self._rows + self._cols + 4) * self._res, growth)
        c0 = math.ceil(umin - 1.0 - g)
        c1 = math.floor(umax + g)
        cols_iter = range(c0, c1 + 1) if dx >= 0.0 else range(c1, c0 - 1, -1)
        rows, cols = self._rows, self._cols
        cc = self._colcum
        blk = self._blocked
        pad = 4e-16 * (abs(w0) + smax + 1.0)
        best = math.inf
        face = NO_HIT
        for c in cols_iter:
            if dx != 0.0:
                sa, sb = _column_span(c, u0, dx, g, smax)
                if sa > sb:
                    continue
            else:
                sa, sb = 0.0, smax
            if sa >= best:
                break  # columns are visited in travel order: nothing later can come first
            if c < 0 or c >= cols:
                best = sa
                face = FACE_X
                break
            ra, rb = _row_span(w0, dy, sa, sb, wmin, wmax, pad, g)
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
                        face = FACE_X if sa >= sr else FACE_Y
                    break
        if best == math.inf or best * self._res >= max_dist:
            return max_dist, NO_HIT
        return best * self._res, face

    def chord_count(self, a_norm, dt):
        """Chords of equal duration that keep one step within ``PATH_TOL_CELLS`` of its parabola
        (sagitta ``a_norm h^2 / 8``): ``a_norm`` the acceleration's norm (m/s^2), ``dt`` the step (s)."""
        if a_norm == 0.0 or dt == 0.0:
            return 1
        tol = PATH_TOL_CELLS * self._res
        return max(1, math.ceil(dt * math.sqrt(a_norm / (8.0 * tol))))

    def path_hits_xy(self, px, py, vx, vy, ax, ay, dt, qx=None, qy=None):
        """:meth:`path_hits` on floats: the step from ``(px, py)`` (m) with velocity ``(vx, vy)`` (m/s) and
        acceleration ``(ax, ay)`` (m/s^2) held for ``dt`` (s) to ``(qx, qy)`` (m).

        Pass the end point the caller's integrator computed (:func:`robot_sim.dynamics.integrate_xy`), so
        that the swept path ends exactly where the state goes; left out, it is the chords' own formula at
        ``t = dt``.
        """
        if qx is None:
            qx = px + vx * dt + 0.5 * ax * dt * dt
            qy = py + vy * dt + 0.5 * ay * dt * dt
        inv = self._inv_res
        ox, oy = self._ox, self._oy
        xmin, xmax, ymin, ymax = parabola_bbox(px, py, vx, vy, ax, ay, dt, qx, qy)
        g = PATH_GROWTH_CELLS
        n_box = self._box_touch((xmin - ox) * inv, (xmax - ox) * inv, (ymin - oy) * inv,
                                (ymax - oy) * inv, g)
        if n_box == 0:
            return False
        u_prev = (px - ox) * inv
        w_prev = (py - oy) * inv
        n = self.chord_count(math.hypot(ax, ay), dt)
        for x, y in parabola_chords(px, py, vx, vy, ax, ay, dt, qx, qy, n):
            u = (x - ox) * inv
            w = (y - oy) * inv
            if self._seg_hits(u_prev, w_prev, u, w, g):
                return True
            u_prev, w_prev = u, w
        return False

    # ----------------------------------------------------------------- kernels (grid units)
    def _box_touch(self, umin, umax, wmin, wmax, g):
        """Blocked cells whose squares grown by g meet the box; -1 if it touches outside the map."""
        try:
            c0 = math.ceil(umin - 1.0 - g)
            c1 = math.floor(umax + g)
            r0 = math.ceil(wmin - 1.0 - g)
            r1 = math.floor(wmax + g)
        except (OverflowError, ValueError):     # a grid coordinate beyond floats (a point at 1e308 m): off the map
            return -1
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
        if _beyond_cells(umin, umax, wmin, wmax):
            return True       # it reaches far off the map (and its cells would not be ints)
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
        pad = 4e-16 * (abs(w0) + length + 1.0)   # the rounding of s * dy
        for c in range(c0, c1 + 1):
            if c < 0 or c >= cols:
                return True  # the segment spans this column's x range, which lies off the map
            if dx != 0.0:
                # parameter interval (arc length in cells) inside the grown column, clipped to the segment
                sa, sb = _column_span(c, u0, dx, g, length)
                if sa > sb:
                    continue
                ra, rb = _row_span(w0, dy, sa, sb, wmin, wmax, pad, g)
            else:
                ra, rb = r0, r1   # a vertical segment spans its own rows
            if ra < 0 or rb >= rows:
                return True
            if cc.item(rb + 1, c) - cc.item(ra, c) > 0:
                return True
        return False
