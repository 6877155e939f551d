"""Unit tests of robot_sim.dynamics and robot_sim.collision: clipping, exact integration, swept collision,
episode events."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test the sources beside this file

from robot_sim.collision import PATH_TOL_CELLS, CollisionGrid  # noqa: E402
from robot_sim.dynamics import (  # noqa: E402
    PointMassSim,
    SimParams,
    StepResult,
    clip_accel,
    integrate,
    max_start_speed,
)


# --------------------------------------------------------------------------- references
def seg_meets_box(p0, p1, xmin, xmax, ymin, ymax):
    """Liang-Barsky: does the closed segment meet the closed box? (exact comparisons of equal rationals)"""
    t0, t1 = 0.0, 1.0
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    for p, q in ((-dx, p0[0] - xmin), (dx, xmax - p0[0]), (-dy, p0[1] - ymin), (dy, ymax - p0[1])):
        if p == 0.0:
            if q < 0.0:
                return False
        else:
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    return t0 <= t1


def reference_segment_hits(blocked, res, origin, p0, p1):
    ox, oy = origin
    rows, cols = blocked.shape
    w, h = cols * res, rows * res
    for p in (p0, p1):  # both ends strictly inside the open map rectangle => the whole segment is
        if not (ox < p[0] < ox + w and oy < p[1] < oy + h):
            return True
    for r, c in zip(*np.nonzero(blocked)):
        if seg_meets_box(p0, p1, ox + c * res, ox + (c + 1) * res, oy + r * res, oy + (r + 1) * res):
            return True
    return False


def distance_to_blocked(points, blocked, res, origin):
    """Smallest Euclidean distance from any of ``points`` (n, 2) to a blocked closed cell or off-map."""
    ox, oy = origin
    rows, cols = blocked.shape
    x, y = points[:, 0], points[:, 1]
    inside = np.minimum.reduce([x - ox, ox + cols * res - x, y - oy, oy + rows * res - y])
    best = np.maximum(inside, 0.0).min()
    rr, cc = np.nonzero(blocked)
    if rr.size:
        x0 = ox + cc * res
        y0 = oy + rr * res
        ddx = np.maximum.reduce([x0[None] - x[:, None], np.zeros((len(x), len(x0))),
                                 x[:, None] - (x0[None] + res)])
        ddy = np.maximum.reduce([y0[None] - y[:, None], np.zeros((len(y), len(y0))),
                                 y[:, None] - (y0[None] + res)])
        best = min(best, np.hypot(ddx, ddy).min())
    return best


def free_sim(rows=20, cols=60, res=0.1, goal=(5.5, 1.0), **kw):
    return PointMassSim(np.zeros((rows, cols), bool), res, (0.0, 0.0), goal, SimParams(**kw))


# --------------------------------------------------------------------------- params
# (bad values, and agreement with the node's table: tests/test_settings.py)
def test_sim_params_defaults():
    p = SimParams()
    assert (p.dt, p.a_max, p.robot_radius, p.goal_radius, p.max_steps) == (0.1, 1.0, 0.2, 0.4, 1500)


# --------------------------------------------------------------------------- clipping
def test_clip_accel_norm_and_direction():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        a = rng.normal(size=2) * rng.choice([0.1, 1.0, 10.0, 1e6])
        a_max = float(rng.uniform(0.1, 3.0))
        before = a.copy()
        c = clip_accel(a, a_max)
        assert np.array_equal(a, before)  # input untouched
        n = np.hypot(*a)
        for norm in (np.hypot(*c), math.hypot(*c), np.linalg.norm(c)):
            assert norm <= a_max  # never over, not even by an ulp, whichever norm routine
        if n < a_max * (1 - 1e-15):
            assert np.array_equal(c, a)
        else:
            assert_allclose(np.hypot(*c), a_max, rtol=1e-12)
            assert abs(a[0] * c[1] - a[1] * c[0]) <= 1e-12 * n * a_max  # parallel
            assert a @ c > 0  # same sense
    assert_allclose(clip_accel([3.0, 4.0], 1.0), [0.6, 0.8], rtol=1e-14)


@pytest.mark.parametrize('bad', [[float('nan'), 0.0], [0.0, float('inf')], [-float('inf'), 1.0]])
def test_clip_accel_refuses_non_finite(bad):
    with pytest.raises(ValueError, match='not finite'):
        clip_accel(bad, 1.0)


def test_clip_accel_refuses_bad_limit_and_shape():
    with pytest.raises(ValueError):
        clip_accel([1.0, 0.0], 0.0)
    with pytest.raises(ValueError):
        clip_accel([1.0, 0.0, 0.0], 1.0)


# --------------------------------------------------------------------------- integration
def test_integrate_closed_form():
    p, v = integrate([1.0, -2.0], [0.5, 0.25], [-0.3, 0.8], 0.7)
    assert_allclose(p, [1.0 + 0.5 * 0.7 - 0.15 * 0.49, -2.0 + 0.25 * 0.7 + 0.4 * 0.49], rtol=0, atol=1e-15)
    assert_allclose(v, [0.5 - 0.21, 0.25 + 0.56], rtol=0, atol=1e-15)


def test_integrate_matches_fine_euler():
    p0, v0, a = np.array([0.3, 0.1]), np.array([1.2, -0.7]), np.array([-0.6, 0.9])
    pe, ve = integrate(p0, v0, a, 1.0)
    errors = []
    for n in (10_000, 100_000):
        h = 1.0 / n
        vs = v0[None] + a[None] * h * np.arange(n)[:, None]  # explicit Euler velocities v_0..v_{n-1}
        p = p0 + h * vs.sum(axis=0)
        v = v0 + a * h * n
        assert_allclose(ve, v, atol=1e-12)
        errors.append(np.abs(pe - p).max())
    assert errors[1] < 1e-5
    assert 8 < errors[0] / errors[1] < 12  # first-order convergence onto the exact value


def test_sim_steps_compose_exactly():
    sim = free_sim(rows=40, cols=80)
    sim.reset([1.0, 1.0], [0.5, 0.2])
    for _ in range(10):
        r = sim.step([0.3, 0.4])
    p, v = integrate([1.0, 1.0], [0.5, 0.2], [0.3, 0.4], 1.0)
    assert_allclose(r.pos, p, atol=1e-13)
    assert_allclose(r.vel, v, atol=1e-13)
    assert r.steps == 10 and math.isclose(r.t, 1.0)


def test_sim_clips_command():
    sim = free_sim()
    sim.reset([1.0, 1.0])
    r = sim.step([10.0, 0.0])
    assert_allclose(r.vel, [0.1, 0.0], atol=1e-15)


# --------------------------------------------------------------------------- segment traversal
def test_segment_hits_matches_reference_on_random_segments():
    rng = np.random.default_rng(1)
    res, origin = 0.1, (-0.3, 0.7)
    blocked = rng.random((12, 15)) < 0.15
    g = CollisionGrid(blocked, res, origin)
    lo = np.array([origin[0] - 0.2, origin[1] - 0.2])
    hi = np.array([origin[0] + 1.7, origin[1] + 1.4])
    hits = 0
    for i in range(1500):
        p0 = rng.uniform(lo, hi)
        p1 = p0 + rng.normal(size=2) * rng.choice([0.02, 0.1, 0.5])
        want = reference_segment_hits(blocked, res, origin, p0, p1)
        assert g.segment_hits(p0, p1) == want, (p0, p1)
        hits += want
    assert 300 < hits < 1400  # both outcomes well represented


def test_segment_hits_matches_reference_on_grid_aligned_segments():
    """Endpoints on half-cell lattice points: many segments run along borders or through corners."""
    rng = np.random.default_rng(2)
    blocked = rng.random((8, 8)) < 0.2
    g = CollisionGrid(blocked, 1.0, (0.0, 0.0))
    for _ in range(1500):
        p0 = rng.integers(1, 16, size=2) * 0.5
        p1 = rng.integers(1, 16, size=2) * 0.5
        assert g.segment_hits(p0, p1) == reference_segment_hits(blocked, 1.0, (0.0, 0.0), p0, p1), (p0, p1)


def test_segment_along_cell_border():
    blocked = np.zeros((8, 8), bool)
    blocked[2, 2:6] = True  # y in [0.5, 0.75], x in [0.5, 1.5]
    g = CollisionGrid(blocked, 0.25, (0.0, 0.0))
    assert g.segment_hits([0.25, 0.75], [1.75, 0.75])          # along the top border: contact
    assert g.segment_hits([0.25, 0.5], [1.75, 0.5])            # along the bottom border
    assert not g.segment_hits([0.25, 0.75 + 1e-6], [1.75, 0.75 + 1e-6])
    assert not g.segment_hits([0.25, 1.0], [1.75, 1.0])        # border between two free rows
    assert g.segment_hits([0.5, 0.25], [0.5, 1.25])            # vertical, along the left border
    assert not g.segment_hits([0.5 - 1e-6, 0.25], [0.5 - 1e-6, 1.25])
    assert not g.segment_hits([0.25, 0.25], [0.25, 1.75])      # vertical border of two free columns
    assert g.point_blocked([1.0, 0.75]) and not g.point_blocked([1.0, 0.76])


def test_segment_grazing_a_corner():
    blocked = np.zeros((8, 8), bool)
    blocked[3, 3] = True  # [0.75, 1.0] x [0.75, 1.0]
    g = CollisionGrid(blocked, 0.25, (0.0, 0.0))
    assert g.segment_hits([0.5, 1.5], [1.5, 0.5])      # anti-diagonal through the corner (1, 1)
    assert g.segment_hits([1.5, 1.5], [1.0, 1.0])      # ends exactly on the corner
    assert not g.segment_hits([0.5 + 1e-6, 1.5 + 1e-6], [1.5 + 1e-6, 0.5 + 1e-6])
    assert not g.segment_hits([1.5, 1.5], [1.0 + 1e-6, 1.0 + 1e-6])


def test_leaving_the_map_is_a_hit():
    g = CollisionGrid(np.zeros((4, 4), bool), 1.0, (0.0, 0.0))
    assert not g.segment_hits([0.5, 0.5], [3.5, 3.5])
    assert g.segment_hits([0.5, 0.5], [4.5, 3.5])
    assert g.segment_hits([0.5, 0.5], [0.0, 0.5])  # touching the map edge
    assert g.point_blocked([-1.0, 2.0]) and g.point_blocked([2.0, 4.0])


def test_points_too_far_for_a_cell_index_are_off_the_map_not_an_error():
    """A finite point at 1e308 m has no finite grid coordinate on a 0.05 m grid (x / 0.05 overflows):
    math.floor refused it (OverflowError), which killed the sim node on such an /initialpose. It is off
    the map, blocked, and a hit; a ray from the map of a length beyond floats stops at the map's edge."""
    g = CollisionGrid(np.zeros((4, 4), bool), 0.05, (0.0, 0.0))
    for p in ([1e308, 0.1], [0.1, -1e308], [-1e308, 1e308]):
        assert g.point_blocked(p) and g.in_contact(p)
        assert g.segment_hits([0.1, 0.1], p) and g.segment_hits(p, [0.1, 0.1])
        assert g.ray_distance(p, [1.0, 0.0], 1.0) == 0.0
    assert g.path_hits([0.1, 0.1], [1e308, 0.0], [0.0, 0.0], 0.1)
    assert g.ray_distance([0.1, 0.1], [1.0, 0.0], 1e300) == g.ray_distance([0.1, 0.1], [1.0, 0.0], 1.0) < 0.1
    sim = PointMassSim(np.zeros((40, 40), bool), 0.05, (0.0, 0.0), (0.2, 0.2))
    with pytest.raises(ValueError, match='off the map'):
        sim.reset([1e308, 1.0])
    sim.reset([1.0, 1.0], [1e308, -1e308])          # finite: accepted, and its first step is a crash
    assert sim.step([0.0, 0.0]).event == 'crash'


