"""The ROS-free cores composed in one loop: the same numbers as the ROS graph in lockstep mode.

The world is built exactly as the nodes build it: the field node's grids (float32, the published
representation), the sim's configuration-space obstacles from the same occupancy data, the same
parameter values (see :mod:`harmonic_nav.envs`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from harmonic_field.fields import HarmonicFields, blocked_point_text, compute_fields
from harmonic_field.grid import inflate
from harmonic_field.maps import OccupancyMap, load_map, obstacle_mask
from mixing_policy.agent import FixedMixAgent
from mixing_policy.controller import ControllerParams, FieldSampler, MixedController
from mixing_policy.driver import TrialDriver, drive_sims, release_heap, settle_heap

if TYPE_CHECKING:   # the learning modules import torch (180 MB): an evaluation does without them
    from mixing_policy.learner import LearnerConfig
    from mixing_policy.session import GridInfo, LearningSession, SessionConfig
from robot_sim.collision import CollisionGrid
from robot_sim.dynamics import PointMassSim, SimParams

from .envs import EnvError, Environment


@dataclass
class World:
    """A solved environment: map, fields, the sim's obstacles and every parameter."""

    env: Environment
    omap: OccupancyMap
    fields: HarmonicFields
    blocked: np.ndarray
    sim_params: SimParams
    controller_params: ControllerParams

    def sampler(self) -> FieldSampler:
        f = self.fields
        return FieldSampler(f.dir_dirichlet, f.dir_neumann, f.clearance, self.omap.resolution, self.omap.origin)

    def controller(self) -> MixedController:
        return MixedController(self.sampler(), self.controller_params)

    def sim(self) -> PointMassSim:
        return PointMassSim(self.blocked, self.omap.resolution, self.omap.origin, self.fields.goal_xy,
                            self.sim_params)


def build_world(env: Environment) -> World:
    fp, sp, pp = (env.params[n] for n in ('harmonic_field', 'robot_sim', 'mixing_policy'))
    check_field_params(fp)
    omap = load_map(env.map_yaml)
    fields = compute_fields(omap, env.goal, goal_radius=float(fp['goal_radius']),
                            robot_radius=float(fp['robot_radius']), method=fp['solver'],
                            parallel_bytes=float(fp['parallel_solve_gb']) * 1e9)
    sim_params = SimParams(dt=float(sp['dt']), a_max=float(sp['a_max']), robot_radius=float(sp['robot_radius']),
                           goal_radius=float(sp['goal_radius']), max_steps=int(sp['max_steps']))
    blocked = inflate(obstacle_mask(omap), sim_params.robot_radius, omap.resolution)
    try:
        cparams = ControllerParams.from_mapping(pp)
    except ValueError as exc:
        raise EnvError(f'mixing_policy: {exc}') from None
    return World(env, omap, fields, blocked, sim_params, cparams)


def check_field_params(fp: dict) -> None:
    """The harmonic_field parameters against their ranges and choices (its node checks them as well), as
    SimParams and ControllerParams check the others: a goal_radius of 1e308 m was an OverflowError."""
    from harmonic_field.params import PARAMS
    for spec in PARAMS:                         # what the node admits (ParamSpec.check), in SimParams' words
        if spec.name not in fp or spec.check(v := fp[spec.name]) is None:
            continue
        if spec.range is not None:
            lo, hi = spec.range
            raise EnvError(f'harmonic_field {spec.name} = {v!r} is out of range; allowed: {lo:g} <= {spec.name} '
                           f'<= {hi:g}')
        raise EnvError(f'harmonic_field {spec.name} = {v!r} is not one of {", ".join(spec.choices)}')


def check_starts(world: World, starts: list[tuple[float, float]]) -> None:
    """Refuse starts off the map, in a (configuration-space) wall, touching one, or cut off from the goal.

    "Touching" is the simulator's own contact test (:meth:`robot_sim.collision.CollisionGrid.in_contact`):
    a start on (or within the path tolerance of) the border of an inflated obstacle cell lies in a free
    cell, but its first step is a crash whatever the command.
    """
    omap, f = world.omap, world.fields
    grid = None
    for x, y in starts:
        if not omap.contains(x, y):
            raise EnvError(f'start ({x}, {y}) lies outside the map')
        r, c = omap.cell_of(x, y)
        if world.blocked[r, c]:
            raise EnvError(blocked_point_text('start', omap, world.blocked, x, y, world.sim_params.robot_radius))
        if grid is None:
            grid = CollisionGrid(world.blocked, omap.resolution, omap.origin)
        if grid.in_contact((x, y)):
            raise EnvError(f'start ({x}, {y}) touches an obstacle inflated by the robot radius '
                           f'({world.sim_params.robot_radius:g} m): the robot would crash at its first step')
        if not f.free[r, c]:
            raise EnvError(f'start ({x}, {y}) is not connected to the goal')


def starts_in_goal(world: World, starts) -> list[tuple[float, float, float]]:
    """The starts inside the goal disc (``goal_radius`` around the goal), each as (x, y, metres to the goal):
    the simulator ends their trials at the first step, as arrivals of 0.1 s that teach nothing."""
    gx, gy = world.fields.goal_xy
    rad = world.sim_params.goal_radius
    return [(x, y, d) for x, y in starts if (d := math.hypot(x - gx, y - gy)) <= rad]


