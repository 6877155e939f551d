"""Unit tests of mixing_policy.learner and mixing_policy.session: the RBF Q network, network inversion,
the Q(lambda) update, and the learning session's schedule, determinism and checkpoints (ROS-free)."""

import copy
import io
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from mixing_policy.profile import min_time_lower_bound
from numpy.testing import assert_allclose

sys.path.insert(0, str(Path(__file__).resolve().parent))
import policy_test_paths  # noqa: E402,F401  (first: it puts the sources here on sys.path)

from mixing_policy.controller import ControllerParams, FieldSampler, MixedController  # noqa: E402
from mixing_policy.learner import (  # noqa: E402
    HarmonicLearner,
    LearnerConfig,
    RBFQNetwork,
    linear_schedule,
    seed_everything,
)
from mixing_policy.session import GridInfo, LearningSession, SessionConfig  # noqa: E402
from robot_sim.dynamics import PointMassSim, SimParams  # noqa: E402

from conftest import clearance_of  # noqa: E402


@pytest.fixture(autouse=True, scope='module')
def _one_torch_thread():
    """The network's ops are tiny; multi-threaded MKL on a loaded machine makes them ~1000x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


BOUNDS = (0.0, 0.0, 4.0, 3.0)       # x0, y0, width, height (m)
V_MAX = 1.0


K5 = LearnerConfig(n_k=5)
"""Five k centres (at 0, 0.25, ..., 1): the layer the known-function inversion tests are written for."""


def learner(cfg=None, baseline=None):
    return HarmonicLearner(cfg or LearnerConfig(), BOUNDS, V_MAX, baseline)


def set_weight(lrn, w):
    with torch.no_grad():
        lrn.net.weight.copy_(torch.as_tensor(np.asarray(w, float)))


def random_state(rng):
    return rng.uniform(BOUNDS[:2], BOUNDS[2:]), rng.uniform(-V_MAX, V_MAX, 2)


# --------------------------------------------------------------------------- config
# (bad values, and agreement with the node's learner.* parameters: tests/test_settings.py)
def test_learner_config_defaults_and_schedule():
    cfg = LearnerConfig()
    assert cfg.as_dict()['n_k'] == 9 and cfg.as_dict() == LearnerConfig().as_dict()
    LearnerConfig(alpha=1.0, lam=0.0, gamma=1.0, n_x=1)   # the closed ends are allowed
    assert_allclose([linear_schedule(0.3, 0.05, 200, t) for t in (-5, 0, 200, 201, 10_000)],
                    [0.3, 0.3, 0.05, 0.05, 0.05], rtol=1e-12)
    assert math.isclose(linear_schedule(0.3, 0.05, 200, 50), 0.3 - 0.25 * 0.25, rel_tol=1e-12)
    with pytest.raises(ValueError):
        SessionConfig(trials=0)
    with pytest.raises(ValueError):
        SessionConfig(eval_every=0)


def test_seed_everything():
    a = seed_everything(7)
    ta = torch.rand(3)
    b = seed_everything(7)
    assert torch.equal(ta, torch.rand(3))
    assert a.random() == b.random()
    assert seed_everything(8).random() != seed_everything(7).random()


# --------------------------------------------------------------------------- network
def test_network_shapes_and_normalised_features():
    cfg = LearnerConfig(n_x=4, n_y=3, n_v=2, n_k=5)
    net = RBFQNetwork(cfg)
    assert net.weight.shape == (4 * 3 * 2 * 2, 5) and net.n_state == 48
    torch.manual_seed(0)
    s = torch.rand(7, 3, 4, dtype=torch.float64) * torch.tensor([1.0, 1.0, 2.0, 2.0]) - torch.tensor(
        [0.0, 0.0, 1.0, 1.0])
    k = torch.rand(7, 3, dtype=torch.float64)
    phi, psi = net.state_features(s), net.k_features(k)
    assert phi.shape == (7, 3, 48) and psi.shape == (7, 3, 5)
    assert net(s, k).shape == (7, 3)
    assert_allclose(phi.sum(-1).numpy(), 1.0, atol=1e-12)
    assert_allclose(psi.sum(-1).numpy(), 1.0, atol=1e-12)
    assert (phi > 0).all() and (psi > 0).all()
    # centres: x, y over [0, 1], velocities over [-1, 1], k over [0, 1]
    assert_allclose(net.ck.numpy(), [0.0, 0.25, 0.5, 0.75, 1.0])
    assert_allclose(net.cv.numpy(), [-1.0, 1.0])
    # a unit sitting exactly on a centre is the most active one
    on = torch.tensor([net.cx[2], net.cy[1], net.cv[0], net.cv[1]], dtype=torch.float64)
    assert int(net.state_features(on).argmax()) == ((2 * 3 + 1) * 2 + 0) * 2 + 1
    assert int(net.k_features(torch.tensor(0.75, dtype=torch.float64)).argmax()) == 3


def test_forward_is_the_explicit_double_sum_and_linear_in_weights():
    cfg = LearnerConfig(n_x=3, n_y=2, n_v=2, n_k=4)
    net = RBFQNetwork(cfg)
    rng = np.random.default_rng(1)
    w1 = rng.normal(size=net.weight.shape)
    w2 = rng.normal(size=net.weight.shape)
    s = torch.as_tensor(rng.uniform([0, 0, -1, -1], [1, 1, 1, 1], size=(20, 4)))
    k = torch.as_tensor(rng.uniform(0, 1, 20))

    def fwd(w):
        with torch.no_grad():
            net.weight.copy_(torch.as_tensor(w))
            return net(s, k).numpy()

    out = fwd(w1)
    phi, psi = net.state_features(s).numpy(), net.k_features(k).numpy()
    for n in range(20):
        want = sum(w1[i, j] * phi[n, i] * psi[n, j] for i in range(net.n_state) for j in range(cfg.n_k))
        assert math.isclose(out[n], want, rel_tol=1e-12, abs_tol=1e-12)
    assert_allclose(fwd(2.5 * w1 - 0.75 * w2), 2.5 * out - 0.75 * fwd(w2), atol=1e-12)
    assert_allclose(fwd(np.zeros_like(w1)), 0.0)
    # a constant weight matrix is a constant function (both feature layers sum to one)
    assert_allclose(fwd(np.full_like(w1, -3.0)), -3.0, atol=1e-12)


def test_learner_q_views_agree():
    lrn = learner(baseline=lambda x, y: -0.5 * x)
    rng = np.random.default_rng(2)
    set_weight(lrn, rng.normal(size=lrn.net.weight.shape))
    for _ in range(20):
        pos, vel = random_state(rng)
        ks = rng.uniform(0, 1, 6)
        qv = lrn.q_values(pos, vel, ks)
        norm = torch.tensor([pos[0] / 4.0, pos[1] / 3.0, vel[0], vel[1]], dtype=torch.float64)
        assert_allclose(lrn.normalise(pos, vel).numpy(), norm.numpy(), atol=1e-15)
        with torch.no_grad():
            net_q = lrn.net(norm.expand(6, 4), torch.as_tensor(ks)).numpy()
        assert_allclose(qv, net_q - 0.5 * pos[0], atol=1e-12)
        for kk, q in zip(ks, qv):
            assert math.isclose(lrn.q(pos, vel, kk), q, abs_tol=1e-12)
            f = lrn.features(pos, vel, kk)
            assert f.shape == lrn.net.weight.shape and math.isclose(float(f.sum()), 1.0, rel_tol=1e-12)


# --------------------------------------------------------------------------- inversion
def brute_force_argmax(lrn, pos, vel):
    ks = np.linspace(0.0, 1.0, 10001)
    qs = lrn.q_values(pos, vel, ks)
    return ks[int(np.argmax(qs))], float(qs.max())


def dense_argmax(lrn, pos, vel):
    ks = np.linspace(0.0, 1.0, lrn.cfg.dense_k)
    qs = lrn.q_values(pos, vel, ks)
    return ks[int(np.argmax(qs))], float(qs.max())


@pytest.mark.parametrize('values, k_near', [
    ([-9.0, -4.0, -1.0, 0.0, -1.0], 0.75),     # peak at centre 3 of 5
    ([-1.0, 0.0, -1.0, -4.0, -9.0], 0.25),     # peak at centre 1 of 5
    ([-4.0, -3.0, -2.0, -1.0, 0.0], 1.0),      # increasing: max at the boundary k = 1
    ([0.0, -1.0, -2.0, -3.0, -4.0], 0.0),      # decreasing: max at k = 0
    ([0.0, -5.0, -5.0, -5.0, -0.5], 0.0),      # two maxima at the ends, the left one higher
])
def test_greedy_finds_the_argmax_of_a_known_function(values, k_near):
    lrn = learner(K5, baseline=lambda x, y: -2.0)
    w = np.tile(np.asarray(values), (lrn.net.n_state, 1))   # Q(s, k) = sum_j values_j psi_j(k) - 2
    set_weight(lrn, w)
    rng = np.random.default_rng(3)
    for _ in range(5):
        pos, vel = random_state(rng)
        k, q = lrn.greedy(pos, vel)
        kb, qb = brute_force_argmax(lrn, pos, vel)
        kd, qd = dense_argmax(lrn, pos, vel)
        assert abs(k - k_near) <= 0.05, (k, k_near)
        assert abs(k - kb) <= 0.02 and abs(k - kd) <= 0.02, (k, kb, kd)
        assert abs(k - kb) <= 2e-3
        assert q >= qd - 1e-12 and qb - 1e-6 <= q <= qb + 1e-6
        assert math.isclose(q, lrn.q(pos, vel, k), abs_tol=1e-12)
        if k_near in (0.0, 1.0):
            assert k == k_near                      # clamped exactly onto the boundary
    assert lrn.stats['inversions'] == 5 and lrn.stats['inversion_disagreements'] == 0


def test_greedy_matches_brute_force_on_random_weights():
    lrn = learner()
    rng = np.random.default_rng(4)
    for _ in range(120):
        set_weight(lrn, rng.normal(size=lrn.net.weight.shape))
        pos, vel = random_state(rng)
        k, q = lrn.greedy(pos, vel)
        kb, qb = brute_force_argmax(lrn, pos, vel)
        kd, qd = dense_argmax(lrn, pos, vel)
        assert 0.0 <= k <= 1.0
        assert q >= qd - 1e-12                       # never worse than the dense grid
        assert qb - 1e-6 <= q <= qb + 1e-6           # the global maximum up to the grids' resolution
        assert abs(k - kb) <= 2e-3 or abs(qb - q) < 1e-6   # (two near-equal peaks: either will do)
        assert abs(k - kd) <= 1.0 / (lrn.cfg.dense_k - 1) + 1e-9 or abs(qd - q) < 1e-6
        assert math.isclose(q, lrn.q(pos, vel, k), abs_tol=1e-12)
        assert math.isclose(q, float(lrn.q_values(pos, vel, [k])[0]), abs_tol=1e-12)


def test_greedy_batch_equals_greedy():
    lrn = learner(K5, baseline=lambda x, y: -x - y)  # the baseline does not move the argmax
    rng = np.random.default_rng(5)
    set_weight(lrn, rng.normal(size=lrn.net.weight.shape))
    states = np.column_stack([rng.uniform(0, 4, 300), rng.uniform(0, 3, 300), rng.uniform(-1, 1, (300, 2))])
    kb = lrn.greedy_batch(states)
    assert kb.shape == (300,)
    ks = np.array([lrn.greedy(s[:2], s[2:])[0] for s in states])
    assert_allclose(kb, ks, atol=1e-6)
    # and for the known peaked function
    set_weight(lrn, np.tile([-9.0, -4.0, -1.0, 0.0, -1.0], (lrn.net.n_state, 1)))
    assert_allclose(lrn.greedy_batch(states[:20]), [lrn.greedy(s[:2], s[2:])[0] for s in states[:20]],
                    atol=1e-6)


@pytest.mark.parametrize('kind', ['harmonic', 'primitive'])
def test_greedy_batch_in_blocks_gives_every_state_the_bits_of_one_block(kind, monkeypatch):
    """The k map of a large map goes through greedy_batch in blocks of BATCH_ROWS states (the features of
    all states at once were 2.2 GB on the Nav2 depot): every state's result is that of one call on all."""
    from mixing_policy.learner import PrimitiveLearner
    lrn = learner() if kind == 'harmonic' else PrimitiveLearner(LearnerConfig(), BOUNDS, V_MAX)
    rng = np.random.default_rng(11)
    set_weight(lrn, rng.normal(size=lrn.net.weight.shape))
    states = np.column_stack([rng.uniform(0, 4, 997), rng.uniform(0, 3, 997), rng.uniform(-1, 1, (997, 2))])
    states[::3, 2:] = 0.0                            # the k map's states: at rest
    whole = lrn.greedy_batch(states)
    for rows in (1, 7, 64, 500):
        monkeypatch.setattr(HarmonicLearner, 'BATCH_ROWS', rows)
        got = lrn.greedy_batch(states)
        assert got.shape == whole.shape and np.array_equal(got, whole), rows


