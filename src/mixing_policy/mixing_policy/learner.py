"""Q-learning of the mixing coefficient k(s) (paper Appendix A, eq. 2), ROS-free, in torch.

Q(s, k) lives in a two-layer network (paper Fig. 1A): a radial-basis hidden layer over the normalised
state (x, y, vx, vy) and k, and a linear output. The hidden units sit on a product grid (centres
along x, y, vx, vy and k) with Gaussian activations normalised to sum to one, so the hidden layer of
one input is ``phi(s) (outer) psi(k)`` and

    Q(s, k) = V0(s) + sum_ij W[i, j] phi_i(s) psi_j(k)

``V0(s)`` is a fixed, optimistic baseline: minus the least time to cover the geodesic distance from
rest with ``|a| <= a_max`` (:class:`mixing_policy.session.GridInfo`), so initial values are optimistic
but bounded, and the network only learns the (negative) excess time. The greedy k is found by network inversion: gradient
ascent on k from several starting points, clamped to [0, 1], cross-checked against a dense grid of k
(the better of the two wins; disagreements are counted). Learning is Watkins-style Q(lambda) over
decisions taken every ``decision_steps`` control steps (semi-MDP: the reward of a decision is minus
the time it lasted), with replacing eligibility traces and a step size normalised by the squared norm
of the hidden activation (so it does not depend on how many units fire). A crash ends the trial with
``crash_penalty`` seconds of extra cost; the goal ends it with no bootstrap; a timeout bootstraps.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .learner_config import LearnerConfig, config_docs  # noqa: F401  (re-exported: their home before)


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """Linear interpolation from start to end over ``duration`` steps, then constant.

    >>> [round(linear_schedule(0.3, 0.05, 200, t), 6) for t in (0, 100, 999)]
    [0.3, 0.175, 0.05]
    """
    frac = min(max(t, 0) / max(duration, 1), 1.0)
    return start + frac * (end - start)


def _centres(n: int, lo: float, hi: float) -> torch.Tensor:
    return torch.linspace(lo, hi, n, dtype=torch.float64) if n > 1 else torch.tensor([(lo + hi) / 2],
                                                                                    dtype=torch.float64)


class RBFQNetwork(nn.Module):
    """Q(s, k) with a normalised radial-basis hidden layer on a product grid and a linear output.

    Inputs are normalised: x, y in [0, 1] over the map, vx, vy in [-1, 1] (units of the reachable speed
    ``v_scale``), k in [0, 1].
    """

    def __init__(self, cfg: LearnerConfig, n_out: int | None = None):
        super().__init__()
        self.cfg = cfg
        self.register_buffer('cx', _centres(cfg.n_x, 0.0, 1.0))
        self.register_buffer('cy', _centres(cfg.n_y, 0.0, 1.0))
        self.register_buffer('cv', _centres(cfg.n_v, -1.0, 1.0))
        self.register_buffer('ck', _centres(cfg.n_k, 0.0, 1.0))
        spacing = lambda n, span: span / max(n - 1, 1)  # noqa: E731
        self.sx = cfg.width * spacing(cfg.n_x, 1.0)
        self.sy = cfg.width * spacing(cfg.n_y, 1.0)
        self.sv = cfg.width * spacing(cfg.n_v, 2.0)
        self.sk = cfg.width * spacing(cfg.n_k, 1.0)
        self.n_state = cfg.n_x * cfg.n_y * cfg.n_v * cfg.n_v
        # one output column per k centre (harmonic learner) or per discrete action (primitive learner)
        self.weight = nn.Parameter(torch.zeros(self.n_state, n_out or cfg.n_k, dtype=torch.float64))

    @staticmethod
    def _gauss(x: torch.Tensor, c: torch.Tensor, s: float) -> torch.Tensor:
        return torch.exp(-0.5 * ((x[..., None] - c) / s) ** 2)

    def state_features(self, s: torch.Tensor) -> torch.Tensor:
        """phi(s), shape (..., n_state), normalised to sum 1."""
        gx = self._gauss(s[..., 0], self.cx, self.sx)
        gy = self._gauss(s[..., 1], self.cy, self.sy)
        gvx = self._gauss(s[..., 2], self.cv, self.sv)
        gvy = self._gauss(s[..., 3], self.cv, self.sv)
        phi = (gx[..., :, None, None, None] * gy[..., None, :, None, None] * gvx[..., None, None, :, None]
               * gvy[..., None, None, None, :]).flatten(-4)
        return phi / phi.sum(-1, keepdim=True)

    def k_features(self, k: torch.Tensor) -> torch.Tensor:
        """psi(k), shape (..., n_k), normalised to sum 1."""
        g = self._gauss(k, self.ck, self.sk)
        return g / g.sum(-1, keepdim=True)

    def forward(self, s: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Learned part of Q (without the V0 baseline) for states (..., 4) and k (...)."""
        return ((self.state_features(s) @ self.weight) * self.k_features(k)).sum(-1)


