"""Unit-mass point robot with bounded acceleration and exact swept collision (ROS-free core).

The robot is a point in configuration space: ``x' = v``, ``v' = a``, ``|a| <= a_max``. The map given to
this module is already inflated by the robot radius, so a *crash* is any part of the swept path touching a
blocked cell. The acceleration is held constant over a step, so one step of the motion is an exact
parabola; it is integrated in closed form, never with Euler.

The swept test of a step is :meth:`robot_sim.collision.CollisionGrid.path_hits` (closed cells, the
grid conventions and the tolerances are in :mod:`robot_sim.collision`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import attrgetter

import numpy as np

from hnav_ros.params import check_real, check_settings, setting

from .collision import CollisionGrid, as_vec2, finite_xy, parabola_bbox, parabola_chords

__all__ = [
    'SimParams',
    'StepResult',
    'PointMassSim',
    'clip_accel',
    'clip_xy',
    'integrate',
    'integrate_xy',
    'max_start_speed',
]

EVENTS = (None, 'goal', 'crash', 'timeout')
"""The values of ``StepResult.event``."""


@dataclass(frozen=True)
class SimParams:
    """Simulator settings (all SI units).

    Each field's default and allowed values are written once, on the field (:func:`hnav_ros.params.setting`):
    the robot_sim node's parameter table takes them from there (``ParamSpec.of``), so a value the node
    refuses is refused here too, with the same bounds.

    Parameters
    ----------
    dt : float
        Integration step in seconds; the command is held constant over it.
    a_max : float
        Largest acceleration norm in m/s^2; commands are norm-clipped to it.
    v_max_start : float
        Upper bound on the speed of random start states in m/s (the trainer also keeps starts inside the
        braking envelope, see :func:`max_start_speed`); not used by the integrator, not a node parameter.
    robot_radius : float
        Robot radius in metres. The sim itself works on the already inflated grid; this is the radius the
        caller inflated with, kept here so one parameter set describes the robot.
    goal_radius : float
        Radius in metres of the goal disc around ``goal_xy``; the episode ends when the swept path enters
        it.
    max_steps : int
        Steps after which the episode ends with ``'timeout'``.

    Examples
    --------
    >>> SimParams(dt=0.05).dt
    0.05
    >>> SimParams(dt=0.0)
    Traceback (most recent call last):
        ...
    ValueError: SimParams.dt = 0.0 is out of range; allowed: 0.0001 <= dt <= 1.0
    """

    dt: float = setting(0.1, range=(1e-4, 1.0))
    a_max: float = setting(1.0, range=(1e-3, 100.0))
    v_max_start: float = setting(1.0, range=(0.0, math.inf))
    robot_radius: float = setting(0.2, range=(0.0, 10.0))
    goal_radius: float = setting(0.4, range=(0.01, 100.0))
    max_steps: int = setting(1500, range=(1, 10_000_000))

    def __post_init__(self):
        check_settings(self)


_CLIP_SHRINK = 1.0 - 2.0 ** -50


def clip_xy(ax, ay, a_max):
    """:func:`clip_accel` on floats, with no checks: ``(ax, ay)`` (m/s^2) norm-clipped to ``a_max`` > 0.

    The simulator clips every command with it and the controller clips its own with it too, so both
    sides agree to the bit; the result's norm never exceeds ``a_max``, not even by one ulp.
    """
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
    check_real('clip_accel', 'a_max', a_max, lambda v: v > 0, 'a_max > 0')
    ax, ay = clip_xy(*_command_xy(a), float(a_max))
    return np.array([ax, ay], dtype=np.float64)


def _command_xy(acc):
    """A commanded acceleration as two finite floats; NaN or infinity is a bug upstream and refused."""
    a = as_vec2(acc, 'acceleration')
    ax = float(a[0])
    ay = float(a[1])
    if not (math.isfinite(ax) and math.isfinite(ay)):
        raise ValueError(f'acceleration {[ax, ay]} is not finite (NaN/inf commands are refused)')
    return ax, ay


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
    px, py = as_vec2(pos, 'pos')
    vx, vy = as_vec2(vel, 'vel')
    ax, ay = as_vec2(acc, 'acc')
    qx, qy, wx, wy = integrate_xy(float(px), float(py), float(vx), float(vy), float(ax), float(ay), float(dt))
    return np.array([qx, qy]), np.array([wx, wy])


def integrate_xy(px, py, vx, vy, ax, ay, dt):
    """:func:`integrate` on floats: the position (m) and velocity (m/s) ``(qx, qy, wx, wy)`` after ``dt``
    seconds of the acceleration ``(ax, ay)`` from ``(px, py)`` at ``(vx, vy)``.

    The one formula of a step: the simulator advances its state with it and the controller's safety
    filter predicts the next state with it, so the prediction is the state the sim will be in.
    """
    h = 0.5 * dt * dt
    return px + vx * dt + ax * h, py + vy * dt + ay * h, vx + ax * dt, vy + ay * dt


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
    check_real('max_start_speed', 'a_max', a_max, lambda v: v > 0, 'a_max > 0')
    check_real('max_start_speed', 'brake_fraction', brake_fraction, lambda v: 0 < v <= 1,
                '0 < brake_fraction <= 1')
    check_real('max_start_speed', 'clearance_m', clearance_m, lambda v: True, 'a finite number')
    return math.sqrt(2.0 * brake_fraction * a_max * max(float(clearance_m), 0.0))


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
        self._gx, self._gy = finite_xy(goal_xy, 'goal_xy')
        self._state = None  # (px, py, vx, vy) as Python floats
        self._steps = 0
        self._event = None

    # read-only views
    params = property(attrgetter('_params'), doc='The :class:`SimParams`.')
    grid = property(attrgetter('_grid'), doc='The :class:`robot_sim.collision.CollisionGrid` the sim tests against.')
    steps = property(attrgetter('_steps'), doc='Steps taken since the last reset.')
    event = property(attrgetter('_event'), doc='The terminal event of the episode so far (None while it runs).')
    done = property(lambda self: self._event is not None, doc='True once the episode has ended.')
    t = property(lambda self: self._steps * self._params.dt, doc='Sim time since the last reset (s).')
    goal_xy = property(lambda self: np.array([self._gx, self._gy]), doc='Centre of the goal disc (m), a new array.')
    pos = property(lambda self: self._state_vec(0), doc='Position (m), a new array.')
    vel = property(lambda self: self._state_vec(2), doc='Velocity (m/s), a new array.')

    def _state_vec(self, i):
        if self._state is None:
            raise RuntimeError('PointMassSim: call reset(pos, vel) before using the state')
        return np.array(self._state[i:i + 2], dtype=np.float64)

    def reset(self, pos, vel=(0.0, 0.0)):
        """Start a new episode at ``pos`` with velocity ``vel`` (t = 0, steps = 0).

        Raises
        ------
        ValueError
            If ``pos`` or ``vel`` is not a finite 2-vector, or ``pos`` is in (or on the border of) a blocked
            cell, off the map, or in contact (:meth:`CollisionGrid.in_contact`: a step from it crashes).
        """
        px, py = finite_xy(pos, 'pos')
        vx, vy = finite_xy(vel, 'vel')
        if self._grid.point_blocked((px, py)):
            raise ValueError(f'start position {[px, py]} is blocked or off the map')
        if self._grid.in_contact((px, py)):
            raise ValueError(f'start position {[px, py]} touches an (inflated) obstacle or the map edge: '
                             f'its first step would be a crash')
        self._state = (px, py, vx, vy)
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
        ax, ay = clip_xy(*_command_xy(acc), prm.a_max)
        dt = prm.dt
        px, py, vx, vy = self._state
        qx, qy, wx, wy = integrate_xy(px, py, vx, vy, ax, ay, dt)
        event = None
        if self._grid.path_hits_xy(px, py, vx, vy, ax, ay, dt, qx, qy):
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
        xmin, xmax, ymin, ymax = parabola_bbox(px, py, vx, vy, ax, ay, dt, qx, qy)
        ddx = max(xmin - gx, 0.0, gx - xmax)
        ddy = max(ymin - gy, 0.0, gy - ymax)
        r2 = rad * rad
        if ddx * ddx + ddy * ddy > r2:
            return False
        n = self._grid.chord_count(math.hypot(ax, ay), dt)
        x0, y0 = px, py
        for x, y in parabola_chords(px, py, vx, vy, ax, ay, dt, qx, qy, n):   # the chords path_hits tests
            if _seg_point_dist2(x0, y0, x, y, gx, gy) <= r2:
                return True
            x0, y0 = x, y
        return False
