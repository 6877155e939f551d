"""hnav topic pub (ros2's syntax) and hnav goal X,Y against a running graph (issue 15)."""
import json
import os
import subprocess
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import PoseStamped, PoseWithCovariance, Twist
from std_msgs.msg import Float32MultiArray, Int32, String

from conftest import HNAV, hnav
from harmonic_nav.graph_tools import GraphTool, ToolError, to_yaml
from harmonic_nav.message_fill import make_message

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.ros

PILLAR_ROOM = 'config/maps/pillar_room.yaml'      # origin (-10, -6): x in [-10, 10), y in [-6, 6)


# ------------------------------------------------------------------------------ messages from YAML
def test_pose_stamped_in_ros2_syntax():
    name, msg = make_message('geometry_msgs/msg/PoseStamped',
                             '{header: {frame_id: map}, pose: {position: {x: 1.0, y: -2}, orientation: {w: 1}}}')
    assert name == 'geometry_msgs/msg/PoseStamped' and isinstance(msg, PoseStamped)
    assert msg.header.frame_id == 'map' and (msg.pose.position.x, msg.pose.position.y) == (1.0, -2.0)
    assert msg.pose.position.z == 0.0 and msg.pose.orientation.w == 1.0


def test_short_type_names_and_the_default_message():
    assert make_message('geometry_msgs/Twist', "{linear: {x: 0.5}, angular: {z: -1.0}}")[0] == 'geometry_msgs/msg/Twist'
    _, twist = make_message('geometry_msgs/Twist', "{linear: {x: 0.5}, angular: {z: -1.0}}")
    assert (twist.linear.x, twist.angular.z, twist.linear.y) == (0.5, -1.0, 0.0)
    for empty in ('', '  ', None, '{}'):
        assert make_message('geometry_msgs/Twist', empty)[1] == Twist()
    assert make_message('std_msgs/String', 'data: hello')[1] == String(data='hello')
    assert make_message('std_msgs/msg/String', "{data: '42'}")[1].data == '42'


def test_nested_arrays_of_messages_and_numbers():
    _, msg = make_message('std_msgs/msg/Float32MultiArray',
                          '{layout: {dim: [{label: rows, size: 2, stride: 4}, {label: cols, size: 2, stride: 2}]}, '
                          'data: [1, 2.5, -3, 1e-3]}')
    assert isinstance(msg, Float32MultiArray)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [('rows', 2, 4), ('cols', 2, 2)]
    assert list(msg.data) == pytest.approx([1.0, 2.5, -3.0, 1e-3])
    _, poly = make_message('geometry_msgs/Polygon', 'points: [{x: 1}, {x: 2, y: 3}]')
    assert [(p.x, p.y) for p in poly.points] == [(1.0, 0.0), (2.0, 3.0)]
    _, cov = make_message('geometry_msgs/PoseWithCovariance', f'covariance: {list(range(36))}')
    assert isinstance(cov, PoseWithCovariance) and list(cov.covariance) == [float(i) for i in range(36)]


def test_the_yaml_hnav_topic_echo_prints_publishes_the_same_message():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    msg = DiagnosticArray(status=[DiagnosticStatus(level=b'\x01', name='a: b', values=[KeyValue(key='k', value='v')]),
                                  DiagnosticStatus(name='second')])
    msg.header.frame_id = 'map'
    msg.header.stamp.sec = 12
    assert make_message('diagnostic_msgs/msg/DiagnosticArray', to_yaml(msg, full_arrays=True))[1] == msg


def test_header_auto_and_stamp_now_take_the_current_time():
    before = time.time()
    _, a = make_message('geometry_msgs/PoseStamped', 'header: auto')
    _, b = make_message('geometry_msgs/PoseStamped', '{header: {stamp: now, frame_id: map}}')
    for m in (a, b):
        assert before - 1 <= m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec <= time.time() + 1
    assert (a.header.frame_id, b.header.frame_id) == ('', 'map')


