"""The harmonic learner's hyperparameters (ROS-free, torch-free: the parameter tables and the commands
that only evaluate read them without loading torch); :mod:`mixing_policy.learner` re-exports them."""
from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

from hnav_ros.params import check_settings, setting

_COUNT = (1, 10_000_000)
"""The range of every count (centres, steps, trials, iterations, points), as the node's other counts..."""
_FEATURE_AXIS = (1, 100_000)
"""... but the centres along x and y (n_v up to 316): with the other axes at 1 centre, at most
MAX_STATE_FEATURES state features (and :func:`check_learner_size` bounds their product)..."""
_INVERSION_COUNT = (1, 1_000_000)
"""... and n_k and the inversion's starts and iterations: at most MAX_INVERSION_WORK k evaluations."""


@dataclass(frozen=True)
class LearnerConfig:
    """Every hyperparameter of the harmonic learner, in one place: default and allowed values on each
    field (:func:`hnav_ros.params.setting`), which the mixing_policy node's ``learner.*`` parameters take."""

    n_x: int = setting(12, range=_FEATURE_AXIS)
    """RBF centres along x (spread over the map's width)."""
    n_y: int = setting(6, range=_FEATURE_AXIS)
    """RBF centres along y (over the map's height)."""
    n_v: int = setting(5, range=(1, 316))
    """RBF centres per velocity axis (over [-v_scale, v_scale], the reachable speed, see GridInfo)."""
    n_k: int = setting(9, range=_INVERSION_COUNT)
    """RBF centres along k (over [0, 1])."""
    width: float = setting(0.75, range=(0.01, 10.0))
    """Gaussian width in units of the centre spacing (same along every axis)."""
    decision_steps: int = setting(20, range=_COUNT)
    """Control steps per decision: k is held for decision_steps * dt seconds (2 s: one k per 2 s moves the
    trial time enough for Q to rank the k; docs/RESULTS.md compares 3-30 steps)."""
    alpha: float = setting(0.5, range=(0.001, 1.0))
    """Step size, divided by the squared norm of the hidden activation (normalised LMS)."""
    lam: float = setting(1.0, range=(0.0, 1.0))
    """Eligibility-trace decay (lambda); traces are cut after an exploratory decision (Watkins), so 1 gives
    Monte Carlo returns over each greedy stretch."""
    gamma: float = setting(1.0, range=(0.0, 1.0))
    """Discount per second of decision time (1: minimum time to the goal)."""
    epsilon_start: float = setting(0.3, range=(0.0, 1.0))
    """Exploration probability at the first trial (a uniformly random k for one decision)."""
    epsilon_end: float = setting(0.05, range=(0.0, 1.0))
    """Exploration probability after epsilon_decay_trials."""
    epsilon_decay_trials: int = setting(200, range=_COUNT)
    """Trials over which epsilon decays linearly."""
    crash_penalty: float = setting(20.0, range=(0.0, 1e6))
    """Extra cost (seconds) of a crash; the trial ends."""
    inversion_starts: int = setting(5, range=_INVERSION_COUNT)
    """Starting points of the gradient ascent on k (spread over [0, 1])."""
    inversion_iters: int = setting(12, range=_INVERSION_COUNT)
    """Gradient-ascent iterations per inversion."""
    inversion_lr: float = setting(0.1, range=(0.0, 1.0))
    """First gradient-ascent step on k (sign of the gradient; the step shrinks by 0.6 per iteration)."""
    dense_k: int = setting(41, range=_COUNT)
    """Points of the dense k grid that cross-checks the inversion."""

    def __post_init__(self):
        check_settings(self)
        check_learner_size(self)

    def as_dict(self) -> dict:
        return asdict(self)


def config_docs() -> dict[str, str]:
    """The docstring line of every LearnerConfig field (for parameter descriptions and the README)."""
    return dict(_config_docs())


@functools.cache
def _config_docs() -> dict[str, str]:
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(LearnerConfig))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = ' '.join(str(nxt.value.value).split())
    return docs


@dataclass(frozen=True)
class SessionConfig:
    """The schedule of one learning run (the policy node's ``trials``, ``eval_every`` and ``seed`` are
    these fields: their defaults and ranges are written here only)."""

    trials: int = setting(300, range=(1, 10_000_000))
    """Learning trials (evaluations and baselines come on top)."""
    eval_every: int = setting(25, range=(1, 10_000_000))
    """Greedy evaluation from the stars after every this many learning trials."""
    seed: int = setting(0, range=(0, 2**31 - 1))
    """Seeds the start draws and the exploration (one seed reproduces a run)."""

    def __post_init__(self):
        check_settings(self)


MAX_STATE_FEATURES = 100_000
"""The most RBF state features, ``n_x * n_y * n_v**2`` (default 1,800): the k map evaluates them for 1,024
states a block, 0.8 GB at this limit."""
MAX_WEIGHTS = 10_000_000
"""The most weights, state features times ``n_k`` (default 16,200), and the most entries of the dense k grid's
features, ``dense_k * n_k`` (default 369): 80 MB of float64 each."""
MAX_INVERSION_WORK = 1_000_000
"""The most k evaluations of one network inversion, ``inversion_starts * inversion_iters * n_k`` (default
540): about 0.2 s a decision at this limit, against a policy step of under 1 ms."""


def check_learner_size(cfg: LearnerConfig) -> None:
    """Refuse (ValueError, one line) a network or an inversion too large to run: each count may lie in its
    range alone (``n_x`` up to 10,000,000), but ``learner.n_x:=100000`` was a 1 GB network that sat at
    its first trial."""
    features = cfg.n_x * cfg.n_y * cfg.n_v ** 2
    for what, n, limit, default in (
            (f'n_x * n_y * n_v^2 = {cfg.n_x} * {cfg.n_y} * {cfg.n_v}^2 state features', features, MAX_STATE_FEATURES,
             '1,800'),
            (f'{features} state features * n_k {cfg.n_k} weights', features * cfg.n_k, MAX_WEIGHTS, '16,200'),
            (f'dense_k * n_k = {cfg.dense_k} * {cfg.n_k} dense-grid features', cfg.dense_k * cfg.n_k, MAX_WEIGHTS,
             '369'),
            (f'inversion_starts * inversion_iters * n_k = {cfg.inversion_starts} * {cfg.inversion_iters} * {cfg.n_k} '
             'evaluations a decision', cfg.inversion_starts * cfg.inversion_iters * cfg.n_k, MAX_INVERSION_WORK, '540')):
        if n > limit:
            raise ValueError(f'LearnerConfig: {what} = {n:,} is above the limit of {limit:,}: too large to run '
                             f'(the defaults give {default})')
