"""The trial driver: the trials and rounds of a schedule, for one robot or several. ROS-free, torch-free.

A *schedule* (:class:`Schedule`) says which trial comes next and what to do in it:
:class:`mixing_policy.agent.FixedSchedule` (one trial of a fixed k from every start) and
:class:`mixing_policy.session.LearningSession` (baselines, learning trials, greedy evaluations).
A :class:`TrialDriver` runs one in rounds. The policy node feeds it from ROS messages; the headless
trainer feeds it from in-process simulators (:func:`drive_sims`). The round protocol is written here
once, so one seed gives one run either way.

Rounds. Every robot with a trial gives one input per round: a state (its trial's start state, or the
state after its last command) or the end of its trial. When every robot with a trial has its input,
the round is processed in robot order: a state gets a command (:meth:`Schedule.act`), an end is
recorded (:meth:`Schedule.end_trial`). After a round in which a trial ended, robots without a trial
get the next one, in robot order (:meth:`TrialDriver.assign`). With one robot a round is one input.

A round need not wait for all its inputs: robot i is processed as soon as robots 0 .. i-1 of the round
are and its own input is in (:meth:`TrialDriver.round_answers`). The schedule sees the same calls in the
same order either way, so a node that processes each robot as it comes (the robots' round trips overlap)
gives the records of one that waits for the whole round (the headless trainer).
"""
from __future__ import annotations

import atexit
import gc
import json
import math
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


def settle_heap() -> None:
    """Collect the garbage, then move every object alive now to the collector's permanent generation.

    Called once the world, the network and the schedule exist, before the trials run. With torch (and
    rclpy) loaded the heap holds hundreds of thousands of tracked objects; a full collection walks them
    all (tens of milliseconds, inside whichever control step triggers it), and the younger generations'
    passes grow with what they inherit. Frozen, those objects are never scanned again, so the periodic
    passes scan only what the trials allocate. Reference counting frees everything as before; the results
    do not change (the collector never touches numbers). ``gc.freeze`` is process-wide and may be called
    again (a new goal, a new session).
    """
    gc.collect()
    gc.freeze()
    if not _unfreeze_at_exit:
        # frozen objects are never collected, and some of rclpy's and Fast DDS's only go with a collection:
        # frozen until exit, their participants' shared-memory segments stayed in /dev/shm
        atexit.register(gc.unfreeze)
        _unfreeze_at_exit.append(True)


_unfreeze_at_exit: list[bool] = []


def release_heap() -> None:
    """Undo :func:`settle_heap` once the trials are over: the frozen objects become collectable again.

    Needed before shutdown: rclpy's entities that sit in reference cycles are only freed by the collector,
    and a frozen Fast DDS participant would never be destroyed, leaving its /dev/shm segments behind.
    """
    gc.unfreeze()


@dataclass(frozen=True)
class Trial:
    kind: str               # 'fixed' (eval mode), 'dirichlet' | 'neumann' (baselines), 'eval' (greedy), 'learn'
    pos: tuple
    vel: tuple
    star: int | None = None
    index: int = 0          # learning-trial number for 'learn', evaluation point for the others


