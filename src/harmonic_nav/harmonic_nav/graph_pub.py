"""``hnav topic pub`` and ``hnav goal``: publishing into a running graph without ros2cli.

:func:`publish` is ``ros2 topic pub`` (the message comes from :mod:`.message_fill`, before any of this
runs, so bad input publishes nothing); :func:`send_goal` puts a PoseStamped on the field node's goal topic
(:data:`hnav_ros.qos.GOAL_POSE`) and, with ``wait``, waits for the field node's answer: its latched
active goal (:data:`hnav_ros.qos.ACTIVE_GOAL`, published after the new grids) for that goal, or its log
line rejecting it on /rosout.
"""
from __future__ import annotations

import math
import os
import sys
import time

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy,
                       qos_check_compatible)

from .cli_graph import GOAL_TIMEOUT_S, MATCH_WAIT_S
from .errors import RunnerError, ToolError
from .graph_tools import GraphTool

#: seconds a reliable publisher waits for its last message to be acknowledged before it goes
ACK_WAIT_S = 5.0
#: history depth of these publishers. Fast DDS piggybacks a heartbeat on a sample only every so many samples
#: of the writer's depth: with depth 10 one message is acknowledged at the next periodic heartbeat (~3 s
#: later), with depth 1 at once
DEPTH = 1

RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT,
               'system_default': ReliabilityPolicy.SYSTEM_DEFAULT}
DURABILITY = {'volatile': DurabilityPolicy.VOLATILE, 'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
              'system_default': DurabilityPolicy.SYSTEM_DEFAULT}


def pub_qos(reliability: str = 'reliable', durability: str = 'volatile', depth: int = DEPTH) -> QoSProfile:
    """The publisher's QoS from the --qos-* options (default: reliable, volatile, keep last 1)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=RELIABILITY[reliability],
                      durability=DURABILITY[durability])


def check_topic_name(topic: str) -> str:
    """``topic`` as an absolute name; ToolError if it is not a valid ROS topic name."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name
    try:
        validate_topic_name(topic)
    except InvalidTopicNameException as exc:
        why = str(exc).splitlines()[0].removeprefix('Invalid topic name: ').rstrip(':')
        raise ToolError(f'{topic!r} is not a valid topic name: {why}') from None
    return topic if topic.startswith('/') else '/' + topic


def _domain() -> str:
    return os.environ.get('ROS_DOMAIN_ID', '0')


def _wait_for_subscribers(tool: GraphTool, pub, topic: str, pub_type: str, n: int, wait_s: float) -> None:
    """Spin until ``pub`` has ``n`` matched subscriptions; a RunnerError naming the likely cause if not (a
    ToolError, at once, if the topic turns out to carry another type)."""
    own = tool.node.get_fully_qualified_name()

    def others() -> list:
        return [s for s in tool.node.get_subscriptions_info_by_topic(topic)
                if f'{s.node_namespace.rstrip("/")}/{s.node_name}' != own]

    def other_types() -> list[str]:
        return sorted({s.topic_type for s in others()} - {pub_type})
    if tool.spin(wait_s, until=lambda: pub.get_subscription_count() >= n or bool(other_types())) and \
            not other_types():
        return
    if other_types():
        raise ToolError(f'{topic} carries {", ".join(other_types())} in the graph, not {pub_type}; nothing was '
                        'published')
    subs = others()
    if not subs:
        raise RunnerError(f'nothing subscribes to {topic} on ROS domain {_domain()} (waited {wait_s:g} s; is a '
                          f'graph up? hnav up starts one); nothing was published')
    reasons = [r for s in subs if (r := qos_check_compatible(pub.qos_profile, s.qos_profile))[0]
               == QoSCompatibility.ERROR]
    why = f'; {len(reasons)} of them ask for a QoS this publisher does not offer: {reasons[0][1]}' if reasons else ''
    raise RunnerError(f'{pub.get_subscription_count()} of the {n} subscriptions wanted on {topic} matched within '
                      f'{wait_s:g} s ({len(subs)} exist{why}); nothing was published')


def _check_type(tool: GraphTool, topic: str, type_name: str) -> None:
    types = tool.topics().get(topic)
    if types and type_name not in types:
        raise ToolError(f'{topic} carries {", ".join(types)} in the graph, not {type_name}; nothing was published')