class HarmonicLearner:
    """Q(lambda) over the mixing coefficient; ``act`` / ``observe`` / ``end_trial`` kept apart from the env.

    Parameters
    ----------
    cfg : LearnerConfig
    bounds : (x0, y0, width, height) of the map in metres (for normalisation)
    v_max : float
    baseline : callable (x, y) -> V0 in seconds (<= 0), or None for V0 = 0.
    """

    def __init__(self, cfg: LearnerConfig, bounds, v_max: float, baseline=None):
        self.cfg = cfg
        self.bounds = tuple(float(b) for b in bounds)
        self.v_max = float(v_max)
        self.baseline = baseline
        self.net = self._make_network(cfg)
        self.traces = {0: torch.zeros_like(self.net.weight)}     # eligibility trace of each robot's trial
        self._dense = torch.linspace(0.0, 1.0, cfg.dense_k, dtype=torch.float64)
        self._dense_psi = self.net.k_features(self._dense)               # (dense_k, n_k)
        self._starts = torch.linspace(0.0, 1.0, cfg.inversion_starts, dtype=torch.float64)
        # the inversion runs in numpy on these (n_k centres, S starts: a few numbers each, where torch's
        # per-call overhead, autograd's above all, cost 2.4 ms a decision)
        self._ck = self.net.ck.numpy().copy()
        self._sk = float(self.net.sk)
        self._starts_np = self._starts.numpy().copy()
        self._gauss_m = -0.5 / (self._sk * self._sk)
        # one-state feature path (see _state_phi): every axis's centres in one padded (4, n) block
        net, n = self.net, max(cfg.n_x, cfg.n_y, cfg.n_v)
        self._cen = np.zeros((4, n))
        for row, cen in enumerate((net.cx, net.cy, net.cv, net.cv)):
            self._cen[row, :len(cen)] = cen.numpy()
        self._wid = np.array([[net.sx], [net.sy], [net.sv], [net.sv]])
        self._a2 = np.ones((len(self._ck), 2))                          # [a, 1], a filled per inversion
        # the ascent's working arrays, allocated once: per iteration it is seven ufunc calls on (S, n_k)
        # arrays, where an allocation costs as much as the arithmetic (out= runs the same loops: same bits)
        S, nk = len(self._starts_np), len(self._ck)
        self._asc = {'d': np.empty((S, nk)), 'g': np.empty((S, nk)), 'gd': np.empty((S, nk)),
                     'm1': np.empty((S, 2)), 'm2': np.empty((S, 2))}
        self.stats = {'updates': 0, 'inversion_disagreements': 0, 'inversions': 0}
        self._phi_cache: dict[tuple, torch.Tensor] = {}

    kind = 'harmonic'

    @property
    def trace(self) -> torch.Tensor:
        """The eligibility trace of robot 0 (the only one in a one-robot session)."""
        return self.traces[0]

    def _trace(self, lane: int) -> torch.Tensor:
        t = self.traces.get(lane)
        if t is None:
            t = self.traces[lane] = torch.zeros_like(self.net.weight)
        return t

    def _make_network(self, cfg: LearnerConfig) -> RBFQNetwork:
        return RBFQNetwork(cfg)

    # -- representation ----------------------------------------------------------------------
    def normalise(self, pos, vel) -> torch.Tensor:
        x0, y0, w, h = self.bounds
        return torch.tensor([(pos[0] - x0) / w, (pos[1] - y0) / h, vel[0] / self.v_max, vel[1] / self.v_max],
                            dtype=torch.float64)

    def phi(self, pos, vel) -> torch.Tensor:
        """The hidden layer's state part phi(s), cached for the last few states.

        Every decision evaluates phi at the new state (greedy) and again at the previous one (the update);
        the cache returns the very tensor computed before, so results are bit-identical, only cheaper.
        """
        key = (float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1]))
        hit = self._phi_cache.get(key)
        if hit is not None:
            return hit
        value = self._state_phi(key)
        if len(self._phi_cache) >= 8:
            self._phi_cache.pop(next(iter(self._phi_cache)))
        self._phi_cache[key] = value
        return value

    def _state_phi(self, s) -> torch.Tensor:
        """``net.state_features(normalise(pos, vel))`` for one state ``s = (x, y, vx, vy)``, to the bit.

        The same IEEE operations in the same order as the network's torch path (the exponential and the
        sum are torch's own), on all four axes at once: a quarter of the time of the per-axis torch calls,
        whose cost is per call, not per element. ``test_learner`` checks the equality on random states.
        """
        x0, y0, w, h = self.bounds
        u = (np.array([[(s[0] - x0) / w], [(s[1] - y0) / h], [s[2] / self.v_max], [s[3] / self.v_max]])
             - self._cen) / self._wid
        g = torch.from_numpy(-0.5 * (u * u)).exp_().numpy()
        cfg = self.cfg
        nx, ny, nv = cfg.n_x, cfg.n_y, cfg.n_v
        phi = torch.from_numpy((g[0, :nx, None, None, None] * g[1, None, :ny, None, None]
                                * g[2, None, None, :nv, None] * g[3, None, None, None, :nv]).reshape(-1))
        return phi / phi.sum(-1, keepdim=True)

    def _k_psi(self, k: np.ndarray) -> torch.Tensor:
        """``net.k_features(torch.from_numpy(k))`` to the bit, by the route of :meth:`_state_phi`."""
        u = (k[..., None] - self._ck) / self._sk
        g = torch.from_numpy(-0.5 * (u * u)).exp_()
        return g / g.sum(-1, keepdim=True)

    def v0(self, pos) -> float:
        return float(self.baseline(pos[0], pos[1])) if self.baseline is not None else 0.0

    def q_values(self, pos, vel, ks) -> np.ndarray:
        """Q(s, k) in seconds (baseline included) for an array of k."""
        with torch.no_grad():
            phi = self.phi(pos, vel)
            a = phi @ self.net.weight
            psi = self.net.k_features(torch.as_tensor(np.asarray(ks, float)))
            return (psi @ a).numpy() + self.v0(pos)

    # -- greedy k by network inversion --------------------------------------------------------
    def greedy(self, pos, vel) -> tuple[float, float]:
        """(k*, Q(s, k*)): gradient ascent on k from several starts, cross-checked on a dense grid.

        Sign ascent with a halving step (bisects onto the peak) on q(k) = psi(k) . a, a = phi(s) W, with
        the analytic derivative of the normalised Gaussian features (G = sum_j g_j):
        dq/dk = (sum_j a_j g_j' G - sum_j a_j g_j sum_j g_j') / G^2, g_j' = -g_j (k - c_j) / s^2;
        only its sign is used, i.e. the sign of the numerator. :meth:`greedy_autograd` is the same
        ascent with torch autograd (the reference the tests compare against).
        """
        with torch.no_grad():
            a_t = self.phi(pos, vel) @ self.net.weight                  # (n_k,)
        # sign(dq/dk) = sign((sum_j a_j g_j)(sum_j g_j d_j) - (sum_j a_j g_j d_j)(sum_j g_j)), d_j = k - c_j
        # (the numerator times s^2 > 0): two (S, n_k) @ (n_k, 2) products against [a, 1] per iteration
        a2 = self._a2
        a2[:, 0] = a_t.numpy()
        c, m = self._ck, self._gauss_m
        b = self._asc
        d, g, gd, m1, m2 = b['d'], b['g'], b['gd'], b['m1'], b['m2']
        sub, mul, mm = np.subtract, np.multiply, np.matmul
        k = self._starts_np.copy()
        kc = k[:, None]
        ks = k.tolist()
        lr = self.cfg.inversion_lr
        for _ in range(self.cfg.inversion_iters):
            sub(kc, c, out=d)                                           # (S, n_k)
            mul(d, d, out=g)
            mul(g, m, out=g)
            np.exp(g, out=g)
            mm(g, a2, out=m1)                                           # (S, 2): sum a g, sum g
            mul(g, d, out=gd)
            mm(gd, a2, out=m2)                                          # (S, 2): sum a g d, sum g d
            # the step per start in Python floats: the same IEEE operations as numpy's
            # k = clip(k + lr * sign(m1a m2g - m2a m1g), 0, 1) (sign(+-0) = +0, NaN kept), cheaper than
            # eight ufunc calls on S numbers each
            for i, ((sag, sg), (sagd, sgd)) in enumerate(zip(m1.tolist(), m2.tolist())):
                t = sag * sgd - sagd * sg
                kn = ks[i] + (1.0 if t > 0.0 else -1.0 if t < 0.0 else 0.0 if t == t else t) * lr
                ks[i] = (kn if kn < 1.0 or kn != kn else 1.0) if kn > 0.0 or kn != kn else 0.0
            k[:] = ks
            lr *= 0.6
        return self._best_of(k, a_t, pos)

    def _best_of(self, k: np.ndarray, a: torch.Tensor, pos) -> tuple[float, float]:
        """The best ascent end point ``k`` (S,), cross-checked on the dense k grid: (k*, Q(s, k*)).

        The values come from the network's own torch features, so Q(s, k) is the same number, to the
        last bit, wherever it is evaluated (update targets, tests, the k map); the argmax and the
        indexing read those tensors' numpy views (the same first maximum as torch.argmax, without
        torch's per-call cost; no tensor here needs autograd).
        """
        q_asc = (self._k_psi(k) @ a).numpy()
        i = int(q_asc.argmax())
        k_asc, q_best = float(k[i]), float(q_asc[i])
        q_dense = (self._dense_psi @ a).numpy()
        j = int(q_dense.argmax())
        self.stats['inversions'] += 1
        if float(q_dense[j]) > q_best + 1e-9:
            self.stats['inversion_disagreements'] += 1
            k_asc, q_best = float(self._dense[j]), float(q_dense[j])
        return k_asc, q_best + self.v0(pos)

    def greedy_autograd(self, pos, vel) -> tuple[float, float]:
        """The inversion of :meth:`greedy` with torch autograd for dq/dk (slower; the tests' reference)."""
        with torch.no_grad():
            a = self.phi(pos, vel) @ self.net.weight      # (n_k,)
        k = self._starts.clone().requires_grad_(True)
        lr = self.cfg.inversion_lr
        for _ in range(self.cfg.inversion_iters):
            q = self.net.k_features(k) @ a
            (grad,) = torch.autograd.grad(q.sum(), k)
            with torch.no_grad():
                k += lr * torch.sign(grad)       # sign ascent with a halving step: bisects onto the peak
                k.clamp_(0.0, 1.0)
            lr *= 0.6
        return self._best_of(k.detach().numpy(), a, pos)

    BATCH_ROWS = 1024
    """States per block of :meth:`greedy_batch`: its features are (rows, n_state) float64 (1,800 columns by
    default), 2.2 GB for the 156,000 cells of the Nav2 depot at once (the k map: 4.7 GB peak, 6.3 s) and
    19 GB for the warehouse. A block is 15 MB (the depot's k map: 3.0 s, nothing above the process's
    own memory; 4,096 rows took 3.6 s, 256 rows 4.4 s), and every row comes out the same to the bit
    whatever the block (tested)."""

    def greedy_batch(self, states: np.ndarray) -> np.ndarray:
        """Greedy k for many states at once, shape (N, 4) = x, y, vx, vy in metres and m/s (same method),
        :attr:`BATCH_ROWS` states at a time."""
        states = np.asarray(states, float)
        if len(states) <= self.BATCH_ROWS:
            return self._greedy_block(states)
        return np.concatenate([self._greedy_block(states[i:i + self.BATCH_ROWS])
                               for i in range(0, len(states), self.BATCH_ROWS)])

    def _greedy_block(self, states: np.ndarray) -> np.ndarray:
        x0, y0, w, h = self.bounds
        st = torch.as_tensor(states)
        norm = torch.stack([(st[:, 0] - x0) / w, (st[:, 1] - y0) / h, st[:, 2] / self.v_max, st[:, 3] / self.v_max], 1)
        with torch.no_grad():
            a = self.net.state_features(norm) @ self.net.weight                          # (N, n_k)
            k = self._starts.repeat(len(st), 1)                                          # (N, S)
            lr = self.cfg.inversion_lr
            eps = 1e-6
            for _ in range(self.cfg.inversion_iters):
                grad = (self.net.k_features(k + eps) * a[:, None]).sum(-1) - (self.net.k_features(k - eps) * a[:, None]).sum(-1)
                k = (k + lr * torch.sign(grad)).clamp(0.0, 1.0)
                lr *= 0.6
            q = (self.net.k_features(k) * a[:, None]).sum(-1)
            best = q.argmax(1)
            k_best = k[torch.arange(len(st)), best]
            q_best = q[torch.arange(len(st)), best]
            qd = a @ self._dense_psi.T                                                    # (N, dense_k)
            j = qd.argmax(1)
            better = qd[torch.arange(len(st)), j] > q_best + 1e-9
            k_best = torch.where(better, self._dense[j], k_best)
        return k_best.numpy()

    # -- learning -----------------------------------------------------------------------------
    def features(self, pos, vel, k: float) -> torch.Tensor:
        with torch.no_grad():
            phi = self.phi(pos, vel)
            psi = self._k_psi(np.array(float(k)))
            return phi[:, None] * psi[None, :]

    def q(self, pos, vel, k: float) -> float:
        return float((self.features(pos, vel, k) * self.net.weight.detach()).sum()) + self.v0(pos)

    def begin_trial(self, lane: int = 0) -> None:
        self._trace(lane).zero_()

    def update(self, pos, vel, k: float, reward: float, duration: float, q_next: float | None,
               cut_traces: bool, lane: int = 0) -> dict:
        """One Q(lambda) step for the decision (s, k) that earned ``reward`` over ``duration`` seconds.

        ``q_next`` is max_k Q(s', k) at the next decision point, or None when the trial ended there
        (goal or crash: no bootstrap). ``cut_traces``: the next action is exploratory (Watkins).
        ``lane``: the robot whose trial this is (each robot has its own trace; the weights are shared).
        Returns metrics ``train/td_error`` and ``train/q``.
        """
        cfg = self.cfg
        f = self.features(pos, vel, k)
        q_sa = float((f * self.net.weight.detach()).sum()) + self.v0(pos)
        discount = cfg.gamma ** duration
        target = reward if q_next is None else reward + discount * q_next
        delta = target - q_sa
        trace = self._trace(lane)
        with torch.no_grad():
            trace.mul_(discount * cfg.lam)
            torch.maximum(trace, f, out=trace)                      # replacing traces
            step = cfg.alpha / float((f * f).sum())
            self.net.weight.add_(step * delta * trace)
            if cut_traces or q_next is None:
                trace.zero_()
        self.stats['updates'] += 1
        return {'train/td_error': delta, 'train/q': q_sa}

    # -- persistence --------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {'weight': self.net.weight.detach().clone(), 'config': self.cfg.as_dict(), 'stats': dict(self.stats),
                'kind': self.kind}

    def load_state_dict(self, state: dict) -> None:
        if state.get('kind', 'harmonic') != self.kind:
            raise ValueError(f'checkpoint is of a {state.get("kind")} learner, not {self.kind}')
        if state['config'] != self.cfg.as_dict():
            raise ValueError('checkpoint was made with other learner hyperparameters')
        with torch.no_grad():
            self.net.weight.copy_(state['weight'])
        self.stats = dict(state['stats'])
        for t in self.traces.values():
            t.zero_()