def test_in_contact_is_the_first_step_crash_test():
    """A point within the path tolerance of a blocked cell crashes at its first step whatever the command
    (even moving away, even at rest), and reset() refuses it. Just outside the tolerance, a step at rest
    is not a crash."""
    res = 0.05000000074505806                  # a Nav2 map's float32 resolution: x = 3.0 is a hair off the border
    blocked = np.zeros((40, 100), bool)
    blocked[16:24, 60:68] = True                # x in [3.0, 3.4), y in [0.8, 1.2)
    sim = PointMassSim(blocked, res, (0.0, 0.0), (1.0, 1.5), SimParams(dt=0.1, goal_radius=0.1))
    g = sim.grid
    tol = PATH_TOL_CELLS * res
    touching = [(3.0, 1.0), (3.0 - 0.5 * tol, 1.0), (3.1, 0.8 - 0.5 * tol), (3.0 - 0.5 * tol, 0.8 - 0.5 * tol),
                (1e-6, 1.0), (2.0, 40 * res - 1e-6)]                  # the map's edges too
    for p in touching:
        assert g.in_contact(p), p
        assert g.path_hits(p, [0.0, 0.0], [0.0, 0.0], 0.0), p
        for acc in ([0.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 1.0], [-1.0, 1.0]):
            assert g.path_hits(p, [0.0, 0.0], acc, 0.1), (p, acc)    # every first step from it is a crash ...
        with pytest.raises(ValueError):
            sim.reset(p)                        # ... so reset refuses it
    for p in ((3.0 - 2 * tol, 1.0), (3.1, 0.8 - 2 * tol), (0.5, 0.5), (3.0 - 0.5 * res, 1.0)):
        assert not g.in_contact(p), p
        sim.reset(p)
        assert sim.step([0.0, 0.0]).event is None, p
        sim.reset(p)
        assert sim.step([-1.0, 0.0]).event is None, p       # away from the pillar
    assert g.in_contact([3.1, 1.0]) and g.in_contact([-1.0, 1.0])   # inside, off the map
    rng = np.random.default_rng(0)
    for p in rng.uniform([2.9, 0.7], [3.5, 1.3], size=(300, 2)):
        assert g.in_contact(p) == g.path_hits(p, [0.0, 0.0], [0.0, 0.0], 0.0)
        if g.in_contact(p) and not g.point_blocked(p):
            sim.reset(p)
            assert sim.step(rng.uniform(-1, 1, 2)).event == 'crash', p