@pytest.mark.parametrize('type_name, body, words', [
    ('geometry_msgs/msg/NoSuchType', '', 'has no message type'),
    ('std_msgs/string', '', 'did you mean std_msgs/msg/String'),
    ('tf2_msgs/msg/TFMessage', '', 'not installed'),
    ('std_msgs/srv/String', '', 'not a message type'),
    ('PoseStamped', '', 'not a message type'),
    ('std_msgs/String', '{data: hello', 'does not parse'),
    ('std_msgs/String', '[1, 2]', 'must be a mapping'),
    ('std_msgs/String', 'dta: hello', "no field 'dta'"),
    ('geometry_msgs/PoseStamped', '{pose: {position: {w: 1}}}', "no field 'pose.position.w'"),
    ('geometry_msgs/PoseStamped', '{pose: {position: {x: abc}}}', "'pose.position.x' is float64 and takes a number"),
    ('geometry_msgs/PoseStamped', '{pose: 3}', 'takes a mapping'),
    ('std_msgs/String', 'data: 42', 'takes a string'),
    ('std_msgs/Bool', 'data: 1', 'takes true or false'),
    ('std_msgs/Int8', 'data: 300', 'out of its range'),
    ('std_msgs/UInt32', 'data: -1', 'out of its range'),
    ('std_msgs/Int32', 'data: 1.5', 'takes an integer'),
    ('std_msgs/Int32', 'data: true', 'takes an integer'),
    ('std_msgs/Float32', 'data: 1.0e39', 'out of its range'),
    ('std_msgs/Float64', 'data: ', 'got nothing'),
    ('std_msgs/Float32MultiArray', 'data: 1.0', 'takes a list'),
    ('std_msgs/Float32MultiArray', 'data: [1.0, x]', "'data[1]'"),
    ('geometry_msgs/PoseWithCovariance', 'covariance: [1, 2, 3]', 'exactly 36 values'),
    ('geometry_msgs/Polygon', 'points: [{x: 1}, 2]', "'points[1]'"),
])
def test_bad_messages_are_refused_naming_the_field(type_name, body, words, bad_input):
    with bad_input.case(f'topic pub: {type_name} {body!r}'):
        with pytest.raises(ToolError) as err:
            make_message(type_name, body)
        assert words in str(err.value) and '\n' not in str(err.value)


@pytest.mark.parametrize('args, words', [
    (('topic', 'pub', '/chatter', 'std_msgs/msg/Nope', '{data: 1}'), 'has no message type'),
    (('topic', 'pub', '--once', '/chatter', 'std_msgs/String', '{data: hello'), 'does not parse'),
    (('topic', 'pub', '/chatter', 'std_msgs/String', '{dta: hello}'), "no field 'dta'"),
    (('topic', 'pub', '/chatter', 'std_msgs/Int32', 'data: 1.5'), 'takes an integer'),
    (('topic', 'pub', '/bad topic', 'std_msgs/String'), 'not a valid topic name'),
    (('topic', 'pub', '--rate', '0', '/chatter', 'std_msgs/String'), '--rate must be'),
    (('topic', 'pub', '--times', '0', '/chatter', 'std_msgs/String'), '--times must be'),
    (('goal', '1,2,3'), 'two numbers'),
    (('goal', 'inf,1'), 'finite'),
    (('goal', '1,2', '--wait', '--timeout', '0'), '--timeout must be'),
])
def test_bad_input_is_one_line_exit_2_before_joining_the_graph(args, words, bad_input, domain_id):
    with bad_input.case(f'hnav {" ".join(args)}'):
        t0 = time.monotonic()
        out = hnav(*args, domain_id=domain_id, timeout=60)
        assert out.returncode == 2 and words in out.stderr, out.stderr
        assert out.stderr.startswith('hnav: error: ') and len(out.stderr.strip().splitlines()) == 1
        assert not out.stdout
        assert time.monotonic() - t0 < 30


@pytest.mark.parametrize('argv', [
    ['goal', '-1.5,0.5'], ['goal', '-1.5,0.5', '--wait'], ['goal', '--wait', '-1.5,0.5', '--frame', 'map'],
    ['goal', '--', '-1.5,0.5'], ['goal', '--frame=map', '-1.5,0.5', '--timeout', '5'],
])
def test_goal_takes_negative_coordinates_anywhere_on_the_line(argv):
    from harmonic_nav.cli import build_parser, join_negative_values
    args = build_parser().parse_args(join_negative_values(argv))
    assert args.xy == '-1.5,0.5' and args.frame == 'map'