#: The primitive learner's actions: a_max times {zero, the 8 compass directions} (index 0 = zero).
PRIMITIVE_DIRECTIONS = np.array([[0.0, 0.0]] + [[np.cos(i * np.pi / 4), np.sin(i * np.pi / 4)] for i in range(8)])


class PrimitiveLearner(HarmonicLearner):
    """The paper's baseline: the same network family and Q(lambda) update over primitive accelerations.

    Q(s, a) = V0(s) + sum_ij W_ij phi_i(s) [a == j] for the 9 actions of :data:`PRIMITIVE_DIRECTIONS`
    (the RBF state layer of :class:`RBFQNetwork`, one output per action); greedy = argmax over the 9.
    Everything else (traces, normalised step size, baseline, checkpoint) is inherited, not copied.

    >>> cfg = LearnerConfig(n_x=2, n_y=2, n_v=1, decision_steps=1)
    >>> learner = PrimitiveLearner(cfg, (0.0, 0.0, 1.0, 1.0), 1.0)
    >>> learner.greedy((0.5, 0.5), (0.0, 0.0))
    (0, 0.0)
    """

    kind = 'primitive'
    n_actions = len(PRIMITIVE_DIRECTIONS)

    def _make_network(self, cfg: LearnerConfig) -> RBFQNetwork:
        return RBFQNetwork(cfg, n_out=self.n_actions)

    def action_values(self, pos, vel) -> np.ndarray:
        """Q(s, a) in seconds for the 9 actions."""
        with torch.no_grad():
            a = self.phi(pos, vel) @ self.net.weight
        return a.numpy() + self.v0(pos)

    def greedy(self, pos, vel) -> tuple[int, float]:
        q = self.action_values(pos, vel)
        i = int(np.argmax(q))
        return i, float(q[i])

    def _greedy_block(self, states: np.ndarray) -> np.ndarray:
        """The greedy action of each state (the blocks of :meth:`HarmonicLearner.greedy_batch`)."""
        x0, y0, w, h = self.bounds
        st = torch.as_tensor(states)
        norm = torch.stack([(st[:, 0] - x0) / w, (st[:, 1] - y0) / h, st[:, 2] / self.v_max, st[:, 3] / self.v_max], 1)
        with torch.no_grad():
            return (self.net.state_features(norm) @ self.net.weight).argmax(1).numpy()

    def features(self, pos, vel, action) -> torch.Tensor:
        with torch.no_grad():
            phi = self.phi(pos, vel)
            onehot = torch.zeros(self.n_actions, dtype=torch.float64)
            onehot[int(action)] = 1.0
            return phi[:, None] * onehot[None, :]

    def q_values(self, pos, vel, ks=None) -> np.ndarray:
        return self.action_values(pos, vel)

    @staticmethod
    def acceleration(action: int, a_max: float) -> np.ndarray:
        return a_max * PRIMITIVE_DIRECTIONS[int(action)]


LEARNERS = {'harmonic': HarmonicLearner, 'primitive': PrimitiveLearner}


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch and return the numpy Generator that draws starts and exploration."""
    torch.manual_seed(seed)
    return np.random.default_rng(seed)

