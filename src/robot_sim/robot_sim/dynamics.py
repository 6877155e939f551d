"""Unit-mass point robot with bounded acceleration and exact swept collision (ROS-free core).

The robot is a point in configuration space: ``x' = v``, ``v' = a``, ``|a| <= a_max``. The map given to
this module is already inflated by the robot radius, so a *crash* is any part of the swept path touching a
blocked cell. The acceleration is held constant over a step, so one step of the motion is an exact
parabola; it is integrated in closed form, never with Euler.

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
from dataclasses import dataclass

import numpy as np

__all__ = [
    'EPS_CELLS',
    'PATH_TOL_CELLS',
    'SimParams',
    'StepResult',
    'CollisionGrid',
    'PointMassSim',
    'clip_accel',
    'integrate',
    'max_start_speed',
]

EPS_CELLS = 1e-9
"""Growth of blocked squares (in cells) that absorbs float64 rounding at cell borders."""

PATH_TOL_CELLS = 1e-3
"""Largest allowed distance (in cells) between one step's parabola and the chords that replace it."""

EVENTS = (None, 'goal', 'crash', 'timeout')
"""The values of ``StepResult.event``."""


def _check_real(owner, name, value, ok, allowed):
    """Raise a one-line ValueError unless ``value`` is a finite real number with ``ok(value)``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or not ok(value):
        raise ValueError(f'{owner}.{name} = {value!r} is out of range; allowed: {allowed}')


@dataclass(frozen=True)
class SimParams:
    """Simulator settings (all SI units).

    Parameters
    ----------
    dt : float
        Integration step in seconds; the command is held constant over it. ``0 < dt <= 1``.
    a_max : float
        Largest acceleration norm in m/s^2; commands are norm-clipped to it. ``a_max > 0``.
    v_max_start : float
        Upper bound on the speed of random start states in m/s (the trainer also keeps starts inside the
        braking envelope, see :func:`max_start_speed`); not used by the integrator. ``v_max_start >= 0``.
    robot_radius : float
        Robot radius in metres. The sim itself works on the already inflated grid; this is the radius the
        caller inflated with, kept here so one parameter set describes the robot. ``robot_radius >= 0``.
    goal_radius : float
        Radius in metres of the goal disc around ``goal_xy``; the episode ends when the swept path enters
        it. ``goal_radius > 0``.
    max_steps : int
        Steps after which the episode ends with ``'timeout'``. ``max_steps >= 1``.

    Examples
    --------
    >>> SimParams(dt=0.05).dt
    0.05
    >>> SimParams(dt=0.0)
    Traceback (most recent call last):
        ...
    ValueError: SimParams.dt = 0.0 is out of range; allowed: 0 < dt <= 1
    """

    dt: float = 0.1
    a_max: float = 1.0
    v_max_start: float = 1.0
    robot_radius: float = 0.2
    goal_radius: float = 0.4
    max_steps: int = 1500

    def __post_init__(self):
        _check_real('SimParams', 'dt', self.dt, lambda v: 0 < v <= 1, '0 < dt <= 1')
        _check_real('SimParams', 'a_max', self.a_max, lambda v: v > 0, 'a_max > 0')
        _check_real('SimParams', 'v_max_start', self.v_max_start, lambda v: v >= 0, 'v_max_start >= 0')
        _check_real('SimParams', 'robot_radius', self.robot_radius, lambda v: v >= 0, 'robot_radius >= 0')
        _check_real('SimParams', 'goal_radius', self.goal_radius, lambda v: v > 0, 'goal_radius > 0')
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, numbers.Integral) \
                or self.max_steps < 1:
            raise ValueError(f'SimParams.max_steps = {self.max_steps!r} is out of range; '
                             'allowed: integer >= 1')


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


_CLIP_SHRINK = 1.0 - 2.0 ** -50


def _clip_xy(ax, ay, a_max):
    """Norm-clip (ax, ay) to a_max; the result's norm never exceeds a_max, not even by one ulp."""
    n = math.hypot(ax, ay)
    cap = a_max * _CLIP_SHRINK
    if n <= cap:
        return ax, ay
    # Land 4 ulps short of a_max, so that no norm routine (math.hypot, np.hypot, np.linalg.norm), each
    # within an ulp or two of the true norm, reports more than a_max.
    s = cap / n
    return ax * s, ay * s


def clip_accel(a, a_max):
    """Norm-clip an acceleration to ``a_max``, keeping its direction.

    Parameters
    ----------
    a : array_like, shape (2,)
        Commanded acceleration in m/s^2.
    a_max : float
        Largest allowed norm, ``> 0``.

    Returns
    -------
    numpy.ndarray, shape (2,), float64
        ``a`` itself (as a new array) if ``|a| <= a_max (1 - 2^-50)``, else ``a`` rescaled to that norm:
        4 ulps (relative 1e-15) short of ``a_max``, so that no norm routine reports more than ``a_max``.

    Raises
    ------
    ValueError
        If ``a`` contains NaN or infinity (a non-finite command is a bug upstream, never clipped), or
        ``a_max`` is not a finite positive number.

    Examples
    --------
    >>> clip_accel([3.0, 4.0], 1.0).round(12)
    array([0.6, 0.8])
    >>> clip_accel([0.3, 0.0], 1.0)
    array([0.3, 0. ])
    """
    _check_real('clip_accel', 'a_max', a_max, lambda v: v > 0, 'a_max > 0')
    v = _as_vec2(a, 'acceleration')
    if not (math.isfinite(v[0]) and math.isfinite(v[1])):
        raise ValueError(f'acceleration {v.tolist()} is not finite (NaN/inf commands are refused)')
    ax, ay = _clip_xy(float(v[0]), float(v[1]), float(a_max))
    return np.array([ax, ay], dtype=np.float64)