# --------------------------------------------------------------------------- update
@pytest.mark.parametrize('alpha', [0.5, 0.2])
def test_terminal_update_converges_at_the_exact_geometric_rate(alpha):
    lrn = learner(LearnerConfig(alpha=alpha))
    pos, vel, k = np.array([1.3, 0.7]), np.array([0.2, -0.4]), 0.3
    assert lrn.q(pos, vel, k) == 0.0
    err = 0.0 - (-1.0)
    for n in range(6):
        q_before = lrn.q(pos, vel, k)
        m = lrn.update(pos, vel, k, reward=-1.0, duration=1.0, q_next=None, cut_traces=True)
        assert math.isclose(m['train/q'], q_before, abs_tol=1e-12)
        assert math.isclose(m['train/td_error'], -1.0 - q_before, abs_tol=1e-12)
        err *= 1.0 - alpha
        assert math.isclose(lrn.q(pos, vel, k) + 1.0, err, rel_tol=1e-9, abs_tol=1e-12), n
        assert not lrn.trace.any()                  # cut after a terminal step
    for _ in range(94):
        lrn.update(pos, vel, k, -1.0, 1.0, None, True)
    assert math.isclose(lrn.q(pos, vel, k), -1.0, abs_tol=2 * (1.0 - alpha) ** 100)
    assert lrn.stats['updates'] == 100