class Schedule(ABC):
    """The one protocol of a schedule of trials; robots are lanes ``0 .. robots - 1``.

    ``next_trial`` / ``act`` / ``end_trial`` run the trials; the rest serves checkpoints, reports and
    new fields. A schedule that keeps no state worth a checkpoint inherits ``save`` and ``load`` (they
    keep nothing) and ``report`` (no learning progress).
    """

    robots: int = 1
    learns: bool = False
    """It learns: its state is worth a checkpoint, and new fields make what it learned stale."""
    maps_k: bool = False
    """:meth:`k_map` gives the greedy k per cell."""
    eval_points: int = 0
    """Greedy evaluations completed so far."""
    learn_done: int = 0
    """Learning trials finished so far."""
    records: list[dict]
    """Every finished trial's record, in the order they finished."""

    @property
    @abstractmethod
    def done(self) -> bool:
        """Every trial has run and none is running."""

    @abstractmethod
    def next_trial(self, lane: int = 0) -> Trial | None:
        """Robot ``lane``'s trial: its running one, else the next (None: none now, or none left)."""

    @abstractmethod
    def act(self, pos, vel, lane: int = 0) -> tuple[np.ndarray, float]:
        """The acceleration command and the k for robot ``lane``'s state (NaN k: a primitive action)."""

    @abstractmethod
    def end_trial(self, outcome: str, pos, vel, steps: int, time: float, lane: int = 0) -> dict:
        """Record how robot ``lane``'s trial ended (goal | crash | timeout); returns its record."""

    @abstractmethod
    def running(self) -> list[Trial]:
        """The trials handed out and not ended."""

    @abstractmethod
    def restart_trials(self) -> None:
        """The running trials start again from their start states: nothing of their steps is kept."""

    @abstractmethod
    def use_controller(self, controller) -> None:
        """Act with ``controller`` (new fields: a new goal) from now on."""

    def settle(self) -> None:
        """Do the work that :meth:`act` left for after its command was sent (a learning session's TD
        update of the previous decision); the next call into the schedule does it anyway."""

    def save(self, path: str) -> bool:
        """Write a checkpoint to ``path`` (between trials only); False: this schedule keeps none."""
        return False

    def checkpoint_bytes(self) -> bytes | None:
        """What :meth:`save` would write, as a snapshot in bytes (between trials only), for a writer in
        another thread; None: write with :meth:`save` (or keep none)."""
        return None

    def load(self, path: str) -> bool:
        """Go back to the checkpoint in ``path``; False: this schedule keeps none."""
        return False

    def report(self, record: dict) -> dict:
        """The progress values a trial report carries beside ``record`` (``TrialReport`` fields)."""
        return {}

    def results(self) -> dict | None:
        """The session's results (results.json) once done; None: this schedule has none."""
        return None

    def k_map(self) -> list[list[float | None]]:
        raise ValueError(f'{type(self).__name__} has no k map')


@dataclass(frozen=True)
class TrialEnd:
    """A trial that ended in a round."""

    lane: int
    index: int              # its place in the schedule's records (the report index)
    record: dict
    end: tuple[float, float]
    time: float             # the trial's duration (s)
    end_time: float         # the clock at its end (s): the sim's stamp, or ``time`` without one
    end_speed: float = math.nan     # the robot's speed at its end (m/s)


@dataclass(frozen=True)
class Answer:
    """What the driver answers one robot in a round: a command for a state, or the end of its trial."""

    lane: int
    acc: np.ndarray | None = None
    k: float = math.nan
    end: TrialEnd | None = None


