"""The harmonic learner's hyperparameters (ROS-free, torch-free: the parameter tables and the commands
that only evaluate read them without loading torch); :mod:`mixing_policy.learner` re-exports them."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class LearnerConfig:
    """Every hyperparameter of the harmonic learner, in one place."""

    n_x: int = 12
    """RBF centres along x (spread over the map's width)."""
    n_y: int = 6
    """RBF centres along y (over the map's height)."""
    n_v: int = 5
    """RBF centres per velocity axis (over [-v_scale, v_scale], the reachable speed, see GridInfo)."""
    n_k: int = 9
    """RBF centres along k (over [0, 1])."""
    width: float = 0.75
    """Gaussian width in units of the centre spacing (same along every axis)."""
    decision_steps: int = 5
    """Control steps per decision: k is held for decision_steps * dt seconds."""
    alpha: float = 0.5
    """Step size, divided by the squared norm of the hidden activation (normalised LMS)."""
    lam: float = 0.7
    """Eligibility-trace decay (lambda); traces are cut after an exploratory decision (Watkins)."""
    gamma: float = 1.0
    """Discount per second of decision time (1: minimum time to the goal)."""
    epsilon_start: float = 0.3
    """Exploration probability at the first trial (a uniformly random k for one decision)."""
    epsilon_end: float = 0.05
    """Exploration probability after epsilon_decay_trials."""
    epsilon_decay_trials: int = 200
    """Trials over which epsilon decays linearly."""
    crash_penalty: float = 20.0
    """Extra cost (seconds) of a crash; the trial ends."""
    inversion_starts: int = 5
    """Starting points of the gradient ascent on k (spread over [0, 1])."""
    inversion_iters: int = 12
    """Gradient-ascent iterations per inversion."""
    inversion_lr: float = 0.1
    """First gradient-ascent step on k (sign of the gradient; the step shrinks by 0.6 per iteration)."""
    dense_k: int = 41
    """Points of the dense k grid that cross-checks the inversion."""

    def __post_init__(self):
        for name in ('n_x', 'n_y', 'n_v', 'n_k', 'decision_steps', 'epsilon_decay_trials', 'inversion_starts',
                     'inversion_iters', 'dense_k'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'LearnerConfig.{name} must be an integer >= 1, got {v!r}')
        checks = {'width': (0.0, 10.0), 'alpha': (0.0, 1.0), 'lam': (0.0, 1.0), 'gamma': (0.0, 1.0),
                  'epsilon_start': (0.0, 1.0), 'epsilon_end': (0.0, 1.0), 'crash_penalty': (0.0, 1e6),
                  'inversion_lr': (0.0, 1.0)}
        for name, (lo, hi) in checks.items():
            v = float(getattr(self, name))
            strict = name in ('width', 'alpha')
            if not (lo <= v <= hi) or (strict and v == 0.0):
                raise ValueError(f'LearnerConfig.{name} = {v!r} is outside {"(" if strict else "["}{lo}, {hi}]')

    def as_dict(self) -> dict:
        return asdict(self)


def config_docs() -> dict[str, str]:
    """The docstring line of every LearnerConfig field (for parameter descriptions and the README)."""
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(LearnerConfig))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = ' '.join(str(nxt.value.value).split())
    return docs