def test_terminal_update_with_a_baseline():
    """With V0(s) = -3 the target is still the reward: the network learns the excess +2."""
    lrn = learner(baseline=lambda x, y: -3.0)
    pos, vel, k = np.array([2.0, 1.0]), np.zeros(2), 0.9
    assert lrn.q(pos, vel, k) == -3.0
    lrn.update(pos, vel, k, -1.0, 1.0, None, True)
    assert math.isclose(lrn.q(pos, vel, k), -3.0 + 0.5 * 2.0, abs_tol=1e-12)
    for _ in range(60):
        lrn.update(pos, vel, k, -1.0, 1.0, None, True)
    assert math.isclose(lrn.q(pos, vel, k), -1.0, abs_tol=1e-9)


S1 = (np.array([0.1, 0.1]), np.zeros(2))
S2 = (np.array([3.9, 2.9]), np.zeros(2))            # opposite corner: the features barely overlap


@pytest.mark.parametrize('gamma', [1.0, 0.9])
def test_two_step_chain_bootstraps(gamma):
    """s1 -> s2 -> terminal, reward -1 per step: Q(s1, k) -> -1 + gamma * max_k Q(s2, k) = -1 - gamma."""
    lrn = learner(LearnerConfig(gamma=gamma, n_k=5))        # six k samples pin the five centres
    k1 = 0.4
    errors = []
    for _ in range(150):
        q_next = lrn.greedy(*S2)[1]
        lrn.update(*S1, k1, -1.0, 1.0, q_next, True)
        for k2 in np.linspace(0.0, 1.0, 6):                 # fit Q(s2, .) = -1 for every k
            lrn.update(*S2, k2, -1.0, 1.0, None, True)
        errors.append(abs(lrn.q(*S1, k1) + 1.0 + gamma))
    assert_allclose(lrn.q_values(*S2, np.linspace(0, 1, 21)), -1.0, atol=1e-4)
    assert math.isclose(lrn.greedy(*S2)[1], -1.0, abs_tol=1e-4)
    assert math.isclose(lrn.q(*S1, k1), -1.0 - gamma, abs_tol=1e-4)
    assert errors[-1] < 1e-3 * errors[0]


