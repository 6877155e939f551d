"""Unit tests of mixing_policy.controller: sampling, Appendix B mixing, PD law and braking governor."""

import collections
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

sys.path.insert(0, str(Path(__file__).resolve().parent))
import policy_test_paths  # noqa: E402,F401  (first: it puts the sources here on sys.path)

from mixing_policy.controller import (  # noqa: E402
    MIN_MIX_NORM,
    ControlInfo,
    ControllerParams,
    FieldSampler,
    MixedController,
    mixed_direction,
)
from robot_sim.dynamics import PointMassSim, SimParams, max_start_speed  # noqa: E402

from conftest import clearance_of  # noqa: E402


# --------------------------------------------------------------------------- helpers
def distance_to_nonfree(p, free, res):
    rows, cols = free.shape
    d = min(p[0], cols * res - p[0], p[1], rows * res - p[1])
    rr, cc = np.nonzero(~free)
    if rr.size:
        ddx = np.maximum(np.abs(p[0] - (cc + 0.5) * res) - res / 2, 0.0)
        ddy = np.maximum(np.abs(p[1] - (rr + 0.5) * res) - res / 2, 0.0)
        d = min(d, np.hypot(ddx, ddy).min())
    return d


def random_blocks(rng, rows, cols, count, longest):
    """A free (rows, cols) grid with ``count`` random rectangles of 1..``longest`` cells a side blocked."""
    free = np.ones((rows, cols), bool)
    for _ in range(count):
        r0, c0 = rng.integers(0, rows - 2), rng.integers(0, cols - 2)
        free[r0:r0 + rng.integers(1, longest + 1), c0:c0 + rng.integers(1, longest + 1)] = False
    return free


def random_direction_sampler(rng, free, res):
    """A FieldSampler of a random unit direction per free cell, for either field."""
    rows, cols = free.shape
    dd = rng.normal(size=(rows, cols, 2))
    dn = rng.normal(size=(rows, cols, 2))
    dd /= np.linalg.norm(dd, axis=-1, keepdims=True)
    dn /= np.linalg.norm(dn, axis=-1, keepdims=True)
    dd[~free] = 0
    dn[~free] = 0
    return FieldSampler(dd, dn, clearance_of(free, res), res, (0.0, 0.0))


def adversarial_episodes(ctl, free, res, ep_rng, episodes, steps=150):
    """``episodes`` episodes from random starts inside the envelope (a random position with room for the
    margin, a random velocity from which braking stops before the wall) with a random k every step:
    (crashes, Counter of the command modes)."""
    prm = ctl.params
    rows, cols = free.shape
    reserve = prm.a_max * prm.dt ** 2 / 8 + 2e-3 * res
    sim = PointMassSim(~free, res, (0.0, 0.0), (-1.0, -1.0), SimParams(goal_radius=0.01))
    crashes, modes = 0, collections.Counter()
    for _ in range(episodes):
        while True:
            p = ep_rng.uniform(0.0, cols * res, size=2)
            clr = distance_to_nonfree(p, free, res)
            if clr > prm.margin + reserve:
                break
        th = ep_rng.uniform(0, 2 * np.pi)
        speed = ep_rng.uniform() * max_start_speed(clr - prm.margin - reserve, 1.0, 0.8)
        sim.reset(p, speed * np.array([np.cos(th), np.sin(th)]))
        for _ in range(steps):
            acc, info = ctl.command(sim.pos, sim.vel, float(ep_rng.uniform()))
            modes[info.mode] += 1
            r = sim.step(acc)
            if r.event:
                break
        crashes += r.event == 'crash'
    return crashes, modes


def uniform_field(free, direction):
    f = np.zeros(free.shape + (2,), np.float32)
    f[free] = np.asarray(direction, np.float32)
    return f


def run_episode(ctl, sim, start, vel=(0.0, 0.0), k=0.0, steps=1000):
    sim.reset(start, vel)
    modes = []
    r = None
    for _ in range(steps):
        acc, info = ctl.command(sim.pos, sim.vel, k)
        modes.append(info.mode)
        r = sim.step(acc)
        if r.event:
            break
    return r, modes


CRUISE = {'v_max': 1.0, 'kp': 3.0, 'feedforward': 0.0}
"""The cruise-capped settings (config/cruise/cruise.yaml) the tests of the older envelopes use."""


def corridor(rows, cols, res, mode, end_wall=None, **kw):
    """Map with a wall along the bottom row (and optionally a wall at column end_wall), field +x."""
    blocked = np.zeros((rows, cols), bool)
    blocked[0, :] = True
    if end_wall is not None:
        blocked[:, end_wall:] = True
    free = ~blocked
    field = uniform_field(free, [1.0, 0.0])
    sampler = FieldSampler(field, field, clearance_of(free, res), res, (0.0, 0.0))
    return blocked, MixedController(sampler, ControllerParams(governor=mode, **{**CRUISE, **kw}))


