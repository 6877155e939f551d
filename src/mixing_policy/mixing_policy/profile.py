"""Time bounds for a controller: the time-optimal speed profile along a streamline, and a lower bound.

Both are ROS-free references the controllers are measured against (``hnav headroom``, the efficiency
tests), not part of the control loop.

* :func:`field_streamline` integrates the streamline of the mixed field (constant ``k``) from a start
  to the goal region, with the controller's own sampling and Appendix B mix.
* :func:`optimal_profile_time` is the minimum time along a given path for a unit mass with
  ``|a| <= a_max``, the tangential part and ``v^2 kappa`` sharing it (``a_t^2 + (v^2 kappa)^2 <= a_max^2``),
  and an optional speed cap: a forward pass (accelerate as much as the path allows) and a backward pass
  (brake in time for every slower stretch), from rest, no stop required at the end.
* :func:`min_time_lower_bound` is a true physical bound: no path from rest to the goal is shorter than
  the configuration-space geodesic, and along any path of length ``d`` the speed grows at most at
  ``a_max``, so no controller reaches the goal in less than ``sqrt(2 d / a_max)`` (with a cap ``v``:
  ``d / v + v / (2 a_max)`` once ``d > v^2 / (2 a_max)``).
"""
from __future__ import annotations

import math

import numpy as np

from .controller import MIN_MIX_NORM, FieldSampler, _mix_xy

__all__ = ['field_streamline', 'optimal_profile_time', 'min_time_lower_bound', 'path_curvature']


def field_streamline(sampler: FieldSampler, start, k: float, goal_xy, goal_radius: float, *,
                     step: float | None = None, max_length: float | None = None) -> np.ndarray | None:
    """Points (N, 2) of the streamline of ``(1-k) d_D + k d_N`` from ``start`` into the goal disc.

    Euler steps of ``step`` metres (a quarter cell by default). At a wall the streamline slides along
    the face it would cross, as the controller's reference does. Returns None when it does not reach
    the goal disc within ``max_length`` (default: one cell side per free cell).
    """
    res = sampler.resolution
    h = 0.25 * res if step is None else float(step)
    free = sampler.free
    if max_length is None:
        max_length = float(free.sum()) * res     # a path through every free cell once
    gx, gy = float(goal_xy[0]), float(goal_xy[1])
    r2 = float(goal_radius) ** 2
    x, y = float(start[0]), float(start[1])
    pts = [(x, y)]
    for _ in range(int(max_length / h) + 1):
        if (x - gx) ** 2 + (y - gy) ** 2 <= r2:
            return np.asarray(pts)
        ddx, ddy, dnx, dny, _ = sampler._sample_xy(x, y)
        ux, uy, _k = _mix_xy(ddx, ddy, dnx, dny, float(k), MIN_MIX_NORM)
        if ux == 0.0 and uy == 0.0:
            return None
        nxt = sampler._slide_step(x, y, ux, uy, h)
        if nxt is None:
            return None
        x, y = nxt
        pts.append((x, y))
    return None


def path_curvature(points: np.ndarray, span: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc-length positions and curvature of a polyline, resampled every ``span`` metres.

    The curvature at a vertex is the turning angle between its two chords divided by their mean length;
    resampling at ``span`` (about a cell) keeps the grid's small zig-zags from reading as sharp turns.
    Returns ``(s, kappa)`` for the resampled vertices (kappa 0 at both ends).
    """
    pts = np.asarray(points, float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return np.array([0.0]), np.array([0.0])
    m = max(int(math.ceil(total / span)), 1)
    sq = np.linspace(0.0, total, m + 1)
    q = np.stack([np.interp(sq, s, pts[:, 0]), np.interp(sq, s, pts[:, 1])], 1)
    d = np.diff(q, axis=0)
    ang = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(ang) + np.pi) % (2 * np.pi) - np.pi)
    lens = np.hypot(*d.T)
    kappa = np.zeros(len(sq))
    kappa[1:-1] = turn / np.maximum(0.5 * (lens[:-1] + lens[1:]), 1e-12)
    return sq, kappa


def optimal_profile_time(s: np.ndarray, kappa: np.ndarray, a_max: float, v_cap: float = math.inf,
                         v0: float = 0.0) -> float:
    """Minimum time along a path given by arc lengths ``s`` and curvatures ``kappa`` (see module notes).

    >>> s = np.linspace(0.0, 2.0, 201); round(optimal_profile_time(s, np.zeros_like(s), 1.0), 3)
    2.0
    """
    s = np.asarray(s, float)
    kap = np.asarray(kappa, float)
    n = len(s)
    if n < 2:
        return 0.0
    lim = np.where(kap > 0, np.sqrt(a_max / np.maximum(kap, 1e-300)), math.inf)
    lim = np.minimum(lim, v_cap)
    ds = np.diff(s)

    def tangential(v, k):
        lat = v * v * k
        return math.sqrt(max(a_max * a_max - lat * lat, 0.0))

    v = lim.copy()
    v[0] = min(v0, lim[0])
    for i in range(n - 1):                        # forward: accelerate as far as the turns allow
        v[i + 1] = min(lim[i + 1], math.sqrt(v[i] ** 2 + 2.0 * tangential(v[i], kap[i]) * ds[i]))
    for i in range(n - 2, -1, -1):                # backward: brake in time (no stop at the end)
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * tangential(v[i + 1], kap[i + 1]) * ds[i]))
    vm = 0.5 * (v[:-1] + v[1:])
    if np.any(vm <= 0):
        return math.inf
    return float(np.sum(ds / vm))


def min_time_lower_bound(distance: float, a_max: float, v_cap: float = math.inf) -> float:
    """Least time to cover ``distance`` metres from rest with ``|a| <= a_max`` (and speed <= ``v_cap``).

    >>> round(min_time_lower_bound(2.0, 1.0), 6), round(min_time_lower_bound(10.0, 1.0, 2.0), 6)
    (2.0, 6.0)
    """
    d = max(float(distance), 0.0)
    if math.isfinite(v_cap) and d > v_cap * v_cap / (2.0 * a_max):
        return d / v_cap + v_cap / (2.0 * a_max)
    return math.sqrt(2.0 * d / a_max)