def test_eligibility_trace_credits_the_previous_decision():
    cfg = LearnerConfig(alpha=0.5, lam=0.7, gamma=1.0)
    k1, k2 = 0.2, 0.8
    for cut in (False, True):
        lrn = learner(cfg)
        lrn.begin_trial()
        lrn.update(*S1, k1, 0.0, 1.0, 0.0, cut)          # delta = 0: no change, only the trace
        assert lrn.q(*S1, k1) == 0.0
        assert bool(lrn.trace.any()) is (not cut)
        f1, f2 = lrn.features(*S1, k1), lrn.features(*S2, k2)
        lrn.update(*S2, k2, -1.0, 1.0, None, True)       # delta = -1 at s2
        assert math.isclose(lrn.q(*S2, k2), -0.5, abs_tol=1e-9)
        want = 0.0 if cut else -0.5 * 0.7 * float((f1 * f1).sum()) / float((f2 * f2).sum())
        assert math.isclose(lrn.q(*S1, k1), want, abs_tol=1e-9), (cut, lrn.q(*S1, k1), want)
        if not cut:
            assert want < -1e-3
    lrn.begin_trial()
    assert not lrn.trace.any()


def test_learner_state_dict_round_trip():
    a = learner()
    rng = np.random.default_rng(6)
    for _ in range(5):
        pos, vel = random_state(rng)
        a.update(pos, vel, rng.uniform(), -1.0, 0.5, None, True)
    sd = a.state_dict()
    b = learner()
    b.load_state_dict(sd)
    assert torch.equal(a.net.weight, b.net.weight) and b.stats == a.stats
    a.update(*S1, 0.5, -1.0, 1.0, None, True)           # the checkpoint is a copy
    assert torch.equal(sd['weight'], b.net.weight) and not torch.equal(a.net.weight, b.net.weight)
    with pytest.raises(ValueError):
        learner(LearnerConfig(alpha=0.4)).load_state_dict(sd)


# --------------------------------------------------------------------------- a small synthetic world
RES = 0.2
ROWS, COLS = 12, 20                                   # 2.4 m x 4 m open room
GOAL = (3.5, 1.2)
STARTS = [(0.5, 0.6), (0.5, 1.8)]
MAX_STEPS = 150


class World:
    """Open room, goal disc near the right wall; 'Dirichlet' points at the goal, 'Neumann' spirals in."""

    def __init__(self):
        free = np.ones((ROWS, COLS), bool)
        yc = (np.arange(ROWS) + 0.5) * RES
        xc = (np.arange(COLS) + 0.5) * RES
        X, Y = np.meshgrid(xc, yc)
        to_goal = np.stack([GOAL[0] - X, GOAL[1] - Y], -1)
        dist = np.linalg.norm(to_goal, axis=-1)
        goal = dist <= 0.3
        dd = to_goal / np.maximum(dist, 1e-9)[..., None]
        c, s = math.cos(0.5), math.sin(0.5)
        dn = np.stack([c * dd[..., 0] - s * dd[..., 1], s * dd[..., 0] + c * dd[..., 1]], -1)
        dd[goal | ~free] = 0.0
        dn[goal | ~free] = 0.0
        self.dd, self.dn = dd.astype(np.float32), dn.astype(np.float32)
        self.free, self.goal = free, goal
        self.clearance = clearance_of(free, RES)
        self.params = ControllerParams()

    def grid(self):
        return GridInfo(self.dd, self.dn, self.clearance, RES, (0.0, 0.0), self.params.v_max)

    def controller(self):
        return MixedController(FieldSampler(self.dd, self.dn, self.clearance, RES, (0.0, 0.0)), self.params)

    def sim(self):
        return PointMassSim(~self.free, RES, (0.0, 0.0), GOAL, SimParams(goal_radius=0.3, max_steps=MAX_STEPS))

    def session(self, trials=6, eval_every=3, seed=0, learner_cfg=None, stars=STARTS):
        return LearningSession(self.controller(), self.grid(), stars,
                               SessionConfig(trials=trials, eval_every=eval_every, seed=seed), learner_cfg,
                               dt=0.1, max_steps=MAX_STEPS)


@pytest.fixture(scope='module')
def world():
    return World()


def drive(session, sim, stop_after=None, log=None, trials=None):
    """The headless loop: run trials until the session is done (or ``stop_after`` trials ended)."""
    finished = 0
    while (trial := session.next_trial()) is not None:
        if trials is not None:
            trials.append(trial)
        sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
        while True:
            acc, k = session.act(sim.pos, sim.vel)
            if log is not None:
                log.append((k, float(acc[0]), float(acc[1])))
            r = sim.step(acc)
            if r.event is not None:
                session.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
                break
        finished += 1
        if stop_after is not None and finished >= stop_after:
            return


@pytest.fixture(scope='module')
def reference_run(world):
    """One uninterrupted session (seed 0, 6 learning trials, evaluation every 3): its actions and results."""
    s = world.session(seed=0)
    log, trials = [], []
    drive(s, world.sim(), log=log, trials=trials)
    return s, log, trials


