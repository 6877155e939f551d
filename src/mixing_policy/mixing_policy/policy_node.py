"""The policy node: PD-tracked mixture of the two harmonic controllers, and the trial driver.

Subscribes: /harmonic/dirichlet/gradient, /harmonic/neumann/gradient, /harmonic/clearance (latched),
  /odom, /sim/episode_event.
Publishes: /cmd_accel (geometry_msgs/AccelStamped, stamp = the /odom stamp it answers), /mixing/k
  (std_msgs/Float32), /sim/set_state (nav_msgs/Odometry: start of a trial) and /diagnostics (one
  'mixing_policy/trial' status per finished trial, 'mixing_policy/session' when the schedule is done).

mode 'eval' runs one trial from every start in ``starts`` (flat [x0, y0, x1, y1, ...]) and stops;
mode 'idle' only controls whatever trial someone else starts (e.g. with /initialpose).
"""
from __future__ import annotations

import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped
from harmonic_field import qos
from harmonic_field.conversions import msg_to_grid
from harmonic_field.ros_params import ParamSpec, declare_parameters
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Float32, Float32MultiArray

from .agent import FixedMixAgent
from .controller import ControllerParams, FieldSampler, MixedController

PARAMS = (
    ParamSpec('k', 0.0, 'Mixing coefficient: 0 = Dirichlet, 1 = Neumann.', range=(0.0, 1.0)),
    ParamSpec('v_max', 1.0, 'Cruise speed the PD controller tracks (m/s).', range=(1e-3, 100.0)),
    ParamSpec('a_max', 1.0, 'Largest acceleration norm the controller commands (m/s^2).', range=(1e-3, 100.0)),
    ParamSpec('dt', 0.1, 'Control period (s): must equal the sim\'s dt (the safety filter looks one step '
              'ahead).', range=(1e-4, 1.0)),
    ParamSpec('kp', 3.0, 'PD gain on the velocity error (1/s).', range=(1e-3, 1000.0)),
    ParamSpec('brake_fraction', 0.8, 'Fraction of a_max the braking governor plans with.', range=(0.01, 1.0)),
    ParamSpec('margin', 0.1, 'Distance (m) the governor keeps from configuration-space walls.',
              range=(0.0, 10.0)),
    ParamSpec('governor', 'directional', 'Braking governor: directional, isotropic or off.',
              choices=('directional', 'isotropic', 'off')),
    ParamSpec('mode', 'eval', 'eval: one trial from each start, then stop; idle: control only.',
              choices=('eval', 'idle')),
    ParamSpec('starts', [], 'Trial starts, flat [x0, y0, x1, y1, ...] (m).'),
    ParamSpec('resend_timeout', 1.0, 'Re-send a trial start after this long without an answer (wall s).',
              range=(0.01, 60.0)),
    ParamSpec('frame_id', 'map', 'Frame of the start states.'),
)


def status(name: str, message: str, values: dict, level=DiagnosticStatus.OK) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id='mixing_policy',
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