def test_no_tunnelling_through_a_thin_wall_at_speed():
    res = 0.05
    blocked = np.zeros((20, 60), bool)
    blocked[:, 20] = True  # one cell thick: x in [1.0, 1.05]
    sim = PointMassSim(blocked, res, (0.0, 0.0), (2.5, 0.5), SimParams(goal_radius=0.1))
    # 5 m/s, dt 0.1: 0.5 m = 10 cells per step, both ends in free space.
    start, end = np.array([0.8, 0.5]), np.array([1.3, 0.5])
    assert not sim.grid.point_blocked(start) and not sim.grid.point_blocked(end)
    sim.reset(start, [5.0, 0.0])
    r = sim.step([0.0, 0.0])
    assert r.event == 'crash'
    # diagonal, decelerating: still caught
    sim.reset([0.7, 0.2], [4.0, 3.0])
    assert sim.step([-1.0, 0.0]).event == 'crash'
    # same speed, wall removed: no crash
    open_sim = PointMassSim(np.zeros((20, 60), bool), res, (0.0, 0.0), (2.5, 0.5),
                            SimParams(goal_radius=0.1))
    open_sim.reset(start, [5.0, 0.0])
    assert open_sim.step([0.0, 0.0]).event is None


# --------------------------------------------------------------------------- parabola
def test_path_hits_follows_the_curve_not_the_chord():
    res = 0.05
    g = CollisionGrid(np.zeros((40, 40), bool), res, (0.0, 0.0))
    pos, vel, acc, dt = np.array([0.0, 0.0]) + 0.3, np.array([1.0, 0.0]), np.array([0.0, 1.0]), 1.0
    # curve: (0.3 + t, 0.3 + t^2/2); chord from (0.3, 0.3) to (1.3, 0.8); at x = 0.8: curve y = 0.425,
    # chord y = 0.55.
    on_curve = np.zeros((40, 40), bool)
    on_curve[8, 16] = True  # x in [0.8, 0.85], y in [0.4, 0.45]
    gc = CollisionGrid(on_curve, res, (0.0, 0.0))
    end, _ = integrate(pos, vel, acc, dt)
    assert not gc.segment_hits(pos, end)
    assert gc.path_hits(pos, vel, acc, dt)
    on_chord = np.zeros((40, 40), bool)
    on_chord[11, 16] = True  # y in [0.55, 0.6]: the chord passes, the curve does not
    gk = CollisionGrid(on_chord, res, (0.0, 0.0))
    assert gk.segment_hits(pos, end)
    assert not gk.path_hits(pos, vel, acc, dt)
    assert not g.path_hits(pos, vel, acc, dt)