# --------------------------------------------------------------------------- grid info
def test_grid_info(world):
    g = world.grid()
    assert g.bounds == (0.0, 0.0, COLS * RES, ROWS * RES) and g.shape == (ROWS, COLS)
    assert np.array_equal(g.goal, world.goal) and g.goal.any()
    for r, c in np.argwhere(world.goal):
        assert g.baseline(*g.center(int(r), int(c))) == 0.0
    gx, gy = np.nonzero(world.goal)[1], np.nonzero(world.goal)[0]
    for r, c in [(0, 0), (11, 3), (5, 10)]:
        x, y = g.center(r, c)
        assert g.cell(x, y) == (r, c)
        euclid = min(math.hypot(x - (cc + 0.5) * RES, y - (rr + 0.5) * RES) for rr, cc in zip(gy, gx))
        # V0 = -(least time from rest over the 8-connected distance, which is within 1.09 of the Euclidean)
        lo = -min_time_lower_bound(1.09 * euclid, world.params.a_max, world.params.speed_cap)
        assert lo <= g.baseline(x, y) <= -min_time_lower_bound(euclid, world.params.a_max) + 1e-9
    assert g.cell(-5.0, 100.0) == (ROWS - 1, 0)           # clamped onto the map
    # no cap: the learner's speed scale is the top speed of a straight run over the longest free row/column
    run = max(max(len(m) for m in ''.join('1' if v else '0' for v in line).split('0')) for a in (g.free, g.free.T)
              for line in a)
    assert g.v_scale == pytest.approx(math.sqrt(world.params.a_max * run * RES))
    capped = GridInfo(world.dd, world.dn, world.clearance, RES, (0.0, 0.0), 0.5)
    assert capped.v_scale == 0.5 and capped.baseline(*g.center(0, 0)) <= g.baseline(*g.center(0, 0))
    with pytest.raises(ValueError, match='goal'):
        GridInfo(np.ones_like(world.dd), world.dn, world.clearance, RES, (0.0, 0.0), 1.0)


# --------------------------------------------------------------------------- schedule
def test_session_schedule(world):
    s = world.session(trials=4, eval_every=3, seed=3)
    g = world.grid()
    with pytest.raises(RuntimeError):
        s.act([0.5, 0.6], [0.0, 0.0])
    with pytest.raises(RuntimeError):
        s.end_trial('goal', [0.5, 0.6], [0.0, 0.0], 1, 0.1)
    sim = world.sim()
    trials, kinds_updates = [], []
    while (trial := s.next_trial()) is not None:
        assert s.next_trial() is trial                        # idempotent until it ends
        with pytest.raises(RuntimeError):
            s.state_dict()                                    # checkpoints between trials only
        trials.append(trial)
        updates = s.learner.stats['updates']
        rng_before = copy.deepcopy(s.rng.bit_generator.state)
        sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
        ks = []
        while True:
            if trial.kind == 'eval' and sim.steps % s.learner_cfg.decision_steps == 0:
                greedy_k = copy.deepcopy(s.learner).greedy(sim.pos, sim.vel)[0]
            acc, k = s.act(sim.pos, sim.vel)
            ks.append(k)
            assert 0.0 <= k <= 1.0 and np.hypot(*acc) <= world.params.a_max
            if trial.kind == 'eval':
                assert k == greedy_k                          # evaluations never explore
            r = sim.step(acc)
            if r.event is not None:
                break
        if trial.kind == 'dirichlet':
            assert set(ks) == {0.0}
        if trial.kind == 'neumann':
            assert set(ks) == {1.0}
        # k is held for decision_steps control steps
        assert all(ks[i] == ks[i - 1] for i in range(1, len(ks)) if i % s.learner_cfg.decision_steps)
        if trial.kind != 'learn':
            assert s.rng.bit_generator.state == rng_before    # only learning trials draw random numbers
        with pytest.raises(ValueError, match='outcome'):
            s.end_trial('arrived', r.pos, r.vel, r.steps, r.t)
        assert s.current is trial                             # a refused end leaves the trial running
        rec = s.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
        assert rec['kind'] == trial.kind and rec['outcome'] == r.event and rec['steps'] == r.steps
        assert rec['time_to_goal'] == (r.t if r.event == 'goal' else None)
        kinds_updates.append((trial.kind, s.learner.stats['updates'] - updates))
    assert s.done and s.next_trial() is None

    kinds = [t.kind for t in trials]
    assert kinds == (['dirichlet'] * 2 + ['neumann'] * 2 + ['eval'] * 2 + ['learn'] * 3 + ['eval'] * 2
                     + ['learn'] + ['eval'] * 2)
    assert [t.pos for t in trials[:6]] == [tuple(p) for p in STARTS] * 3
    assert all(t.vel == (0.0, 0.0) for t in trials if t.kind != 'learn')
    assert [t.star for t in trials if t.kind != 'learn'] == [0, 1] * 5
    assert [t.index for t in trials if t.kind == 'eval'] == [0, 0, 1, 1, 2, 2]
    assert [t.index for t in trials if t.kind == 'learn'] == [0, 1, 2, 3]
    # only learning trials learn
    assert all(n == 0 for kind, n in kinds_updates if kind != 'learn')
    assert all(n > 0 for kind, n in kinds_updates if kind == 'learn')
    # random learning starts: free non-goal cells away from the walls, speed within the cap (if any)
    learn = [t for t in trials if t.kind == 'learn']
    assert len({t.pos for t in learn}) == len(learn) and any(np.hypot(*t.vel) > 0 for t in learn)
    for t in learn:
        r, c = g.cell(*t.pos)
        assert g.free[r, c] and not g.goal[r, c]
        assert g.clearance[r, c] > world.params.margin + RES
        assert np.hypot(*t.vel) <= world.params.speed_cap
        cx, cy = g.center(r, c)
        assert abs(t.pos[0] - cx) <= 0.25 * RES and abs(t.pos[1] - cy) <= 0.25 * RES

    res = s.results()
    for key in ('curve', 'pure', 'learned', 'trials', 'crashes_during_learning', 'trials_to_beat_both',
                'hyperparameters', 'seed'):
        assert key in res, key
    assert res['seed'] == 3 and res['trials'] == 4 and res['hyperparameters'] == LearnerConfig().as_dict()
    curve = res['curve']
    assert [p['trials'] for p in curve] == [0, 3, 4] and res['learned'] == curve[-1]
    assert all(len(p['outcomes']) == 2 and len(p['times']) == 2 for p in curve)
    recs = s.records
    assert len(recs) == len(trials)
    assert res['crashes_during_learning'] == sum(r['kind'] == 'learn' and r['outcome'] == 'crash' for r in recs)
    fail = MAX_STEPS * 0.1
    for kind in ('dirichlet', 'neumann'):
        times = [r['time_to_goal'] if r['outcome'] == 'goal' else fail for r in recs if r['kind'] == kind]
        assert math.isclose(res['pure'][kind], float(np.mean(times)), rel_tol=1e-12)
        assert res['pure'][f'{kind}_times'] == [r['time_to_goal'] for r in recs if r['kind'] == kind]
    evals = [r for r in recs if r['kind'] == 'eval']
    for i, p in enumerate(curve):
        block = evals[2 * i:2 * i + 2]
        assert p['outcomes'] == [r['outcome'] for r in block]
        times = [r['time_to_goal'] if r['outcome'] == 'goal' else fail for r in block]
        assert math.isclose(p['mean_time_to_goal'], float(np.mean(times)), rel_tol=1e-12)
    best = min(res['pure']['dirichlet'], res['pure']['neumann'])
    beat = next((p['trials'] for p in curve if all(o == 'goal' for o in p['outcomes'])
                 and p['mean_time_to_goal'] < best), None)
    assert res['trials_to_beat_both'] == beat
    # pure Dirichlet heads straight for the goal in this open room
    assert all(r['outcome'] == 'goal' for r in recs if r['kind'] == 'dirichlet')


