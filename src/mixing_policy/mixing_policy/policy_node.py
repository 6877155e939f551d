"""The policy node: the ROS adapter of :class:`mixing_policy.driver.TrialDriver` (topics and protocol:
docs/ARCHITECTURE.md). Grids -> :class:`MixedController`; /odom and /sim/episode_event -> the driver's
inputs; its answers -> /cmd_accel, /sim/set_state, /mixing/k, /mixing/trace, /mixing/k_map and
/diagnostics (an :mod:`hnav_ros.trial_report` per trial). mode 'eval': one fixed-k trial from every start
in ``starts`` (flat [x0, y0, x1, y1, ...]); 'learn': a :class:`mixing_policy.session.LearningSession`,
checkpointed after every trial (written by a :class:`mixing_policy.durable.DurableWriter` thread; a
trial's report goes out once the checkpoint that holds it is on disk); 'idle': fixed-k control of whatever trial someone else starts.
"""
from __future__ import annotations

import gc
import math
import time
from dataclasses import fields as dc_fields

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from hnav_ros import qos
from hnav_ros.conversions import grid_to_msg, msg_to_grid
from hnav_ros.lifecycle import ManagedNode
from hnav_ros.node_main import spin_node
from hnav_ros.ros_params import declare_parameters
from hnav_ros.trial_report import TrialReport, session_status, to_status
from hnav_ros.wire import odometry_fields
from nav_msgs.msg import OccupancyGrid, Odometry
from std_msgs.msg import Float32MultiArray, Float64MultiArray, Header

from .agent import FixedMixAgent, FixedSchedule, GreedyAgent
from .controller import ControllerParams, FieldSampler, MixedController
from .driver import TrialDriver, TrialEnd, release_heap, settle_heap
from .durable import DurableWriter
from .learner import LearnerConfig
from .params import PARAMS
from .robot_link import RobotLink, robot_namespaces
from .session import GridInfo, LearningSession, SessionConfig, greedy_learner, read_checkpoint