# --------------------------------------------------------------------------- params
# (bad values, and agreement with the node's table: tests/test_settings.py)
def test_controller_params_defaults():
    p = ControllerParams()
    assert (p.v_max, p.a_max, p.kp, p.feedforward, p.brake_fraction, p.margin, p.governor, p.safety_filter,
            p.dt, p.lat_fraction, p.lookahead_points) == (0.0, 1.0, 8.0, 1.0, 0.8, 0.1, 'streamline', True, 0.1, 0.8,
                                                          40)
    assert p.speed_cap == math.inf and ControllerParams(v_max=2.0).speed_cap == 2.0
    with pytest.raises(ValueError, match='needs a speed cap'):
        ControllerParams(governor='off')


# --------------------------------------------------------------------------- sampler
def test_sampler_is_exact_on_a_linear_field():
    rows, cols, res, ox, oy = 6, 7, 0.5, 1.0, -2.0
    yc = oy + (np.arange(rows) + 0.5) * res
    xc = ox + (np.arange(cols) + 0.5) * res
    X, Y = np.meshgrid(xc, yc)

    def vd(x, y):
        return np.stack([2.0 + 0.25 * x - 0.125 * y, 1.0 + 0.125 * x + 0.25 * y], -1)

    def vn(x, y):
        return np.stack([-1.0 + 0.5 * y, 3.0 - 0.25 * x], -1)

    def cl(x, y):
        return 1.0 + 0.125 * x + 0.0625 * y

    s = FieldSampler(vd(X, Y), vn(X, Y), cl(X, Y), res, (ox, oy))  # values exact in float32
    rng = np.random.default_rng(0)
    for _ in range(300):
        x, y = rng.uniform(xc[0], xc[-1]), rng.uniform(yc[0], yc[-1])
        d_d, d_n, c = s.sample([x, y])
        want_d, want_n = vd(x, y), vn(x, y)
        assert_allclose(d_d, want_d / np.linalg.norm(want_d), atol=1e-12)
        assert_allclose(d_n, want_n / np.linalg.norm(want_n), atol=1e-12)
        assert math.isclose(c, cl(x, y), rel_tol=1e-12)


def test_sampler_ignores_non_free_cells():
    dd = np.zeros((2, 2, 2), np.float32)
    dd[0, 0] = [1.0, 0.0]
    dd[1, 0] = [0.0, 1.0]
    dd[1, 1] = [0.6, 0.8]
    dd[0, 1] = [-100.0, 3.0]          # garbage in a non-free cell
    clr = np.array([[0.5, 0.0], [0.25, 1.0]], np.float32)
    s = FieldSampler(dd, -dd, clr, 1.0, (0.0, 0.0))
    d_d, d_n, c = s.sample([0.8, 0.7])  # fx = 0.3, fy = 0.2
    w = {(0, 0): 0.7 * 0.8, (1, 0): 0.7 * 0.2, (1, 1): 0.3 * 0.2}
    v = sum(wi * dd[rc].astype(float) for rc, wi in w.items())
    assert_allclose(d_d, v / np.linalg.norm(v), atol=1e-12)
    assert_allclose(d_n, -v / np.linalg.norm(v), atol=1e-12)
    assert math.isclose(c, sum(wi * float(clr[rc]) for rc, wi in w.items()) / sum(w.values()),
                        rel_tol=1e-12)
    # exactly on the centre of a non-free cell the free stencil cells all weigh zero: averaged equally
    rng = np.random.default_rng(9)
    d3 = rng.normal(size=(3, 3, 2)).astype(np.float32)
    c3 = rng.uniform(0.1, 1.0, size=(3, 3)).astype(np.float32)
    c3[1, 1] = 0.0
    d_d, _, c = FieldSampler(d3, d3, c3, 1.0, (0.0, 0.0)).sample([1.5, 1.5])  # stencil (1..2, 1..2)
    v = d3[1, 2].astype(float) + d3[2, 1] + d3[2, 2]
    assert_allclose(d_d, v / np.linalg.norm(v), atol=1e-12)
    assert math.isclose(c, (float(c3[1, 2]) + float(c3[2, 1]) + float(c3[2, 2])) / 3, rel_tol=1e-12)


def test_sampler_zero_without_free_cells_and_off_map():
    dd = np.ones((4, 4, 2), np.float32)
    clr = np.ones((4, 4), np.float32)
    clr[:2, :2] = 0.0
    s = FieldSampler(dd, dd, clr, 1.0, (0.0, 0.0))
    for p in ([1.0, 1.0], [-5.0, 2.0], [2.0, 40.0]):
        d_d, d_n, c = s.sample(p)
        assert not d_d.any() and not d_n.any() and c == 0.0
    assert s.sample([1.0, 1.6])[2] > 0.0


def test_sampler_output_is_unit_or_zero():
    rng = np.random.default_rng(1)
    dd = rng.normal(size=(9, 9, 2)).astype(np.float32)
    dn = rng.normal(size=(9, 9, 2)).astype(np.float32)
    dn[::3] = 0.0
    clr = (rng.random((9, 9)) < 0.8).astype(np.float32)
    s = FieldSampler(dd, dn, clr, 0.2, (0.0, 0.0))
    for p in rng.uniform(-0.1, 1.9, size=(500, 2)):
        for v in s.sample(p)[:2]:
            n = np.linalg.norm(v)
            assert n == 0.0 or abs(n - 1.0) < 1e-12