def test_k_map(reference_run, world):
    s = copy.deepcopy(reference_run[0])    # greedy() counts inversions: leave the shared run alone
    km = s.k_map()
    g = world.grid()
    assert len(km) == ROWS and all(len(row) == COLS for row in km)
    for r in range(ROWS):
        for c in range(COLS):
            if g.goal[r, c]:
                assert km[r][c] is None
            else:
                assert 0.0 <= km[r][c] <= 1.0
    for r, c in [(0, 0), (6, 4), (11, 19)]:
        k, _ = s.learner.greedy(np.array(g.center(r, c)), np.zeros(2))
        assert abs(km[r][c] - k) <= 1e-4 + 1e-6


def test_the_k_map_is_made_again_only_when_the_weights_changed(reference_run, monkeypatch):
    s = copy.deepcopy(reference_run[0])
    first = s.k_map()
    made = []
    monkeypatch.setattr(type(s), '_k_map', lambda self: made.append(1) or [[0.5]])
    again = s.k_map()
    assert again == first and not made, 'the same weights: the kept map'
    again[0][0] = -1.0                              # a caller's copy: the kept map is not changed through it
    assert s.k_map() == first
    with torch.no_grad():
        s.learner.net.weight[0, 0] += 1e-12         # any change of the weights, however small
    assert s.k_map() == [[0.5]] and made == [1]


# --------------------------------------------------------------------------- determinism
def test_same_seed_same_run_other_seed_other_run(world, reference_run):
    ref, ref_log, _ = reference_run
    assert len(ref_log) > 100 and ref.done
    again = world.session(seed=0)
    log = []
    drive(again, world.sim(), log=log)
    assert log == ref_log
    assert again.results() == ref.results() and again.records == ref.records
    assert torch.equal(again.learner.net.weight, ref.learner.net.weight)
    assert ref.learner.stats['updates'] > 0 and torch.count_nonzero(ref.learner.net.weight) > 0
    other = world.session(seed=1)
    log1 = []
    drive(other, world.sim(), log=log1)
    assert log1 != ref_log
    assert [r['start'] for r in other.records if r['kind'] == 'learn'] != \
           [r['start'] for r in ref.records if r['kind'] == 'learn']


# --------------------------------------------------------------------------- checkpoints
def torch_round_trip(state):
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=False)


