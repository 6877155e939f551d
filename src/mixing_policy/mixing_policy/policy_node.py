"""The policy node: PD-tracked mixture of the two harmonic controllers, and the trial driver.

Subscribes: /harmonic/dirichlet/gradient, /harmonic/neumann/gradient, /harmonic/clearance (latched),
  /odom, /sim/episode_event.
Publishes: /cmd_accel (geometry_msgs/AccelStamped, stamp = the /odom stamp it answers), /mixing/k
  (std_msgs/Float32: the k in use, published when it changes and at the start of each trial), /sim/set_state (nav_msgs/Odometry: start of a trial) and /diagnostics (one
  'mixing_policy/trial' status per finished trial (hnav_ros.trial_report), 'mixing_policy/session' when the schedule is done),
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
from hnav_ros import qos
from hnav_ros.conversions import grid_to_msg, msg_to_grid
from hnav_ros.lifecycle import ManagedNode
from hnav_ros.node_main import spin_node
from hnav_ros.ros_params import declare_parameters
from hnav_ros.trial_report import TrialReport, to_status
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


class RobotLink:
    """One robot as the policy node sees it: its topics and the state of its running trial.

    One robot (``robots`` = 1) lives in the root namespace (/odom, /cmd_accel, ...); with several, robot
    i lives in ``<robot_prefix>i`` (/robot_0/odom, ...). /map, the grids and /diagnostics are shared.
    """

    def __init__(self, node: 'PolicyNode', index: int, namespace: str):
        self.index = index
        self.namespace = namespace
        t = lambda name: qos.robot_topic(name, namespace)  # noqa: E731
        self.cmd_pub = node.create_publisher(AccelStamped, t(qos.CMD_ACCEL), qos.RELIABLE)
        self.k_pub = node.create_publisher(Float32, t(qos.MIXING_K), qos.RELIABLE)
        self.start_pub = node.create_publisher(Odometry, t(qos.SET_STATE), qos.RELIABLE)
        self.odom_sub = node.create_subscription(Odometry, t(qos.ODOM), lambda m: node.odom_callback(m, self),
                                                 qos.RELIABLE)
        self.event_sub = node.create_subscription(DiagnosticStatus, t(qos.EPISODE_EVENT),
                                                  lambda m: node.event_callback(m, self), qos.EVENTS)
        self.cmd_msg = AccelStamped()
        self.k_msg = Float32()
        self.reset()
        self.request_ns = 0             # stamp of the current start request

    def reset(self) -> None:
        self.requested = None           # the Trial we asked the sim for, until it answers
        self.requested_at = 0.0
        self.in_trial = False
        self.last_answered = None       # stamp of the last /odom answered with a command
        self.last_odom_wall = 0.0       # when the last /odom of the running trial arrived
        self.k_sent = None              # the k last published on /mixing/k
        self.pending = None             # this round's input: ('odom', msg, pos, vel) | ('end', msg)

    @property
    def busy(self) -> bool:
        """The robot has a trial: asked for (waiting for its start state) or running."""
        return self.in_trial or self.requested is not None

    def destroy(self, node) -> None:
        for pub in (self.cmd_pub, self.k_pub, self.start_pub):
            node.destroy_publisher(pub)
        for sub in (self.odom_sub, self.event_sub):
            node.destroy_subscription(sub)


class PolicyNode(ManagedNode):
    """Thin adapter: grids -> controller; a schedule (fixed k or learning session) drives the trials.

    A managed node: configure creates the topics; activate starts (or resumes) the schedule, reloading
    the checkpoint it saved on deactivate; deactivate stops driving and saves the checkpoint (the trial
    in progress, if any, is abandoned and redone on activate, as after a kill and --resume); cleanup
    drops the topics and the schedule.

    Rounds. Every input of a robot with a trial (the /odom after its last command, or the end of its
    trial) is held until every robot with a trial has its input; then the round is processed in robot
    order and robots without a trial get the next one, in robot order. With one robot a round is one
    message; with several it makes the run the same as the headless trainer's for one seed
    (:func:`harmonic_nav.headless.run_session_robots`).
    """

    def __init__(self, **kwargs):
        super().__init__('mixing_policy', **kwargs)
        torch.set_num_threads(1)          # per-step tensors are tiny: threads only add latency
        p = self.p = declare_parameters(self, PARAMS)
        self.cparams = ControllerParams.from_mapping(p)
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
        if p['robots'] > 1 and p['mode'] != 'learn':
            raise ValueError(f'mixing_policy: robots = {p["robots"]} needs mode learn (eval and idle drive one robot)')
        if p['robots'] > 1 and not p['robot_prefix'].strip('/'):
            raise ValueError('mixing_policy: robot_prefix must not be empty when robots > 1')
        self.namespaces = [''] if p['robots'] == 1 else [f'{p["robot_prefix"].strip("/")}{i}'
                                                          for i in range(p['robots'])]
        self.grids: dict[str, np.ndarray] = {}
        self.map_info = None
        self.controller: MixedController | None = None
        self.schedule = None            # FixedSchedule | LearningSession
        self.idle_agent: FixedMixAgent | None = None
        self.links: list[RobotLink] = []
        self.done = False
        self.results: list[dict] = []
        self._eval_points = 0           # evaluation points already published (k map)
        self._paused = False            # deactivated with a schedule: reload it on activate
        self.abandoned = 0              # trials abandoned after a stall (sim died, or restarted)
        self._reports: list[tuple] = []  # (index, record, end position, end time) of this round's ends
        self.autostart(p['autostart'])

    # one robot: its link's state under the names the single-robot node always had
    cmd_pub = property(lambda self: self.links[0].cmd_pub)
    start_pub = property(lambda self: self.links[0].start_pub)

    def configure(self) -> None:
        self.links = [RobotLink(self, i, ns) for i, ns in enumerate(self.namespaces)]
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
        self.driver_timer = self.create_timer(0.05, self.drive)

    def activate(self) -> None:
        if self._paused and self.rewind():
            self.get_logger().info(f'reactivated: reloaded {self.p["checkpoint"]} after '
                                   f'{self.schedule.learn_done} trials')
        self._paused = False

    def rewind(self) -> bool:
        """Back to the state after the last finished trial: the checkpoint (learning) or the trial's start.

        Nothing learned during an interrupted trial survives it, so the trial is redone exactly (with
        several robots: every trial since the last checkpoint, which is written when all robots are idle).
        Returns True when a checkpoint was reloaded.
        """
        s = self.schedule
        for link in self.links:
            link.reset()
        self._trace = []
        if isinstance(s, FixedSchedule):
            s.current = None            # the interrupted trial is redone (next_index moves on at its end)
        elif isinstance(s, LearningSession):
            if self.p['checkpoint'] and os.path.isfile(self.p['checkpoint']):
                s.load_state_dict(torch.load(self.p['checkpoint'], weights_only=False))
                self._eval_points = s.eval_points
                return True
            for i, ln in enumerate(s.lanes):   # no checkpoint yet (or none kept): restart the trials
                if ln.current is not None:
                    s._reset_decision(i)
                    s.learner.begin_trial(i)
        return False

    def deactivate(self) -> None:
        s = self.schedule
        if isinstance(s, LearningSession):
            if not s.running() and self.p['checkpoint']:
                atomic_save(s.state_dict(), self.p['checkpoint'])
            elif s.running() and not self.p['checkpoint']:
                self.get_logger().warning('deactivated mid-trial without a checkpoint file: the trial cannot be '
                                          'redone exactly')
            self._paused = True
        elif isinstance(s, FixedSchedule) and s.current is not None:
            s.current = None            # the interrupted trial is redone (next_index moves on at its end)
        for link in self.links:
            link.reset()
        self._trace = []

    def cleanup(self) -> None:
        self.destroy_timer(self.driver_timer)
        for link in self.links:
            link.destroy(self)
        self.links = []
        for pub in (self.diag_pub, self.k_map_pub, self.trace_pub):
            self.destroy_publisher(pub)
        for sub in self.grid_subs + [self.map_sub]:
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
                            self.cparams.v_max, self.cparams.a_max)
            try:
                session = LearningSession(self.controller, grid, self.starts, self.session_cfg, self.learner_cfg,
                                          dt=self.p['dt'], max_steps=self.p['max_steps'], learner=self.p['learner'],
                                          robots=self.p['robots'])
            except ValueError as exc:
                self.get_logger().error(f'cannot learn on these grids: {exc}')
                self.done = True
                self.publish_status('mixing_policy/session', 'failed', {'reason': str(exc)}, DiagnosticStatus.ERROR)
                return
            if self.p['resume']:
                session.load_state_dict(torch.load(self.p['checkpoint'], weights_only=False))
                self.get_logger().info(f'resumed from {self.p["checkpoint"]} after {session.learn_done} trials')
            self.schedule = session
            self._eval_points = session.eval_points

    # -- trials -------------------------------------------------------------------------------
    def drive(self) -> None:
        """Timer: stalls, re-sends of unanswered starts, and the first trials once everything is there."""
        if not self.lc_active or self.p['mode'] == 'idle':
            return
        now = time.monotonic()
        stalled = [ln for ln in self.links if ln.in_trial and now - ln.last_odom_wall > self.p['stall_timeout']]
        if stalled:
            self.abandoned += 1
            names = ', '.join(ln.namespace or '/' for ln in stalled)
            self.get_logger().warning(f'no /odom for {self.p["stall_timeout"]} s during a trial (robot {names}: the '
                                      'sim died or restarted?): the trial is abandoned and redone from the last '
                                      'checkpoint')
            self.rewind()
        if self.schedule is None or self.done:
            return
        for link in self.links:
            if link.requested is not None and not link.in_trial and now - link.requested_at > self.p['resend_timeout']:
                self.send_start(link, link.requested)
        if not any(link.busy for link in self.links):
            if any(link.start_pub.get_subscription_count() == 0 for link in self.links):
                return                  # every robot's sim must listen before the first trials go out
            self.assign()

    def assign(self) -> None:
        """Robots without a trial get the next one, in robot order; the session ends when none is left."""
        s = self.schedule
        for link in self.links:
            if link.busy:
                continue
            trial = s.next_trial(link.index) if isinstance(s, LearningSession) else s.next_trial()
            if trial is None:
                continue
            # a new request gets a new, strictly increasing stamp; a re-send keeps it (the sim tells them apart)
            link.request_ns = max(link.request_ns + 1, time.time_ns())
            self.send_start(link, trial)
        if not any(link.busy for link in self.links) and s.done:
            self.done = True
            self.finish_session()

    def send_start(self, link: RobotLink, trial) -> None:
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(link.request_ns, 1_000_000_000)
        msg.header.frame_id = self.p['frame_id']
        msg.pose.pose.position.x, msg.pose.pose.position.y = trial.pos
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = trial.vel
        link.requested = trial
        link.requested_at = time.monotonic()
        link.start_pub.publish(msg)

    def begins_trial(self, link: RobotLink, pos: np.ndarray, vel: np.ndarray) -> bool:
        """The first /odom of the requested start state begins the trial; until then the start is re-sent."""
        t = link.requested
        if link.in_trial or t is None or tuple(pos) != tuple(t.pos) or tuple(vel) != tuple(t.vel):
            return False
        link.requested = None
        link.in_trial = True
        link.last_odom_wall = time.monotonic()
        link.k_sent = None              # every trial publishes its first k
        self._tracing = len(self.links) == 1 and self.trace_pub.get_subscription_count() > 0
        return True

    def event_callback(self, msg: DiagnosticStatus, link: RobotLink | None = None) -> None:
        link = link or self.links[0]
        v = {kv.key: kv.value for kv in msg.values}
        # 'reset' is informational: a trial begins on its first /odom (begins_trial). Beginning it on
        # the event lost trials when /odom was not matched yet: the start was then never re-sent.
        if msg.message == 'rejected' and link.requested is not None:
            self.get_logger().error(f'start {link.requested.pos} rejected by the sim: {v.get("reason", "")}; '
                                    'stopping')
            self.done = True
            self.publish_status('mixing_policy/session', 'failed', {'reason': v.get('reason', '')},
                                DiagnosticStatus.ERROR)
        elif msg.message in ('goal', 'crash', 'timeout') and link.in_trial and link.pending is None:
            link.pending = ('end', msg)
            self.process_round()

    def process_round(self) -> None:
        """Process the round once every robot with a trial has its input (at once with one robot)."""
        if not all(ln.pending is not None for ln in self.links if ln.busy):
            return
        ended = False
        for link in self.links:
            item, link.pending = link.pending, None
            if item is None:
                continue
            if item[0] == 'odom':
                self.act(link, *item[1:])
            else:
                self.end(link, item[1])
                ended = True
        if ended and not self.done:
            s = self.schedule
            # the checkpoint first, then the reports: a kill between the two loses a report (the checkpoint
            # holds the trial), never counts a trial twice; several robots: when all of them are idle
            if isinstance(s, LearningSession) and self.p['checkpoint'] and not s.running():
                atomic_save(s.state_dict(), self.p['checkpoint'])
            for report in self._reports:
                self.publish_trial(*report)
            self._reports = []
            if isinstance(s, LearningSession) and s.eval_points > self._eval_points:
                self._eval_points = s.eval_points
                self.publish_k_map()
            self.assign()

    def end(self, link: RobotLink, msg: DiagnosticStatus) -> None:
        v = {kv.key: kv.value for kv in msg.values}
        pos = np.array([float(v['x']), float(v['y'])])
        vel = np.array([float(v['vx']), float(v['vy'])])
        link.in_trial = False
        self.publish_trace()
        s = self.schedule
        if isinstance(s, LearningSession):
            rec = s.end_trial(msg.message, pos, vel, int(v['steps']), float(v['time']), lane=link.index)
        else:
            rec = s.end_trial(msg.message, pos, vel, int(v['steps']), float(v['time']))
        self.results.append(rec)
        end_time = int(v['stamp_ns']) * 1e-9 if 'stamp_ns' in v else float(v['time'])
        self._reports.append((self.trial_number() - 1, rec, pos, end_time))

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

    def publish_trial(self, index: int, rec: dict, end, end_time: float) -> None:
        report = TrialReport(index=index, kind=rec['kind'], outcome=rec['outcome'], steps=rec['steps'],
                             start=(rec['start'][0], rec['start'][1]), end=(float(end[0]), float(end[1])),
                             end_time=end_time, time_to_goal=rec['time_to_goal'], k=float(self.p['k']),
                             robot=rec.get('robot'), **self.schedule.report(rec))
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [to_status(report)]
        self.diag_pub.publish(arr)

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
    def odom_callback(self, msg: Odometry, link: RobotLink | None = None) -> None:
        link = link or self.links[0]
        if self.controller is None or not self.lc_active:
            return
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if stamp == link.last_answered:
            # a repeat (the sim's lockstep resend rule, or its answer to a re-sent start): act once per
            # stamp, but send that stamp's command again, since it may be the command that was lost
            link.last_odom_wall = time.monotonic()
            link.cmd_pub.publish(link.cmd_msg)
            return
        pos = np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])
        vel = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self.get_logger().error(f'/odom with a non-finite state {pos.tolist()}, {vel.tolist()} rejected',
                                    throttle_duration_sec=1.0)
            return
        link.last_odom_wall = time.monotonic()
        if self.p['mode'] == 'idle':
            acc, k_used = self.idle_agent.act(pos, vel)
            self.send_command(link, msg, stamp, pos, vel, acc, k_used)
            return
        if link.pending is not None or not (link.in_trial or self.begins_trial(link, pos, vel)):
            return
        link.pending = ('odom', msg, stamp, pos, vel)
        self.process_round()

    def act(self, link: RobotLink, msg: Odometry, stamp, pos: np.ndarray, vel: np.ndarray) -> None:
        s = self.schedule
        if isinstance(s, LearningSession):
            acc, k_used = s.act(pos, vel, lane=link.index)
        else:
            acc, k_used = s.act(pos, vel)
        self.send_command(link, msg, stamp, pos, vel, acc, k_used)

    def send_command(self, link: RobotLink, msg: Odometry, stamp, pos, vel, acc, k_used: float) -> None:
        link.last_answered = stamp
        cmd = link.cmd_msg               # preallocated and refilled: the hot path of the loop
        cmd.header.stamp = msg.header.stamp
        cmd.header.frame_id = msg.header.frame_id
        cmd.accel.linear.x, cmd.accel.linear.y = float(acc[0]), float(acc[1])
        link.cmd_pub.publish(cmd)
        # /mixing/k on change only (k is held for decision_steps steps; constant in eval): a publish costs
        # a tenth of a step. NaN: a primitive action, no k.
        if self._tracing and link.in_trial:
            self._trace.append((self.trial_number(), stamp[0] + stamp[1] * 1e-9, pos[0], pos[1], vel[0], vel[1],
                                k_used))
            if len(self._trace) >= self.p['trace_every']:
                self.publish_trace()
        if k_used == k_used and k_used != link.k_sent and link.k_pub.get_subscription_count():
            link.k_sent = k_used
            link.k_msg.data = float(k_used)
            link.k_pub.publish(link.k_msg)


def main(args=None):
    spin_node(PolicyNode, 'mixing_policy', args, (ValueError, OSError))


if __name__ == '__main__':
    main()
