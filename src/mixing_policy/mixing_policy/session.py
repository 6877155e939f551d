"""A learning session: the trial schedule, exploration, evaluation and the learning curve. ROS-free.

The policy node and the headless trainer drive the same :class:`LearningSession` through one
:class:`mixing_policy.driver.TrialDriver` (``next_trial`` / ``act`` / ``end_trial`` in rounds), so one
seed gives one curve either way.

Schedule: the pure Dirichlet and Neumann policies once from every star (baselines), then a greedy
evaluation from every star (no exploration, no learning) before the first learning trial, after every
``eval_every`` learning trials and after the last one. Learning trials start at a random free cell with
a random velocity inside the braking envelope (the robot can always stop before the nearest wall).
"""
from __future__ import annotations

import copy
import io
import math
import pickle
from dataclasses import asdict

import numpy as np
import torch
from harmonic_field.grid import geodesic_distance
from robot_sim.dynamics import max_start_speed

from .controller import MixedController, speed_cap
from .driver import Schedule, Trial
from .durable import atomic_write
from .profile import min_time_lower_bound
from .learner import LEARNERS, LearnerConfig, PrimitiveLearner, linear_schedule, seed_everything
from .learner_config import SessionConfig  # noqa: F401  (re-exported: the session's schedule)

FORMAT_VERSION = 1


class GridInfo:
    """What the learner needs of the map, derived from the published float32 grids only.

    free = clearance > 0; goal = free cells where both descent directions are zero; the baseline
    V0 = -(least time from rest over the 8-connected geodesic distance to the goal with |a| <= a_max and
    the speed cap, :func:`mixing_policy.profile.min_time_lower_bound`), sampled at the nearest cell.
    ``v_max = 0`` means no cap. ``v_scale`` is the speed the learner normalises velocities by: the cap, or
    where it is higher or absent, the top speed of a straight run along the longest free row or column
    (accelerate over half of it, brake over the other half: ``sqrt(a_max L)``).
    """

    def __init__(self, dir_d, dir_n, clearance, resolution: float, origin, v_max: float, a_max: float = 1.0):
        self.clearance = np.asarray(clearance, np.float32)
        self.free = self.clearance > 0
        zero = (np.abs(np.asarray(dir_d)).sum(-1) == 0) & (np.abs(np.asarray(dir_n)).sum(-1) == 0)
        self.goal = self.free & zero
        if not self.goal.any():
            raise ValueError('no goal cells in the grids (both directions zero inside free space)')
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.shape = self.free.shape
        self.geodesic = geodesic_distance(self.free, self.goal, connectivity=8) * self.resolution
        self.v_max = float(v_max)
        self.a_max = float(a_max)
        self.cap = speed_cap(self.v_max)
        self.v_scale = min(self.cap, math.sqrt(self.a_max * _longest_free_run(self.free) * self.resolution))
        rows, cols = self.shape
        self.bounds = (self.origin[0], self.origin[1], cols * self.resolution, rows * self.resolution)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        c = min(max(int(math.floor((x - self.origin[0]) / self.resolution)), 0), self.shape[1] - 1)
        r = min(max(int(math.floor((y - self.origin[1]) / self.resolution)), 0), self.shape[0] - 1)
        return r, c

    def center(self, r: int, c: int) -> tuple[float, float]:
        return (self.origin[0] + (c + 0.5) * self.resolution, self.origin[1] + (r + 0.5) * self.resolution)

    def baseline(self, x: float, y: float) -> float:
        d = self.geodesic[self.cell(x, y)]
        return -min_time_lower_bound(float(d), self.a_max, self.cap) if math.isfinite(d) else 0.0


def _longest_free_run(free: np.ndarray) -> int:
    """Cells in the longest run of free cells along a row or a column (at least 1)."""
    best = 1
    for a in (free, free.T):
        pad = np.zeros((a.shape[0], 1), bool)
        edges = np.diff(np.concatenate([pad, a, pad], axis=1).astype(np.int8), axis=1)
        starts = np.argwhere(edges == 1)
        ends = np.argwhere(edges == -1)
        if len(starts):
            best = max(best, int((ends[:, 1] - starts[:, 1]).max()))
    return best