def integrate(pos, vel, acc, dt):
    """Advance a unit-mass point under constant acceleration, exactly.

    ``p(dt) = p + v dt + a dt^2 / 2``, ``v(dt) = v + a dt``.

    Parameters
    ----------
    pos, vel, acc : array_like, shape (2,)
        Position (m), velocity (m/s) and acceleration (m/s^2); not modified.
    dt : float
        Duration in seconds.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        New position and velocity, float64.

    Examples
    --------
    >>> p, v = integrate([0.0, 0.0], [1.0, 0.0], [0.0, 2.0], 0.5)
    >>> p.tolist(), v.tolist()
    ([0.5, 0.25], [1.0, 1.0])
    """
    p = _as_vec2(pos, 'pos')
    v = _as_vec2(vel, 'vel')
    a = _as_vec2(acc, 'acc')
    dt = float(dt)
    return p + v * dt + a * (0.5 * dt * dt), v + a * dt


def max_start_speed(clearance_m, a_max, brake_fraction):
    """Largest speed from which braking at ``brake_fraction * a_max`` stops within ``clearance_m``.

    ``sqrt(2 * brake_fraction * a_max * max(clearance_m, 0))``: the braking envelope random start states
    must lie in, or some trials are doomed before the first action (DESIGN.md, calibration notes). Pass
    the clearance already reduced by whatever margin the controller keeps.

    Examples
    --------
    >>> round(max_start_speed(0.5, 1.0, 0.8), 6)
    0.894427
    >>> max_start_speed(-0.1, 1.0, 0.8)
    0.0
    """
    _check_real('max_start_speed', 'a_max', a_max, lambda v: v > 0, 'a_max > 0')
    _check_real('max_start_speed', 'brake_fraction', brake_fraction, lambda v: 0 < v <= 1,
                '0 < brake_fraction <= 1')
    _check_real('max_start_speed', 'clearance_m', clearance_m, lambda v: True, 'a finite number')
    return math.sqrt(2.0 * brake_fraction * a_max * max(float(clearance_m), 0.0))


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


def _seg_point_dist2(ax, ay, bx, by, gx, gy):
    """Squared distance from (gx, gy) to the segment (ax, ay) -> (bx, by)."""
    ex = bx - ax
    ey = by - ay
    l2 = ex * ex + ey * ey
    t = 0.0 if l2 == 0.0 else ((gx - ax) * ex + (gy - ay) * ey) / l2
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    dx = ax + t * ex - gx
    dy = ay + t * ey - gy
    return dx * dx + dy * dy


@dataclass(frozen=True)
class StepResult:
    """Outcome of one :meth:`PointMassSim.step`.

    Parameters
    ----------
    pos, vel : numpy.ndarray, shape (2,)
        State after the step (for a crash too: the integrated post-step state, see PointMassSim).
    t : float
        Sim time after the step, ``steps * dt`` seconds.
    steps : int
        Steps taken since the last reset, this one included.
    event : {None, 'goal', 'crash', 'timeout'}
        Terminal event of this step, if any.
    """

    pos: np.ndarray
    vel: np.ndarray
    t: float
    steps: int
    event: str | None