def test_sampler_all_free_block_path_gives_the_bits_of_the_general_loop():
    """_sample_xy's unrolled path for a 2 x 2 block of free cells returns exactly what its general loop does."""
    import copy
    rng = np.random.default_rng(7)
    dd = rng.normal(size=(12, 15, 2)).astype(np.float32)
    dn = rng.normal(size=(12, 15, 2)).astype(np.float32)
    dn[4:6, 4:9] = 0.0                            # zero directions inside free cells (a goal)
    cl = np.where(rng.random((12, 15)) < 0.8, rng.uniform(0.01, 2.0, (12, 15)), 0.0).astype(np.float32)
    fast = FieldSampler(dd, dn, cl, 0.25, (-1.5, 0.5))
    slow = copy.copy(fast)
    slow._blk_m = memoryview(np.zeros(cl.size, np.uint8))     # every sample takes the general loop
    pts = rng.uniform([-1.7, 0.3], [2.4, 3.7], (4000, 2))
    pts[:200] = np.round(pts[:200] / 0.125) * 0.125            # on cell centres and edges
    blocks = 0
    for x, y in pts:
        got, want = fast._sample_xy(x, y), slow._sample_xy(x, y)
        assert got == want and all(math.copysign(1, a) == math.copysign(1, b) for a, b in zip(got, want))
        c0, r0 = math.floor((x + 1.5) / 0.25 - 0.5), math.floor((y - 0.5) / 0.25 - 0.5)
        blocks += bool(0 <= r0 < 11 and 0 <= c0 < 14 and (cl[r0:r0 + 2, c0:c0 + 2] > 0).all())
    assert blocks > 1000                          # the unrolled path was taken, often


def test_sampler_survives_pickle_and_deepcopy():
    """The sampler's flat read views are rebuilt on unpickling: the copy samples the same numbers."""
    import copy
    import pickle
    rng = np.random.default_rng(3)
    d = rng.normal(size=(6, 9, 2)).astype(np.float32)
    cl = rng.uniform(-0.5, 1.0, (6, 9)).astype(np.float32)
    s = FieldSampler(d, -d, cl, 0.3, (-1.0, 2.0))
    pts = rng.uniform([-1.2, 1.8], [1.9, 4.0], (50, 2))
    for twin in (pickle.loads(pickle.dumps(s)), copy.deepcopy(s)):
        for p in pts:
            assert [np.asarray(v).tolist() for v in twin.sample(p)] == [np.asarray(v).tolist() for v in s.sample(p)]


def test_sampler_refuses_bad_grids():
    z = np.zeros((3, 4, 2), np.float32)
    with pytest.raises(ValueError, match='dir_n'):
        FieldSampler(z, z[:, :3], np.ones((3, 4)), 1.0, (0, 0))
    with pytest.raises(ValueError, match='clearance'):
        FieldSampler(z, z, np.full((3, 4), np.nan), 1.0, (0, 0))
    with pytest.raises(ValueError, match='resolution'):
        FieldSampler(z, z, np.ones((3, 4)), 0.0, (0, 0))


def test_ray_clearance_exact_distances():
    res = 0.2
    free = np.ones((10, 20), bool)
    free[:, 10] = False   # x in [2.0, 2.2]
    free[8, :] = False    # y in [1.6, 1.8]
    z = np.zeros((10, 20, 2), np.float32)
    s = FieldSampler(z, z, clearance_of(free, res), res, (0.0, 0.0))
    assert math.isclose(s.ray_clearance([0.3, 0.5], [1.0, 0.0], 10.0), 1.7, abs_tol=1e-8)
    assert math.isclose(s.ray_clearance([0.3, 0.5], [3.0, 3.0], 10.0), 1.1 * math.sqrt(2), abs_tol=1e-8)
    assert math.isclose(s.ray_clearance([0.3, 0.5], [-1.0, 0.0], 10.0), 0.3, abs_tol=1e-8)  # map edge
    assert s.ray_clearance([0.3, 0.5], [1.0, 0.0], 0.5) == 0.5
    assert s.ray_clearance([2.1, 0.5], [1.0, 0.0], 5.0) == 0.0  # starts in a non-free cell
    with pytest.raises(ValueError):
        s.ray_clearance([0.3, 0.5], [0.0, 0.0], 1.0)


def test_ray_clearance_matches_fine_marching():
    rng = np.random.default_rng(2)
    res = 0.1
    free = rng.random((15, 15)) > 0.15
    z = np.zeros((15, 15, 2), np.float32)
    s = FieldSampler(z, z, clearance_of(free, res), res, (0.0, 0.0))
    step = 1e-4
    for _ in range(60):
        p = rng.uniform(0.0, 1.5, size=2)
        th = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(th), np.sin(th)])
        got = s.ray_clearance(p, d, 1.0)
        ts = np.arange(0.0, 1.0 + step, step)
        pts = p + ts[:, None] * d
        r = np.floor(pts[:, 1] / res).astype(int)
        c = np.floor(pts[:, 0] / res).astype(int)
        bad = (r < 0) | (r >= 15) | (c < 0) | (c >= 15)
        ok = ~bad
        bad[ok] = ~free[r[ok], c[ok]]
        want = ts[np.argmax(bad)] if bad.any() else 1.0
        assert want - step - 1e-9 <= got <= want + 1e-9, (p, d, got, want)