def read_checkpoint(path) -> object:
    """What the checkpoint file ``path`` holds (``torch.load``); ValueError, one line, when it cannot be
    read: missing, unreadable, torn or not a torch file (pickle, zip and I/O errors all end here)."""
    try:
        return torch.load(path, weights_only=False)
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror or exc}') from None
    except Exception as exc:            # a torn or foreign file: UnpicklingError, zip errors, EOFError, ...
        raise ValueError(f'cannot read {path}: {type(exc).__name__}: {" ".join(str(exc).split())}') from None


def greedy_learner(grid: GridInfo, state: dict):
    """``(learner, config)``: the harmonic learner of a checkpoint ``state`` (:meth:`LearningSession.state_dict`,
    as ``hnav run`` writes checkpoint.pt) on ``grid``, with the hyperparameters it was made with, for
    :class:`mixing_policy.agent.GreedyAgent`. ValueError (one line) for another format or learner."""
    if not isinstance(state, dict) or state.get('format_version') != FORMAT_VERSION:
        got = state.get('format_version') if isinstance(state, dict) else type(state).__name__
        raise ValueError(f'not a checkpoint of format {FORMAT_VERSION} (got {got!r})')
    saved = state.get('learner') or {}
    if saved.get('kind', 'harmonic') != 'harmonic':
        raise ValueError(f'the checkpoint is of the {saved.get("kind")} learner, whose policy is over accelerations, '
                         'not k(s)')
    cfg = LearnerConfig(**saved['config'])
    learner = LEARNERS['harmonic'](cfg, grid.bounds, grid.v_scale, grid.baseline)
    if tuple(saved['weight'].shape) != tuple(learner.net.weight.shape):
        raise ValueError(f'the checkpoint\'s weights are {tuple(saved["weight"].shape)}, this map\'s network '
                         f'{tuple(learner.net.weight.shape)}')
    learner.load_state_dict(saved)
    return learner, cfg


def start_cell_mask(grid: GridInfo, margin: float) -> np.ndarray:
    """Cells a learning trial may start in: free, not goal, clearance above ``margin`` + one cell."""
    return grid.free & ~grid.goal & (grid.clearance > margin + grid.resolution)


