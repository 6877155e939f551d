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
from harmonic_field.ros_params import declare_parameters
from harmonic_field.lifecycle import ManagedNode
from harmonic_field.node_main import spin_node
from nav_msgs.msg import OccupancyGrid, Odometry
from std_msgs.msg import Float32, Float32MultiArray, Float64MultiArray

from .agent import FixedMixAgent, FixedSchedule
from .controller import ControllerParams, FieldSampler, MixedController
from .learner import LearnerConfig
from .params import PARAMS
from .session import GridInfo, LearningSession, SessionConfig, atomic_save



def status(name: str, message: str, values: dict, level=DiagnosticStatus.OK) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id='mixing_policy',
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


class PolicyNode(ManagedNode):
    """Thin adapter: grids -> controller; a schedule (fixed k or learning session) drives the trials.

    A managed node: configure creates the topics; activate starts (or resumes) the schedule, reloading
    the checkpoint it saved on deactivate; deactivate stops driving and saves the checkpoint (the trial
    in progress, if any, is abandoned and redone on activate, as after a kill and --resume); cleanup
    drops the topics and the schedule.
    """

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

        self._paused = False            # deactivated with a schedule: reload it on activate
        self.last_odom_wall = 0.0       # when the last /odom of the running trial arrived
        self.abandoned = 0              # trials abandoned after a stall (sim died, or restarted)
        self.autostart(p['autostart'])

    def configure(self) -> None:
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

    def activate(self) -> None:
        if self._paused and self.rewind():
            self.get_logger().info(f'reactivated: reloaded {self.p["checkpoint"]} after '
                                   f'{self.schedule.learn_done} trials')
        self._paused = False

    def rewind(self) -> bool:
        """Back to the state after the last finished trial: the checkpoint (learning) or the trial's start.

        Nothing learned during an interrupted trial survives it, so the trial is redone exactly.
        Returns True when a checkpoint was reloaded.
        """
        s = self.schedule
        self.in_trial = False
        self.requested = None
        self.last_answered = None
        self._trace = []
        if isinstance(s, FixedSchedule):
            s.current = None            # the interrupted trial is redone (next_index moves on at its end)
        elif isinstance(s, LearningSession):
            if self.p['checkpoint'] and os.path.isfile(self.p['checkpoint']):
                s.load_state_dict(torch.load(self.p['checkpoint'], weights_only=False))
                self._eval_points = s.eval_points
                return True
            if s.current is not None:   # no checkpoint yet (or none kept): restart the trial, keep what was learned
                s._reset_decision()
                s.learner.begin_trial()
        return False

    def deactivate(self) -> None:
        s = self.schedule
        if isinstance(s, LearningSession):
            if s.current is None and self.p['checkpoint']:
                atomic_save(s.state_dict(), self.p['checkpoint'])
            elif s.current is not None and not self.p['checkpoint']:
                self.get_logger().warning('deactivated mid-trial without a checkpoint file: the trial cannot be '
                                          'redone exactly')
            self._paused = True
        elif isinstance(s, FixedSchedule) and s.current is not None:
            s.current = None            # the interrupted trial is redone (next_index moves on at its end)
        self.in_trial = False
        self.requested = None
        self.last_answered = None
        self._trace = []

    def cleanup(self) -> None:
        self.destroy_timer(self.driver_timer)
        for pub in (self.cmd_pub, self.k_pub, self.start_pub, self.diag_pub, self.k_map_pub, self.trace_pub):
            self.destroy_publisher(pub)
        for sub in self.grid_subs + [self.map_sub, self.odom_sub, self.event_sub]:
            self.destroy_subscription(sub)
        self.schedule = self.controller = self.idle_agent = None
        self.grids = {}
        self.map_info = None
        self._paused = False

    # -- fields -------------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        info = (float(msg.info.resolution), (msg.info.origin.position.x, msg.info.origin.position.y),
                (int(msg.info.height), int(msg.info.width)))
        if info == self.map_info:
            return
        self.map_info = info
        self.build()

    def grid_callback(self, name: str, msg: Float32MultiArray) -> None:
        try:
            grid = msg_to_grid(msg)
        except ValueError as exc:
            self.get_logger().error(f'{name} grid rejected: {exc}')
            return
        if not np.all(np.isfinite(grid)):
            self.get_logger().error(f'{name} grid rejected: it holds NaN or inf')
            return
        old = self.grids.get(name)
        if old is not None and old.shape == grid.shape and np.array_equal(old, grid):
            return                      # the same grid again (a restarted field node latches it anew)
        self.grids[name] = grid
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
        if self.in_trial and self.lc_active and self.p['mode'] != 'idle' and \
                time.monotonic() - self.last_odom_wall > self.p['stall_timeout']:
            self.abandoned += 1
            self.get_logger().warning(f'no /odom for {self.p["stall_timeout"]} s during a trial (the sim died or '
                                      'restarted?): the trial is abandoned and redone from the last checkpoint')
            self.rewind()
        if not self.lc_active or self.schedule is None or self.done or self.in_trial:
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
        self.last_odom_wall = time.monotonic()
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
            # the checkpoint first, then the report: a kill between the two loses a report (the checkpoint
            # holds the trial), never counts a trial twice
            if isinstance(self.schedule, LearningSession) and self.p['checkpoint']:
                atomic_save(self.schedule.state_dict(), self.p['checkpoint'])
            eval_closed = isinstance(self.schedule, LearningSession) and self.schedule.eval_points > self._eval_points
            self.publish_trial(rec, pos, int(v['stamp_ns']) * 1e-9 if 'stamp_ns' in v else float(v['time']))
            if eval_closed:
                self._eval_points = self.schedule.eval_points
                self.publish_k_map()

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

    def trial_number(self) -> int:
        """The index the running trial's report gets: its place in the session (stable across restarts)."""
        s = self.schedule
        return len(s.records) if isinstance(s, LearningSession) else len(self.results)

    def publish_trial(self, rec: dict, end, end_time: float) -> None:
        values = {'index': self.trial_number() - 1, 'kind': rec['kind'],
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
        if self.controller is None or not self.lc_active:
            return
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if stamp == self.last_answered:
            # a repeat (the sim's lockstep resend rule, or its answer to a re-sent start): act once per
            # stamp, but send that stamp's command again, since it may be the command that was lost
            self.last_odom_wall = time.monotonic()
            self.cmd_pub.publish(self._cmd_msg)
            return
        pos = np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])
        vel = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self.get_logger().error(f'/odom with a non-finite state {pos.tolist()}, {vel.tolist()} rejected',
                                    throttle_duration_sec=1.0)
            return
        self.last_odom_wall = time.monotonic()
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
            self._trace.append((self.trial_number(), stamp[0] + stamp[1] * 1e-9, pos[0], pos[1], vel[0], vel[1],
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