# --------------------------------------------------------------------------- Appendix B
def test_mixed_direction_endpoints_and_interior():
    d, n = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    u, k = mixed_direction(d, n, 0.0)
    assert_allclose(u, d, atol=1e-15) and k == 0.0
    u, k = mixed_direction(d, n, 1.0)
    assert_allclose(u, n, atol=1e-15) and k == 1.0
    u, k = mixed_direction(d, n, 0.3)
    v = 0.7 * d + 0.3 * n
    assert_allclose(u, v / np.linalg.norm(v), atol=1e-15) and k == 0.3


@pytest.mark.parametrize('k_req, k_want', [
    (0.5, 0.5 - MIN_MIX_NORM / 2), (0.499, 0.5 - MIN_MIX_NORM / 2), (0.502, 0.5 + MIN_MIX_NORM / 2),
    (0.2, 0.2),
])
def test_mixed_direction_vanishing_case(k_req, k_want):
    d = np.array([0.6, 0.8])
    u, k = mixed_direction(d, -d, k_req)
    assert 0.0 <= k <= 1.0
    assert math.isclose(np.linalg.norm(u), 1.0, rel_tol=1e-12)
    assert math.isclose(k, k_want, abs_tol=1e-12)
    assert np.linalg.norm((1 - k) * d - k * d) >= MIN_MIX_NORM * (1 - 1e-9)
    assert_allclose(u, d if k < 0.5 else -d, atol=1e-12)


def test_mixed_direction_nearly_opposite_and_one_zero():
    th = 1e-6
    d, n = np.array([1.0, 0.0]), np.array([-math.cos(th), math.sin(th)])
    u, k = mixed_direction(d, n, 0.5)
    assert math.isclose(np.linalg.norm(u), 1.0, rel_tol=1e-12) and 0.0 <= k <= 1.0
    assert np.linalg.norm((1 - k) * d + k * n) >= MIN_MIX_NORM * (1 - 1e-9)
    u, k = mixed_direction([0.0, 0.0], [0.0, 1.0], 0.0)   # Dirichlet zero: k moves just enough
    assert_allclose(u, [0.0, 1.0]) and math.isclose(k, MIN_MIX_NORM, rel_tol=1e-12)
    u, k = mixed_direction([0.0, 0.0], [0.0, 0.0], 0.4)   # inside the goal
    assert not u.any() and k == 0.4
    with pytest.raises(ValueError):
        mixed_direction(d, n, 1.5)


# --------------------------------------------------------------------------- controller law
def test_goal_cells_are_the_free_cells_with_both_directions_zero():
    """The sampler's goal mask: free, and every component of both directions zero (-0.0 is zero; one zero
    component is not enough), as ``ndarray.any`` over the components would say."""
    rng = np.random.default_rng(4)
    shape = (12, 17)
    dd = rng.choice(np.array([0.0, -0.0, 0.6, -1.0], np.float32), shape + (2,))
    dn = rng.choice(np.array([0.0, -0.0, 0.8], np.float32), shape + (2,))
    dd[:3], dn[:3] = 0.0, -0.0                     # whole rows of goal-like cells
    clearance = rng.choice(np.array([0.0, 0.3], np.float32), shape)
    s = FieldSampler(dd, dn, clearance, 0.1, (-1.0, 2.0))
    want = (clearance > 0) & ~dd.any(-1) & ~dn.any(-1)
    assert want.any() and (~want & (clearance > 0)).any()
    np.testing.assert_array_equal(s._goal, want)


def test_pd_law_in_open_space_and_in_the_goal():
    free = np.ones((20, 20), bool)
    field = uniform_field(free, [1.0, 0.0])
    s = FieldSampler(field, field, clearance_of(free, 0.2), 0.2, (0.0, 0.0))
    ctl = MixedController(s, ControllerParams(governor='directional', **CRUISE))
    acc, info = ctl.command([2.0, 2.0], [0.8, 0.1], 0.5)
    assert isinstance(info, ControlInfo) and info.mode == 'track' and info.speed_limit == 1.0
    assert_allclose(acc, [3.0 * 0.2, -3.0 * 0.1], atol=1e-15)
    assert_allclose(info.v_ref, [1.0, 0.0])
    z = np.zeros_like(field)
    ctl0 = MixedController(FieldSampler(z, z, clearance_of(free, 0.2), 0.2, (0.0, 0.0)),
                           ControllerParams(governor='directional', **CRUISE))
    acc, info = ctl0.command([2.0, 2.0], [0.1, -0.2], 0.5)   # no direction: brake to rest
    assert info.speed_limit == 0.0 and not info.v_ref.any()
    assert_allclose(acc, [-0.3, 0.6], atol=1e-15)


def vortex_sampler(rows=100, res=0.1):
    """Open square whose both fields turn counter-clockwise round its centre: streamlines are circles."""
    free = np.ones((rows, rows), bool)
    c = (np.arange(rows) + 0.5) * res - rows * res / 2
    x, y = np.meshgrid(c, c)
    r = np.hypot(x, y)
    field = np.stack([-y / r, x / r], axis=-1).astype(np.float32)
    return FieldSampler(field, field, clearance_of(free, res), res, (0.0, 0.0)), free, rows * res / 2