def test_path_hits_agrees_with_dense_sampling():
    rng = np.random.default_rng(3)
    res, origin = 0.05, (0.0, 0.0)
    blocked = rng.random((16, 16)) < 0.12
    g = CollisionGrid(blocked, res, origin)
    ts = np.linspace(0.0, 1.0, 4001)
    undecided = 0
    for _ in range(200):
        pos = rng.uniform(0.05, 0.75, size=2)
        vel = rng.normal(size=2) * 0.3
        acc = rng.normal(size=2) * 0.5
        dt = float(rng.uniform(0.05, 1.0))
        t = ts * dt
        pts = pos + vel * t[:, None] + 0.5 * acc * t[:, None] ** 2
        spacing = np.hypot(*np.diff(pts, axis=0).T).max()
        d = distance_to_blocked(pts, blocked, res, origin)
        got = g.path_hits(pos, vel, acc, dt)
        if d == 0.0:
            assert got, (pos, vel, acc, dt)
        elif d > spacing + 2 * PATH_TOL_CELLS * res + 1e-9:
            assert not got, (pos, vel, acc, dt, d)
        else:
            undecided += 1
    assert undecided < 10


# --------------------------------------------------------------------------- episode events
def test_goal_detected_when_passing_through_at_speed():
    sim = free_sim(goal=(3.0, 1.0), goal_radius=0.1)
    sim.reset([2.7, 1.0], [5.0, 0.0])
    r = sim.step([0.0, 0.0])
    assert np.hypot(*(r.pos - [3.0, 1.0])) > 0.1  # both ends outside the disc
    assert r.event == 'goal'
    sim.reset([2.7, 1.15], [5.0, 0.0])  # passes 0.15 from the centre: outside
    assert sim.step([0.0, 0.0]).event is None