class TrialDriver:
    """Drives a :class:`Schedule` in rounds (see the module docstring).

    ``checkpoint``: the schedule's checkpoint file ('' for none), written by :meth:`checkpoint` and
    :meth:`pause`, reloaded by :meth:`rewind`. ``writer``: a :class:`mixing_policy.durable.DurableWriter`
    that writes the checkpoints in its thread (None: :meth:`checkpoint` writes them itself); either way
    :meth:`durable` says which checkpoints are on disk.
    """

    def __init__(self, schedule: Schedule, checkpoint: str = '', writer=None):
        self.schedule = schedule
        self.checkpoint_path = checkpoint
        self.writer = writer
        self._written: list = []                                     # tokens of checkpoints written here
        self.trials: list[Trial | None] = [None] * schedule.robots   # handed to each robot, not yet ended
        self.inputs: list[tuple | None] = [None] * schedule.robots   # this round's input of each robot
        self.eval_points = schedule.eval_points                      # evaluations already announced
        self.finished = 0                                            # trials ended through this driver
        self.cursor = 0                                              # the next robot of this round

    @property
    def busy(self) -> bool:
        """Some robot has a trial (handed out, not ended)."""
        return any(t is not None for t in self.trials)

    @property
    def done(self) -> bool:
        return not self.busy and self.schedule.done

    @property
    def next_index(self) -> int:
        """The report index of the trial that ends next (one robot: the running trial's)."""
        return len(self.schedule.records)

    def assign(self) -> list[tuple[int, Trial]]:
        """Robots without a trial get the next one, in robot order: the (robot, trial) pairs handed out.

        A new trial's start state is that robot's input in the next round.
        """
        new = []
        for lane, current in enumerate(self.trials):
            if current is None and (trial := self.schedule.next_trial(lane)) is not None:
                self.trials[lane] = trial
                new.append((lane, trial))
        return new

    def holds(self, lane: int) -> bool:
        """Robot ``lane`` has no trial, or its input for this round is in already."""
        return self.trials[lane] is None or self.inputs[lane] is not None

    def put_state(self, lane: int, pos, vel) -> bool:
        """Robot ``lane``'s state (its start, or after its last command); True when the round can go on
        (:meth:`ready`)."""
        self._put(lane, ('state', pos, vel))
        return self.ready()

    def put_end(self, lane: int, outcome: str, pos, vel, steps: int, time: float,
                end_time: float | None = None) -> bool:
        """Robot ``lane``'s trial ended; True when the round can go on (:meth:`ready`)."""
        self._put(lane, ('end', outcome, pos, vel, steps, time, end_time))
        return self.ready()

    def _put(self, lane: int, item: tuple) -> None:
        if self.holds(lane):
            raise RuntimeError(f'robot {lane}: ' + ('no trial' if self.trials[lane] is None else
                                                    'a second input in one round'))
        self.inputs[lane] = item

    def _next_lane(self) -> int | None:
        """The first robot from the cursor on that has a trial (None: the round is over)."""
        trials = self.trials                # a plain loop: called several times a step, a generator costs more
        for lane in range(self.cursor, len(trials)):
            if trials[lane] is not None:
                return lane
        return None

    def ready(self) -> bool:
        """The round can go on: the next robot of the round (in robot order) has its input."""
        lane = self._next_lane()
        return lane is not None and self.inputs[lane] is not None

    def complete(self) -> bool:
        """Every robot of the round still to be processed has its input."""
        return self.busy and self._next_lane() is not None and all(
            t is None or i is not None for t, i in zip(self.trials[self.cursor:], self.inputs[self.cursor:]))

    @property
    def in_round(self) -> bool:
        """Part of the round is processed and the rest waits for its inputs."""
        return self.cursor > 0

    def run_round(self) -> list[Answer]:
        """Process the complete round (the rest of it) in robot order: the answers, in robot order."""
        if not self.complete():
            raise RuntimeError('the round is not complete')
        return list(self.round_answers())

    def round_answers(self):
        """Process the round in robot order for as long as the next robot's input is in, yielding each
        robot's answer as soon as it is computed: a node sends one robot its command while it computes
        the next one's, so that the robots step while the round goes on. It stops at the first robot
        whose input is missing (:attr:`in_round`; put it and iterate again) or at the round's end. The
        same answers, in the same order, as :meth:`run_round` over the whole round (iterate it to its
        end before the next input is put)."""
        if not self.ready():
            raise RuntimeError('the round is not complete')
        s = self.schedule
        last = False
        while not last and (item := self.inputs[lane := self._next_lane()]) is not None:
            self.inputs[lane] = None
            self.cursor = lane + 1
            last = self._next_lane() is None
            if last:
                self.cursor = 0         # the last robot of the round: its answer ends the round
            if item[0] == 'state':
                acc, k = s.act(item[1], item[2], lane=lane)
                yield Answer(lane, acc, k)
                continue
            _, outcome, pos, vel, steps, time, end_time = item
            rec = s.end_trial(outcome, pos, vel, steps, time, lane=lane)
            self.trials[lane] = None
            self.finished += 1
            end = (float(pos[0]), float(pos[1]))
            yield Answer(lane, end=TrialEnd(lane, len(s.records) - 1, rec, end, float(time),
                                            float(time) if end_time is None else float(end_time),
                                            math.hypot(float(vel[0]), float(vel[1]))))

    def report(self, end: TrialEnd) -> dict:
        """The fields of ``end``'s trial report (``hnav_ros.trial_report.TrialReport`` fields but ``k``).

        The schedule's progress is read now: call it after the round.
        """
        rec = end.record
        return dict(index=end.index, kind=rec['kind'], outcome=rec['outcome'], steps=rec['steps'],
                    start=(rec['start'][0], rec['start'][1]), end=end.end, end_time=end.end_time,
                    end_speed=end.end_speed,
                    time_to_goal=rec['time_to_goal'], robot=rec.get('robot'), **self.schedule.report(rec))

    def new_eval_point(self) -> bool:
        """A greedy evaluation completed since the last call (the k map changed)."""
        if self.schedule.eval_points <= self.eval_points:
            return False
        self.eval_points = self.schedule.eval_points
        return True

    def write_results(self, path: str) -> bool:
        """Write the schedule's results as JSON to ``path`` (a temporary file, then a rename: never torn).
        False when ``path`` is '' or the schedule has no results."""
        results = self.schedule.results()
        if not path or results is None:
            return False
        write_json(path, results)
        return True

    # -- checkpoints, stalls and pauses -----------------------------------------------------------
    def checkpoint(self, token=None) -> bool:
        """Write the checkpoint if there is a file for it and no trial runs (several robots: all idle).

        With a writer it is queued (a snapshot: the trials go on meanwhile). ``token``: anything but None,
        handed back by :meth:`durable` once this checkpoint is on disk (None: nothing is handed back).
        False: no checkpoint (no file, a trial runs, or the schedule keeps none); the token is not kept.
        """
        s, path = self.schedule, self.checkpoint_path
        if not path or s.running():
            return False
        data = s.checkpoint_bytes() if self.writer is not None else None
        if data is None:
            if not s.save(path):
                return False
            if token is not None:
                self._written.append(token)
            return True
        self.writer.submit(path, data, token)
        return True

    def durable(self) -> list:
        """The tokens of the checkpoints on disk since the last call, in the order they were written."""
        out, self._written = self._written, []
        if self.writer is not None and self.writer.pending:
            out = out + self.writer.durable()
        return out

    def pause(self) -> bool:
        """Stop driving: the checkpoint is written (between trials; on disk when this returns) and the
        running trials are dropped (:meth:`rewind` redoes them). False when a learning trial runs and
        there is no checkpoint file, so that it cannot be redone exactly."""
        self._drop()
        if not self.schedule.running():
            self.checkpoint()
        self.flush_writer()             # the checkpoints queued before, the one just made
        if not self.schedule.running():
            return True
        return bool(self.checkpoint_path) or not self.schedule.learns

    def flush_writer(self) -> None:
        """Wait for the queued checkpoints; their tokens stay for :meth:`durable`."""
        if self.writer is not None:
            self._written += self.writer.flush()

    def rewind(self) -> bool:
        """Back to the state after the last finished trial: the checkpoint, else the running trials' starts.

        Nothing learned during an interrupted trial survives it, so the trial is redone exactly (with
        several robots: every trial since the checkpoint, which is written when all robots are idle).
        The robots get their trials again from :meth:`assign`. True when a checkpoint was reloaded.
        """
        self._drop()
        self.flush_writer()             # the newest checkpoint, not the one on disk before it
        s, path = self.schedule, self.checkpoint_path
        if path and os.path.isfile(path) and s.load(path):
            self.eval_points = s.eval_points
            return True
        s.restart_trials()
        return False

    def _drop(self) -> None:
        self.trials = [None] * len(self.trials)
        self.inputs = [None] * len(self.inputs)
        self.cursor = 0


