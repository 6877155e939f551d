"""The policy node: PD-tracked mixture of the two harmonic controllers, and the trial driver.

Subscribes: /harmonic/dirichlet/gradient, /harmonic/neumann/gradient, /harmonic/clearance (latched),
  /odom, /sim/episode_event.
Publishes: /cmd_accel (geometry_msgs/AccelStamped, stamp = the /odom stamp it answers), /mixing/k
  (std_msgs/Float32: the k in use, published when it changes and at the start of each trial), /sim/set_state (nav_msgs/Odometry: start of a trial) and /diagnostics (one
  'mixing_policy/trial' status per finished trial, 'mixing_policy/session' when the schedule is done),
  /mixing/k_map (std_msgs/Float32MultiArray on the /map grid, latched: the greedy k at zero velocity
  per cell, NaN where there is no free cell; after each greedy evaluation, while someone subscribes),
  /mixing/trace (std_msgs/Float64MultiArray, rows x 7: trial index, t, x, y, vx, vy, k of every
  step it answered, in batches of ``trace_every`` steps and at the end of each trial, while someone
  subscribes: observers such as the recorder get every step at a 20th of the messages).

mode 'eval' runs one trial of the fixed-k mixture from every start in ``starts`` (flat
[x0, y0, x1, y1, ...]) and stops; mode 'learn' runs a :class:`mixing_policy.session.LearningSession`
(baselines, random-start learning trials, greedy evaluations from the stars) and writes a checkpoint
after every trial (atomically: write, then rename) and the session's results when it is done;
mode 'idle' only controls whatever trial someone else starts (e.g. with /initialpose), with fixed k.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import fields as dc_fields

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped
from harmonic_field import qos
from harmonic_field.conversions import grid_to_msg, msg_to_grid
from harmonic_field.ros_params import ParamSpec, declare_parameters
from harmonic_field.node_main import spin_node
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.node import Node
from std_msgs.msg import Float32, Float32MultiArray, Float64MultiArray

from .agent import FixedMixAgent, FixedSchedule
from .controller import ControllerParams, FieldSampler, MixedController
from .learner import LearnerConfig, config_docs
from .session import GridInfo, LearningSession, SessionConfig, atomic_save

PARAMS = (
    ParamSpec('k', 0.0, 'Mixing coefficient of the fixed policy (eval, idle): 0 = Dirichlet, 1 = Neumann.',
              range=(0.0, 1.0)),
    ParamSpec('v_max', 1.0, 'Cruise speed the PD controller tracks (m/s).', range=(1e-3, 100.0)),
    ParamSpec('a_max', 1.0, 'Largest acceleration norm the controller commands (m/s^2).', range=(1e-3, 100.0)),
    ParamSpec('dt', 0.1, 'Control period (s): must equal the sim\'s dt (the safety filter looks one step '
              'ahead).', range=(1e-4, 1.0)),
    ParamSpec('max_steps', 1500, 'The sim\'s timeout in steps (a failed evaluation counts as that long).',
              range=(1, 10_000_000)),
    ParamSpec('kp', 3.0, 'PD gain on the velocity error (1/s).', range=(1e-3, 1000.0)),
    ParamSpec('brake_fraction', 0.8, 'Fraction of a_max the braking governor plans with.', range=(0.01, 1.0)),
    ParamSpec('margin', 0.1, 'Distance (m) the governor keeps from configuration-space walls.',
              range=(0.0, 10.0)),
    ParamSpec('governor', 'directional', 'Braking governor: directional, isotropic or off.',
              choices=('directional', 'isotropic', 'off')),
    ParamSpec('mode', 'eval', 'eval: fixed k from each start, then stop; learn: learn k(s) online; '
              'idle: control only.', choices=('eval', 'learn', 'idle')),
    ParamSpec('starts', [], 'Star starts, flat [x0, y0, x1, y1, ...] (m).'),
    ParamSpec('learner', 'harmonic', 'learn: harmonic (k(s) over the two fields) or primitive (the 9 raw '
              'accelerations, the paper\'s baseline).', choices=('harmonic', 'primitive')),
    ParamSpec('trials', 300, 'learn: learning trials.', range=(1, 10_000_000)),
    ParamSpec('eval_every', 25, 'learn: greedy evaluation from the stars after this many trials.',
              range=(1, 10_000_000)),
    ParamSpec('seed', 0, 'learn: seed of start draws and exploration.', range=(0, 2**31 - 1)),
    ParamSpec('checkpoint', '', 'learn: checkpoint file, rewritten after every trial ("" = none).'),
    ParamSpec('resume', False, 'learn: continue from the checkpoint file.'),
    ParamSpec('results', '', 'learn: JSON file the session results are written to when done ("" = none).'),
    ParamSpec('resend_timeout', 1.0, 'Re-send a trial start after this long without an answer (wall s).',
              range=(0.01, 60.0)),
    ParamSpec('frame_id', 'map', 'Frame of the start states.'),
    ParamSpec('trace_every', 20, 'Steps per /mixing/trace message (while subscribed).', range=(1, 100000)),
) + tuple(ParamSpec(f'learner.{f.name}', f.default, 'learn: ' + config_docs()[f.name])
          for f in dc_fields(LearnerConfig))


def status(name: str, message: str, values: dict, level=DiagnosticStatus.OK) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id='mixing_policy',
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


class PolicyNode(Node):
    """Thin adapter: grids -> controller; a schedule (fixed k or learning session) drives the trials."""

    def __init__(self, **kwargs):
        super().__init__('mixing_policy', **kwargs)
        torch.set_num_threads(1)          # per-step tensors are tiny: threads only add latency
        p = self.p = declare_parameters(self, PARAMS)
        self.cparams = ControllerParams(v_max=p['v_max'], a_max=p['a_max'], kp=p['kp'],
                                        brake_fraction=p['brake_fraction'], margin=p['margin'],
                                        governor=p['governor'], dt=p['dt'])
        self.learner_cfg = LearnerConfig(**{f.name: p[f'learner.{f.name}'] for f in dc_fields(LearnerConfig)})
        self.session_cfg = SessionConfig(trials=p['trials'], eval_every=p['eval_every'], seed=p['seed'])
        if p['resume'] and not p['checkpoint']:
            raise ValueError('mixing_policy: resume needs a checkpoint file')
        flat = p['starts']
        if len(flat) % 2:
            raise ValueError(f'mixing_policy: starts must hold x, y pairs, got {len(flat)} numbers')
        self.starts = [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat), 2)]
        if p['mode'] == 'learn' and not self.starts:
            raise ValueError('mixing_policy: mode learn needs star starts')
        self.grids: dict[str, np.ndarray] = {}
        self.map_info = None
        self.controller: MixedController | None = None
        self.schedule = None            # FixedSchedule | LearningSession
        self.idle_agent: FixedMixAgent | None = None
        self.requested = None           # the Trial we asked the sim for, until it answers
        self.requested_at = 0.0
        self.in_trial = False
        self.done = False
        self.results: list[dict] = []
        self.last_answered = None       # stamp of the last /odom answered with a command
        self.request_ns = 0             # stamp of the current start request
        self._eval_points = 0           # evaluation points already published (k map)

        self._cmd_msg = AccelStamped()
        self._k_msg = Float32()
        self._k_sent = None             # the k last published on /mixing/k
        self.cmd_pub = self.create_publisher(AccelStamped, qos.CMD_ACCEL, qos.RELIABLE)
        self.k_pub = self.create_publisher(Float32, qos.MIXING_K, qos.RELIABLE)
        self.start_pub = self.create_publisher(Odometry, qos.SET_STATE, qos.RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
        self.k_map_pub = self.create_publisher(Float32MultiArray, qos.K_MAP, qos.LATCHED)
        self.trace_pub = self.create_publisher(Float64MultiArray, qos.TRACE, qos.EVENTS)
        self._trace: list[tuple] = []
        self._tracing = False           # someone subscribed to /mixing/trace when the trial began
        self.grid_subs = [
            self.create_subscription(Float32MultiArray, topic, lambda m, n=name: self.grid_callback(n, m), qos.LATCHED)
            for name, topic in (('dirichlet', qos.GRADIENT['dirichlet']), ('neumann', qos.GRADIENT['neumann']),
                                ('clearance', qos.CLEARANCE))]
        self.map_sub = self.create_subscription(OccupancyGrid, qos.MAP, self.map_callback, qos.LATCHED)
        self.odom_sub = self.create_subscription(Odometry, qos.ODOM, self.odom_callback, qos.RELIABLE)
        self.event_sub = self.create_subscription(DiagnosticStatus, qos.EPISODE_EVENT, self.event_callback, qos.EVENTS)
        self.driver_timer = self.create_timer(0.05, self.drive)

    # -- fields -------------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        self.map_info = (float(msg.info.resolution), (msg.info.origin.position.x, msg.info.origin.position.y),
                         (int(msg.info.height), int(msg.info.width)))
        self.build()

    def grid_callback(self, name: str, msg: Float32MultiArray) -> None:
        try:
            self.grids[name] = msg_to_grid(msg)
        except ValueError as exc:
            self.get_logger().error(f'{name} grid rejected: {exc}')
            return
        self.build()

    def build(self) -> None:
        if self.map_info is None or len(self.grids) < 3:
            return
        res, origin, shape = self.map_info
        if any(g.shape[:2] != shape for g in self.grids.values()):
            self.get_logger().warning('gradient grids do not match /map (yet); waiting for both')
            return
        sampler = FieldSampler(self.grids['dirichlet'], self.grids['neumann'], self.grids['clearance'],
                               res, origin)
        self.controller = MixedController(sampler, self.cparams)
        self.idle_agent = FixedMixAgent(self.controller, float(self.p['k']))
        if self.schedule is not None:   # new grids (a new goal): the running schedule drives with them
            if isinstance(self.schedule, FixedSchedule):
                self.schedule.agent = self.idle_agent
            else:
                self.schedule.controller = self.controller
                self.get_logger().warning('new fields during learning: the controller follows the new goal, but '
                                          'the learned k(s) was learned for the old one (it stays safe, not fast)')
            return
        if self.p['mode'] == 'eval':
            self.schedule = FixedSchedule(self.idle_agent, self.starts)
        elif self.p['mode'] == 'learn':
            grid = GridInfo(self.grids['dirichlet'], self.grids['neumann'], self.grids['clearance'], res, origin,
                            self.cparams.v_max)
            session = LearningSession(self.controller, grid, self.starts, self.session_cfg, self.learner_cfg,
                                      dt=self.p['dt'], max_steps=self.p['max_steps'], learner=self.p['learner'])
            if self.p['resume']:
                session.load_state_dict(torch.load(self.p['checkpoint'], weights_only=False))
                self.get_logger().info(f'resumed from {self.p["checkpoint"]} after {session.learn_done} trials')
            self.schedule = session
            self._eval_points = session.eval_points

    # -- trials -------------------------------------------------------------------------------
    def drive(self) -> None:
        """Timer: start the next trial once everything is there; re-send an unanswered start."""
        if self.schedule is None or self.done or self.in_trial:
            return
        if self.start_pub.get_subscription_count() == 0:
            return
        if self.requested is not None:
            if time.monotonic() - self.requested_at > self.p['resend_timeout']:
                self.send_start(self.requested)
            return
        trial = self.schedule.next_trial()
        if trial is None:
            self.done = True
            self.finish_session()
            return
        # a new request gets a new, strictly increasing stamp; a re-send keeps it (the sim tells them apart)
        self.request_ns = max(self.request_ns + 1, time.time_ns())
        self.send_start(trial)

    def send_start(self, trial) -> None:
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.request_ns, 1_000_000_000)
        msg.header.frame_id = self.p['frame_id']
        msg.pose.pose.position.x, msg.pose.pose.position.y = trial.pos
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = trial.vel
        self.requested = trial
        self.requested_at = time.monotonic()
        self.start_pub.publish(msg)

    def maybe_begin_trial(self, pos: np.ndarray, vel: np.ndarray) -> None:
        """The first /odom of the requested start state begins the trial; until then the start is re-sent."""
        t = self.requested
        if self.in_trial or t is None or tuple(pos) != tuple(t.pos) or tuple(vel) != tuple(t.vel):
            return
        self.requested = None
        self.in_trial = True
        self._k_sent = None             # every trial publishes its first k
        self._tracing = self.trace_pub.get_subscription_count() > 0

    def event_callback(self, msg: DiagnosticStatus) -> None:
        v = {kv.key: kv.value for kv in msg.values}
        pos = np.array([float(v['x']), float(v['y'])])
        vel = np.array([float(v['vx']), float(v['vy'])])
        # 'reset' is informational: a trial begins on its first /odom (maybe_begin_trial). Beginning it on
        # the event lost trials when /odom was not matched yet: the start was then never re-sent.
        if msg.message == 'rejected' and self.requested is not None:
            self.get_logger().error(f'start {self.requested.pos} rejected by the sim: {v.get("reason", "")}; '
                                    'stopping')
            self.done = True
            self.publish_status('mixing_policy/session', 'failed', {'reason': v.get('reason', '')},
                                DiagnosticStatus.ERROR)
        elif msg.message in ('goal', 'crash', 'timeout') and self.in_trial:
            self.in_trial = False
            self.publish_trace()
            rec = self.schedule.end_trial(msg.message, pos, vel, int(v['steps']), float(v['time']))
            self.results.append(rec)
            eval_closed = isinstance(self.schedule, LearningSession) and self.schedule.eval_points > self._eval_points
            self.publish_trial(rec, pos, int(v['stamp_ns']) * 1e-9 if 'stamp_ns' in v else float(v['time']))
            if eval_closed:
                self._eval_points = self.schedule.eval_points
                self.publish_k_map()
            if isinstance(self.schedule, LearningSession) and self.p['checkpoint']:
                atomic_save(self.schedule.state_dict(), self.p['checkpoint'])

    def publish_status(self, name: str, message: str, values: dict, level=DiagnosticStatus.OK) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status(name, message, values, level)]
        self.diag_pub.publish(arr)

    def publish_trace(self) -> None:
        if not self._trace:
            return
        rows = np.array(self._trace, dtype=np.float64)
        self._trace = []
        self.trace_pub.publish(grid_to_msg(rows, double=True))     # columns: trial, t, x, y, vx, vy, k

    def publish_trial(self, rec: dict, end, end_time: float) -> None:
        values = {'index': len(self.results) - 1, 'kind': rec['kind'],
                  'start_x': repr(rec['start'][0]), 'start_y': repr(rec['start'][1]), 'outcome': rec['outcome'],
                  'end_x': repr(float(end[0])), 'end_y': repr(float(end[1])), 'end_time': repr(end_time),
                  'time_to_goal': repr(rec['time_to_goal']), 'steps': rec['steps'], 'k': self.p['k']}
        if isinstance(self.schedule, LearningSession):
            s = self.schedule
            values.update(trial=s.learn_done, epsilon=round(s.epsilon(), 4), crashes=s.learn_crashes,
                          eval_points=len(s.curve),
                          last_eval=s.curve[-1]['mean_time_to_goal'] if s.curve else '')
            if rec['kind'] in ('dirichlet', 'neumann'):
                values['pure_mean'] = s.pure_means()[rec['kind']]
        self.publish_status('mixing_policy/trial', rec['outcome'], values,
                            DiagnosticStatus.OK if rec['outcome'] == 'goal' else DiagnosticStatus.WARN)

    def publish_k_map(self) -> None:
        """The zero-velocity greedy k map (paper Fig. 2D/3C), for viewers: computed only when subscribed."""
        s = self.schedule
        if s.primitive or not self.k_map_pub.get_subscription_count():
            return
        kmap = np.array([[np.nan if v is None else v for v in row] for row in s.k_map()], dtype=np.float32)
        self.k_map_pub.publish(grid_to_msg(kmap))

    def finish_session(self) -> None:
        if isinstance(self.schedule, LearningSession) and self.p['results']:
            tmp = self.p['results'] + '.tmp'
            with open(tmp, 'w') as fh:
                json.dump(self.schedule.results(), fh)
            os.replace(tmp, self.p['results'])
        self.publish_status('mixing_policy/session', 'done', {'trials': len(self.results)})

    # -- control ------------------------------------------------------------------------------
    def odom_callback(self, msg: Odometry) -> None:
        if self.controller is None:
            return
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if stamp == self.last_answered:
            return                      # a repeat (the sim re-answered a re-sent start): act once per stamp
        pos = np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])
        vel = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
        if self.p['mode'] == 'idle':
            acc, k_used = self.idle_agent.act(pos, vel)
        else:
            self.maybe_begin_trial(pos, vel)
            if not self.in_trial:
                return
            acc, k_used = self.schedule.act(pos, vel)
        self.last_answered = stamp
        cmd = self._cmd_msg              # preallocated and refilled: the hot path of the loop
        cmd.header.stamp = msg.header.stamp
        cmd.header.frame_id = msg.header.frame_id
        cmd.accel.linear.x, cmd.accel.linear.y = float(acc[0]), float(acc[1])
        self.cmd_pub.publish(cmd)
        # /mixing/k on change only (k is held for decision_steps steps; constant in eval): a publish costs
        # a tenth of a step. NaN: a primitive action, no k.
        if self._tracing and self.in_trial:
            self._trace.append((len(self.results), stamp[0] + stamp[1] * 1e-9, pos[0], pos[1], vel[0], vel[1],
                                k_used))
            if len(self._trace) >= self.p['trace_every']:
                self.publish_trace()
        if k_used == k_used and k_used != self._k_sent and self.k_pub.get_subscription_count():
            self._k_sent = k_used
            self._k_msg.data = float(k_used)
            self.k_pub.publish(self._k_msg)


def main(args=None):
    spin_node(PolicyNode, 'mixing_policy', args, (ValueError, OSError))


if __name__ == '__main__':
    main()