def test_crash_takes_priority_over_goal_and_reports_post_step_state():
    blocked = np.zeros((20, 60), bool)
    blocked[:, 32] = True  # x in [3.2, 3.3]
    sim = PointMassSim(blocked, 0.1, (0.0, 0.0), (3.0, 1.0), SimParams(goal_radius=0.1))
    sim.reset([2.7, 1.0], [6.0, 0.0])  # passes the goal, then the wall, within one step
    r = sim.step([0.5, 0.0])
    assert r.event == 'crash'
    p, v = integrate([2.7, 1.0], [6.0, 0.0], [0.5, 0.0], 0.1)
    assert_allclose(r.pos, p, atol=1e-15)
    assert_allclose(sim.pos, p, atol=1e-15)
    assert_allclose(r.vel, v, atol=1e-15)
    assert sim.done and sim.event == 'crash'


def test_timeout_and_terminal_refusal():
    sim = free_sim(max_steps=5)
    with pytest.raises(RuntimeError, match='reset'):
        sim.step([0.0, 0.0])
    sim.reset([1.0, 1.0])
    events = [sim.step([0.0, 0.0]).event for _ in range(5)]
    assert events == [None] * 4 + ['timeout']
    assert sim.steps == 5 and math.isclose(sim.t, 0.5) and sim.done
    with pytest.raises(RuntimeError, match="'timeout'"):
        sim.step([0.0, 0.0])
    sim.reset([1.0, 1.0], [0.1, 0.0])
    assert sim.steps == 0 and sim.t == 0.0 and not sim.done
    r = sim.step([0.0, 0.0])
    assert isinstance(r, StepResult) and r.steps == 1 and r.event is None