def write_json(path, obj) -> None:
    """``obj`` as JSON to ``path`` through a temporary file and a rename: a reader never sees it torn."""
    tmp = f'{path}.tmp'
    with open(tmp, 'w') as fh:
        json.dump(obj, fh)
    os.replace(tmp, path)


def drive_sims(driver: TrialDriver, sims, *, on_step=None, on_trial=None, stop_after: int | None = None) -> None:
    """Run ``driver``'s schedule to its end with in-process simulators, one per robot.

    ``sims[i]`` has ``reset(pos, vel)``, ``pos``, ``vel`` and ``step(acc) -> result`` with ``event``
    (None while the trial runs), ``pos``, ``vel``, ``steps`` and ``t`` (:class:`robot_sim.dynamics.PointMassSim`).
    ``on_step(lane, pos, t, k)``: before each step, the state acted in (``t``: trial time) and its k.
    ``on_trial(end: TrialEnd)``: after each trial. ``stop_after``: stop after that many finished trials,
    at the first round end at which no trial runs.
    """
    times = [0.0] * len(sims)

    def start(new) -> None:
        for lane, trial in new:
            sims[lane].reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
            times[lane] = 0.0
            driver.put_state(lane, sims[lane].pos, sims[lane].vel)

    start(driver.assign())
    while driver.busy:
        ended = False
        for a in driver.run_round():
            sim = sims[a.lane]
            if a.end is not None:
                ended = True
                if on_trial is not None:
                    on_trial(a.end)
                continue
            if on_step is not None:
                on_step(a.lane, sim.pos, times[a.lane], a.k)
            r = sim.step(a.acc)
            times[a.lane] = r.t
            if r.event is None:
                driver.put_state(a.lane, sim.pos, sim.vel)
            else:
                driver.put_end(a.lane, r.event, r.pos, r.vel, r.steps, r.t)
        if stop_after is not None and driver.finished >= stop_after and not driver.schedule.running():
            return
        if ended:
            start(driver.assign())
