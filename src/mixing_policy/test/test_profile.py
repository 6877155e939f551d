"""The reference bounds of mixing_policy.profile on exact cases."""
import math

import numpy as np
import pytest
from mixing_policy.controller import FieldSampler
from mixing_policy.profile import field_streamline, min_time_lower_bound, optimal_profile_time, path_curvature


def test_straight_line_from_rest_is_bang_acceleration():
    s = np.linspace(0.0, 8.0, 801)
    assert optimal_profile_time(s, np.zeros_like(s), 2.0) == pytest.approx(math.sqrt(2 * 8.0 / 2.0), rel=1e-3)
    # with a cap: accelerate to it, then cruise
    assert optimal_profile_time(s, np.zeros_like(s), 1.0, v_cap=2.0) == pytest.approx(8.0 / 2.0 + 1.0, rel=1e-3)


def test_circle_at_the_lateral_limit():
    """A long circle of radius R: the speed settles at sqrt(a R), the time approaches length / sqrt(a R)."""
    R, a = 2.0, 1.0
    s = np.linspace(0.0, 200.0, 20001)
    kap = np.full_like(s, 1.0 / R)
    t = optimal_profile_time(s, kap, a)
    assert t == pytest.approx(200.0 / math.sqrt(a * R), rel=0.03)
    assert t > 200.0 / math.sqrt(a * R)          # starting from rest costs time


def test_a_sharp_corner_forces_braking_before_it():
    s = np.linspace(0.0, 20.0, 2001)
    kap = np.zeros_like(s)
    kap[1000] = 100.0                               # a near-stop at s = 10 (v <= 0.1)
    t = optimal_profile_time(s, kap, 1.0)
    # accelerate over 5 m and brake over 5 m to ~0 (sqrt(2 * 5) s each), then accelerate over the last
    # 10 m with no stop at the end (sqrt(2 * 10) s)
    assert t == pytest.approx(2 * math.sqrt(10.0) + math.sqrt(20.0), rel=0.03)
    assert t > optimal_profile_time(s, np.zeros_like(s), 1.0)


def test_lower_bound_formula():
    assert min_time_lower_bound(0.0, 1.0) == 0.0
    assert min_time_lower_bound(8.0, 1.0) == pytest.approx(4.0)
    assert min_time_lower_bound(8.0, 1.0, v_cap=2.0) == pytest.approx(8.0 / 2.0 + 1.0)
    assert min_time_lower_bound(1.0, 1.0, v_cap=2.0) == pytest.approx(math.sqrt(2.0))   # cap never reached


def test_path_curvature_of_a_circle():
    th = np.linspace(0.0, math.pi, 400)
    pts = np.stack([3.0 * np.cos(th), 3.0 * np.sin(th)], 1)
    s, kap = path_curvature(pts, 0.1)
    assert s[-1] == pytest.approx(3.0 * math.pi, rel=1e-3)
    assert np.allclose(kap[1:-1], 1.0 / 3.0, rtol=0.02)


def test_streamline_of_a_uniform_field_is_straight_and_reaches_the_goal():
    rows, cols, res = 5, 30, 0.2
    d = np.zeros((rows, cols, 2), np.float32)
    d[..., 0] = 1.0
    cl = np.ones((rows, cols), np.float32)
    smp = FieldSampler(d, d, cl, res, (0.0, 0.0))
    pts = field_streamline(smp, (0.5, 0.5), 0.3, (5.0, 0.5), 0.2)
    assert pts is not None and np.allclose(pts[:, 1], 0.5)
    assert math.hypot(pts[-1, 0] - 5.0, pts[-1, 1] - 0.5) <= 0.2
    # a goal the field never reaches: None
    assert field_streamline(smp, (0.5, 0.5), 0.3, (0.1, 0.9), 0.05, max_length=10.0) is None