class LearningSession(Schedule):
    """Trial schedule + learner + PD controller for one run: a :class:`mixing_policy.driver.Schedule`.

    ``robots`` robots (lanes) feed the one learner, each with its own running trial.
    """

    learns = True

    def __init__(self, controller: MixedController, grid: GridInfo, stars, cfg: SessionConfig,
                 learner_cfg: LearnerConfig | None = None, dt: float = 0.1, max_steps: int = 1500,
                 learner: str = 'harmonic', robots: int = 1):
        self.controller = controller
        self.grid = grid
        self.stars = [(float(x), float(y)) for x, y in stars]
        if not self.stars:
            raise ValueError('a learning session needs at least one star start')
        self.cfg = cfg
        if isinstance(robots, bool) or not isinstance(robots, (int, np.integer)) or int(robots) < 1:
            raise ValueError(f'robots must be an integer >= 1, got {robots!r}')
        self.robots = int(robots)
        self.lanes = [_Lane() for _ in range(self.robots)]
        self.learner_cfg = learner_cfg or LearnerConfig()
        self.dt = float(dt)
        self.max_steps = int(max_steps)
        self.rng = seed_everything(cfg.seed)
        if learner not in LEARNERS:
            raise ValueError(f'unknown learner {learner!r} (one of: {", ".join(LEARNERS)})')
        self._learner = LEARNERS[learner](self.learner_cfg, grid.bounds, grid.v_scale, grid.baseline)
        self._pending = None            # the last decision's TD update, deferred (see settle)
        self.primitive = isinstance(self._learner, PrimitiveLearner)
        cp = controller.params
        # random starts: free, non-goal cells with some clearance; speed inside the braking envelope
        self.start_cells = np.argwhere(start_cell_mask(grid, cp.margin))
        if len(self.start_cells) == 0:
            raise ValueError('no free cell far enough from the walls to start a trial')
        if self.robots > len(self.start_cells):
            raise ValueError(f'{self.robots} robots but only {len(self.start_cells)} free start cells')
        self.queue: list[Trial] = []
        self.learn_done = 0             # learning trials finished
        self.learn_started = 0          # learning trials handed to a robot
        self.eval_points = 0
        self.records: list[dict] = []   # every finished trial
        self._pickled = _RecordPickles()  # the records' pickles, each made once (the checkpoint's bulk)
        self.curve: list[dict] = []     # evaluation points
        self.baselines: dict[str, list[dict]] = {'dirichlet': [], 'neumann': []}
        self.learn_crashes = 0
        self.learn_timeouts = 0
        self._eval_buffer: list[dict] = []
        self._schedule_start()
        for i in range(self.robots):
            self._reset_decision(i)

    # -- the learner and its deferred update ---------------------------------------------------
    @property
    def learner(self):
        """The learner, with every update made so far applied (:meth:`settle` first)."""
        if self._pending is not None:
            self.settle()
        return self._learner

    def settle(self) -> None:
        """Make the TD update that :meth:`act` deferred, if any.

        On a decision step :meth:`act` picks the new k with the weights as they are and only then
        learns from the previous decision, so that update does not change the command: :meth:`act`
        returns the command first and leaves the update pending. It is made here, and every access to
        the learner (the next :meth:`act`, :meth:`end_trial`, the k map, a checkpoint, the results)
        makes it first, so the weights see the same updates in the same order as without the deferral,
        to the bit. A node calls this after it has sent the command, while the robot steps.
        """
        pending, self._pending = self._pending, None
        if pending is not None:
            lane, ppos, pvel, pk, duration, q_next, cut = pending
            self._learner.update(ppos, pvel, pk, -duration, duration, q_next, cut, lane=lane)

    # -- robots (lanes) -----------------------------------------------------------------------
    @property
    def current(self) -> Trial | None:
        """The trial robot 0 is running (the only robot of a one-robot session)."""
        return self.lanes[0].current

    @current.setter
    def current(self, trial: Trial | None) -> None:
        self.lanes[0].current = trial

    def running(self) -> list[Trial]:
        return [ln.current for ln in self.lanes if ln.current is not None]

    @property
    def maps_k(self) -> bool:
        return not self.primitive

    def restart_trials(self) -> None:
        for i, ln in enumerate(self.lanes):
            if ln.current is not None:
                self._reset_decision(i)
                self.learner.begin_trial(i)

    def use_controller(self, controller: MixedController) -> None:
        self.controller = controller

    def _lane(self, lane: int) -> '_Lane':
        if not (0 <= int(lane) < self.robots):
            raise ValueError(f'robot {lane!r} out of range (0..{self.robots - 1})')
        return self.lanes[int(lane)]

    # -- schedule -----------------------------------------------------------------------------
    def _schedule_start(self) -> None:
        for kind in ('dirichlet', 'neumann'):
            self.queue += [Trial(kind, s, (0.0, 0.0), i) for i, s in enumerate(self.stars)]
        self._schedule_eval()

    def _schedule_eval(self) -> None:
        self.queue += [Trial('eval', s, (0.0, 0.0), i, self.eval_points) for i, s in enumerate(self.stars)]

    def _random_start(self) -> tuple[tuple, tuple]:
        g, cp = self.grid, self.controller.params
        r, c = self.start_cells[self.rng.integers(len(self.start_cells))]
        cx, cy = g.center(int(r), int(c))
        jitter = (self.rng.random(2) - 0.5) * 0.5 * g.resolution
        pos = (cx + float(jitter[0]), cy + float(jitter[1]))
        reserve = cp.a_max * self.dt ** 2 / 8 + 2e-3 * g.resolution
        room = float(g.clearance[r, c]) - 0.75 * g.resolution - cp.margin - reserve
        speed = self.rng.random() * min(cp.speed_cap, max_start_speed(room, cp.a_max, cp.brake_fraction))
        heading = self.rng.random() * 2 * math.pi
        return pos, (speed * math.cos(heading), speed * math.sin(heading))

    @property
    def done(self) -> bool:
        return not self.running() and not self.queue and self.learn_done >= self.cfg.trials

    def _eval_boundary(self) -> int:
        """The learning-trial count at which the next greedy evaluation is due."""
        e = self.cfg.eval_every
        return min(self.cfg.trials, (self.learn_done // e + 1) * e)

    def next_trial(self, lane: int = 0) -> Trial | None:
        """The next trial for robot ``lane``: None when the session is complete or, with several robots,
        when this robot must wait. Idempotent until the trial ends.

        With several robots, star trials (baselines, greedy evaluations) and learning trials never run at
        the same time: an evaluation starts when every learning trial before it has ended (the weights
        are frozen while it runs) and learning resumes when the whole evaluation has ended. With one
        robot this is the plain sequence.
        """
        ln = self._lane(lane)
        if ln.current is not None:
            return ln.current
        running = self.running()
        if self.queue:
            if any(t.kind == 'learn' for t in running):
                return None
            trial = self.queue.pop(0)
        else:
            if self.learn_done >= self.cfg.trials and not running:
                return None
            if any(t.kind != 'learn' for t in running) or self.learn_started >= self._eval_boundary():
                return None
            pos, vel = self._random_start()
            trial = Trial('learn', pos, vel, None, self.learn_started)
            self.learn_started += 1
        ln.current = trial
        self._reset_decision(lane)
        self.learner.begin_trial(lane)
        return trial

    # -- acting -------------------------------------------------------------------------------
    def _reset_decision(self, lane: int = 0) -> None:
        ln = self.lanes[lane]
        ln.step = 0
        ln.k = 0.0
        ln.prev = None                  # (pos, vel, k, step) of the last learning decision
        ln.exploratory = False

    def epsilon(self) -> float:
        lc = self.learner_cfg
        return linear_schedule(lc.epsilon_start, lc.epsilon_end, lc.epsilon_decay_trials, self.learn_done)

    def act(self, pos, vel, lane: int = 0) -> tuple[np.ndarray, float]:
        """Acceleration command and k for the current state of robot ``lane``'s trial."""
        ln = self._lane(lane)
        trial = ln.current
        if trial is None:
            raise RuntimeError('act() outside a trial: call next_trial() first')
        pos = np.asarray(pos, float)
        vel = np.asarray(vel, float)
        if trial.kind in ('dirichlet', 'neumann'):
            ln.k = 0.0 if trial.kind == 'dirichlet' else 1.0
        elif ln.step % self.learner_cfg.decision_steps == 0:
            learner = self.learner          # settles an update still pending (another robot's)
            k_greedy, q_greedy = learner.greedy(pos, vel)
            explore = trial.kind == 'learn' and self.rng.random() < self.epsilon()
            if self.primitive:       # the action is an index into PRIMITIVE_DIRECTIONS
                k = int(self.rng.integers(PrimitiveLearner.n_actions)) if explore else k_greedy
            else:
                k = float(self.rng.random()) if explore else k_greedy
            if trial.kind == 'learn' and ln.prev is not None:
                ppos, pvel, pk, pstep = ln.prev  # the update of the previous decision: after the command
                self._pending = (lane, ppos, pvel, pk, (ln.step - pstep) * self.dt, q_greedy, explore)
            ln.k, ln.exploratory = k, explore
            if trial.kind == 'learn':
                ln.prev = (pos.copy(), vel.copy(), k, ln.step)
        ln.step += 1
        if self.primitive and trial.kind in ('eval', 'learn'):
            return PrimitiveLearner.acceleration(ln.k, self.controller.params.a_max), float('nan')
        acc, _info = self.controller.command(pos, vel, ln.k)
        return acc, ln.k

    def _learn_from_prev(self, lane: int, q_next: float | None, cut: bool, extra_cost: float = 0.0) -> None:
        ln = self.lanes[lane]
        ppos, pvel, pk, pstep = ln.prev
        duration = (ln.step - pstep) * self.dt
        self.learner.update(ppos, pvel, pk, -duration - extra_cost, duration, q_next, cut, lane=lane)

    # -- trial ends ---------------------------------------------------------------------------
    def end_trial(self, outcome: str, pos, vel, steps: int, time: float, lane: int = 0) -> dict:
        """Record the outcome (goal | crash | timeout) of robot ``lane``'s trial; learn from its last decision."""
        ln = self._lane(lane)
        trial = ln.current
        if trial is None:
            raise RuntimeError('end_trial() outside a trial')
        if outcome not in ('goal', 'crash', 'timeout'):
            raise ValueError(f'unknown outcome {outcome!r}')
        if trial.kind == 'learn' and ln.prev is not None:
            ln.step = int(steps)
            if outcome == 'timeout':
                _, q_next = self.learner.greedy(np.asarray(pos, float), np.asarray(vel, float))
                self._learn_from_prev(lane, q_next, True)
            else:
                self._learn_from_prev(lane, None, True,
                                      self.learner_cfg.crash_penalty if outcome == 'crash' else 0.0)
        rec = {'kind': trial.kind, 'index': trial.index, 'star': trial.star, 'start': list(trial.pos),
               'start_vel': list(trial.vel), 'outcome': outcome, 'steps': int(steps),
               'time_to_goal': float(time) if outcome == 'goal' else None}
        if self.robots > 1:
            rec['robot'] = int(lane)
        self.records.append(rec)
        ln.current = None
        if trial.kind in ('dirichlet', 'neumann'):
            self.baselines[trial.kind].append(rec)
        elif trial.kind == 'eval':
            self._eval_buffer.append(rec)
            if len(self._eval_buffer) == len(self.stars):
                self._close_eval_point()
        else:
            self.learn_done += 1
            self.learn_crashes += outcome == 'crash'
            self.learn_timeouts += outcome == 'timeout'
            if self.learn_done % self.cfg.eval_every == 0 or self.learn_done == self.cfg.trials:
                self._schedule_eval()
        return rec

    def _close_eval_point(self) -> None:
        recs = sorted(self._eval_buffer, key=lambda r: r['star'])     # robots finish stars in any order
        self._eval_buffer = []
        self.curve.append({'trials': self.learn_done, 'mean_time_to_goal': _star_mean(recs, self.max_steps * self.dt),
                           'times': [r['time_to_goal'] for r in recs],
                           'outcomes': [r['outcome'] for r in recs],
                           'crashes_during_learning': self.learn_crashes})
        self.eval_points += 1

    # -- results ------------------------------------------------------------------------------
    def k_map(self) -> list[list[float | None]]:
        """Greedy k at zero velocity in every free cell centre (None elsewhere): paper Fig. 2D / 3C.

        A function of the weights alone: the last map is kept with the weights it was made from, and a
        call with the same weights (the recorder's map of the last evaluation, then the results') gets a
        copy of it instead of every free cell's inversion again (24 s on the Nav2 warehouse).
        """
        if self.primitive:
            raise ValueError('the primitive learner has no mixing coefficient to map')
        weights = self.learner.net.weight.detach().numpy().tobytes()
        kept = getattr(self, '_k_map_kept', None)
        if kept is not None and kept[0] is self.grid and kept[1] == weights:
            return [list(row) for row in kept[2]]
        km = self._k_map()
        self._k_map_kept = (self.grid, weights, km)
        return [list(row) for row in km]

    def _k_map(self) -> list[list[float | None]]:
        g = self.grid
        cells = np.argwhere(g.free & ~g.goal)
        states = np.zeros((len(cells), 4))
        # g.center of every cell: the same float operations, in numpy
        states[:, 0] = g.origin[0] + (cells[:, 1] + 0.5) * g.resolution
        states[:, 1] = g.origin[1] + (cells[:, 0] + 0.5) * g.resolution
        ks = self.learner.greedy_batch(states)
        kmap = np.full(g.shape, np.nan)
        kmap[cells[:, 0], cells[:, 1]] = np.round(ks, 4)
        return [[None if v != v else v for v in row] for row in kmap.tolist()]

    def report(self, record: dict) -> dict:
        """Learning progress for the report of ``record``'s trial (read when the report goes out)."""
        out = dict(trial=self.learn_done, epsilon=round(self.epsilon(), 4), crashes=self.learn_crashes,
                   eval_points=len(self.curve), last_eval=self.curve[-1]['mean_time_to_goal'] if self.curve else None)
        pure = self.pure_means()
        if record['kind'] in ('dirichlet', 'neumann'):
            out['pure_mean'] = pure[record['kind']]
        out.update({f'pure_{kind}': mean for kind, mean in pure.items() if mean is not None})
        return out

    def pure_means(self) -> dict[str, float | None]:
        """Mean time to goal over the stars of each pure policy (None until its baseline is complete)."""
        return {k: _star_mean(sorted(v, key=lambda r: r['star']), self.max_steps * self.dt)
                if len(v) == len(self.stars) else None for k, v in self.baselines.items()}

    def results(self) -> dict:
        # in star order (several robots finish them in any order): the same sums, to the last bit
        by_star = {k: sorted(v, key=lambda r: r['star']) for k, v in self.baselines.items()}
        pure = {k: _star_mean(v, self.max_steps * self.dt) for k, v in by_star.items()}
        best_pure = min((v for v in pure.values() if v is not None), default=None)
        beat = next((p['trials'] for p in self.curve
                     if best_pure is not None and p['mean_time_to_goal'] is not None
                     and all(o == 'goal' for o in p['outcomes']) and p['mean_time_to_goal'] < best_pure), None)
        return {'format_version': FORMAT_VERSION,
                'curve': self.curve,
                'pure': {'dirichlet': pure['dirichlet'], 'neumann': pure['neumann'],
                         'dirichlet_times': [r['time_to_goal'] for r in by_star['dirichlet']],
                         'neumann_times': [r['time_to_goal'] for r in by_star['neumann']]},
                'learned': self.curve[-1] if self.curve else None,
                'trials': self.learn_done,
                'crashes_during_learning': self.learn_crashes,
                'timeouts_during_learning': self.learn_timeouts,
                'trials_to_beat_both': beat,
                'stars': [list(s) for s in self.stars],
                'seed': self.cfg.seed,
                'robots': self.robots,
                'session': asdict(self.cfg),
                'learner': self.learner.kind,
                'hyperparameters': self.learner_cfg.as_dict(),
                'learner_stats': dict(self.learner.stats)}

    # -- checkpoint ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue exactly where the last finished trial left off: a snapshot, not
        live lists. The records, the curve, the baselines and the evaluation buffer only grow by entries
        that never change once added, so copies of those lists (of the same entries) are their snapshot;
        the rest is deep-copied. (Deep-copying every record cost the policy node O(trials) per trial, since
        it checkpoints after each one: tens of ms per trial after 2,000 trials.)"""
        if self.running():
            raise RuntimeError('checkpoint between trials only (with several robots: when all are idle)')
        state = copy.deepcopy({'format_version': FORMAT_VERSION, 'learner': self.learner.state_dict(),
                               'rng': self.rng.bit_generator.state, 'queue': [asdict(t) for t in self.queue],
                               'learn_done': self.learn_done, 'learn_started': self.learn_started,
                               'robots': self.robots, 'eval_points': self.eval_points})
        state.update({'records': self._pickled.snapshot(self.records), 'curve': list(self.curve),
                      'baselines': {k: list(v) for k, v in self.baselines.items()},
                      'learn_crashes': self.learn_crashes, 'learn_timeouts': self.learn_timeouts,
                      'eval_buffer': list(self._eval_buffer),
                      'session': asdict(self.cfg), 'stars': copy.deepcopy(self.stars)})
        return state

    def save(self, path: str) -> bool:
        """:meth:`state_dict` to ``path``, atomically (:func:`atomic_save`)."""
        atomic_save(self.state_dict(), path)
        return True

    def checkpoint_bytes(self) -> bytes:
        """The bytes :meth:`save` writes (for a writer in another thread: they are a snapshot)."""
        return torch_bytes(self.state_dict())

    def load(self, path: str) -> bool:
        """:meth:`load_state_dict` from the checkpoint file ``path``."""
        self.load_state_dict(torch.load(path, weights_only=False))
        return True

    def load_state_dict(self, state: dict) -> None:
        if state.get('format_version') != FORMAT_VERSION:
            raise ValueError(f'checkpoint format {state.get("format_version")!r} is not {FORMAT_VERSION}')
        if [tuple(s) for s in state['stars']] != self.stars:
            raise ValueError('checkpoint was made with other star starts (another environment?)')
        saved = dict(state['session'])
        mine = asdict(self.cfg)
        if saved['seed'] != mine['seed'] or saved['eval_every'] != mine['eval_every']:
            raise ValueError('checkpoint was made with another seed or evaluation schedule')
        if int(state.get('robots', 1)) != self.robots:
            raise ValueError(f'checkpoint was made with {state.get("robots", 1)} robots, not {self.robots}')
        self.learner.load_state_dict(state['learner'])
        self.rng.bit_generator.state = state['rng']
        self.queue = [Trial(**{**t, 'pos': tuple(t['pos']), 'vel': tuple(t['vel'])}) for t in state['queue']]
        self.learn_done = int(state['learn_done'])
        self.learn_started = int(state.get('learn_started', self.learn_done))
        self.eval_points = int(state['eval_points'])
        self.records = list(state['records'])
        self._pickled = _RecordPickles()
        self.curve = list(state['curve'])
        self.baselines = {k: list(v) for k, v in state['baselines'].items()}
        self.learn_crashes = int(state['learn_crashes'])
        self.learn_timeouts = int(state['learn_timeouts'])
        self._eval_buffer = list(state['eval_buffer'])
        for i, ln in enumerate(self.lanes):
            ln.current = None
            self._reset_decision(i)


class _Lane:
    """What one robot's running trial needs: the trial, its step count, the k in use, the last decision."""

    __slots__ = ('current', 'step', 'k', 'prev', 'exploratory')

    def __init__(self):
        self.current: Trial | None = None
        self.step = 0
        self.k = 0.0
        self.prev = None
        self.exploratory = False


class _RecordPickles:
    """The session's records pickled once each, in order: a record never changes once added, so a
    checkpoint after every trial pickles only the new ones. (torch.save pickled every record again,
    through its Python-level persistent_id hook: 11 ms per checkpoint at 2,000 records, 1.5 ms at 100.)"""

    def __init__(self):
        self.blob = bytearray()
        self.count = 0

    def snapshot(self, records: list) -> 'RecordList':
        for rec in records[self.count:]:
            self.blob += pickle.dumps(rec, protocol=pickle.HIGHEST_PROTOCOL)
        self.count = len(records)
        return RecordList(records, bytes(self.blob))


def _unpickle_records(blob: bytes) -> list:
    buf, out = io.BytesIO(blob), []
    while buf.tell() < len(blob):
        out.append(pickle.load(buf))
    return out


class RecordList(list):
    """A list of records that pickles as the concatenated pickles made by :class:`_RecordPickles` (one
    bytes object for torch.save's pickler); it loads back as a plain list of equal records."""

    def __init__(self, records, blob: bytes):
        super().__init__(records)
        self._blob = blob

    def __reduce_ex__(self, protocol):
        return _unpickle_records, (self._blob,)


def atomic_save(obj, path: str) -> None:
    """torch.save to ``path`` via a temporary file and a rename: a torn checkpoint is never seen."""
    atomic_write(path, torch_bytes(obj))


def torch_bytes(obj) -> bytes:
    """What ``torch.save(obj, file)`` writes to a file, as bytes."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _star_mean(recs: list[dict], fail_time: float) -> float | None:
    """Mean time to goal over star trials; a failed trial counts as ``fail_time`` (the timeout)."""
    if not recs:
        return None
    return float(np.mean([r['time_to_goal'] if r['outcome'] == 'goal' else fail_time for r in recs]))

