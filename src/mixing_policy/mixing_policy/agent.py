"""Agents: what picks k at each step. ROS-free; the policy node and the headless trainer share them.

An agent sees the robot state and returns the acceleration command and the k it used. Episode
bookkeeping (``begin_trial`` / ``end_trial``) is explicit so that learning agents (next issue) can
hook their updates onto the same calls in both paths.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import MixedController

POLICIES = {'dirichlet': 0.0, 'neumann': 1.0}


def policy_k(policy: str, k: float | None = None) -> float:
    """The constant k of a named policy: dirichlet -> 0, neumann -> 1, mix -> ``k``.

    >>> policy_k('neumann'), policy_k('mix', 0.25)
    (1.0, 0.25)
    """
    if policy in POLICIES:
        return POLICIES[policy]
    if policy != 'mix':
        raise ValueError(f'unknown policy {policy!r} (dirichlet, neumann or mix)')
    if k is None or not (0.0 <= k <= 1.0):
        raise ValueError(f'k must lie in [0, 1], got {k!r}')
    return float(k)


@dataclass
class FixedMixAgent:
    """Follows the PD-tracked mixture with a constant k (k = 0: Dirichlet, k = 1: Neumann)."""

    controller: MixedController
    k: float

    def __post_init__(self):
        if not (0.0 <= self.k <= 1.0):
            raise ValueError(f'k must lie in [0, 1], got {self.k!r}')

    def begin_trial(self, pos: np.ndarray, vel: np.ndarray) -> None:
        pass

    def act(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, float]:
        acc, info = self.controller.command(pos, vel, self.k)
        return acc, float(info.k_used) if hasattr(info, 'k_used') else float(info['k_used'])

    def end_trial(self, outcome: str, pos: np.ndarray, vel: np.ndarray) -> None:
        pass