def publish(tool: GraphTool, topic: str, type_name: str, msg, *, rate: float = 1.0, times: int | None = None,
            wait_subscriptions: int = 0, wait_s: float = MATCH_WAIT_S, qos: QoSProfile | None = None,
            refresh=None, out=sys.stdout) -> int:
    """Publish ``msg`` on ``topic`` ``times`` times (None: until Ctrl-C) at ``rate`` Hz, as ros2 topic pub does.

    ``wait_subscriptions``: first wait (up to ``wait_s``) until this many subscriptions matched (a
    RunnerError if they do not: nothing is published). ``refresh()``, if given, makes the message again for
    every publication (new stamps). Returns how many messages went out; a reliable
    publisher waits for them to be acknowledged before it returns.
    """
    topic = check_topic_name(topic)
    _check_type(tool, topic, type_name)
    qos = qos or pub_qos()
    pub = tool.node.create_publisher(type(msg), topic, qos)
    if wait_subscriptions > 0:
        _wait_for_subscribers(tool, pub, topic, type_name, wait_subscriptions, wait_s)
    print('publisher: beginning loop', file=out, flush=True)
    period = 1.0 / rate
    sent = 0
    next_at = time.monotonic()
    try:
        while times is None or sent < times:
            if refresh is not None:
                msg = refresh()
            pub.publish(msg)
            sent += 1
            print(f'publishing #{sent}: {msg!r}\n', file=out, flush=True)
            if times is not None and sent >= times:
                break
            next_at += period
            tool.spin(max(next_at - time.monotonic(), 0.0))
    except KeyboardInterrupt:
        pass
    finally:
        if qos.reliability == ReliabilityPolicy.RELIABLE and sent:
            pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))
        else:
            tool.spin(0.2)         # best effort: give the last message a moment on the wire
    return sent


def goal_message(x: float, y: float, frame: str, stamp):
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp = stamp
    msg.pose.position.x, msg.pose.position.y = float(x), float(y)
    msg.pose.orientation.w = 1.0
    return msg


def send_goal(tool: GraphTool, x: float, y: float, *, frame: str = 'map', wait: bool = False,
              timeout: float = GOAL_TIMEOUT_S, wait_s: float = MATCH_WAIT_S) -> dict:
    """Send the goal (x, y) to the field node (once, after it matched); with ``wait``, until its new grids.

    Returns {'goal': [x, y], 'frame': ..., 'topic': ...} and, with ``wait``, 'seconds' (publish -> the field
    node's active goal for (x, y), which it publishes after the grids), without it 'acknowledged' (the
    field node's reader acknowledged the message within ACK_WAIT_S). The field node rejecting the goal
    (off the map, in a wall, another frame: its log line on /rosout) is a ToolError with its reason;
    no answer within ``timeout`` a RunnerError.
    """
    from geometry_msgs.msg import PoseStamped
    from hnav_ros import qos
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ToolError(f'the goal must be finite, got ({x}, {y})')
    topic = qos.GOAL_POSE
    active: list = []          # (receive time, message) of the field node's active goal
    rejected: list[str] = []
    if wait:
        from rcl_interfaces.msg import Log
        tool.node.create_subscription(PoseStamped, qos.ACTIVE_GOAL,
                                      lambda m: active.append((time.perf_counter(), m)), qos.LATCHED)

        def on_log(m) -> None:
            if m.name.split('.')[-1] == 'harmonic_field' and m.level >= Log.WARN and \
                    m.msg.startswith(('goal rejected', 'goal ignored')):
                rejected.append(m.msg)
        tool.node.create_subscription(Log, '/rosout', on_log, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE))
    offered = qos.TOPICS[topic][1]
    pub = tool.node.create_publisher(PoseStamped, topic, QoSProfile(
        depth=DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=offered.reliability, durability=offered.durability))
    t_wait = time.monotonic()
    _wait_for_subscribers(tool, pub, topic, qos.TOPICS[topic][0], 1, wait_s)
    if wait:                   # the current active goal (latched) first: the answer is the one after it
        tool.spin(max(wait_s - (time.monotonic() - t_wait), 1.0), until=lambda: bool(active))
    before = len(active)
    msg = goal_message(x, y, frame, tool.node.get_clock().now().to_msg())
    rejected.clear()
    t0 = time.perf_counter()
    pub.publish(msg)
    result = {'goal': [float(x), float(y)], 'frame': frame, 'topic': topic}
    if not wait:
        result['acknowledged'] = bool(pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S)))
        return result

    def answers() -> list[float]:
        """Receive times of the field node's active goals for this goal, published after it was sent."""
        return [t for t, m in active[before:] if (m.pose.position.x, m.pose.position.y) ==
                (msg.pose.position.x, msg.pose.position.y)]
    tool.spin(timeout, until=lambda: bool(rejected) or bool(answers()))
    if rejected:
        reason = rejected[0].split(': ', 1)[-1]
        raise ToolError(f'the field node rejected the goal ({x:g}, {y:g}): {reason}')
    if not answers():
        raise RunnerError(f'the field node did not publish grids for the goal ({x:g}, {y:g}) within {timeout:g} s')
    result['seconds'] = round(answers()[0] - t0, 4)
    return result