@dataclass
class EpisodeResult:
    start: tuple[float, float]
    outcome: str
    time_to_goal: float | None
    steps: int
    trajectory: list[tuple[float, float]] = field(default_factory=list, repr=False)
    ks: list[float] = field(default_factory=list, repr=False)
    """With ``record``: the k the agent used at each step (one fewer than the trajectory's points)."""
    end: tuple[float, float] | None = None
    end_speed: float | None = None
    """Where the trial ended and the robot's speed there (m/s)."""

    def as_dict(self) -> dict:
        return {'start': [self.start[0], self.start[1]], 'outcome': self.outcome,
                'time_to_goal': self.time_to_goal, 'steps': self.steps,
                'end': None if self.end is None else [self.end[0], self.end[1]], 'end_speed': self.end_speed}


def run_episode(sim: PointMassSim, agent, start, vel=(0.0, 0.0), *, record: bool = False) -> EpisodeResult:
    """One trial: reset, act/step until a terminal event (``record``: the positions and the k of every step)."""
    sim.reset(np.asarray(start, float), np.asarray(vel, float))
    agent.begin_trial(sim.pos, sim.vel)
    traj = [tuple(sim.pos)] if record else []
    ks = []
    while True:
        acc, k = agent.act(sim.pos, sim.vel)
        result = sim.step(acc)
        if record:
            traj.append((float(result.pos[0]), float(result.pos[1])))
            ks.append(k)
        if result.event is not None:
            agent.end_trial(result.event, result.pos, result.vel)
            ttg = float(result.t) if result.event == 'goal' else None
            return EpisodeResult((float(start[0]), float(start[1])), result.event, ttg, int(result.steps), traj,
                                 ks, (float(result.pos[0]), float(result.pos[1])),
                                 math.hypot(float(result.vel[0]), float(result.vel[1])))


def evaluate(world: World, k: float, starts=None, *, record: bool = False) -> list[EpisodeResult]:
    """One trial of the constant-k mixture from every start."""
    return evaluate_agent(world, FixedMixAgent(world.controller(), k), starts, record=record)


def evaluate_learned(world: World, state: dict, starts=None, *, record: bool = False) -> list[EpisodeResult]:
    """One trial of the greedy k(s) learned in checkpoint ``state`` from every start (ValueError: not a
    harmonic learner's checkpoint, or another map's network)."""
    from mixing_policy.agent import GreedyAgent
    from mixing_policy.session import greedy_learner
    learner, cfg = greedy_learner(grid_info(world), state)
    return evaluate_agent(world, GreedyAgent(world.controller(), learner, cfg.decision_steps), starts, record=record)


def evaluate_agent(world: World, agent, starts=None, *, record: bool = False) -> list[EpisodeResult]:
    """One trial of ``agent`` from every start (the environment's stars by default), checked first."""
    starts = world.env.starts if starts is None else starts
    check_starts(world, starts)
    sim = world.sim()
    return [run_episode(sim, agent, s, record=record) for s in starts]


def grid_info(world: World) -> GridInfo:
    from mixing_policy.session import GridInfo
    f = world.fields
    return GridInfo(f.dir_dirichlet, f.dir_neumann, f.clearance, world.omap.resolution, world.omap.origin,
                    world.controller_params.v_max, world.controller_params.a_max)


def build_session(world: World, cfg: SessionConfig, learner_cfg: LearnerConfig | None = None,
                  learner: str = 'harmonic', robots: int = 1) -> LearningSession:
    """A learning session on ``world`` with the environment's stars (``learner``: harmonic or primitive;
    ``robots``: how many robots feed the one learner)."""
    from mixing_policy.session import LearningSession
    check_starts(world, world.env.starts)
    return LearningSession(world.controller(), grid_info(world), world.env.starts, cfg, learner_cfg,
                           dt=world.sim_params.dt, max_steps=world.sim_params.max_steps, learner=learner,
                           robots=robots)


def run_session(world: World, session: LearningSession, *, on_trial=None, stop_after: int | None = None,
                recorder=None) -> None:
    """Drive ``session`` to completion with the ROS-free sim, one per robot, in the policy node's rounds.

    The rounds are :class:`mixing_policy.driver.TrialDriver`'s, the same the policy node runs through
    ROS, so one seed gives the same run through the graph.
    ``on_trial(record)``: after each trial. ``stop_after``: stop after that many finished trials, at the
    first moment no robot runs a trial (tests of checkpoint and resume).
    ``recorder``: a :class:`harmonic_nav.recording.Recorder` that logs every step and trial (as the
    recorder node does for the ROS graph). One robot: step by step. Several: each trial at once when it
    ends, in the order of their indices (the order they end in), as the recorder node logs them.
    """
    clock = [0.0] * session.robots  # each sim's clock, the recording's sim_time: monotone over its trials
    on_step = None
    steps: list[list] = [[] for _ in range(session.robots)]     # several robots: each one's running trial
    if recorder is not None:
        from .recording import record_session_trial

        def on_step(lane, pos, t, k):  # one row per state the policy acted in, with the k it chose there
            if session.robots == 1:
                recorder.step(clock[0] + t, float(pos[0]), float(pos[1]), k)
            else:
                steps[lane].append((clock[lane] + t, float(pos[0]), float(pos[1]), k))

    def ended(end) -> None:
        if recorder is not None:
            rows, steps[end.lane] = steps[end.lane], []
            if rows:
                a = np.asarray(rows, np.float64)
                recorder.steps(a[:, 0], a[:, 1:3], a[:, 3])
            record_session_trial(recorder, session, end.record, end.end, clock[end.lane] + end.time)
            clock[end.lane] += end.time
        if on_trial is not None:
            on_trial(end.record)

    driver, sims = TrialDriver(session), [world.sim() for _ in range(session.robots)]
    settle_heap()
    try:
        drive_sims(driver, sims, on_step=on_step, on_trial=ended, stop_after=stop_after)
    finally:
        release_heap()