@pytest.mark.parametrize('radius', [1.5, 2.5])
def test_turn_feedforward_keeps_the_robot_on_a_curved_streamline(radius):
    """On circular streamlines the plain PD law lags outward until the velocity error pays for the turn;
    the feed-forward turns the velocity with the field, so the robot stays on its circle."""
    sampler, free, centre = vortex_sampler()
    drift = {}
    for ff in (0.0, 1.0):
        ctl = MixedController(sampler, ControllerParams(feedforward=ff))
        sim = PointMassSim(~free, 0.1, (0.0, 0.0), (-1.0, -1.0), SimParams(goal_radius=0.01))
        sim.reset(np.array([centre + radius, centre]), np.zeros(2))
        worst = 0.0
        for _ in range(150):                    # 15 s: up to the turn's speed limit, then round the circle
            acc, info = ctl.command(sim.pos, sim.vel, 0.0)
            assert info.mode == 'track' and np.hypot(*acc) <= 1.0 + 1e-12
            r = sim.step(acc)
            assert r.event is None
            worst = max(worst, abs(np.hypot(*(np.asarray(r.pos) - centre)) - radius))
        drift[ff] = worst
    # measured: 1.42 m without, 0.05 m (radius 1.5) and 0.07 m (2.5) with the feed-forward
    assert drift[1.0] < 0.04 * radius and drift[0.0] > 10 * drift[1.0], drift


def test_feedforward_zero_is_the_plain_pd_law():
    """feedforward = 0 adds nothing: the command is kp (s u - v) clipped to a_max, as the cruise setup measured
    it; the default adds the centripetal |v| min(s, |v|) / r toward the turn's centre."""
    sampler, _, centre = vortex_sampler()
    pos = [centre + 2.0, centre]
    s = MixedController(sampler, ControllerParams()).command(pos, [0.0, 1.0], 0.0)[1].speed_limit
    vel = [0.0, s]                              # on the circle at the reference speed: the PD asks nothing
    acc, info = MixedController(sampler, ControllerParams(feedforward=0.0)).command(pos, vel, 0.0)
    pd = 8.0 * (info.v_ref - vel)
    assert_allclose(acc, pd / max(1.0, np.hypot(*pd)), atol=1e-12)
    assert np.hypot(*acc) < 1e-6
    acc_on, info_on = MixedController(sampler, ControllerParams()).command(pos, vel, 0.0)
    assert info_on.speed_limit == info.speed_limit == s and info_on.mode == 'track'
    # (the forward difference over one step also brakes a little: the chord, 1 - cos of the step's turn)
    assert_allclose(acc_on, [-s * s / 2.0, 0.0], rtol=0.05, atol=0.04 * s * s)


def test_streamline_envelope_sets_no_limit_beyond_the_goal_cells():
    """The look-ahead ends where the streamline enters a goal cell (free, both directions zero): the trial ends
    there, so a turn the field makes on the goal's far side must not slow the approach."""
    rows, cols, res = 30, 60, 0.2
    free = np.ones((rows, cols), bool)
    clr = clearance_of(free, res)
    straight = uniform_field(free, [1.0, 0.0])
    turning = straight.copy()
    turning[:, 31:] = (0.0, -1.0)                 # beyond the goal the field turns a right angle
    for f in (straight, turning):
        f[13:17, 30] = 0.0                        # the goal cells: one column thick (x 6.0 .. 6.2), so no
                                                  # sample on the way is all goal (zero): it turns there
    start, vel = [3.0, 3.0], [3.0, 0.0]           # 3 m/s, 3 m before the goal: the turn is within reach
    limits = []
    for f in (straight, turning):
        ctl = MixedController(FieldSampler(f, f, clr, res, (0.0, 0.0)), ControllerParams())
        limits.append(ctl.command(start, vel, 0.0)[1].speed_limit)
    assert limits[0] == limits[1]
    assert limits[0] > 3.0                        # nothing ahead limits it: above the current speed
    # the same turn before the goal does limit it (the look-ahead does see that far)
    early = straight.copy()
    early[:, 25:30] = (0.0, -1.0)
    ctl = MixedController(FieldSampler(early, early, clr, res, (0.0, 0.0)), ControllerParams())
    assert ctl.command(start, vel, 0.0)[1].speed_limit < 0.8 * limits[0]