class PolicyNode(Node):
    """Thin adapter around :class:`mixing_policy.controller.MixedController` and an agent."""

    def __init__(self, **kwargs):
        super().__init__('mixing_policy', **kwargs)
        p = self.p = declare_parameters(self, PARAMS)
        self.cparams = ControllerParams(v_max=p['v_max'], a_max=p['a_max'], kp=p['kp'],
                                        brake_fraction=p['brake_fraction'], margin=p['margin'],
                                        governor=p['governor'], dt=p['dt'])
        flat = p['starts'] if p['mode'] == 'eval' else []
        if len(flat) % 2:
            raise ValueError(f'mixing_policy: starts must hold x, y pairs, got {len(flat)} numbers')
        self.starts = [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat), 2)]
        self.grids: dict[str, np.ndarray] = {}
        self.agent: FixedMixAgent | None = None
        self.next_start = 0
        self.requested = None          # (x, y) of the start we asked for, until its reset event
        self.requested_at = 0.0
        self.in_trial = False
        self.results: list[dict] = []
        self.done = False

        self._cmd_msg = AccelStamped()
        self._k_msg = Float32()
        self.cmd_pub = self.create_publisher(AccelStamped, qos.CMD_ACCEL, qos.RELIABLE)
        self.k_pub = self.create_publisher(Float32, qos.MIXING_K, qos.RELIABLE)
        self.start_pub = self.create_publisher(Odometry, qos.SET_STATE, qos.RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
        self.grid_subs = [
            self.create_subscription(Float32MultiArray, qos.GRADIENT['dirichlet'],
                                     lambda m: self.grid_callback('dirichlet', m), qos.LATCHED),
            self.create_subscription(Float32MultiArray, qos.GRADIENT['neumann'],
                                     lambda m: self.grid_callback('neumann', m), qos.LATCHED),
            self.create_subscription(Float32MultiArray, qos.CLEARANCE,
                                     lambda m: self.grid_callback('clearance', m), qos.LATCHED),
        ]
        self.map_info = None
        self.map_sub = self.create_subscription(OccupancyGrid, qos.MAP, self.map_callback, qos.LATCHED)
        self.odom_sub = self.create_subscription(Odometry, qos.ODOM, self.odom_callback, qos.RELIABLE)
        self.event_sub = self.create_subscription(DiagnosticStatus, qos.EPISODE_EVENT, self.event_callback, qos.EVENTS)
        self.driver_timer = self.create_timer(0.05, self.drive)

    # -- fields -------------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        self.map_info = (float(msg.info.resolution), (msg.info.origin.position.x, msg.info.origin.position.y),
                         (int(msg.info.height), int(msg.info.width)))
        self.build_agent()

    def grid_callback(self, name: str, msg: Float32MultiArray) -> None:
        try:
            self.grids[name] = msg_to_grid(msg)
        except ValueError as exc:
            self.get_logger().error(f'{name} grid rejected: {exc}')
            return
        self.build_agent()

    def build_agent(self) -> None:
        if self.map_info is None or len(self.grids) < 3:
            return
        res, origin, shape = self.map_info
        if any(g.shape[:2] != shape for g in self.grids.values()):
            self.get_logger().warning('gradient grids do not match /map (yet); waiting for both')
            return
        sampler = FieldSampler(self.grids['dirichlet'], self.grids['neumann'], self.grids['clearance'],
                               res, origin)
        self.agent = FixedMixAgent(MixedController(sampler, self.cparams), float(self.p['k']))

    # -- trials -------------------------------------------------------------------------------
    def drive(self) -> None:
        """Timer: start the next trial once everything is there; re-send an unanswered start."""
        if self.p['mode'] != 'eval' or self.done or self.agent is None or self.in_trial:
            return
        if self.start_pub.get_subscription_count() == 0:
            return
        now = time.monotonic()
        if self.requested is not None:
            if now - self.requested_at > self.p['resend_timeout']:
                self.send_start(self.requested)
            return
        if self.next_start >= len(self.starts):
            self.done = True
            self.publish_session()
            return
        self.send_start(self.starts[self.next_start])

    def send_start(self, xy) -> None:
        msg = Odometry()
        msg.header.frame_id = self.p['frame_id']
        msg.pose.pose.position.x, msg.pose.pose.position.y = xy
        msg.pose.pose.orientation.w = 1.0
        self.requested = xy
        self.requested_at = time.monotonic()
        self.start_pub.publish(msg)

    def event_callback(self, msg: DiagnosticStatus) -> None:
        v = {kv.key: kv.value for kv in msg.values}
        pos = np.array([float(v['x']), float(v['y'])])
        vel = np.array([float(v['vx']), float(v['vy'])])
        if msg.message == 'reset':
            self.maybe_begin_trial(pos, vel)
            return
        if msg.message == 'rejected' and self.requested is not None:
            self.get_logger().error(f'start {self.requested} rejected by the sim: {v.get("reason", "")}')
            self.finish_trial('rejected', v)
            return
        if msg.message in ('goal', 'crash', 'timeout') and self.in_trial:
            if self.agent is not None:
                self.agent.end_trial(msg.message, pos, vel)
            self.finish_trial(msg.message, v)

    def finish_trial(self, outcome: str, v: dict) -> None:
        start = self.requested if outcome == 'rejected' else (
            self.starts[self.next_start] if self.next_start < len(self.starts) else None)
        result = {'start': list(start) if start else None, 'outcome': outcome,
                  'time_to_goal': float(v['time']) if outcome == 'goal' else None,
                  'steps': int(v.get('steps', 0))}
        self.results.append(result)
        self.in_trial = False
        self.requested = None
        if self.p['mode'] == 'eval':
            self.next_start += 1
        arr = DiagnosticArray()
        arr.status = [status('mixing_policy/trial', outcome, {
            'index': len(self.results) - 1, 'start_x': repr(start[0]) if start else '',
            'start_y': repr(start[1]) if start else '', 'outcome': outcome,
            'time_to_goal': repr(result['time_to_goal']), 'steps': result['steps'], 'k': self.p['k']},
            level=DiagnosticStatus.OK if outcome == 'goal' else DiagnosticStatus.WARN)]
        self.diag_pub.publish(arr)

    def publish_session(self) -> None:
        arr = DiagnosticArray()
        arr.status = [status('mixing_policy/session', 'done', {'trials': len(self.results)})]
        self.diag_pub.publish(arr)

    # -- control ------------------------------------------------------------------------------
    def maybe_begin_trial(self, pos: np.ndarray, vel: np.ndarray) -> None:
        """The sim answered our start: its 'reset' event and the first /odom may come in either order."""
        if self.in_trial or self.requested is None or tuple(pos) != tuple(self.requested):
            return
        self.requested = None
        self.in_trial = True
        self.agent.begin_trial(pos, vel)

    def odom_callback(self, msg: Odometry) -> None:
        if self.agent is None:
            return
        pos = np.array([msg.pose.pose.position.x, msg.pose.pose.position.y])
        vel = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y])
        if self.p['mode'] == 'eval':
            self.maybe_begin_trial(pos, vel)
            if not self.in_trial:
                return
        acc, k_used = self.agent.act(pos, vel)
        cmd = self._cmd_msg              # preallocated and refilled: the hot path of the loop
        cmd.header.stamp = msg.header.stamp
        cmd.header.frame_id = msg.header.frame_id
        cmd.accel.linear.x, cmd.accel.linear.y = float(acc[0]), float(acc[1])
        self.cmd_pub.publish(cmd)
        if self.k_pub.get_subscription_count():
            self._k_msg.data = k_used
            self.k_pub.publish(self._k_msg)


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = PolicyNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f'mixing_policy: error: {exc}', flush=True)
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