class PolicyNode(ManagedNode):
    """A managed node: configure creates the topics; activate starts (or resumes) the schedule, reloading
    the checkpoint it saved on deactivate; deactivate stops driving and saves the checkpoint (a trial in
    progress is abandoned and redone on activate, as after a kill and --resume); cleanup drops the topics
    and the schedule. Each robot's /odom (or trial end) waits for the driver's round to be complete.
    """

    def __init__(self, **kwargs):
        super().__init__('mixing_policy', **kwargs)
        torch.set_num_threads(1)          # per-step tensors are tiny: threads only add latency
        p = self.p = declare_parameters(self, PARAMS, live=frozenset({'k'}), on_live=self._on_live_parameters)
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
        self.policy_state = None
        if p['policy_checkpoint']:
            if p['mode'] != 'eval':
                raise ValueError(f'mixing_policy: policy_checkpoint is read in mode eval, not {p["mode"]}')
            try:
                self.policy_state = read_checkpoint(p['policy_checkpoint'])
            except ValueError as exc:
                raise ValueError(f'mixing_policy: policy_checkpoint: {exc}') from None
        if p['robots'] > 1 and p['mode'] != 'learn':
            raise ValueError(f'mixing_policy: robots = {p["robots"]} needs mode learn (eval and idle drive one robot)')
        self.namespaces = robot_namespaces(p['robots'], p['robot_prefix'])
        self.grids: dict[str, np.ndarray] = {}
        self.map_info = None
        self.controller: MixedController | None = None
        self.driver: TrialDriver | None = None
        self.idle_agent: FixedMixAgent | None = None
        self.links: list[RobotLink] = []
        self.done = False
        self._paused = False            # deactivated with a schedule: rewind it on activate
        self.abandoned = 0              # trials abandoned after a stall (sim died, or restarted)
        self.autostart(p['autostart'])

    cmd_pub = property(lambda self: self.links[0].cmd_pub)   # one robot: its /cmd_accel publisher

    def destroy_node(self) -> None:
        self.close_writer()
        # settle_heap froze the heap: the collector must reach the rclpy objects again (some go only with a
        # collection), or their Fast DDS shared-memory segments can outlive a normal exit
        release_heap()
        super().destroy_node()
        gc.collect()

    def configure(self) -> None:
        self.links = [RobotLink(self, i, ns) for i, ns in enumerate(self.namespaces)]
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
        self.k_map_pub = self.create_publisher(Float32MultiArray, qos.K_MAP, qos.LATCHED)
        self.trace_pub = self.create_publisher(Float64MultiArray, qos.TRACE, qos.EVENTS)
        self._trace: list[tuple] = []
        self._ends: list[TrialEnd] = []     # trial ends of the round in progress
        grids = (('dirichlet', qos.GRADIENT['dirichlet']), ('neumann', qos.GRADIENT['neumann']),
                 ('clearance', qos.CLEARANCE))
        self.subs = [self.create_subscription(Float32MultiArray, topic, lambda m, n=name: self.grid_callback(n, m),
                                              qos.LATCHED) for name, topic in grids]
        self.subs.append(self.create_subscription(OccupancyGrid, qos.MAP, self.map_callback, qos.LATCHED))
        self.driver_timer = self.create_timer(0.05, self.drive)

    def activate(self) -> None:
        if self._paused and self.rewind():
            self.get_logger().info(f'reactivated: reloaded {self.p["checkpoint"]} after '
                                   f'{self.driver.schedule.learn_done} trials')
        self._paused = False

    def rewind(self) -> bool:
        """Back to the last finished trial (:meth:`TrialDriver.rewind`); True when a checkpoint was reloaded."""
        self.reset_links()
        if self.driver is None:
            return False
        back = self.driver.rewind()
        self.publish_durable()          # the reports of the checkpoints it waited for
        return back

    def reset_links(self) -> None:
        for link in self.links:
            link.reset()
        self._trace = []
        self._ends: list[TrialEnd] = []     # trial ends of the round in progress

    def deactivate(self) -> None:
        if self.driver is not None and not self.driver.pause():
            self.get_logger().warning('deactivated mid-trial without a checkpoint file: the trial cannot be '
                                      'redone exactly')
        self.publish_durable()
        self._paused = self.driver is not None
        self.reset_links()

    def cleanup(self) -> None:
        self.close_writer()
        release_heap()
        self.destroy_timer(self.driver_timer)
        for link in self.links:
            link.destroy(self)
        for pub in (self.diag_pub, self.k_map_pub, self.trace_pub):
            self.destroy_publisher(pub)
        for sub in self.subs:
            self.destroy_subscription(sub)
        self.links, self.grids, self.map_info, self._paused = [], {}, None, False
        self.driver = self.controller = self.idle_agent = None

    # -- fields -------------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        info = (float(msg.info.resolution), (msg.info.origin.position.x, msg.info.origin.position.y),
                (int(msg.info.height), int(msg.info.width)))
        if info != self.map_info:
            self.map_info = info
            self.build()

    def grid_callback(self, name: str, msg: Float32MultiArray) -> None:
        try:
            grid = msg_to_grid(msg)
            if not np.all(np.isfinite(grid)):
                raise ValueError('it holds NaN or inf')
        except ValueError as exc:
            self.get_logger().error(f'{name} grid rejected: {exc}')
            return
        old = self.grids.get(name)
        if old is not None and old.shape == grid.shape and np.array_equal(old, grid):
            return                      # the same grid again (a restarted field node latches it anew)
        self.grids[name] = grid
        self.build()

    def build(self) -> None:
        if self.map_info is None or len(self.grids) < 3:
            return
        (res, origin, shape), g, p = self.map_info, self.grids, self.p
        if any(v.shape[:2] != shape for v in g.values()):
            self.get_logger().warning('gradient grids do not match /map (yet); waiting for both')
            return
        self.controller = MixedController(FieldSampler(g['dirichlet'], g['neumann'], g['clearance'], res, origin),
                                          self.cparams)
        self.idle_agent = FixedMixAgent(self.controller, float(p['k']))
        if self.driver is not None:     # new grids (a new goal): the running schedule drives with them
            self.driver.schedule.use_controller(self.controller)
            if self.driver.schedule.learns:
                self.get_logger().warning('new fields during learning: the controller follows the new goal, but '
                                          'the learned k(s) was learned for the old one (it stays safe, not fast)')
            return
        def grid() -> GridInfo:         # the learner's view of the grids (eval of a learned k(s), learn)
            return GridInfo(g['dirichlet'], g['neumann'], g['clearance'], res, origin, self.cparams.v_max,
                            self.cparams.a_max)

        if p['mode'] == 'eval' and self.policy_state is not None:
            try:
                learner, cfg = greedy_learner(grid(), self.policy_state)
            except ValueError as exc:
                return self._cannot('drive the learned policy', exc)
            agent = GreedyAgent(self.controller, learner, cfg.decision_steps)
            self.driver = TrialDriver(FixedSchedule(agent, self.starts))
        elif p['mode'] == 'eval':
            self.driver = TrialDriver(FixedSchedule(self.idle_agent, self.starts))
        elif p['mode'] == 'learn':
            try:
                session = LearningSession(self.controller, grid(), self.starts, self.session_cfg, self.learner_cfg,
                                          dt=p['dt'], max_steps=p['max_steps'], learner=p['learner'],
                                          robots=p['robots'])
            except ValueError as exc:
                return self._cannot('learn', exc)
            if p['resume'] and session.load(p['checkpoint']):
                self.get_logger().info(f'resumed from {p["checkpoint"]} after {session.learn_done} trials')
            self.driver = TrialDriver(session, p['checkpoint'], writer=DurableWriter())
        if self.driver is not None:
            settle_heap()           # before the first trial: the collector leaves the built world alone

    def _cannot(self, what: str, exc: Exception) -> None:
        """The schedule cannot run on these grids: log it, stop, and say so on /diagnostics."""
        self.get_logger().error(f'cannot {what} on these grids: {exc}')
        self.done = True
        self.publish(session_status('failed', DiagnosticStatus.ERROR, reason=str(exc)))

    def _on_live_parameters(self, changed: dict) -> None:
        """``k`` set while the node runs: the fixed policy (idle and eval modes) mixes with it from the next
        command on, and with every controller built later (a new goal)."""
        if 'k' in changed and self.idle_agent is not None:      # self.p holds the new k already
            self.idle_agent.k = self.p['k']

    # -- trials -------------------------------------------------------------------------------
    def drive(self) -> None:
        """Timer: stalls, re-sends of unanswered starts, and the first trials once everything is there."""
        if not self.lc_active or self.p['mode'] == 'idle':
            return
        now = time.monotonic()
        stalled = [ln for ln in self.links if ln.stalled(now, self.p['stall_timeout'])]
        if stalled:
            self.abandoned += 1
            names = ', '.join(ln.namespace or '/' for ln in stalled)
            self.get_logger().warning(f'no /odom for {self.p["stall_timeout"]} s during a trial (robot {names}: the sim '
                                      'died or restarted?): the trial is abandoned and redone from the last checkpoint')
            self.rewind()
        if self.driver is None:
            return
        self.publish_durable()
        if self.done:
            return
        for link in self.links:
            if link.resend_due(now, self.p['resend_timeout']):
                link.send_start(link.requested, self.p['frame_id'])
        if not self.driver.busy and all(link.start_pub.get_subscription_count() for link in self.links):
            self.assign()               # every robot's sim must listen before the first trials go out

    def assign(self) -> None:
        """Robots without a trial get the next one, in robot order; the session ends when none is left."""
        for lane, trial in self.driver.assign():
            self.links[lane].request(trial, self.p['frame_id'])
        if self.driver.done:
            self.done = True
            self.driver.flush_writer()      # every report before the results and 'done'
            self.publish_durable()
            written = self.driver.write_results(self.p['results'])
            self.publish(session_status('done', trials=self.driver.finished))
            self.get_logger().info(self.done_line(written))

    def done_line(self, written: bool) -> str:
        """The log line at the end of the session (``hnav up`` shows no table): trials, last evaluation, file."""
        line = f'session done: {self.driver.finished} trials'
        curve = getattr(self.driver.schedule, 'curve', None)
        if curve and curve[-1].get('mean_time_to_goal') is not None:
            last = curve[-1]
            line += (f'; the last greedy evaluation, after {last["trials"]} learning trials: '
                     f'{last["mean_time_to_goal"]:.2f} s from the stars, {last["crashes_during_learning"]} '
                     'crashes during learning')
        return line + (f'; results in {self.p["results"]}' if written else '')

    def event_callback(self, msg: DiagnosticStatus, link: RobotLink | None = None) -> None:
        link = link or self.links[0]         # 'reset' is informational: see RobotLink.begins_trial
        if msg.message == 'rejected' and link.requested is not None:
            reason = next((kv.value for kv in msg.values if kv.key == 'reason'), '')
            self.get_logger().error(f'start {link.requested.pos} rejected by the sim: {reason}; stopping')
            self.done = True
            self.publish(session_status('failed', DiagnosticStatus.ERROR, reason=reason))
        elif msg.message in ('goal', 'crash', 'timeout') and link.in_trial and not self.driver.holds(link.index):
            if self.driver.put_end(link.index, *link.trial_end(msg)):
                self.process_round()

    def process_round(self) -> None:
        """The driver's round, robot by robot as their inputs come in (in robot order: robot i waits for
        robots 0 .. i-1 of its round); after the round's last robot, its trial ends are reported."""
        if self.driver.writer is not None and self.driver.writer.pending:
            self.publish_durable()
        while self.driver.ready():
            for a in self.driver.round_answers():      # each command sent as soon as it is computed
                link = self.links[a.lane]
                if a.end is None:
                    self.send_command(link, *link.odom, a.acc, a.k)
                    continue
                link.in_trial = False
                self.publish_trace()
                self._ends.append(a.end)
            self.driver.schedule.settle()    # the deferred TD update, while the robots step
            if self.driver.in_round:
                return                  # the next robot's input is not in yet
            ends, self._ends = self._ends, []
            self.end_round(ends)

    def end_round(self, ends: list[TrialEnd]) -> None:
        if ends and not self.done:
            # the checkpoint first, then the reports (made now, sent once the checkpoint is on disk): a
            # kill between the two loses a report (the checkpoint holds the trial), never counts a trial
            # twice; several robots: when all of them are idle
            # traced: the recorder waits for that many rows (another topic: no order)
            # the k map of a new evaluation point goes out after the reports (as the headless trainer records
            # them), made now: the learner goes on meanwhile
            out = [self.diag_msg(to_status(TrialReport(k=float(self.p['k']), traced=self.links[end.lane].traced,
                                                       **self.driver.report(end)))) for end in ends]
            if self.driver.new_eval_point() and (k_map := self.k_map_msg()) is not None:
                out.append(k_map)
            if not self.driver.checkpoint(out):
                self.publish_all(out)
            self.publish_durable()
            self.assign()

    def publish_durable(self) -> None:
        """The reports of the trials whose checkpoint is on disk now."""
        if self.driver is None:
            return
        for out in self.driver.durable():
            self.publish_all(out)

    def publish_all(self, out: list) -> None:
        """Publish each message of ``out`` on its topic: trial reports on /diagnostics, a k map."""
        for msg in out:
            (self.diag_pub if isinstance(msg, DiagnosticArray) else self.k_map_pub).publish(msg)

    def close_writer(self) -> None:
        """Every queued checkpoint on disk (and its reports sent, while the publisher exists); the writer's
        thread ends."""
        driver = getattr(self, 'driver', None)      # None too where __init__ refused a parameter before it
        writer = driver.writer if driver is not None else None
        if writer is None:
            return
        self.driver.flush_writer()
        self.publish_durable()          # a driver exists only between configure and cleanup: so do the topics
        writer.close()
        self.driver.writer = None

    def publish(self, st: DiagnosticStatus) -> None:
        self.diag_pub.publish(self.diag_msg(st))

    def diag_msg(self, st: DiagnosticStatus) -> DiagnosticArray:
        return DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[st])

    def publish_trace(self) -> None:
        """/mixing/trace, columns: trial, t, x, y, vx, vy, k, robot. One robot: ``trial`` is the index its
        running trial will have (``robot`` -1). Several: a trial's index is known only when it ends, so
        ``trial`` is -1 and ``robot`` says whose step it is; the report's ``traced`` says how many of that
        robot's rows belong to the trial it reports (they arrive in order, on this one topic)."""
        if self._trace:
            self.trace_pub.publish(grid_to_msg(np.array(self._trace, dtype=np.float64), double=True))
            self._trace = []

    def k_map_msg(self) -> Float32MultiArray | None:
        """The zero-velocity greedy k map (paper Fig. 2D/3C), for viewers: made only when subscribed."""
        s = self.driver.schedule
        if not s.maps_k or not self.k_map_pub.get_subscription_count():
            return None
        return grid_to_msg(np.array(s.k_map(), dtype=np.float32))   # None -> NaN

    # -- control ------------------------------------------------------------------------------
    def odom_callback(self, msg: bytes | Odometry, link: RobotLink | None = None) -> None:
        """A robot's /odom: serialised (the subscription is raw: :mod:`hnav_ros.wire`) or a message."""
        link = link or self.links[0]
        if self.controller is None or not self.lc_active:
            return
        try:
            stamp, frame_id, pos, vel = odometry_fields(msg)
        except ValueError as exc:
            self.get_logger().error(f'/odom that is not a nav_msgs/Odometry rejected: {exc}', throttle_duration_sec=1.0)
            return
        if link.repeat(stamp):
            return
        if not all(map(math.isfinite, (*pos, *vel))):      # math, not numpy: a few microseconds a step
            self.get_logger().error(f'/odom with a non-finite state {list(pos)}, {list(vel)} rejected',
                                    throttle_duration_sec=1.0)
            return
        pos, vel = np.array(pos), np.array(vel)
        link.last_odom_wall = time.monotonic()
        if self.p['mode'] == 'idle':
            acc, k_used = self.idle_agent.act(pos, vel)
            self.send_command(link, frame_id, stamp, pos, vel, acc, k_used)
            return
        if self.driver is None or self.driver.holds(link.index):
            return
        if link.begins_trial(pos, vel):
            link.tracing = self.trace_pub.get_subscription_count() > 0
            link.traced = 0
        elif not link.in_trial:
            return
        link.odom = (frame_id, stamp, pos, vel)
        if self.driver.put_state(link.index, pos, vel):
            self.process_round()

    def send_command(self, link: RobotLink, frame_id: str, stamp, pos, vel, acc, k_used: float) -> None:
        link.command(frame_id, stamp, acc)
        if link.tracing and link.in_trial:
            one = len(self.links) == 1
            self._trace.append((self.driver.next_index if one else -1, stamp[0] + stamp[1] * 1e-9, pos[0], pos[1],
                                vel[0], vel[1], k_used, -1 if one else link.index))
            link.traced += 1
            if len(self._trace) >= self.p['trace_every']:
                self.publish_trace()
        link.publish_k(k_used)


def main(args=None):
    spin_node(PolicyNode, 'mixing_policy', args, (ValueError, OSError))


if __name__ == '__main__':
    main()
