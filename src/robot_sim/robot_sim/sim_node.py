"""The simulator node: a unit-mass point robot with bounded acceleration on the /map grid.

Subscribes: /map (latched; obstacles inflated by robot_radius = configuration space), /harmonic/goal
  (latched; the goal region is a disc of goal_radius), /cmd_accel (geometry_msgs/AccelStamped),
  /initialpose (geometry_msgs/PoseWithCovarianceStamped: teleport, zero velocity) and /sim/set_state
  (nav_msgs/Odometry: teleport with a velocity).
Publishes: /odom (nav_msgs/Odometry, map frame, stamp = sim time), /clock, /sim/episode_event
  (diagnostic_msgs/DiagnosticStatus: reset | goal | crash | timeout | rejected) and /diagnostics.

Episode protocol (race-free): a trial starts with a reset request; the sim answers with a 'reset'
event and the odometry of the start state. In lockstep mode every /odom is answered by one
/cmd_accel carrying the same stamp; only then does the sim advance by dt (a command with any other
stamp is stale and ignored). A terminal step (goal, crash, timeout) publishes no /odom, only the
event with the final state, so a controller never acts on a terminal state. Sim time is global and
monotone over trials (the clock never jumps back).
"""
from __future__ import annotations

import math
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped, PoseWithCovarianceStamped
from hnav_ros import qos
from hnav_ros.conversions import msg_to_occupancy, ns_to_time, time_to_ns
from hnav_ros.lifecycle import ManagedNode
from hnav_ros.node_main import spin_node
from hnav_ros.ros_params import declare_parameters
from hnav_ros.wire import OdometryWire, accel_fields
from harmonic_field.grid import inflate
from harmonic_field.maps import OccupancyMap, obstacle_mask
from nav_msgs.msg import OccupancyGrid, Odometry
from rosgraph_msgs.msg import Clock

from .dynamics import PointMassSim, SimParams
from .params import PARAMS