class PointMassSim:
    """Unit-mass point robot with bounded acceleration on a configuration-space grid.

    One :meth:`step` clips the command to ``a_max``, integrates exactly over ``dt`` and classifies the
    swept path, in this order:

    1. ``'crash'`` if the parabola touches a blocked cell or leaves the map (no tunnelling at any speed);
    2. ``'goal'`` if it enters the goal disc (the closest point of the swept chords to ``goal_xy`` is within
       ``goal_radius``, so passing through the disc at speed counts);
    3. ``'timeout'`` when ``steps`` reaches ``max_steps``;
    4. ``None`` otherwise.

    On every event, the crash included, the sim's state is the integrated post-step state (for a crash it
    may lie inside the wall): the sim reports what the dynamics did and never invents a contact point or a
    stop. After a terminal event :meth:`step` raises ``RuntimeError`` until :meth:`reset`.

    Parameters
    ----------
    blocked : bool array (rows, cols)
        Configuration-space obstacles (the map already inflated by the robot radius).
    resolution : float
        Cell side (m).
    origin : (float, float)
        Lower-left corner of cell (0, 0).
    goal_xy : (float, float)
        Centre of the goal disc.
    params : SimParams, optional

    Examples
    --------
    >>> import numpy as np
    >>> sim = PointMassSim(np.zeros((10, 10), bool), 0.1, (0.0, 0.0), (0.8, 0.5), SimParams())
    >>> sim.reset([0.2, 0.5])
    >>> r = sim.step([1.0, 0.0])
    >>> r.steps, round(r.t, 3), r.event, r.pos.round(3).tolist()
    (1, 0.1, None, [0.205, 0.5])
    """

    def __init__(self, blocked, resolution, origin, goal_xy, params=None):
        self._params = SimParams() if params is None else params
        if not isinstance(self._params, SimParams):
            raise ValueError(f'params must be a SimParams, got {type(self._params).__name__}')
        self._grid = CollisionGrid(blocked, resolution, origin)
        g = _finite_vec2(goal_xy, 'goal_xy')
        self._gx, self._gy = float(g[0]), float(g[1])
        self._state = None  # (px, py, vx, vy) as Python floats
        self._steps = 0
        self._event = None

    @property
    def params(self):
        return self._params

    @property
    def grid(self):
        """The :class:`CollisionGrid` the sim tests against."""
        return self._grid

    @property
    def goal_xy(self):
        return np.array([self._gx, self._gy])

    @property
    def pos(self):
        self._require_reset()
        return np.array(self._state[:2], dtype=np.float64)

    @property
    def vel(self):
        self._require_reset()
        return np.array(self._state[2:], dtype=np.float64)

    @property
    def t(self):
        return self._steps * self._params.dt

    @property
    def steps(self):
        return self._steps

    @property
    def event(self):
        """The terminal event of the episode so far (None while it runs)."""
        return self._event

    @property
    def done(self):
        return self._event is not None

    def _require_reset(self):
        if self._state is None:
            raise RuntimeError('PointMassSim: call reset(pos, vel) before using the state')

    def reset(self, pos, vel=(0.0, 0.0)):
        """Start a new episode at ``pos`` with velocity ``vel`` (t = 0, steps = 0).

        Raises
        ------
        ValueError
            If ``pos`` or ``vel`` is not a finite 2-vector, or ``pos`` is in (or on the border of) a blocked
            cell or off the map.
        """
        p = _finite_vec2(pos, 'pos')
        v = _finite_vec2(vel, 'vel')
        if self._grid.point_blocked(p):
            raise ValueError(f'start position {p.tolist()} is blocked or off the map')
        self._state = (float(p[0]), float(p[1]), float(v[0]), float(v[1]))
        self._steps = 0
        self._event = None

    def step(self, acc):
        """Apply ``acc`` (clipped to ``a_max``) for ``dt`` and return the :class:`StepResult`.

        Raises
        ------
        RuntimeError
            Before the first :meth:`reset`, or after a terminal event until the next reset.
        ValueError
            If ``acc`` is not finite.
        """
        if self._state is None:
            raise RuntimeError('PointMassSim: call reset(pos, vel) before step()')
        if self._event is not None:
            raise RuntimeError(f'PointMassSim: the episode ended with {self._event!r}; call reset()')
        prm = self._params
        a = _as_vec2(acc, 'acceleration')
        ax = float(a[0])
        ay = float(a[1])
        if not (math.isfinite(ax) and math.isfinite(ay)):
            raise ValueError(f'acceleration {[ax, ay]} is not finite (NaN/inf commands are refused)')
        ax, ay = _clip_xy(ax, ay, prm.a_max)
        dt = prm.dt
        px, py, vx, vy = self._state
        h = 0.5 * dt * dt
        qx = px + vx * dt + ax * h
        qy = py + vy * dt + ay * h
        wx = vx + ax * dt
        wy = vy + ay * dt
        grid = self._grid
        event = None
        if grid._path_hits_xy(px, py, vx, vy, ax, ay, dt, qx, qy):
            event = 'crash'
        elif self._path_enters_goal(px, py, vx, vy, ax, ay, dt, qx, qy):
            event = 'goal'
        self._steps += 1
        if event is None and self._steps >= prm.max_steps:
            event = 'timeout'
        self._state = (qx, qy, wx, wy)
        self._event = event
        return StepResult(np.array([qx, qy]), np.array([wx, wy]), self._steps * dt, self._steps, event)

    def _path_enters_goal(self, px, py, vx, vy, ax, ay, dt, qx, qy):
        gx, gy = self._gx, self._gy
        rad = self._params.goal_radius
        xmin, xmax, ymin, ymax = self._grid._path_bbox(px, py, vx, vy, ax, ay, dt, qx, qy)
        ddx = max(xmin - gx, 0.0, gx - xmax)
        ddy = max(ymin - gy, 0.0, gy - ymax)
        r2 = rad * rad
        if ddx * ddx + ddy * ddy > r2:
            return False
        n = self._grid._chord_count(math.hypot(ax, ay), dt)
        step = dt / n
        x0, y0 = px, py
        for i in range(1, n + 1):
            if i == n:
                x, y = qx, qy
            else:
                t = i * step
                x = px + vx * t + 0.5 * ax * t * t
                y = py + vy * t + 0.5 * ay * t * t
            if _seg_point_dist2(x0, y0, x, y, gx, gy) <= r2:
                return True
            x0, y0 = x, y
        return False