@pytest.mark.parametrize('mode', ['streamline', 'directional', 'isotropic', 'off'])
@pytest.mark.parametrize('safety_filter', [True, False])
def test_acceleration_bounded_and_deterministic(mode, safety_filter):
    rng = np.random.default_rng(3)
    res = 0.2
    free = rng.random((20, 20)) > 0.2
    dd = rng.normal(size=(20, 20, 2)).astype(np.float32)
    dn = rng.normal(size=(20, 20, 2)).astype(np.float32)
    dd[~free] = 0
    dn[~free] = 0
    s = FieldSampler(dd, dn, clearance_of(free, res), res, (0.0, 0.0))
    prm = ControllerParams(governor=mode, safety_filter=safety_filter, a_max=0.7, v_max=2.0)
    ctl = MixedController(s, prm)
    modes = set()
    for _ in range(1500):
        p = rng.uniform(-0.5, 4.5, size=2)
        v = rng.normal(size=2) * rng.choice([0.1, 1.0, 5.0])
        k = float(rng.uniform())
        acc, info = ctl.command(p, v, k)
        assert np.all(np.isfinite(acc))
        assert max(np.linalg.norm(acc), np.hypot(*acc), math.hypot(*acc)) <= 0.7
        assert 0.0 <= info.k_used <= 1.0 and 0.0 <= info.speed_limit <= 2.0
        acc2, info2 = ctl.command(p, v, k)
        assert np.array_equal(acc, acc2) and info2 == info[:1] + info2[1:2] + info[2:]
        modes.add(info.mode)
    # every branch of the filter was exercised, or none when it is off (the streamline envelope brakes
    # for the turns of these random fields early enough that the filter never needs to keep the turn);
    # the creep where a wall lies within the margin of a slow robot (the isotropic envelope: a random state
    # that slow and that close to a wall is rare), never without a margin to give up ('off')
    if mode in ('streamline', 'directional'):
        assert 'creep' in modes, modes
    elif mode == 'off':
        assert 'creep' not in modes, modes
    modes.discard('creep')
    if mode == 'streamline' and safety_filter:
        assert {'track', 'brake'} <= modes <= {'track', 'turn_brake', 'brake'}, modes
    else:
        assert modes == ({'track', 'turn_brake', 'brake'} if safety_filter else {'track'})


def test_command_refuses_bad_inputs():
    free = np.ones((5, 5), bool)
    f = uniform_field(free, [1.0, 0.0])
    ctl = MixedController(FieldSampler(f, f, clearance_of(free, 0.2), 0.2, (0.0, 0.0)))
    for args in (([0.5, 0.5], [0.0, 0.0], -0.1), ([0.5, 0.5], [0.0, 0.0], float('nan')),
                 ([float('nan'), 0.5], [0.0, 0.0], 0.5), ([0.5, 0.5], [0.0, float('inf')], 0.5)):
        with pytest.raises(ValueError):
            ctl.command(*args)


# --------------------------------------------------------------------------- governor in closed loop
@pytest.mark.parametrize('mode', ['directional', 'isotropic', 'off'])
@pytest.mark.parametrize('creep_margin', [0.1, 0.02])
def test_governor_stops_before_a_dead_end(mode, creep_margin):
    """Straight field into a dead end: with the safety filter, any envelope stops short of the wall. It
    keeps the margin; with the creep (creep_margin below the margin) it then creeps on at walking pace to
    the creep margin, as it would into a passage that turns there ('off' has no margin to give up)."""
    res = 0.2
    blocked, ctl = corridor(8, 40, res, mode, end_wall=30, creep_margin=creep_margin)   # wall ahead at x = 6.0
    sim = PointMassSim(blocked, res, (0.0, 0.0), (7.0, 0.9), SimParams(goal_radius=0.1))
    r, modes = run_episode(ctl, sim, [0.5, 0.9], steps=400)
    assert r.event is None, r
    assert np.linalg.norm(r.vel) < 1e-3
    kept = 0.1 if mode == 'off' else creep_margin
    assert 6.0 - kept - 0.3 < r.pos[0] < 6.0 - kept        # came close, kept the (creep) margin
    assert modes[0] == 'track'
    assert ('creep' in modes) == (kept < 0.1), modes


def test_without_governor_the_dead_end_crashes():
    res = 0.2
    blocked, ctl = corridor(8, 40, res, 'off', end_wall=30, safety_filter=False)
    sim = PointMassSim(blocked, res, (0.0, 0.0), (7.0, 0.9), SimParams(goal_radius=0.1))
    r, _ = run_episode(ctl, sim, [0.5, 0.9], steps=400)
    assert r.event == 'crash'


def test_directional_governor_runs_beside_a_wall_faster_than_isotropic():
    """Wall-parallel corridor, robot 1.5 cells from the wall: only the isotropic rule throttles it."""
    res = 0.2
    times = {}
    for mode in ('directional', 'isotropic'):
        blocked, ctl = corridor(10, 60, res, mode)
        sim = PointMassSim(blocked, res, (0.0, 0.0), (10.5, 0.5), SimParams(goal_radius=0.3))
        r, _ = run_episode(ctl, sim, [0.5, 0.5], steps=600)   # y = 0.5: 0.3 m above the wall top
        assert r.event == 'goal', (mode, r)
        times[mode] = r.t
    assert times['directional'] < 0.7 * times['isotropic'], times


def test_directional_filter_never_crashes_on_adversarial_fields():
    """Random obstacles, a random direction per cell, a random k every step, starts inside the envelope:
    the safety filter keeps every episode crash-free; the unguarded controller crashes."""
    rng = np.random.default_rng(5)
    res, rows, cols = 0.2, 24, 24
    free = random_blocks(rng, rows, cols, 10, 4)
    s = random_direction_sampler(rng, free, res)
    crashes = {}
    variants = {'streamline': ('streamline', True, 2.0), 'streamline, no cap': ('streamline', True, 0.0),
                'directional': ('directional', True, 2.0), 'isotropic': ('isotropic', True, 2.0),
                'filter only': ('off', True, 2.0), 'unguarded': ('off', False, 2.0)}
    for name, (mode, safety, cap) in variants.items():
        ctl = MixedController(s, ControllerParams(v_max=cap, governor=mode, safety_filter=safety))
        crashes[name], _ = adversarial_episodes(ctl, free, res, np.random.default_rng(6), 25)
    assert crashes['streamline'] == crashes['streamline, no cap'] == 0, crashes
    assert crashes['directional'] == crashes['isotropic'] == crashes['filter only'] == 0, crashes
    assert crashes['unguarded'] >= 5, crashes


