"""PD-tracked mixture of the Dirichlet and Neumann harmonic controllers (ROS-free core).

The robot follows ``u = (1 - k) d_D + k d_N`` (unit-normalised), the mix of the two unit descent
directions sampled at its position, with a PD law on velocity::

    v_ref = s * u,    a = kp * (v_ref - v) + a_turn,    |a| <= a_max,

where the reference speed ``s <= v_max`` is limited by a braking governor (near a slanted wall the
directional governor may also turn ``v_ref`` along the wall, see below) and the feed-forward
``a_turn = feedforward min(s, |v|) (u(x + v dt) - u(x)) / dt`` is the acceleration that turns the velocity
with the field over the next step (on the streamline, ``|v|^2 kappa`` toward the turn's centre), so the
robot does not lag outward through a curve. ``k`` is what the learner picks.

Why a *directional* governor
----------------------------
With bounded acceleration, following a safe *direction* field is not safe: the robot needs
``v^2 / (2 a)`` metres to stop and the fields turn at door jambs and dead ends faster than that.
The calibration notes (DESIGN.md) measured pure Neumann crashing from 2-5 of 6 starts, and an isotropic
governor ``s <= sqrt(2 bf a_max (clearance - margin))`` removing those crashes but making Neumann 2-4x
slower: Neumann hugs walls, so the *distance to the nearest wall* is always small, although the wall is
beside the robot, not in front of it. Only the distance *in the direction of travel* matters for
braking. Two independent pieces:

1. **Speed envelope** (``governor``). ``'directional'`` (default):
   ``s_u = min(v_max, sqrt(2 bf a_max (D_u - margin)))`` where ``D_u`` is the free distance along ``u``
   (:meth:`FieldSampler.ray_clearance`, an exact grid traversal), planning to brake with
   ``brake_fraction * a_max`` so that the PD keeps authority to steer. Running beside a wall at full
   speed is allowed; a wall ahead slows the robot down smoothly. When the wall that ``u`` hits is met at a
   slant, the envelope may instead *slide*: split ``u`` at the (axis-aligned) face it hits into the
   approach part ``u_n`` and the part along the face ``u_t``, limit the approach speed by the braking
   distance to the face's line (``D_u |u_n|``) and the speed along the face by the free distance along
   ``u_t``; this reference is used when its progress along ``u`` beats ``s_u``. Without it a field that
   leans a few degrees into a wall the robot already runs beside (discretisation at walls; Neumann hugs
   them) stops the robot for good: ``D_u`` is then below the margin forever. ``'isotropic'`` is the
   calibration prototype (``s_u`` with the sampled clearance instead of ``D_u``), ``'off'`` is
   ``s = v_max``.

2. **Safety filter on the actual velocity** (``safety_filter=True``, one-step look-ahead). The PD lags
   its reference (by about ``bf a_max / kp`` while it follows an envelope), so an envelope alone can
   overrun: with ``kp = 3`` even the isotropic envelope drives head-on into a dead end at ~0.3 m/s.
   The filter keeps the invariant *"braking in a straight line from the current state stops before the
   first non-free cell, with margin"*: ``|v|^2 / (2 bf a_max) + a_max dt^2 / 8 + margin + tol < D_v``,
   ``D_v`` the free distance along ``v`` (``a_max dt^2 / 8`` bounds the extra distance of the last,
   partial braking step; ``tol`` covers the simulator's 1e-3-cell swept test). A command is accepted only
   if its swept step is free (:meth:`robot_sim.collision.CollisionGrid.path_hits` on the non-free mask)
   and the invariant holds at the predicted next state. Candidates, first accepted wins: ``'track'`` (the
   PD command), ``'turn_brake'`` (keep the PD's turning component, brake with the rest of ``a_max``; then
   half, a quarter, ... of that turn: ``turn_brake_tries`` turns in all),
   ``'brake'`` (``-min(a_max, |v|/dt) v/|v|``, not checked: straight braking at ``a_max >= bf a_max``
   stays on the checked line and preserves the invariant). By induction **no k (constant or not), and no
   direction field at all, can crash** a robot that starts inside the envelope
   (``robot_sim.dynamics.max_start_speed`` of the clearance minus margin and reserve) -- provided the
   simulator uses the same ``dt`` and ``a_max`` and its blocked cells lie inside this controller's
   non-free cells (``clearance <= 0``).

3. **Creep** (``creep_margin < margin``). In front of a passage that turns within less than ``margin``
   (a diagonal gap one cell wide in SLAM speckle) no speed is safe at ``margin``: the reference speed is 0
   or the filter brakes. Near rest (``|v|`` below the speed that brakes within ``margin - creep_margin``) the
   command is then that of the same controller with ``creep_margin`` as its margin, when that one moves
   (``'creep'``); both keep the filter's invariant, with the weaker margin ``creep_margin``, so the induction
   of 2. holds with it. Everywhere else the command is the same, to the bit, as without the creep.

``governor='off', safety_filter=False`` tracks ``v_max u`` unguarded (it crashes; kept to show what
the governor buys); ``'isotropic'`` without the filter reproduces the calibration prototype.

Appendix B (vanishing mix)
--------------------------
``|u(k)|^2 = |d_D + k (d_N - d_D)|^2`` is quadratic in ``k``. For unit inputs it only vanishes when
``d_N = -d_D`` and ``k = 1/2``. Where ``|u(k)| < MIN_MIX_NORM`` (0.01) the requested ``k`` is moved to
the nearest root of ``|u(k)|^2 = MIN_MIX_NORM^2`` inside [0, 1] (an exact tie, up to rounding, goes to
the smaller k, toward Dirichlet). 0.01 keeps the normalised direction's rounding error from the float32
fields below 1e-5 rad while excluding a k-interval no wider than 0.01.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace
from operator import attrgetter
from typing import NamedTuple

import numpy as np

from hnav_ros.params import check_real, check_settings, setting, setting_of
from robot_sim.collision import FACE_X, NO_HIT, PATH_GROWTH_CELLS, PATH_TOL_CELLS, CollisionGrid, finite_xy
from robot_sim.dynamics import SimParams, clip_xy, integrate_xy  # the sim's own clip and step: both agree

__all__ = [
    'GOVERNOR_MODES',
    'MIN_MIX_NORM',
    'ControlInfo',
    'ControllerParams',
    'FieldSampler',
    'MixedController',
    'mixed_direction',
]

GOVERNOR_MODES = ('streamline', 'directional', 'isotropic', 'off')
"""Allowed values of ``ControllerParams.governor``."""

MIN_MIX_NORM = 1e-2
"""Appendix B threshold: the mixed vector ``(1-k) d_D + k d_N`` is kept at least this long."""

ZERO_DIR = 1e-6
"""An interpolated direction shorter than this is noise (float32 unit vectors carry ~1e-7 error): zero."""


@dataclass(frozen=True)
class ControllerParams:
    """Settings of :class:`MixedController` (SI units).

    Each field's default and allowed values are written once, on the field (:func:`hnav_ros.params.setting`;
    ``a_max`` and ``dt`` are the simulator's own, :class:`robot_sim.dynamics.SimParams`): the mixing_policy
    node's parameter table takes them from there, so the node and this class refuse the same values.

    Parameters
    ----------
    v_max : float
        Speed cap in m/s; ``0`` (the default) means **no cap**, the paper's dynamics, where ``|a| <= a_max``
        is the only constraint.
    a_max : float
        Acceleration bound in m/s^2; must equal the simulator's.
    kp : float
        PD gain on the velocity error in 1/s: ``a = kp (v_ref - v) + a_turn`` before clipping.
    feedforward : float
        Gain of the turn feed-forward ``a_turn = feedforward min(|v_ref|, |v|) (u(x + v dt) - u(x)) / dt``:
        the acceleration that turns the velocity with the mixed field over the next step, so that the robot
        stays on the streamline in a turn instead of lagging outward until the velocity error is large
        enough (``|v|^2 kappa`` toward the turn's centre on the streamline). ``0`` is the plain PD law (the
        cruise setup).
    brake_fraction : float
        Fraction of ``a_max`` the governor plans to brake with (the rest is steering authority).
    margin : float
        Distance in metres the governor keeps from the first non-free cell (near rest, where no speed is
        safe at it, ``creep_margin``).
    creep_margin : float
        The margin, in metres, kept instead of ``margin`` where no speed is safe at ``margin`` and the robot
        is nearly at rest (``|v|`` below the speed that brakes within ``margin - creep_margin``): it then
        creeps through a passage that turns within less than ``margin`` (a diagonal gap one cell wide in
        SLAM speckle) instead of standing still. Both margins keep the safety filter's invariant. No effect
        where it is not below ``margin``.
    governor : str
        Speed envelope of the reference: ``'streamline'`` (the default: braking and cornering along the
        streamline the mixed field will take, then the directional slide at walls), ``'directional'``
        (braking distance along the straight ray ``u``), ``'isotropic'`` (along the clearance, the
        calibration prototype) or ``'off'`` (``v_max``; needs a cap).
    lat_fraction : float
        Streamline envelope: the lateral acceleration ``|v|^2 kappa`` it plans for in a turn of curvature
        ``kappa``, as a fraction of ``a_max``.
    lookahead_points : int
        Streamline envelope: most samples of the streamline integrated ahead (the step grows with the
        braking distance, never below half a cell).
    turn_brake_tries : int
        Safety filter: how many turns its ``'turn_brake'`` override tries before it brakes straight: the PD
        command's turning part, then half of it, a quarter, ... (``1``: the PD's turn only, as runs made before
        this setting did), each braking with the rest of ``a_max``, so that a robot that must brake in a
        curve keeps following it.
    safety_filter : bool
        One-step look-ahead that overrides the PD command with braking whenever straight-line braking from
        the next state could no longer stop before a non-free cell (see the module notes).
    dt : float
        Control period in seconds, over which a command is held (the look-ahead of the safety filter);
        must equal the simulator's ``dt``.

    Examples
    --------
    >>> ControllerParams(kp=2.0).kp
    2.0
    >>> ControllerParams(governor='fast')  # doctest: +ELLIPSIS
    Traceback (most recent call last):
        ...
    ValueError: ControllerParams.governor = 'fast' is out of range; allowed: one of ('streamline', ...)
    """

    v_max: float = setting(0.0, range=(0.0, 1000.0), hint=' (0 = no cap)')
    a_max: float = setting_of(SimParams, 'a_max')
    kp: float = setting(8.0, range=(1e-3, 1000.0))
    feedforward: float = setting(1.0, range=(0.0, 2.0))
    brake_fraction: float = setting(0.8, range=(0.01, 1.0))
    margin: float = setting(0.1, range=(0.0, 10.0))
    creep_margin: float = setting(0.02, range=(0.0, 10.0))
    governor: str = setting('streamline', choices=GOVERNOR_MODES)
    safety_filter: bool = setting(True)
    turn_brake_tries: int = setting(3, range=(1, 16))
    dt: float = setting_of(SimParams, 'dt')
    lat_fraction: float = setting(0.8, range=(0.01, 1.0))
    lookahead_points: int = setting(40, range=(4, 1000))

    def __post_init__(self):
        check_settings(self)
        if self.governor == 'off' and self.v_max == 0:
            raise ValueError("ControllerParams.governor = 'off' needs a speed cap; allowed: v_max > 0 with it")

    @classmethod
    def from_mapping(cls, values) -> 'ControllerParams':
        """The controller's settings out of a parameter mapping (the policy node's, or an environment's):
        every field of this class present in ``values``, the defaults for the rest."""
        from dataclasses import fields as _fields
        # ROS hands a double parameter written as 1 over as an int: make floats floats (the checks refuse
        # a bool or a str in a numeric field with their own message)
        return cls(**{f.name: float(values[f.name]) if f.type == 'float' and _is_number(values[f.name])
                      else values[f.name] for f in _fields(cls) if f.name in values})

    @property
    def speed_cap(self) -> float:
        """The cap in m/s: ``v_max``, or infinity where ``v_max == 0`` (no cap)."""
        return speed_cap(self.v_max)


def speed_cap(v_max: float) -> float:
    """The speed cap a ``v_max`` parameter stands for: ``v_max``, or infinity for 0 (no cap).

    >>> speed_cap(0.0), speed_cap(2.5)
    (inf, 2.5)
    """
    return math.inf if v_max == 0 else float(v_max)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


class ControlInfo(NamedTuple):
    """What :meth:`MixedController.command` decided, besides the acceleration."""

    k_used: float
    """The mixing coefficient after Appendix B (equals the requested k unless the mix vanished)."""
    v_ref: np.ndarray
    """Reference velocity (m/s), shape (2,): ``s * u``, or the along-the-wall reference of the envelope."""
    speed_limit: float
    """Reference speed ``|v_ref|`` (m/s): ``v_max`` cut by the governor; 0 where the direction is zero."""
    mode: str
    """``'track'`` (PD command), ``'turn_brake'`` or ``'brake'`` (the safety filter overrode it), ``'creep'``
    (the PD command under ``creep_margin``: no speed was safe at ``margin``, near rest)."""


def _check_k(k):
    if type(k) is float and 0.0 <= k <= 1.0:        # the usual case, quickly
        return k
    if isinstance(k, bool) or not isinstance(k, numbers.Real) or not (0.0 <= k <= 1.0):
        raise ValueError(f'mixing coefficient k = {k!r} is out of range; allowed: 0 <= k <= 1')
    return float(k)


class FieldSampler:
    """Bilinear sampling of the two unit direction grids and the clearance grid.

    Parameters
    ----------
    dir_d, dir_n : array_like, float32 (rows, cols, 2)
        Unit descent directions of the Dirichlet and Neumann potentials (zero outside free space and in
        the goal), ``[..., 0] = x``, ``[..., 1] = y``. Stored as float32 copies (the canonical
        representation); arithmetic is float64.
    clearance : array_like, float32 (rows, cols)
        Metres from each cell centre to the nearest c-space obstacle; free space is ``clearance > 0``.
    resolution : float
        Cell side in metres.
    origin : (float, float)
        World (x, y) of the lower-left corner of cell (0, 0).

    Examples
    --------
    >>> import numpy as np
    >>> d = np.zeros((2, 2, 2), np.float32); d[..., 0] = 1.0
    >>> s = FieldSampler(d, -d, np.ones((2, 2), np.float32), 1.0, (0.0, 0.0))
    >>> [a.tolist() for a in s.sample([1.0, 1.0])[:2]], float(s.sample([1.0, 1.0])[2])
    ([[1.0, 0.0], [-1.0, 0.0]], 1.0)
    """

    def __init__(self, dir_d, dir_n, clearance, resolution, origin):
        dd = np.array(dir_d, dtype=np.float32, copy=True)
        dn = np.array(dir_n, dtype=np.float32, copy=True)
        cl = np.array(clearance, dtype=np.float32, copy=True)
        if cl.ndim != 2 or cl.size == 0:
            raise ValueError(f'clearance must be a non-empty (rows, cols) array, got shape {cl.shape}')
        want = cl.shape + (2,)
        for name, arr in (('dir_d', dd), ('dir_n', dn)):
            if arr.shape != want:
                raise ValueError(f'{name} must have shape {want} to match clearance, got {arr.shape}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} contains NaN or infinity')
        if not np.all(np.isfinite(cl)):
            raise ValueError('clearance contains NaN or infinity')
        check_real('FieldSampler', 'resolution', resolution, lambda v: v > 0, 'resolution > 0')
        ox, oy = finite_xy(origin, 'origin')
        for arr in (dd, dn, cl):
            arr.setflags(write=False)
        self._dd, self._dn, self._cl = dd, dn, cl
        self._free = cl > 0
        self._free.setflags(write=False)
        self._rows, self._cols = cl.shape
        # cells (r, c) whose 2 x 2 block (r..r+1, c..c+1) is all free: _sample_xy's branch-free path
        blk = np.zeros(cl.shape, np.uint8)
        f = self._free
        blk[:-1, :-1] = f[:-1, :-1] & f[:-1, 1:] & f[1:, :-1] & f[1:, 1:]
        self._blk = blk
        # the goal cells: free, and zero in both direction grids (compute_fields zeroes exactly those)
        # (both components compared: ndarray.any over a last axis of length 2 takes ten times as long)
        self._goal = self._free & (dd[..., 0] == 0) & (dd[..., 1] == 0) & (dn[..., 0] == 0) & (dn[..., 1] == 0)
        self._goal.setflags(write=False)
        self._res = float(resolution)
        self._inv_res = 1.0 / self._res
        self._ox, self._oy = ox, oy
        self._grid = CollisionGrid(~self._free, self._res, (ox, oy))
        self._make_views()

    _VIEWS = ('_cl_m', '_dd_m', '_dn_m', '_free_m', '_blk_m', '_goal_m')

    def _make_views(self):
        # flat, zero-copy views for the per-step scalar reads (a memoryview index is a few times cheaper
        # than ndarray.item and returns the same Python float)
        self._cl_m = memoryview(self._cl.reshape(-1))
        self._dd_m = memoryview(self._dd.reshape(-1))
        self._dn_m = memoryview(self._dn.reshape(-1))
        self._free_m = memoryview(self._free.reshape(-1).view(np.uint8))
        self._blk_m = memoryview(self._blk.reshape(-1))
        self._goal_m = memoryview(self._goal.reshape(-1).view(np.uint8))

    def __getstate__(self):   # memoryviews neither pickle nor copy: rebuilt from the arrays
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._make_views()

    # read-only views; the map frame is the collision grid's
    free = property(attrgetter('_free'), doc='Read-only bool (rows, cols): ``clearance > 0``.')
    collision_grid = property(attrgetter('_grid'), doc=':class:`robot_sim.collision.CollisionGrid` of the '
                              'non-free cells: the geometry of the governor and the safety filter.')
    resolution = property(lambda self: self._grid.resolution, doc='Cell side (m).')
    origin = property(lambda self: self._grid.origin, doc='Map-frame (x, y) (m) of the corner of cell (0, 0).')

    def sample(self, pos):
        """Directions and clearance at ``pos``.

        Bilinear interpolation over the four cell centres around ``pos``, using only the free ones
        (weights renormalised over them; if their weights sum to zero -- ``pos`` exactly on a non-free
        cell centre -- the free ones are averaged equally). Directions are renormalised to unit length,
        or zero when the interpolated vector is shorter than ``ZERO_DIR``.

        Returns
        -------
        (d_d, d_n, clearance) : (ndarray (2,), ndarray (2,), float)
            Zeros and 0.0 if none of the four cells is free (or ``pos`` is far off the map).
        """
        x, y = finite_xy(pos, 'pos')
        ddx, ddy, dnx, dny, clr = self._sample_xy(x, y)
        return np.array([ddx, ddy]), np.array([dnx, dny]), clr

    def _sample_xy(self, x, y):
        gx = (x - self._ox) * self._inv_res - 0.5
        gy = (y - self._oy) * self._inv_res - 0.5
        c0 = math.floor(gx)
        r0 = math.floor(gy)
        fx = gx - c0
        fy = gy - r0
        rows, cols = self._rows, self._cols
        cl, dd, dn = self._cl_m, self._dd_m, self._dn_m
        inv = 0.0                      # 1 / (sum of the weights), set by whichever path sums them
        if 0 <= r0 < rows and 0 <= c0 < cols and self._blk_m[r0 * cols + c0]:
            # all four cells free (most samples): the loop below with its branches unrolled, the same
            # operations in the same order, so the same bits (the sums start from 0.0 there too);
            # MixedController._streamline_speed writes this path out once more in its look-ahead, without
            # the clearance: change both (test_streamline_envelope_loop_gives_the_bits_of_the_plain_loop)
            gx = 1.0 - fx
            gy = 1.0 - fy
            w0 = gx * gy
            w1 = fx * gy
            w2 = gx * fy
            w3 = fx * fy
            i = r0 * cols + c0
            j = i + cols
            i2 = i + i
            j2 = j + j
            sw = 0.0 + w0 + w1 + w2 + w3
            a0 = 0.0 + w0 * dd[i2] + w1 * dd[i2 + 2] + w2 * dd[j2] + w3 * dd[j2 + 2]
            a1 = 0.0 + w0 * dd[i2 + 1] + w1 * dd[i2 + 3] + w2 * dd[j2 + 1] + w3 * dd[j2 + 3]
            a2 = 0.0 + w0 * dn[i2] + w1 * dn[i2 + 2] + w2 * dn[j2] + w3 * dn[j2 + 2]
            a3 = 0.0 + w0 * dn[i2 + 1] + w1 * dn[i2 + 3] + w2 * dn[j2 + 1] + w3 * dn[j2 + 3]
            a4 = 0.0 + w0 * cl[i] + w1 * cl[i + 1] + w2 * cl[j] + w3 * cl[j + 1]
            if sw > 1e-12:
                inv = 1.0 / sw
        if inv == 0.0:                 # the general loop: some cell not free, or off the map
            sw = 0.0
            nfree = 0
            a0 = a1 = a2 = a3 = a4 = 0.0   # weighted sums: ddx, ddy, dnx, dny, clearance
            e0 = e1 = e2 = e3 = e4 = 0.0   # unweighted sums (fallback when every free weight is zero)
            for r, c, w in ((r0, c0, (1.0 - fx) * (1.0 - fy)), (r0, c0 + 1, fx * (1.0 - fy)),
                            (r0 + 1, c0, (1.0 - fx) * fy), (r0 + 1, c0 + 1, fx * fy)):
                if 0 <= r < rows and 0 <= c < cols:
                    i = r * cols + c
                    k = cl[i]
                    if k > 0.0:
                        i += i
                        v0 = dd[i]
                        v1 = dd[i + 1]
                        v2 = dn[i]
                        v3 = dn[i + 1]
                        nfree += 1
                        sw += w
                        a0 += w * v0
                        a1 += w * v1
                        a2 += w * v2
                        a3 += w * v3
                        a4 += w * k
                        e0 += v0
                        e1 += v1
                        e2 += v2
                        e3 += v3
                        e4 += k
            if nfree == 0:
                return 0.0, 0.0, 0.0, 0.0, 0.0
            if sw > 1e-12:
                inv = 1.0 / sw
            else:
                a0, a1, a2, a3, a4 = e0, e1, e2, e3, e4
                inv = 1.0 / nfree
        clr = a4 * inv
        nd = math.hypot(a0, a1)   # the common factor inv does not change the direction
        nn = math.hypot(a2, a3)
        if nd * inv > ZERO_DIR:
            ddx, ddy = a0 / nd, a1 / nd
        else:
            ddx = ddy = 0.0
        if nn * inv > ZERO_DIR:
            dnx, dny = a2 / nn, a3 / nn
        else:
            dnx = dny = 0.0
        return ddx, ddy, dnx, dny, clr

    def _in_goal_xy(self, x, y):
        """Does (x, y) lie in a goal cell (free, both directions zero)?"""
        c = math.floor((x - self._ox) * self._inv_res)
        r = math.floor((y - self._oy) * self._inv_res)
        return 0 <= r < self._rows and 0 <= c < self._cols and self._goal_m[r * self._cols + c] != 0

    def _is_free_xy(self, x, y):
        c = math.floor((x - self._ox) * self._inv_res)
        r = math.floor((y - self._oy) * self._inv_res)
        return 0 <= r < self._rows and 0 <= c < self._cols and self._free_m[r * self._cols + c] != 0

    def _slide_step(self, x, y, dx, dy, h):
        """One streamline step of ``h`` metres along the unit (dx, dy): the point it lands on if that is
        free, else the step along the x or the y part alone (sliding along the face it would cross, as the
        directional reference does), else None."""
        nx, ny = x + h * dx, y + h * dy
        if self._is_free_xy(nx, ny):
            return nx, ny
        for sx, sy in ((dx, 0.0), (0.0, dy)):
            ln = abs(sx + sy)
            if ln < 1e-9:
                continue
            tx, ty = x + h * sx / ln, y + h * sy / ln
            if self._is_free_xy(tx, ty):
                return tx, ty
        return None

    def ray_clearance(self, pos, direction, max_dist):
        """Free distance (m) from ``pos`` along ``direction`` to the first non-free cell, ``<= max_dist``.

        Exact grid traversal (closed cells, see ``robot_sim.collision``); 0 if ``pos`` is not free; cells
        off the map count as non-free. ``direction`` must be non-zero (it is normalised).

        Examples
        --------
        >>> import numpy as np
        >>> cl = np.ones((1, 5), np.float32); cl[0, 4] = 0.0
        >>> z = np.zeros((1, 5, 2), np.float32)
        >>> round(FieldSampler(z, z, cl, 1.0, (0.0, 0.0)).ray_clearance([0.5, 0.5], [1.0, 0.0], 10.0), 6)
        3.5
        """
        return self._grid.ray_distance(pos, direction, max_dist)


def _mix_xy(ddx, ddy, dnx, dny, k, tau):
    """Appendix B mix of two 2-vectors; returns (ux, uy, k_used) with u unit (or zero)."""
    if ddx == 0.0 and ddy == 0.0 and dnx == 0.0 and dny == 0.0:
        return 0.0, 0.0, k
    wx = dnx - ddx
    wy = dny - ddy
    ux = ddx + k * wx
    uy = ddy + k * wy
    n = math.hypot(ux, uy)
    if n < tau:
        # |u(k)|^2 - tau^2 = A k^2 + B k + C < 0 here, with A > 0: k lies between the two roots.
        A = wx * wx + wy * wy
        B = 2.0 * (ddx * wx + ddy * wy)
        C = ddx * ddx + ddy * ddy - tau * tau
        disc = max(B * B - 4.0 * A * C, 0.0)
        q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
        roots = sorted(((q / A) if A > 0.0 else math.inf, (C / q) if q != 0.0 else math.inf))
        lo, hi = roots
        best = None
        for cand in (lo, hi):   # nearest root inside [0, 1]; ties keep the smaller one
            if 0.0 <= cand <= 1.0 and (best is None or abs(cand - k) < abs(best - k)):
                best = cand
        if best is None:        # the whole of [0, 1] is too short: take the longer end
            best = 0.0 if ddx * ddx + ddy * ddy >= dnx * dnx + dny * dny else 1.0
        k = best
        ux = ddx + k * wx
        uy = ddy + k * wy
        n = math.hypot(ux, uy)
        if n == 0.0:
            return 0.0, 0.0, k
    return ux / n, uy / n, k


def mixed_direction(d_d, d_n, k, min_norm=MIN_MIX_NORM):
    """Unit mix ``u = (1-k) d_d + k d_n`` with the Appendix B fix for a vanishing mix.

    Parameters
    ----------
    d_d, d_n : array_like, shape (2,)
        Dirichlet and Neumann directions (unit, or zero inside the goal / off free space).
    k : float
        Requested mixing coefficient, ``0 <= k <= 1`` (0 = pure Dirichlet, 1 = pure Neumann).
    min_norm : float, optional
        Shortest acceptable ``|(1-k) d_d + k d_n|`` before normalising (``MIN_MIX_NORM``).

    Returns
    -------
    (u, k_used) : (ndarray (2,), float)
        ``u`` unit, or zero if both inputs are zero. ``k_used == k`` unless the mix was shorter than
        ``min_norm``; then it is the nearest k in [0, 1] where the length equals ``min_norm`` (closed form:
        the length squared is quadratic in k), ties toward the smaller k.

    Examples
    --------
    >>> u, k = mixed_direction([1.0, 0.0], [-1.0, 0.0], 0.5)
    >>> u.tolist(), round(k, 6)
    ([1.0, 0.0], 0.495)
    >>> mixed_direction([1.0, 0.0], [0.0, 1.0], 1.0)[0].tolist()
    [0.0, 1.0]
    """
    ddx, ddy = finite_xy(d_d, 'd_d')
    dnx, dny = finite_xy(d_n, 'd_n')
    k = _check_k(k)
    if isinstance(min_norm, bool) or not isinstance(min_norm, numbers.Real) or not (0 < min_norm < 1):
        raise ValueError(f'min_norm = {min_norm!r} is out of range; allowed: 0 < min_norm < 1')
    ux, uy, k_used = _mix_xy(ddx, ddy, dnx, dny, k, float(min_norm))
    return np.array([ux, uy]), k_used


class MixedController:
    """PD tracking of the mixed harmonic direction with a braking governor (see the module notes).

    Parameters
    ----------
    sampler : FieldSampler
    params : ControllerParams, optional

    Examples
    --------
    >>> import numpy as np
    >>> d = np.zeros((3, 20, 2), np.float32); d[..., 0] = 1.0
    >>> cl = np.ones((3, 20), np.float32)
    >>> ctl = MixedController(FieldSampler(d, d, cl, 0.2, (0.0, 0.0)), ControllerParams())
    >>> acc, info = ctl.command([0.5, 0.3], [0.0, 0.0], 0.3)
    >>> acc.round(12).tolist(), info.mode   # no cap: the reference leads |v| by a_max (1/kp + 2 dt)
    ([1.0, 0.0], 'track')
    >>> round(info.speed_limit, 6)
    0.325
    """

    def __init__(self, sampler, params=None):
        if not isinstance(sampler, FieldSampler):
            raise ValueError(f'sampler must be a FieldSampler, got {type(sampler).__name__}')
        self._sampler = sampler
        self._params = ControllerParams() if params is None else params
        if not isinstance(self._params, ControllerParams):
            raise ValueError(f'params must be a ControllerParams, got {type(self._params).__name__}')
        p = self._params
        self._bfa2 = 2.0 * p.brake_fraction * p.a_max
        # Look-ahead reserve: the extra distance of the last, partial braking step, plus a hair.
        self._reserve = p.a_max * p.dt * p.dt / 8.0 + 2.0 * PATH_TOL_CELLS * sampler.resolution
        self._cap = p.speed_cap
        self._diag = math.hypot(sampler._rows, sampler._cols) * sampler.resolution + 1.0
        self._alat = p.lat_fraction * p.a_max
        # the PD saturates (|kp (s u - v)| >= a_max along v) once the reference is this much above |v|:
        # the streamline envelope need not look further ahead than the braking distance of |v| + probe
        self._probe = p.a_max * (1.0 / p.kp + 2.0 * p.dt)
        # where no speed is safe at `margin` near rest: the same controller with the creep margin
        self._creep = None
        if p.creep_margin < p.margin and p.governor != 'off':
            self._creep = MixedController(sampler, replace(p, margin=p.creep_margin))
            self._creep_speed = math.sqrt(self._bfa2 * (p.margin - p.creep_margin))

    params = property(attrgetter('_params'), doc='The :class:`ControllerParams`.')
    sampler = property(attrgetter('_sampler'), doc='The :class:`FieldSampler`.')

    def command(self, pos, vel, k):
        """Acceleration for the state (``pos``, ``vel``) under mixing coefficient ``k``.

        Parameters
        ----------
        pos, vel : array_like, shape (2,)
            Position (m) and velocity (m/s), finite.
        k : float
            Mixing coefficient in [0, 1].

        Returns
        -------
        (acc, info) : (ndarray (2,), ControlInfo)
            ``|acc| <= a_max`` always.
        """
        px, py = finite_xy(pos, 'pos')
        vx, vy = finite_xy(vel, 'vel')
        k = _check_k(k)
        p = self._params
        smp = self._sampler
        ddx, ddy, dnx, dny, clr = smp._sample_xy(px, py)
        ux, uy, k_used = _mix_xy(ddx, ddy, dnx, dny, k, MIN_MIX_NORM)
        mode = p.governor
        if ux == 0.0 and uy == 0.0:
            rx = ry = s = 0.0
        elif mode == 'streamline':
            sp = math.hypot(vx, vy)
            # A command is held for dt: both envelopes plan to reach each limit one step of travel early.
            lead = sp * p.dt
            cap = self._streamline_speed(px, py, ux, uy, k_used, sp, lead)
            rx, ry, s = self._directional_ref(px, py, ux, uy, cap, self._reserve + lead)
        elif mode == 'directional':
            rx, ry, s = self._directional_ref(px, py, ux, uy, self._cap)
        else:
            if mode == 'isotropic':
                s = min(self._cap, math.sqrt(self._bfa2 * max(clr - p.margin, 0.0)))
            else:
                s = p.v_max
            rx = s * ux
            ry = s * uy
        ax = p.kp * (rx - vx)
        ay = p.kp * (ry - vy)
        if p.feedforward != 0.0 and s > 0.0:
            fx, fy = self._turn_feedforward(px, py, vx, vy, ux, uy, k_used, s)
            ax += fx
            ay += fy
        ax, ay = clip_xy(ax, ay, p.a_max)
        action = 'track'
        if p.safety_filter and not self._safe(px, py, vx, vy, ax, ay):
            ax, ay, action = self._override(px, py, vx, vy, ax, ay)
        # no safe progress at `margin` (no reference speed, or the filter brakes) near rest: creep
        if (s == 0.0 or action == 'brake') and self._creep is not None and (ux != 0.0 or uy != 0.0) \
                and math.hypot(vx, vy) <= self._creep_speed:
            acc, info = self._creep.command((px, py), (vx, vy), k)
            if info.speed_limit > 0.0 and info.mode != 'brake':     # else it stands, as at `margin`
                return acc, info._replace(mode='creep') if info.mode == 'track' else info
        return np.array([ax, ay]), ControlInfo(k_used, np.array([rx, ry]), s, action)

    def _turn_feedforward(self, px, py, vx, vy, ux, uy, k, s):
        """``feedforward min(s, |v|) (u(x + v dt) - u(x)) / dt``: the change of the mixed direction (k held)
        over the next step's travel, as the acceleration that turns the velocity with it; zero where that
        point is not free or has no direction."""
        p = self._params
        smp = self._sampler
        dt = p.dt
        qx = px + vx * dt
        qy = py + vy * dt
        if not smp._is_free_xy(qx, qy):
            return 0.0, 0.0
        ddx, ddy, dnx, dny, _ = smp._sample_xy(qx, qy)
        wx, wy, _ = _mix_xy(ddx, ddy, dnx, dny, k, MIN_MIX_NORM)
        if wx == 0.0 and wy == 0.0:
            return 0.0, 0.0
        g = p.feedforward * min(s, math.hypot(vx, vy)) / dt
        return g * (wx - ux), g * (wy - uy)

    def _streamline_speed(self, px, py, ux, uy, k, speed, lead):
        """Braking and cornering envelope along the streamline of the mixed field (k held) from (px, py).

        The streamline is integrated ahead (Euler, step ``h``) and the reference speed is the largest
        ``s`` from which braking at ``bf a_max`` meets every speed limit ahead of it:
        ``s^2 <= v_lim(sigma)^2 + 2 bf a_max sigma`` for every arc length ``sigma``, with
        ``v_lim^2 = lat_fraction a_max / kappa`` at a turn of curvature ``kappa`` (the turning angle between
        two steps over ``h``), ``v_lim = 0`` at ``margin`` before a non-free cell the streamline would
        enter and cannot slide past (it slides along the face, as the reference does), and no limit
        from the first goal cell on (free, both directions zero: the trial ends there, so a turn the
        field makes inside or beyond the goal does not slow the approach; the safety filter still keeps
        every wall behind the goal within braking reach). The look-ahead ends where no limit further on
        can bind (``2 bf a_max sigma >= s^2``), at most ``lookahead_points`` steps ahead, and it never
        looks beyond the braking distance of ``min(cap, |v| + probe)``: a reference that far above the
        current speed saturates the PD anyway. Every limit is planned ``lead`` metres early (the travel of
        one held command).
        """
        p = self._params
        smp = self._sampler
        res = smp._res
        bfa2 = self._bfa2
        alat = self._alat
        margin = p.margin + lead
        s_hi = min(self._cap, speed + self._probe)
        s2 = s_hi * s_hi
        reach = s2 / bfa2 + margin + res
        n = p.lookahead_points
        h = max(0.5 * res, reach / n)
        x, y, dx, dy = px, py, ux, uy
        sigma = 0.0
        step = smp._slide_step
        sample = smp._sample_xy
        # the usual case of smp._slide_step, smp._in_goal_xy and _mix_xy written out in the loop (the
        # same operations, so the same bits; a call costs as much as its arithmetic here): the step lands
        # on a free point, and the mix is long enough
        ox, oy, inv, rows, cols = smp._ox, smp._oy, smp._inv_res, smp._rows, smp._cols
        free_m, goal_m, blk_m, dd, dn = smp._free_m, smp._goal_m, smp._blk_m, smp._dd_m, smp._dn_m
        floor, hypot, acos = math.floor, math.hypot, math.acos
        for _ in range(n):
            nx_ = x + h * dx
            ny_ = y + h * dy
            tx = (nx_ - ox) * inv               # the point in cells: its cell, and below its sample
            ty = (ny_ - oy) * inv
            c = floor(tx)
            r = floor(ty)
            if 0 <= r < rows and 0 <= c < cols and free_m[r * cols + c] != 0:
                if goal_m[r * cols + c] != 0:  # the trial ends in the goal: no limit from there on
                    break
            else:
                nxt = step(x, y, dx, dy, h)
                if nxt is None:                 # a wall it cannot slide along: stop before it
                    return math.sqrt(min(s2, bfa2 * max(sigma - margin, 0.0)))
                nx_, ny_ = nxt
                if smp._in_goal_xy(nx_, ny_):
                    break
                tx = (nx_ - ox) * inv
                ty = (ny_ - oy) * inv
            sigma += h
            # smp._sample_xy's path for a 2 x 2 block of free cells, written out too (the same operations
            # in the same order; the clearance, unused here, left out); any other point through the call
            gx = tx - 0.5
            gy = ty - 0.5
            c0 = floor(gx)
            r0 = floor(gy)
            i = r0 * cols + c0
            if 0 <= r0 < rows and 0 <= c0 < cols and blk_m[i]:
                fx = gx - c0
                fy = gy - r0
                gx = 1.0 - fx
                gy = 1.0 - fy
                w0 = gx * gy
                w1 = fx * gy
                w2 = gx * fy
                w3 = fx * fy
                sw = 0.0 + w0 + w1 + w2 + w3
            else:
                sw = 0.0
            if sw > 1e-12:
                iw = 1.0 / sw
                j = i + cols
                i2 = i + i
                j2 = j + j
                a0 = 0.0 + w0 * dd[i2] + w1 * dd[i2 + 2] + w2 * dd[j2] + w3 * dd[j2 + 2]
                a1 = 0.0 + w0 * dd[i2 + 1] + w1 * dd[i2 + 3] + w2 * dd[j2 + 1] + w3 * dd[j2 + 3]
                a2 = 0.0 + w0 * dn[i2] + w1 * dn[i2 + 2] + w2 * dn[j2] + w3 * dn[j2 + 2]
                a3 = 0.0 + w0 * dn[i2 + 1] + w1 * dn[i2 + 3] + w2 * dn[j2 + 1] + w3 * dn[j2 + 3]
                nd = hypot(a0, a1)
                nn = hypot(a2, a3)
                if nd * iw > ZERO_DIR:
                    ddx, ddy = a0 / nd, a1 / nd
                else:
                    ddx = ddy = 0.0
                if nn * iw > ZERO_DIR:
                    dnx, dny = a2 / nn, a3 / nn
                else:
                    dnx = dny = 0.0
            else:
                ddx, ddy, dnx, dny, _ = sample(nx_, ny_)
            if ddx == 0.0 and ddy == 0.0 and dnx == 0.0 and dny == 0.0:
                break                           # a free point with no direction (a goal cell's corner)
            ex = ddx + k * (dnx - ddx)
            ey = ddy + k * (dny - ddy)
            norm = hypot(ex, ey)
            if norm < MIN_MIX_NORM:             # the Appendix B fix of a vanishing mix
                ex, ey, _k = _mix_xy(ddx, ddy, dnx, dny, k, MIN_MIX_NORM)
                if ex == 0.0 and ey == 0.0:
                    break
            else:
                ex = ex / norm
                ey = ey / norm
            cosang = dx * ex + dy * ey
            if cosang < 1.0:
                # max(c, -1.0) and max(t, 0.0) written as the comparisons max makes (NaN and -0.0 alike)
                ang = acos(-1.0 if cosang < -1.0 else cosang)
                if ang > 1e-6:
                    # the turn happens over the step just taken: its limit holds from sigma - h on
                    back = sigma - h - lead
                    lim2 = alat * h / ang + bfa2 * (0.0 if back < 0.0 else back)
                    if lim2 < s2:
                        s2 = lim2
            if bfa2 * (sigma - lead) >= s2:
                break
            x, y, dx, dy = nx_, ny_, ex, ey
        return math.sqrt(s2)

    def _directional_ref(self, px, py, ux, uy, cap, slack=0.0):
        """Reference velocity of the directional envelope under the speed ``cap``: (rx, ry, |v_ref|);
        it brakes to stop ``margin + slack`` before the wall."""
        p = self._params
        grid = self._sampler._grid
        margin = p.margin + slack
        reach = min(cap * cap / self._bfa2 + margin, self._diag)   # no ray on the map is longer
        dist, face = grid.ray_hit_xy(px, py, ux, uy, reach)
        if face == NO_HIT:                 # nothing within braking range along u
            return cap * ux, cap * uy, cap
        s_u = min(cap, math.sqrt(self._bfa2 * max(dist - margin, 0.0)))
        # Slide candidate: split u at the (axis-aligned) face it hits first into the approach part
        # (normal to the face) and the part along the face; brake only the approach.
        if face == FACE_X:
            un, tx, ty = ux, 0.0, uy
        else:
            un, tx, ty = uy, ux, 0.0
        c = abs(un)
        lt = abs(tx + ty)
        if lt < 1e-9 or s_u >= cap:
            return s_u * ux, s_u * uy, s_u
        vn = min(cap * c, math.sqrt(self._bfa2 * max(dist * c - margin, 0.0)))
        dist_t = grid.ray_distance_xy(px, py, tx / lt, ty / lt, reach)
        vt = min(cap * lt, math.sqrt(self._bfa2 * max(dist_t - margin, 0.0)))
        if vt * lt + vn * c <= s_u:        # progress along u: sliding does not help
            return s_u * ux, s_u * uy, s_u
        if face == FACE_X:
            rx, ry = math.copysign(vn, un), math.copysign(vt, ty)
        else:
            rx, ry = math.copysign(vt, tx), math.copysign(vn, un)
        return rx, ry, math.hypot(rx, ry)

    # ------------------------------------------------------------------ safety filter
    def _safe(self, px, py, vx, vy, ax, ay):
        """Is the swept step free and straight-line braking from the predicted state still safe?"""
        p = self._params
        dt = p.dt
        grid = self._sampler._grid
        qx, qy, wx, wy = integrate_xy(px, py, vx, vy, ax, ay, dt)
        if grid.path_hits_xy(px, py, vx, vy, ax, ay, dt, qx, qy):
            return False
        sp = math.hypot(wx, wy)
        if sp == 0.0:
            return True
        need = sp * sp / self._bfa2 + p.margin + self._reserve
        # cells grown exactly as the simulator's swept test grows them: a lateral near-miss of a corner
        # by less than its tolerance counts as contact there, so it must here too
        dist = grid.ray_distance_xy(qx, qy, wx / sp, wy / sp, need + 0.5 * grid.resolution, PATH_GROWTH_CELLS)
        return dist > need

    def _override(self, px, py, vx, vy, ax, ay):
        p = self._params
        sp = math.hypot(vx, vy)
        if sp == 0.0:
            return 0.0, 0.0, 'brake'
        ex = vx / sp
        ey = vy / sp
        stop = min(p.a_max, sp / p.dt)   # never reverse within the step
        along = ax * ex + ay * ey
        lx = ax - along * ex           # turning (perpendicular) part of the PD command
        ly = ay - along * ey
        lat = math.hypot(lx, ly)
        if lat > 0.0:
            # keep turning as the PD asks, braking with the rest of a_max; if that is not safe, half and a
            # quarter of the turn (more braking), so that a robot braking in a curve keeps following it
            share = 1.0
            for _ in range(p.turn_brake_tries):
                tl = lat * share
                brake = min(math.sqrt(max(p.a_max * p.a_max - tl * tl, 0.0)), stop)
                tx, ty = clip_xy(lx * share - brake * ex, ly * share - brake * ey, p.a_max)
                if self._safe(px, py, vx, vy, tx, ty):
                    return tx, ty, 'turn_brake'
                share *= 0.5
        bx, by = clip_xy(-stop * ex, -stop * ey, p.a_max)
        return bx, by, 'brake'


