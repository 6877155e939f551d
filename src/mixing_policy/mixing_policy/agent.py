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


class FixedSchedule:
    """One trial of a :class:`FixedMixAgent` from every start: the same interface as a learning session.

    ``next_trial() -> Trial | None``, ``act(pos, vel) -> (acc, k)``, ``end_trial(outcome, pos, vel, steps,
    time) -> record``, ``done``.
    """

    def __init__(self, agent: FixedMixAgent, starts):
        from .session import Trial
        self.agent = agent
        self.trials = [Trial('fixed', (float(x), float(y)), (0.0, 0.0), i, i) for i, (x, y) in enumerate(starts)]
        self.next_index = 0
        self.current = None
        self.records: list[dict] = []

    @property
    def done(self) -> bool:
        return self.current is None and self.next_index >= len(self.trials)

    def next_trial(self):
        if self.current is None and self.next_index < len(self.trials):
            self.current = self.trials[self.next_index]
            self.agent.begin_trial(np.asarray(self.current.pos), np.zeros(2))
        return self.current

    def act(self, pos, vel):
        return self.agent.act(np.asarray(pos, float), np.asarray(vel, float))

    def end_trial(self, outcome: str, pos, vel, steps: int, time: float) -> dict:
        trial = self.current
        self.agent.end_trial(outcome, np.asarray(pos, float), np.asarray(vel, float))
        rec = {'kind': 'fixed', 'index': trial.index, 'star': trial.star, 'start': list(trial.pos),
               'start_vel': [0.0, 0.0], 'outcome': outcome, 'steps': int(steps),
               'time_to_goal': float(time) if outcome == 'goal' else None}
        self.records.append(rec)
        self.current = None
        self.next_index += 1
        return rec