def test_step_after_goal_or_crash_raises():
    sim = free_sim(goal=(1.2, 1.0), goal_radius=0.3)
    sim.reset([1.0, 1.0])
    assert sim.step([0.0, 0.0]).event == 'goal'  # started inside the disc: the first step reports it
    with pytest.raises(RuntimeError):
        sim.step([0.0, 0.0])
    blocked = np.zeros((10, 10), bool)
    blocked[:, 6] = True
    sim = PointMassSim(blocked, 0.1, (0.0, 0.0), (0.2, 0.2), SimParams(goal_radius=0.05))
    sim.reset([0.55, 0.5], [1.0, 0.0])
    assert sim.step([0.0, 0.0]).event == 'crash'
    with pytest.raises(RuntimeError, match="'crash'"):
        sim.step([0.0, 0.0])


def test_reset_validation():
    blocked = np.zeros((10, 10), bool)
    blocked[5, 5] = True
    sim = PointMassSim(blocked, 0.1, (0.0, 0.0), (0.2, 0.2))
    for bad in ([0.55, 0.55], [-0.1, 0.5], [0.5, 1.2], [0.0, 0.5], [float('nan'), 0.5]):
        with pytest.raises(ValueError):
            sim.reset(bad)
    with pytest.raises(ValueError):
        sim.reset([0.2, 0.5], [float('inf'), 0.0])
    with pytest.raises(ValueError):
        sim.reset([0.2, 0.5, 0.1])
    with pytest.raises(RuntimeError):
        _ = sim.pos  # no successful reset yet
    sim.reset([0.2, 0.5], [0.3, 0.0])
    assert_allclose(sim.pos, [0.2, 0.5]) and sim.t == 0.0


def test_reset_refuses_a_start_in_contact():
    """A start the first step would crash from (CollisionGrid.in_contact) is refused, like a blocked one."""
    blocked = np.zeros((10, 10), bool)
    blocked[5, 5] = True                              # the square [0.5, 0.6] x [0.5, 0.6]
    sim = PointMassSim(blocked, 0.1, (0.0, 0.0), (0.2, 0.2))
    touching = [0.5 - 1e-6, 0.55]                    # outside the square, inside the contact tolerance
    assert not sim.grid.point_blocked(touching) and sim.grid.in_contact(touching)
    with pytest.raises(ValueError, match='first step would be a crash'):
        sim.reset(touching)
    sim.reset([0.45, 0.55])                           # half a cell away: accepted, and steps safely
    assert sim.step([0.0, 0.0]).event is None


def test_sim_is_deterministic():
    rng = np.random.default_rng(4)
    acts = rng.normal(size=(200, 2))
    out = []
    for _ in range(2):
        sim = free_sim(rows=60, cols=60, goal=(5.9, 5.9), goal_radius=0.05)
        sim.reset([3.0, 3.0])
        states = []
        for a in acts:
            r = sim.step(a * 0.3)
            states.append(np.r_[r.pos, r.vel])
            if r.event:
                break
        out.append(np.array(states))
    assert len(out[0]) > 50
    assert np.array_equal(out[0], out[1])


def test_max_start_speed_is_the_braking_envelope():
    assert math.isclose(max_start_speed(0.5, 1.0, 0.8), math.sqrt(0.8))
    assert max_start_speed(-1.0, 1.0, 0.8) == 0.0
    with pytest.raises(ValueError):
        max_start_speed(1.0, 1.0, 0.0)
    # From the envelope speed, full braking stops before a wall 1 m ahead (bf < 1 leaves slack).
    blocked = np.zeros((10, 60), bool)
    blocked[:, 40:] = True  # wall at x = 4.0
    sim = PointMassSim(blocked, 0.1, (0.0, 0.0), (0.5, 0.5), SimParams(goal_radius=0.05))
    v0 = max_start_speed(1.0, 1.0, 0.8)
    sim.reset([3.0, 0.5], [v0, 0.0])
    for _ in range(100):
        vx = sim.vel[0]
        r = sim.step([-min(1.0, vx / 0.1), 0.0])
        assert r.event is None
        if r.vel[0] <= 1e-12:
            break
    # stops after v0^2 / (2 a_max) = 0.8 m (+ at most a_max dt^2 / 8 for the last, partial step)
    assert 3.8 - 1e-9 < r.pos[0] < 3.8 + 0.00125 + 1e-9