@pytest.mark.parametrize('stop_after', [5, 8, 12])   # mid first evaluation, mid learning, mid second eval
def test_checkpoint_resume_is_bit_identical(world, reference_run, stop_after):
    ref, ref_log, ref_trials = reference_run
    first = world.session(seed=0)
    log = []
    drive(first, world.sim(), stop_after=stop_after, log=log)
    n_records = len(first.records)
    state = torch_round_trip(first.state_dict())
    resumed = world.session(seed=0)
    resumed.load_state_dict(state)
    assert resumed.records == ref.records[:n_records]
    rest, trials = [], []
    drive(resumed, world.sim(), log=rest, trials=trials)
    assert trials == ref_trials[stop_after:]
    assert log + rest == ref_log
    assert resumed.records == ref.records and resumed.curve == ref.curve
    assert resumed.results() == ref.results()
    assert torch.equal(resumed.learner.net.weight, ref.learner.net.weight)
    assert resumed.done


def test_checkpoint_refuses_other_runs(world):
    s = world.session(seed=0)
    drive(s, world.sim(), stop_after=2)
    state = s.state_dict()
    with pytest.raises(ValueError):
        world.session(seed=1).load_state_dict(copy.deepcopy(state))
    with pytest.raises(ValueError):
        world.session(seed=0, learner_cfg=LearnerConfig(alpha=0.4)).load_state_dict(copy.deepcopy(state))
    with pytest.raises(ValueError):
        world.session(seed=0, eval_every=4).load_state_dict(copy.deepcopy(state))
    with pytest.raises(ValueError):
        world.session(seed=0, stars=STARTS[::-1]).load_state_dict(copy.deepcopy(state))
    with pytest.raises(ValueError):
        world.session(seed=0).load_state_dict({**copy.deepcopy(state), 'format_version': 99})
    fresh = world.session(seed=0, learner_cfg=replace(LearnerConfig()))
    fresh.load_state_dict(copy.deepcopy(state))            # an equal config is accepted
    assert fresh.records == s.records
    s.next_trial()
    with pytest.raises(RuntimeError):
        s.state_dict()


def test_state_dict_is_a_snapshot(world):
    s = world.session(seed=0)
    sim = world.sim()
    drive(s, sim, stop_after=2)
    state = s.state_dict()
    n = len(state['records'])
    drive(s, sim, stop_after=1)
    assert len(state['records']) == n


def test_checkpoint_pickles_each_record_once_and_loads_them_back_equal(world, monkeypatch):
    """The records (the checkpoint's bulk) are pickled once each: a checkpoint after every trial pickles
    only the new ones, and torch.save/torch.load gives back equal plain lists, at every checkpoint."""
    import pickle
    from mixing_policy import session as session_mod
    s = world.session(seed=0)
    sim = world.sim()
    dumped = []
    real_dumps = pickle.dumps
    monkeypatch.setattr(session_mod.pickle, 'dumps', lambda obj, **kw: dumped.append(obj) or real_dumps(obj, **kw))
    for stop in (2, 1, 3):
        drive(s, sim, stop_after=stop)
        before = len(dumped)
        state = torch_round_trip(s.state_dict())
        assert len(dumped) - before == stop                 # only the trials since the last checkpoint
        assert type(state['records']) is list and state['records'] == s.records
        again = world.session(seed=0)
        again.load_state_dict(state)
        assert again.records == s.records
        assert torch_round_trip(again.state_dict())['records'] == s.records   # re-pickled after a load
    assert copy.deepcopy(s.state_dict())['records'] == s.records


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_numpy_inversion_equals_the_autograd_reference_to_the_last_bit(seed):
    """greedy() ascends with the analytic dq/dk in numpy; greedy_autograd() with torch autograd: same (k, Q)."""
    rng = np.random.default_rng(seed)
    lrn = learner(baseline=lambda x, y: -0.1 * x)
    set_weight(lrn, rng.normal(0.0, 3.0, tuple(lrn.net.weight.shape)))
    for _ in range(200):
        pos, vel = random_state(rng)
        assert lrn.greedy(pos, vel) == lrn.greedy_autograd(pos, vel)


@pytest.mark.parametrize('cfg', [LearnerConfig(), LearnerConfig(n_k=5, n_v=3), LearnerConfig(n_x=1, n_y=3, n_v=1, n_k=1)],
                         ids=['default', 'K5', 'degenerate'])
def test_one_state_features_equal_the_network_features_to_the_last_bit(cfg):
    """phi() and the k features of one state take a cheaper route than RBFQNetwork's torch path: same bits."""
    lrn = HarmonicLearner(cfg, (-3.3, 1.7, 10.1, 5.3), 2.7)
    rng = np.random.default_rng(7)
    for _ in range(300):
        pos, vel = rng.uniform(-4.0, 8.0, 2), rng.normal(0.0, 3.0, 2)
        lrn._phi_cache.clear()
        with torch.no_grad():
            ref = lrn.net.state_features(lrn.normalise(pos, vel))
        assert torch.equal(lrn.phi(pos, vel), ref)
        ks = rng.uniform(0.0, 1.0, 5)
        assert torch.equal(lrn._k_psi(ks), lrn.net.k_features(torch.from_numpy(ks)))
        k = float(rng.uniform())
        assert torch.equal(lrn._k_psi(np.array(k)), lrn.net.k_features(torch.tensor(k, dtype=torch.float64)))


def _ascent_with_ufuncs(lrn, pos, vel):
    """The ascent of greedy() as a dozen numpy ufunc calls per iteration (its form before the step per
    start moved to Python floats): the reference the Python step must equal to the bit."""
    with torch.no_grad():
        a = lrn.phi(pos, vel) @ lrn.net.weight
    a2 = np.ones((len(lrn._ck), 2))
    a2[:, 0] = a.numpy()
    c, m = lrn._ck, lrn._gauss_m
    k = lrn._starts_np.copy()
    lr = lrn.cfg.inversion_lr
    for _ in range(lrn.cfg.inversion_iters):
        d = k[:, None] - c
        g = np.exp((d * d) * m)
        m1, m2 = g @ a2, (g * d) @ a2
        t = np.sign(m1[:, 0] * m2[:, 1] - m2[:, 0] * m1[:, 1]) * lr
        k = np.minimum(np.maximum(k + t, 0.0), 1.0)
        lr *= 0.6
    return lrn._best_of(k, a, pos)


