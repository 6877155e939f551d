"""One robot as the policy node sees it: its topics and the policy's side of the episode protocol.

One robot (``robots`` = 1) lives in the root namespace (/odom, /cmd_accel, ...); with several, robot i
lives in ``<robot_prefix>i`` (/robot_0/odom, ...). /map, the grids and /diagnostics are shared.

The protocol (docs/ARCHITECTURE.md): a trial's start goes out on /sim/set_state, stamped with the time
of the request (a re-send keeps the stamp, so the sim tells them apart); the trial begins on the first
/odom of that start state; every /odom stamp is answered once, by a /cmd_accel with the same stamp (a
repeated stamp gets the same command again); /mixing/k goes out when the k in use changes.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from hnav_ros import qos
from hnav_ros.wire import AccelWire
from nav_msgs.msg import Odometry
from std_msgs.msg import Float32


def robot_namespaces(robots: int, prefix: str) -> list[str]:
    """The namespace of each robot: the root for one robot, ``<prefix>0 .. <prefix>N-1`` for several."""
    if robots == 1:
        return ['']
    if not prefix.strip('/'):
        raise ValueError('mixing_policy: robot_prefix must not be empty when robots > 1')
    return [f'{prefix.strip("/")}{i}' for i in range(robots)]


class RobotLink:
    """Robot ``index``'s publishers and subscriptions (``node.odom_callback(msg, link)`` and
    ``node.event_callback(msg, link)`` get its messages) and the state of its trial's transport."""

    def __init__(self, node, index: int, namespace: str):
        self.index = index
        self.namespace = namespace
        t = lambda name: qos.robot_topic(name, namespace)  # noqa: E731
        self.cmd_pub = node.create_publisher(AccelStamped, t(qos.CMD_ACCEL), qos.STREAM)
        self.k_pub = node.create_publisher(Float32, t(qos.MIXING_K), qos.RELIABLE)
        self.start_pub = node.create_publisher(Odometry, t(qos.SET_STATE), qos.RELIABLE)
        # /odom and /cmd_accel travel as bytes (hnav_ros.wire): the loop's hot path builds no message objects
        self.subs = [node.create_subscription(Odometry, t(qos.ODOM), lambda m: node.odom_callback(m, self),
                                              qos.RELIABLE, raw=True),
                     node.create_subscription(DiagnosticStatus, t(qos.EPISODE_EVENT),
                                              lambda m: node.event_callback(m, self), qos.EVENTS)]
        self.cmd_wire = AccelWire()
        self.cmd_bytes = b''            # the last command sent, as published
        self.k_msg = Float32()
        self.reset()
        self.request_ns = 0             # stamp of the current start request

    def reset(self) -> None:
        self.requested = None           # the Trial we asked the sim for, until it answers
        self.requested_at = 0.0
        self.in_trial = False
        self.tracing = False            # someone subscribed to /mixing/trace when its trial began
        self.traced = 0                 # rows of its running trial put on /mixing/trace (the report says so)
        self.last_answered = None       # stamp of the last /odom answered with a command
        self.last_odom_wall = 0.0       # when the last /odom of the running trial arrived
        self.k_sent = None              # the k last published on /mixing/k
        self.odom = None                # (frame_id, stamp, pos, vel) of the /odom held for this round

    def destroy(self, node) -> None:
        for pub in (self.cmd_pub, self.k_pub, self.start_pub):
            node.destroy_publisher(pub)
        for sub in self.subs:
            node.destroy_subscription(sub)

    # -- trial starts ---------------------------------------------------------------------------
    def request(self, trial, frame_id: str) -> None:
        """Ask for a new trial: a new, strictly increasing stamp, then :meth:`send_start`."""
        self.request_ns = max(self.request_ns + 1, time.time_ns())
        self.send_start(trial, frame_id)

    def send_start(self, trial, frame_id: str) -> None:
        """Publish ``trial``'s start state with the current request's stamp (a re-send keeps it)."""
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.request_ns, 1_000_000_000)
        msg.header.frame_id = frame_id
        msg.pose.pose.position.x, msg.pose.pose.position.y = trial.pos
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = trial.vel
        self.requested = trial
        self.requested_at = time.monotonic()
        self.start_pub.publish(msg)

    def resend_due(self, now: float, timeout: float) -> bool:
        return self.requested is not None and not self.in_trial and now - self.requested_at > timeout

    def stalled(self, now: float, timeout: float) -> bool:
        return self.in_trial and now - self.last_odom_wall > timeout

    def begins_trial(self, pos: np.ndarray, vel: np.ndarray) -> bool:
        """The first /odom of the requested start state begins the trial; until then the start is re-sent.

        The sim's 'reset' event is informational: a trial begun on the event was lost when its /odom was
        not matched yet, since the start was then never re-sent.
        """
        t = self.requested
        if self.in_trial or t is None or tuple(pos) != tuple(t.pos) or tuple(vel) != tuple(t.vel):
            return False
        self.requested = None
        self.in_trial = True
        self.last_odom_wall = time.monotonic()
        self.k_sent = None              # every trial publishes its first k
        return True

    @staticmethod
    def trial_end(msg: DiagnosticStatus) -> tuple:
        """The sim's end-of-trial event as :meth:`TrialDriver.put_end`'s arguments after the robot:
        outcome, pos, vel, steps, time and the sim's stamp (s; None without one)."""
        v = {kv.key: kv.value for kv in msg.values}
        return (msg.message, np.array([float(v['x']), float(v['y'])]), np.array([float(v['vx']), float(v['vy'])]),
                int(v['steps']), float(v['time']), int(v['stamp_ns']) * 1e-9 if 'stamp_ns' in v else None)

    # -- answers --------------------------------------------------------------------------------
    def repeat(self, stamp) -> bool:
        """An /odom with the stamp last answered (the sim's lockstep resend rule, or its answer to a re-sent
        start) is acted on once, but gets that stamp's command again: it may be the command that was lost."""
        if stamp != self.last_answered:
            return False
        self.last_odom_wall = time.monotonic()
        self.cmd_pub.publish(self.cmd_bytes)
        return True

    def command(self, frame_id: str, stamp: tuple[int, int], acc) -> None:
        """Answer the /odom of stamp ``stamp`` (sec, nanosec) and frame ``frame_id`` with the acceleration
        ``acc``, in that frame."""
        self.last_answered = stamp
        self.cmd_bytes = self.cmd_wire.encode(stamp, frame_id, float(acc[0]), float(acc[1]))
        self.cmd_pub.publish(self.cmd_bytes)

    def publish_k(self, k: float) -> None:
        """/mixing/k on change only (k is held for decision_steps steps; constant in eval): a publish
        costs a tenth of a step. NaN: a primitive action, no k."""
        if k == k and k != self.k_sent and self.k_pub.get_subscription_count():
            self.k_sent = k
            self.k_msg.data = float(k)
            self.k_pub.publish(self.k_msg)