def _constant_field_controller(blocked, res, direction, **kw):
    free = ~blocked
    field = uniform_field(free, np.asarray(direction) / np.linalg.norm(direction))
    sampler = FieldSampler(field, field, clearance_of(free, res), res, (0.0, 0.0))
    return MixedController(sampler, ControllerParams(**{'governor': 'directional', 'kp': 3.0, **kw}))


def test_directional_slides_along_a_wall_the_field_leans_into():
    """A field leaning 5 degrees into the wall, robot 9 mm from it (where wall hugging at speed can end
    up): braking along u alone would stop it for good; the envelope slides it along the wall instead."""
    res = 0.2
    blocked = np.zeros((10, 60), bool)
    blocked[0, :] = True                                    # wall top at y = 0.2
    th = math.radians(5.0)
    ctl = _constant_field_controller(blocked, res, [math.cos(th), -math.sin(th)], v_max=2.0)
    sim = PointMassSim(blocked, res, (0.0, 0.0), (8.0, 0.25), SimParams(goal_radius=0.1))
    r, modes = run_episode(ctl, sim, [1.0, 0.209], steps=600)
    assert r.event == 'goal', r
    assert r.t < 7.0 / 2.0 + 4.0                            # 7 m: cruising at 2 m/s plus accelerating


@pytest.mark.parametrize('start_y, case', [
    (1.126, 'u hits the wall beside the robot after 1.6 cm: slide down along it'),
    (1.010, 'u passes just below the jamb: the blocked side must not stop it'),
])
def test_directional_gets_past_a_door_jamb(start_y, case):
    """Robot 3 mm beside the end of a wall (a door jamb), field pointing down past the jamb."""
    res = 0.2
    blocked = np.zeros((20, 30), bool)
    blocked[5:, 10:] = True                                 # wall x >= 2.0 above y = 1.0, corner (2, 1)
    ctl = _constant_field_controller(blocked, res, [0.19, -0.98], v_max=2.0)
    sim = PointMassSim(blocked, res, (0.0, 0.0), (2.2, 0.35), SimParams(goal_radius=0.15))
    r, _ = run_episode(ctl, sim, [1.997, start_y], steps=300)
    assert r.event == 'goal', (case, r)
    assert r.t < 3.0, case


def _streamline_speed_plain(ctl, px, py, ux, uy, k, speed, lead):
    """MixedController._streamline_speed with its loop through the sampler's own methods and _mix_xy
    (its form before they were written out in the loop): the reference it must equal to the bit."""
    from mixing_policy.controller import _mix_xy
    p, smp = ctl._params, ctl._sampler
    bfa2, alat, margin = ctl._bfa2, ctl._alat, p.margin + lead
    s_hi = min(ctl._cap, speed + ctl._probe)
    s2 = s_hi * s_hi
    reach = s2 / bfa2 + margin + smp._res
    n = p.lookahead_points
    h = max(0.5 * smp._res, reach / n)
    x, y, dx, dy, sigma = px, py, ux, uy, 0.0
    for _ in range(n):
        nxt = smp._slide_step(x, y, dx, dy, h)
        if nxt is None:
            return math.sqrt(min(s2, bfa2 * max(sigma - margin, 0.0)))
        nx_, ny_ = nxt
        if smp._in_goal_xy(nx_, ny_):
            break
        sigma += h
        ex, ey, _k = _mix_xy(*smp._sample_xy(nx_, ny_)[:4], k, MIN_MIX_NORM)
        if ex == 0.0 and ey == 0.0:
            break
        cosang = dx * ex + dy * ey
        if cosang < 1.0:
            ang = math.acos(max(cosang, -1.0))
            if ang > 1e-6:
                lim2 = alat * h / ang + bfa2 * max(sigma - h - lead, 0.0)
                if lim2 < s2:
                    s2 = lim2
        if bfa2 * (sigma - lead) >= s2:
            break
        x, y, dx, dy = nx_, ny_, ex, ey
    return math.sqrt(s2)