@pytest.mark.parametrize('weights', ['random', 'zero', 'constant', 'one_nan'])
def test_the_ascent_step_in_python_floats_equals_the_ufuncs_to_the_last_bit(weights):
    """sign(+-0) = +0 (a flat q: zero and constant weights), NaN kept, the clip onto [0, 1]: the same
    (k*, Q) as numpy's sign, maximum and minimum, bit for bit (NaN where they give NaN)."""
    rng = np.random.default_rng(11)
    lrn = learner(baseline=lambda x, y: -0.2 * y)
    shape = tuple(lrn.net.weight.shape)
    w = {'random': rng.normal(0.0, 3.0, shape), 'zero': np.zeros(shape), 'constant': np.full(shape, -2.5),
         'one_nan': np.where(np.arange(np.prod(shape)).reshape(shape) == 7, np.nan, 1.0)}[weights]
    set_weight(lrn, w)
    for _ in range(100):
        pos, vel = random_state(rng)
        got, want = lrn.greedy(pos, vel), _ascent_with_ufuncs(lrn, pos, vel)
        assert np.array_equal(np.array(got), np.array(want), equal_nan=True), (got, want)
        assert [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in want]
    if weights == 'one_nan':
        assert math.isnan(got[1])


def test_the_deferred_update_changes_nothing(world):
    """act() leaves the TD update of the previous decision pending (after the command); settling it at
    once after every act, or only where the learner is next used, gives the same run to the bit."""
    runs = []
    for settle_each_step in (False, True):
        s, sim = world.session(seed=2), world.sim()
        pending_seen = 0
        log = []
        while (trial := s.next_trial()) is not None:
            sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
            while True:
                acc, k = s.act(sim.pos, sim.vel)
                log.append((k, float(acc[0]), float(acc[1])))
                pending_seen += s._pending is not None
                if settle_each_step:
                    s.settle()
                    assert s._pending is None
                r = sim.step(acc)
                if r.event is not None:
                    s.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
                    break
        assert pending_seen > 0                              # decisions after the first did defer their update
        runs.append((log, s.records, s.curve, s.learner.net.weight.detach().clone(), dict(s.learner.stats)))
    (log_a, rec_a, curve_a, w_a, st_a), (log_b, rec_b, curve_b, w_b, st_b) = runs
    assert log_a == log_b and rec_a == rec_b and curve_a == curve_b and st_a == st_b
    assert torch.equal(w_a, w_b)
    s = world.session(seed=2)
    s.next_trial()
    while s.current.kind != 'learn':                          # to the first learning trial
        s.end_trial('goal', (0.0, 0.0), (0.0, 0.0), 1, 0.1)
        s.next_trial()
    for _ in range(s.learner_cfg.decision_steps + 1):         # a second decision: the first one's update waits
        s.act((1.0, 1.0), (0.0, 0.0))
    assert s._pending is not None
    updates = s._learner.stats['updates']
    assert s.learner.stats['updates'] == updates + 1 and s._pending is None   # any use of the learner settles it


# --------------------------------------------------------------------------- the learned policy, greedy
def test_greedy_agent_drives_the_sessions_greedy_evaluation(world, reference_run):
    """A GreedyAgent on the learner of a finished session's checkpoint, from the stars at rest, repeats the
    session's last greedy evaluation step for step (the trials hnav eval --policy learned runs)."""
    from mixing_policy.agent import GreedyAgent
    from mixing_policy.session import greedy_learner
    session = reference_run[0]
    learner, cfg = greedy_learner(world.grid(), session.state_dict())
    assert cfg == session.learner_cfg
    agent = GreedyAgent(world.controller(), learner, cfg.decision_steps)
    sim = world.sim()
    times = []
    for start in STARTS:
        sim.reset(np.asarray(start, float))
        agent.begin_trial(sim.pos, sim.vel)
        while (r := sim.step(agent.act(sim.pos, sim.vel)[0])).event is None:
            pass
        times.append(r.t if r.event == 'goal' else None)
    assert times == session.curve[-1]['times']


def test_greedy_learner_refuses_what_it_cannot_drive(world, reference_run):
    from mixing_policy.agent import GreedyAgent
    from mixing_policy.session import greedy_learner
    state = reference_run[0].state_dict()
    with pytest.raises(ValueError, match='not a checkpoint of format'):
        greedy_learner(world.grid(), {'format_version': 99})
    with pytest.raises(ValueError, match='not a checkpoint of format'):
        greedy_learner(world.grid(), [1, 2])
    prim = dict(state, learner=dict(state['learner'], kind='primitive'))
    with pytest.raises(ValueError, match='primitive learner'):
        greedy_learner(world.grid(), prim)
    small = dict(state, learner=dict(state['learner'], weight=state['learner']['weight'][:10]))
    with pytest.raises(ValueError, match="this map's network"):
        greedy_learner(world.grid(), small)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match='decision_steps'):
            GreedyAgent(world.controller(), None, bad)
