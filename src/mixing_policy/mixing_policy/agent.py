"""Agents: what picks k at each step. ROS-free; the policy node and the headless trainer share them.

An agent sees the robot state and returns the acceleration command and the k it used. Episode
bookkeeping (``begin_trial`` / ``end_trial``) is explicit so that an agent with per-trial state can
hook it onto the same calls in both paths. :class:`FixedSchedule` runs an agent as a
:class:`mixing_policy.driver.Schedule`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .controller import MixedController
from .driver import Schedule, Trial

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


@dataclass
class ScheduleAgent:
    """Follows a k schedule in time: ``ks[i]`` for control steps ``i * hold`` to ``(i + 1) * hold - 1`` of
    a trial, the last entry after the list ends. From a fixed start, any state-feedback k(s) that decides
    every ``hold`` steps produces such a schedule, so the best schedule from a start is as fast as any
    k(s) with that decision interval can get there."""

    controller: MixedController
    ks: tuple[float, ...]
    hold: int = 1

    def __post_init__(self):
        self.ks = tuple(float(k) for k in self.ks)
        if not self.ks or any(not (0.0 <= k <= 1.0) for k in self.ks):
            raise ValueError(f'every k of a schedule must lie in [0, 1], got {self.ks!r}')
        if self.hold < 1:
            raise ValueError(f'hold must be at least 1 step, got {self.hold!r}')
        self._step = 0

    def begin_trial(self, pos: np.ndarray, vel: np.ndarray) -> None:
        self._step = 0

    def act(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, float]:
        k = self.ks[min(self._step // self.hold, len(self.ks) - 1)]
        self._step += 1
        acc, info = self.controller.command(pos, vel, k)
        return acc, float(info.k_used)

    def end_trial(self, outcome: str, pos: np.ndarray, vel: np.ndarray) -> None:
        pass


@dataclass
class GreedyAgent:
    """The learned k(s) of ``learner``, greedy: its best k (network inversion) every ``decision_steps``
    control steps, held in between, as the learning session drives its greedy evaluations; nothing is
    explored or learned. ``learner``: a :class:`mixing_policy.learner.HarmonicLearner`
    (:func:`mixing_policy.session.greedy_learner` loads one from a checkpoint)."""

    controller: MixedController
    learner: object
    decision_steps: int

    def __post_init__(self):
        if isinstance(self.decision_steps, bool) or int(self.decision_steps) != self.decision_steps \
                or self.decision_steps < 1:
            raise ValueError(f'decision_steps must be an integer >= 1, got {self.decision_steps!r}')
        self._step = 0
        self._k = 0.0

    def begin_trial(self, pos: np.ndarray, vel: np.ndarray) -> None:
        self._step = 0
        self._k = 0.0

    def act(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, float]:
        pos = np.asarray(pos, float)
        vel = np.asarray(vel, float)
        if self._step % self.decision_steps == 0:
            self._k = float(self.learner.greedy(pos, vel)[0])
        self._step += 1
        acc, _info = self.controller.command(pos, vel, self._k)
        return acc, self._k

    def end_trial(self, outcome: str, pos: np.ndarray, vel: np.ndarray) -> None:
        pass


class FixedSchedule(Schedule):
    """One trial of an agent (:class:`FixedMixAgent`, :class:`GreedyAgent`) from every start, at rest: the
    schedule of eval mode.

    One robot; nothing is learned, so there is no checkpoint and an interrupted trial is simply run again.
    """

    def __init__(self, agent: FixedMixAgent, starts):
        self.agent = agent
        self.trials = [Trial('fixed', (float(x), float(y)), (0.0, 0.0), i, i) for i, (x, y) in enumerate(starts)]
        self.next_index = 0
        self.current = None
        self.records: list[dict] = []

    @staticmethod
    def _check(lane: int) -> None:
        if lane != 0:
            raise ValueError(f'robot {lane!r} out of range (a fixed schedule drives robot 0 only)')

    @property
    def done(self) -> bool:
        return self.current is None and self.next_index >= len(self.trials)

    def running(self) -> list:
        return [] if self.current is None else [self.current]

    def next_trial(self, lane: int = 0):
        self._check(lane)
        if self.current is None and self.next_index < len(self.trials):
            self.current = self.trials[self.next_index]
            self.agent.begin_trial(np.asarray(self.current.pos), np.zeros(2))
        return self.current

    def restart_trials(self) -> None:
        if self.current is not None:
            self.agent.begin_trial(np.asarray(self.current.pos), np.zeros(2))

    def use_controller(self, controller: MixedController) -> None:
        self.agent = replace(self.agent, controller=controller)

    def act(self, pos, vel, lane: int = 0):
        self._check(lane)
        return self.agent.act(np.asarray(pos, float), np.asarray(vel, float))

    def end_trial(self, outcome: str, pos, vel, steps: int, time: float, lane: int = 0) -> dict:
        self._check(lane)
        trial = self.current
        if trial is None:
            raise RuntimeError('end_trial() outside a trial')
        self.agent.end_trial(outcome, np.asarray(pos, float), np.asarray(vel, float))
        rec = {'kind': 'fixed', 'index': trial.index, 'star': trial.star, 'start': list(trial.pos),
               'start_vel': [0.0, 0.0], 'outcome': outcome, 'steps': int(steps),
               'time_to_goal': float(time) if outcome == 'goal' else None}
        self.records.append(rec)
        self.current = None
        self.next_index += 1
        return rec