class SimNode(ManagedNode):
    """Thin adapter around :class:`robot_sim.dynamics.PointMassSim` (a managed node).

    configure: topics and timers; activate: accept reset requests and commands (and step, in realtime
    mode); deactivate: ignore them (a running trial freezes where it is); cleanup: drop the topics.
    """

    def __init__(self, **kwargs):
        super().__init__('robot_sim', **kwargs)
        p = self.p = declare_parameters(self, PARAMS)
        self.params = SimParams(dt=p['dt'], a_max=p['a_max'], robot_radius=p['robot_radius'],
                                goal_radius=p['goal_radius'], max_steps=p['max_steps'])
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.now_ns = 0              # global sim time
        self.last_odom_ns = None     # stamp a lockstep command must answer
        self.omap = None
        self.blocked = None
        self.goal = None
        self.sim: PointMassSim | None = None
        self.active = False
        self.pending_reset = None
        self.last_request_ns = 0        # stamp of the last accepted reset request
        self.trial = 0
        self.stats = {'steps': 0, 'stale_commands': 0, 'rejected_commands': 0, 'stale_requests': 0, 'crashes': 0,
                      'goals': 0, 'timeouts': 0, 'odom_resends': 0}
        self.last_odom_wall = -math.inf  # when the unanswered /odom went out (lockstep resend rule)
        self.last_cmd = np.zeros(2)
        self.last_cmd_wall = -math.inf
        self.configured = False         # the topics and timers exist (configure .. cleanup)
        self.autostart(p['autostart'])

    def configure(self) -> None:
        p = self.p
        # /odom and /cmd_accel travel as bytes (hnav_ros.wire): the loop's hot path builds no message objects
        self._odom_wire = OdometryWire(p['frame_id'], p['child_frame_id'])
        self._clock_msg = Clock()
        # the robot's own topics are relative: in a namespace (hnav run --robots N) they become
        # /robot_i/odom, ...; /map, /harmonic/goal and /diagnostics are shared by every robot
        rel = qos.relative
        self.odom_pub = self.create_publisher(Odometry, rel(qos.ODOM), qos.STREAM)
        self.clock_pub = self.create_publisher(Clock, rel(qos.CLOCK), qos.STREAM)
        self.event_pub = self.create_publisher(DiagnosticStatus, rel(qos.EPISODE_EVENT), qos.EVENTS)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.RELIABLE)
        self.map_sub = self.create_subscription(OccupancyGrid, qos.MAP, self.map_callback, qos.LATCHED)
        self.goal_sub = self.create_subscription(PoseStamped, qos.ACTIVE_GOAL, self.goal_callback,
                                                 qos.LATCHED)
        self.cmd_sub = self.create_subscription(AccelStamped, rel(qos.CMD_ACCEL), self.cmd_callback, qos.RELIABLE,
                                                raw=True)
        self.initialpose_sub = self.create_subscription(PoseWithCovarianceStamped, rel(qos.INITIAL_POSE),
                                                        self.initialpose_callback, qos.RELIABLE)
        self.set_state_sub = self.create_subscription(Odometry, rel(qos.SET_STATE), self.set_state_callback,
                                                      qos.RELIABLE)
        self.diag_timer = self.create_timer(1.0, self.publish_diagnostics)
        self.step_timer = None
        if p['clock_mode'] == 'realtime':
            self.step_timer = self.create_timer(p['dt'] / p['real_time_factor'], self.realtime_tick)
        else:
            self.step_timer = self.create_timer(min(0.1, p['odom_resend_timeout'] / 2), self.resend_tick)
        self.configured = True

    def activate(self) -> None:
        self.publish_clock()

    def cleanup(self) -> None:
        # a timer's event the executor took before the timer was destroyed still runs its callback, after
        # the publishers are gone: the timer callbacks return at once from here on
        self.configured = False
        for t in (self.diag_timer, self.step_timer):
            if t is not None:
                self.destroy_timer(t)
        for pub in (self.odom_pub, self.clock_pub, self.event_pub, self.diag_pub):
            self.destroy_publisher(pub)
        for sub in (self.map_sub, self.goal_sub, self.cmd_sub, self.initialpose_sub, self.set_state_sub):
            self.destroy_subscription(sub)
        self.sim = None
        self.active = False

    # -- inputs -------------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        try:
            omap = OccupancyMap(*msg_to_occupancy(msg))
        except ValueError as exc:
            self.get_logger().error(f'/map rejected: {exc}')
            return
        old = self.omap
        if old is not None and old.resolution == omap.resolution and old.origin == omap.origin and \
                np.array_equal(old.data, omap.data):
            return                      # the same map again (a restarted field node latches it anew)
        self.omap = omap
        self.blocked = inflate(obstacle_mask(self.omap), self.params.robot_radius, self.omap.resolution)
        self.rebuild()

    def goal_callback(self, msg: PoseStamped) -> None:
        goal = (msg.pose.position.x, msg.pose.position.y)
        if goal == self.goal:
            return                      # the same goal again: the running trial goes on untouched
        self.goal = goal
        self.rebuild()

    def rebuild(self) -> None:
        if self.blocked is None or self.goal is None:
            return
        old = self.sim
        self.sim = PointMassSim(self.blocked, self.omap.resolution, self.omap.origin, self.goal, self.params)
        if old is not None and self.active:      # a new goal while driving: keep the robot's state
            self.sim.reset(old.pos, old.vel)
        else:
            self.active = False
        if self.pending_reset is not None:
            pos, vel = self.pending_reset
            self.pending_reset = None
            self.reset(pos, vel)

    def initialpose_callback(self, msg: PoseWithCovarianceStamped) -> None:
        if self.lc_active and self.fresh_request(msg.header.stamp):
            self.reset((msg.pose.pose.position.x, msg.pose.pose.position.y), (0.0, 0.0))

    def set_state_callback(self, msg: Odometry) -> None:
        if self.lc_active and self.fresh_request(msg.header.stamp):
            self.reset((msg.pose.pose.position.x, msg.pose.pose.position.y),
                       (msg.twist.twist.linear.x, msg.twist.twist.linear.y))

    def fresh_request(self, stamp: Time) -> bool:
        """Reset requests carry the time they were made; a re-sent one keeps its stamp.

        A stamp equal to the last accepted one is a re-send (answered again with the current odometry,
        nothing changes); an older one is stale (it overtook nothing: ignored); a zero stamp (a user
        tool that does not stamp) is always accepted.
        """
        ns = time_to_ns(stamp)
        if ns == 0:
            return True
        if ns > self.last_request_ns:
            self.last_request_ns = ns
            return True
        self.stats['stale_requests'] += ns < self.last_request_ns
        if ns == self.last_request_ns and self.active and self.sim is not None:
            self.publish_odom()
        return False

    def cmd_callback(self, msg: bytes | AccelStamped) -> None:
        """A /cmd_accel: serialised (the subscription is raw: :mod:`hnav_ros.wire`) or a message."""
        try:
            (sec, nanosec), _, acc = accel_fields(msg)
        except ValueError as exc:
            self.stats['rejected_commands'] += 1
            self.get_logger().error(f'/cmd_accel that is not a geometry_msgs/AccelStamped rejected: {exc}',
                                    throttle_duration_sec=1.0)
            return
        if not all(map(math.isfinite, acc)):               # math, not numpy: a few microseconds a step
            self.stats['rejected_commands'] += 1
            self.get_logger().error(f'non-finite acceleration command {list(acc)} rejected',
                                    throttle_duration_sec=1.0)
            return
        acc = np.array(acc, dtype=float)
        if self.p['clock_mode'] == 'realtime':
            self.last_cmd = acc
            self.last_cmd_wall = time.monotonic()
            return
        if not self.lc_active or not self.active or sec * 1_000_000_000 + nanosec != self.last_odom_ns:
            self.stats['stale_commands'] += 1
            return
        self.advance(acc)

    # -- stepping -----------------------------------------------------------------------------
    def reset(self, pos, vel) -> None:
        pos = np.asarray(pos, float)
        vel = np.asarray(vel, float)
        if self.sim is None:
            self.pending_reset = (pos, vel)
            return
        try:
            self.sim.reset(pos, vel)
        except ValueError as exc:
            self.active = False
            self.publish_event('rejected', reason=str(exc))
            self.get_logger().warning(f'reset rejected: {exc}')
            return
        self.active = True
        self.trial += 1
        self.publish_event('reset')
        self.publish_odom()

    def advance(self, acc: np.ndarray) -> None:
        result = self.sim.step(acc)
        self.now_ns += self.dt_ns
        self.stats['steps'] += 1
        self.publish_clock()
        if result.event is None:
            self.publish_odom()
            return
        self.active = False
        self.stats[{'goal': 'goals', 'crash': 'crashes', 'timeout': 'timeouts'}[result.event]] += 1
        self.publish_event(result.event)

    def resend_tick(self) -> None:
        """Lockstep resend rule: an /odom unanswered for odom_resend_timeout goes out again, same stamp.

        The policy answers a repeated stamp with the command it already sent for it, and the sim steps
        only on the first command for its stamp, so a lost /odom and a lost /cmd_accel both heal without
        stepping twice or changing the trajectory.
        """
        if self.lc_active and self.active and self.sim is not None and \
                time.monotonic() - self.last_odom_wall > self.p['odom_resend_timeout']:
            self.stats['odom_resends'] += 1
            self.publish_odom()

    def realtime_tick(self) -> None:
        if not self.configured:
            return
        if not self.lc_active or not self.active or self.sim is None:
            self.publish_clock()
            return
        acc = self.last_cmd
        if time.monotonic() - self.last_cmd_wall > self.p['watchdog_timeout']:
            acc = self.brake_command()
        self.advance(acc)

    def brake_command(self) -> np.ndarray:
        """Decelerate along -v without reversing within one step."""
        v = self.sim.vel
        speed = float(np.hypot(*v))
        if speed == 0.0:
            return np.zeros(2)
        mag = min(self.params.a_max, speed / self.params.dt)
        return -v / speed * mag

    # -- outputs ------------------------------------------------------------------------------
    def publish_clock(self) -> None:
        if self.clock_pub.get_subscription_count() == 0:   # serialising for nobody costs a third of a step
            return
        msg = self._clock_msg
        msg.clock.sec, msg.clock.nanosec = divmod(self.now_ns, 1_000_000_000)
        self.clock_pub.publish(msg)

    def publish_odom(self) -> None:
        pos, vel = self.sim.pos, self.sim.vel
        data = self._odom_wire.encode(self.now_ns, float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1]))
        self.last_odom_ns = self.now_ns
        self.last_odom_wall = time.monotonic()
        self.odom_pub.publish(data)

    def publish_event(self, kind: str, reason: str = '') -> None:
        sim = self.sim
        values = {'trial': str(self.trial), 'steps': str(sim.steps), 'time': repr(sim.t),
                  'stamp_ns': str(self.now_ns), 'x': repr(float(sim.pos[0])), 'y': repr(float(sim.pos[1])),
                  'vx': repr(float(sim.vel[0])), 'vy': repr(float(sim.vel[1]))}
        if reason:
            values['reason'] = reason
        level = {'crash': DiagnosticStatus.ERROR, 'rejected': DiagnosticStatus.WARN}.get(kind, DiagnosticStatus.OK)
        status = DiagnosticStatus(level=level, name='robot_sim/episode', message=kind, hardware_id='robot_sim',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.event_pub.publish(status)

    def publish_diagnostics(self) -> None:
        if not self.configured:         # a timer event taken before cleanup (see cleanup)
            return
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_time(self.now_ns)
        values = dict(self.stats, trial=self.trial, active=self.active, sim_time=self.now_ns / 1e9,
                      clock_mode=self.p['clock_mode'])
        arr.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='robot_sim/status',
                                       message='running' if self.active else 'idle', hardware_id='robot_sim',
                                       values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
        self.diag_pub.publish(arr)


def event_values(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of an episode event as a dict."""
    return {kv.key: kv.value for kv in status.values}


def main(args=None):
    spin_node(SimNode, 'robot_sim', args, (ValueError,))


if __name__ == '__main__':
    main()