def test_streamline_envelope_loop_gives_the_bits_of_the_plain_loop():
    """The look-ahead with the slide step, the goal test and the mix written out in its loop: the same
    limit, bit for bit, as the plain loop, on random walls, a goal, opposing fields (vanishing mixes)
    and every speed, including steps that slide along a face and stop at a wall."""
    from mixing_policy.controller import _mix_xy
    rng = np.random.default_rng(21)
    res, rows, cols = 0.2, 30, 30
    free = random_blocks(rng, rows, cols, 14, 5)
    dd = rng.normal(size=(rows, cols, 2))
    dd /= np.linalg.norm(dd, axis=-1, keepdims=True)
    dn = -dd + 0.05 * rng.normal(size=(rows, cols, 2))      # nearly opposite: mixes near k = 0.5 vanish
    dn /= np.linalg.norm(dn, axis=-1, keepdims=True)
    goal = np.zeros((rows, cols), bool)
    goal[12:15, 12:15] = True
    free[goal] = True
    dd[~free | goal] = 0
    dn[~free | goal] = 0
    s = FieldSampler(dd, dn, clearance_of(free, res), res, (-2.0, 1.0))
    ctl = MixedController(s, ControllerParams())
    outcomes = {'vanishing': 0, 'near_stop': 0}
    for _ in range(3000):
        px, py = rng.uniform([-2.0, 1.0], [-2.0 + cols * res, 1.0 + rows * res])
        if not s._is_free_xy(px, py):
            continue
        k = float(rng.choice([0.0, 1.0, 0.5, rng.uniform()]))
        ddx, ddy, dnx, dny, _ = s._sample_xy(px, py)
        ux, uy, k_used = _mix_xy(ddx, ddy, dnx, dny, k, MIN_MIX_NORM)
        if ux == 0.0 and uy == 0.0:
            continue
        outcomes['vanishing'] += k_used != k
        speed = float(rng.uniform(0.0, 6.0))
        lead = speed * ctl._params.dt
        got = ctl._streamline_speed(px, py, ux, uy, k_used, speed, lead)
        want = _streamline_speed_plain(ctl, px, py, ux, uy, k_used, speed, lead)
        assert got == want, (px, py, k, speed, got, want)
        outcomes['near_stop'] += got < 0.3                  # a wall (or the mix) stops it within reach
    assert outcomes['vanishing'] > 50 and outcomes['near_stop'] > 50, outcomes


# --------------------------------------------------------------------------- the creep
#: Around the cell R where pure Dirichlet stood still on the TurtleBot3 world with thirty SLAM speckles
#: (seed 1; tests/test_cli.py), 0.05 m cells, the robot's radius grown in ('#': blocked, top row first):
#: the passage turns up and to the left within less than the 0.1 m margin.
SPECKLE_GAP = """\
.....############
.....############
.....############
......###########
.......##########
.........#######.
..#####.R........
.#######.........
.#######.........
.#######.........
.#######.........
.#######.........
..#####.........."""


@pytest.mark.parametrize('direction', [(-0.55, 0.84), (-1.0, 1.0), (-0.3, 1.0)])
def test_the_creep_gets_through_a_passage_that_turns_within_the_margin(direction):
    """In front of the speckle gap no speed keeps the 0.1 m margin: at rest the robot stood there until the
    timeout, from every start and along every direction through it. Near rest it now keeps creep_margin
    (0.02 m) instead and creeps through (a few steps), without a crash; creep_margin = margin is the old
    controller, which stands still."""
    res = 0.05
    rows = SPECKLE_GAP.splitlines()[::-1]                                    # row 0 = bottom
    blocked = np.pad(np.array([[ch == '#' for ch in row] for row in rows]), 3)
    r0 = next(i for i, row in enumerate(rows) if 'R' in row) + 3
    c0 = rows[r0 - 3].index('R') + 3
    rx, ry = (c0 + 0.5) * res, (r0 + 0.5) * res
    free = ~blocked
    field = uniform_field(free, np.asarray(direction) / np.linalg.norm(direction))
    sampler = FieldSampler(field, field, clearance_of(free, res), res, (0.0, 0.0))
    for creep_margin, arrives in ((0.02, True), (0.1, False)):
        ctl = MixedController(sampler, ControllerParams(creep_margin=creep_margin))
        sim = PointMassSim(blocked, res, (0.0, 0.0), (rx - 0.35, ry + 0.35), SimParams(goal_radius=0.1))
        for start in ((rx, ry), (rx + 0.1, ry - 0.1), (rx + 0.2, ry - 0.15), (rx + 0.3, ry)):
            r, modes = run_episode(ctl, sim, start, steps=300)
            if arrives:
                assert r.event == 'goal' and r.t < 6.0, (start, r)
                assert 1 <= modes.count('creep') <= 10, modes
            else:
                assert r.event is None and np.hypot(*r.vel) < 1e-6, (start, r)   # stands for good
                assert 'creep' not in modes


def test_the_creep_never_crashes_on_adversarial_speckle():
    """SLAM-like speckle on 0.05 m cells (single blocked cells and small clusters, gaps narrower than the
    margin everywhere), a random direction per cell and a random k every step, starts inside the
    envelope: the creep margin keeps the safety filter's invariant, so no episode crashes, and the creep
    is used."""
    rng = np.random.default_rng(8)
    res, rows, cols = 0.05, 60, 60
    free = random_blocks(rng, rows, cols, 160, 2)
    s = random_direction_sampler(rng, free, res)
    for governor in ('streamline', 'directional'):
        ctl = MixedController(s, ControllerParams(governor=governor, v_max=0.0 if governor == 'streamline' else 2.0))
        crashes, modes = adversarial_episodes(ctl, free, res, np.random.default_rng(9), 40)
        assert crashes == 0, (governor, crashes)
        assert modes['creep'] >= 20, (governor, modes)