# ------------------------------------------------------------------------------ publishing into a graph
def _while_listening(domain_id, cls, topic, *args, qos_depth=10):
    """Run ``hnav ARGS`` while this process subscribes to ``topic``: (completed process, messages received)."""
    got = []
    with GraphTool(domain_id=domain_id, discovery_s=0.0) as tool:
        tool.node.create_subscription(cls, topic, got.append, qos_depth)
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        proc = subprocess.Popen([*HNAV, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            tool.spin(0.05)
        tool.spin(0.3)
        stdout, stderr = proc.communicate(timeout=10)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), got


def test_pub_once_waits_for_the_subscriber_and_delivers_one_message(domain_id):
    out, got = _while_listening(domain_id, String, '/chatter', 'topic', 'pub', '--once', '/chatter',
                                'std_msgs/String', '{data: hello}')
    assert out.returncode == 0, out.stderr
    assert [m.data for m in got] == ['hello'] and 'publishing #1' in out.stdout


def test_pub_times_at_a_rate(domain_id):
    t0 = time.monotonic()
    out, got = _while_listening(domain_id, Int32, 'counter', 'topic', 'pub', '-t', '3', '-r', '10',
                                '/counter', 'std_msgs/msg/Int32', 'data: -7')
    assert out.returncode == 0, out.stderr
    assert [m.data for m in got] == [-7, -7, -7] and 'publishing #3' in out.stdout
    assert time.monotonic() - t0 < 30


def test_pub_stamp_now_stamps_every_message_when_it_goes(domain_id):
    from std_msgs.msg import Header
    out, got = _while_listening(domain_id, Header, '/stamped', 'topic', 'pub', '-t', '2', '-r', '5',
                                '/stamped', 'std_msgs/msg/Header', '{frame_id: map, stamp: now}')
    assert out.returncode == 0, out.stderr
    stamps = [m.stamp.sec + 1e-9 * m.stamp.nanosec for m in got]
    assert [m.frame_id for m in got] == ['map', 'map'] and 0.1 < stamps[1] - stamps[0] < 2.0
    assert abs(stamps[1] - time.time()) < 10


def test_pub_refuses_a_type_other_than_the_topics_and_publishes_nothing(domain_id, bad_input):
    with bad_input.case('topic pub: the topic carries another type'):
        out, got = _while_listening(domain_id, String, '/chatter', 'topic', 'pub', '--once', '/chatter',
                                    'std_msgs/msg/Int32', '{data: 1}')
        assert out.returncode == 2 and 'carries std_msgs/msg/String' in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1 and got == []


def test_pub_once_without_a_subscriber_is_a_bounded_error(domain_id):
    t0 = time.monotonic()
    out = hnav('topic', 'pub', '--once', '--max-wait-time', '1', '/nobody', 'std_msgs/String', domain_id=domain_id,
               timeout=60)
    assert out.returncode == 1 and 'nothing subscribes to /nobody' in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and time.monotonic() - t0 < 20


def test_goal_without_a_running_graph_is_a_bounded_error(domain_id):
    t0 = time.monotonic()
    out = hnav('goal', '-1.5,0.5', '--wait', '--max-wait-time', '1', domain_id=domain_id, timeout=60)
    assert out.returncode == 1 and 'nothing subscribes to /goal_pose' in out.stderr and 'hnav up' in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and time.monotonic() - t0 < 20


# ------------------------------------------------------------------------------ hnav goal against hnav up
@pytest.fixture(scope='module')
def graph():
    """`hnav up` on a Nav2 map whose origin is negative (pillar_room), policy idle, in its own process."""
    domain = 190 + os.getpid() % 30
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([*HNAV, 'up', '--map', PILLAR_ROOM, '--goal', '8.5,1.5', '--duration', '180'],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while 'graph up' not in (line := proc.stderr.readline()):
        assert proc.poll() is None and time.monotonic() < deadline, f'hnav up did not come up: {line}'
    yield domain
    proc.terminate()
    proc.wait(timeout=30)


def _active_goal(domain):
    """The field node's goal: its latched /harmonic/goal (hnav_ros.qos.ACTIVE_GOAL)."""
    from hnav_ros import qos
    got = []
    with GraphTool(domain_id=domain, discovery_s=0.0) as tool:
        tool.node.create_subscription(PoseStamped, qos.ACTIVE_GOAL, got.append, qos.LATCHED)
        assert tool.spin(20, until=lambda: bool(got)), 'no /harmonic/goal within 20 s'
    return got[-1].pose.position.x, got[-1].pose.position.y


def test_goal_wait_moves_the_fields_goal_negative_coordinates_too(graph):
    assert _active_goal(graph) == (8.5, 1.5)
    out = hnav('goal', '-8.5,-4.5', '--wait', '--json', domain_id=graph, timeout=90)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result['goal'] == [-8.5, -4.5] and result['topic'] == '/goal_pose' and 0 < result['seconds'] < 60
    assert _active_goal(graph) == (-8.5, -4.5)
    out = hnav('goal', '8.5,1.5', domain_id=graph, timeout=60)          # without --wait: sent, not waited for
    assert out.returncode == 0 and 'sent on /goal_pose' in out.stdout, out.stderr
    deadline = time.monotonic() + 20
    while _active_goal(graph) != (8.5, 1.5):
        assert time.monotonic() < deadline, 'the field node never took the goal sent without --wait'


def test_goal_the_field_node_rejects_is_a_one_line_error(graph, bad_input):
    with bad_input.case('hnav goal off the map'):
        out = hnav('goal', '50,50', '--wait', domain_id=graph, timeout=60)
        assert out.returncode == 2 and 'rejected' in out.stderr and 'outside the map' in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1
    with bad_input.case('hnav goal in another frame'):
        out = hnav('goal', '-8.5,-4.5', '--frame', 'odom', '--wait', domain_id=graph, timeout=60)
        assert out.returncode == 2 and "frame 'odom'" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert _active_goal(graph) in ((8.5, 1.5), (-8.5, -4.5))          # kept: whatever it was before


def test_topic_pub_reaches_the_field_node(graph):
    out = hnav('topic', 'pub', '--once', '/goal_pose', 'geometry_msgs/msg/PoseStamped',
               '{header: {frame_id: map}, pose: {position: {x: -8.5, y: 4.5}, orientation: {w: 1.0}}}',
               domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    deadline = time.monotonic() + 20
    while _active_goal(graph) != (-8.5, 4.5):
        assert time.monotonic() < deadline, 'the field node never took the goal from hnav topic pub'
