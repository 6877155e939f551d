"""hnav topic / node / param against a graph started in another process (issue 6)."""
import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from conftest import HNAV, hnav
from harmonic_nav.graph_tools import ToolError, message_class, to_yaml

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def graph():
    """`hnav up` in its own process: the sim on its wall clock, the policy driving the stars."""
    domain = 150 + os.getpid() % 40
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([*HNAV, 'up', '--env', 'two_room', '--realtime',
                             '--mode', 'eval', '--duration', '240'], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while 'graph up' not in (line := proc.stderr.readline()):
        assert proc.poll() is None and time.monotonic() < deadline, 'hnav up did not come up'
    yield domain
    proc.terminate()
    proc.wait(timeout=30)


def test_topic_list_shows_every_topic_with_its_type(graph):
    out = hnav('topic', 'list', '-t', domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = set(out.stdout.splitlines())
    for want in ('/odom [nav_msgs/msg/Odometry]', '/map [nav_msgs/msg/OccupancyGrid]',
                 '/cmd_accel [geometry_msgs/msg/AccelStamped]', '/harmonic/dirichlet/gradient [std_msgs/msg/Float32MultiArray]',
                 '/mixing/trace [std_msgs/msg/Float64MultiArray]', '/sim/episode_event [diagnostic_msgs/msg/DiagnosticStatus]'):
        assert want in lines


def test_node_list(graph):
    out = hnav('node', 'list', domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    assert {'/harmonic_field', '/robot_sim', '/mixing_policy'} <= set(out.stdout.split())


def test_topic_info_verbose_names_endpoints_and_qos(graph):
    out = hnav('topic', 'info', '/map', '-v', domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    assert 'Type: nav_msgs/msg/OccupancyGrid' in out.stdout and 'Publisher count: 1' in out.stdout
    assert 'Node name: harmonic_field' in out.stdout and 'Durability: TRANSIENT_LOCAL' in out.stdout


def test_topic_echo_once_is_yaml_with_abbreviated_arrays(graph):
    out = hnav('topic', 'echo', '/odom', '--once', '--timeout', '20', domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    doc = yaml.safe_load(out.stdout.split('---')[0])
    assert doc['header']['frame_id'] == 'map' and isinstance(doc['pose']['pose']['position']['x'], float)
    assert '# 36 values' in out.stdout                     # the covariance, abbreviated
    latched = hnav('topic', 'echo', '/map', '--once', '--field', 'info', '--timeout', '20', domain_id=graph, timeout=60)
    info = yaml.safe_load(latched.stdout.split('---')[0])
    assert (info['width'], info['height']) == (128, 64)


def test_topic_hz_of_the_realtime_odometry(graph):
    out = hnav('topic', 'hz', '/odom', '--duration', '3', domain_id=graph, timeout=60)
    assert out.returncode == 0, out.stderr
    rates = [float(line.split(':')[1]) for line in out.stdout.splitlines() if line.startswith('average rate')]
    assert rates and rates[-1] == pytest.approx(10.0, rel=0.15)   # dt = 0.1 s, real-time factor 1


def test_param_get_set_and_a_refused_value(graph):
    out = hnav('param', 'get', '/mixing_policy', 'v_max', domain_id=graph, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == 'Double value is: 0.0', out.stderr
    out = hnav('param', 'set', 'mixing_policy', 'k', '0.25', domain_id=graph, timeout=60)
    assert out.returncode == 0 and 'successful' in out.stdout, out.stderr
    assert hnav('param', 'get', 'mixing_policy', 'k', domain_id=graph, timeout=60).stdout.strip() == 'Double value is: 0.25'
    out = hnav('param', 'set', 'mixing_policy', 'k', '7', domain_id=graph, timeout=60)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and 'refused' in out.stderr
    assert hnav('param', 'get', 'mixing_policy', 'k', domain_id=graph, timeout=60).stdout.strip() == 'Double value is: 0.25'


def test_param_set_reads_numbers_as_a_person_writes_them_and_names_a_wrong_type(graph):
    """YAML 1.1 reads 1e-2 (no dot) as a string; a double parameter takes it as the number. A value of the
    wrong type is refused with the types named, not rclpy's enum numbers."""
    out = hnav('param', 'set', 'mixing_policy', 'k', '1e-2', domain_id=graph, timeout=60)
    assert out.returncode == 0 and 'successful' in out.stdout, out.stderr
    assert hnav('param', 'get', 'mixing_policy', 'k', domain_id=graph, timeout=60).stdout.strip() == 'Double value is: 0.01'
    for name, value, said in (('k', 'abc', 'it takes a double, got a string'),
                              ('governor', '3', 'it takes a string, got an integer'),
                              ('k', 'nan', 'out of range')):
        out = hnav('param', 'set', 'mixing_policy', name, value, domain_id=graph, timeout=60)
        assert out.returncode == 2 and said in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    hnav('param', 'set', 'mixing_policy', 'k', '0.25', domain_id=graph, timeout=60)    # as the test above left it


@pytest.mark.parametrize('args, words', [
    (('topic', 'echo', '/no_such_topic', '--once'), 'does not exist'),
    (('topic', 'info', '/no_such_topic'), 'does not exist'),
    (('topic', 'echo', '/odom', '--field', 'pose.nope'), 'no field'),
    (('param', 'get', '/no_such_node', 'x'), 'not in the graph'),
    (('param', 'get', '/mixing_policy', 'no_such_param'), 'no parameter'),
])
def test_bad_questions_are_one_line_errors(graph, args, words):
    out = hnav(*args, domain_id=graph, timeout=60)
    assert out.returncode == 2 and words in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_a_type_the_wheels_do_not_ship_is_refused():
    with pytest.raises(ToolError, match='not installed'):
        message_class('tf2_msgs/msg/TFMessage')
    with pytest.raises(ToolError, match='not a message type'):
        message_class('nav_msgs/Odometry')


def test_yaml_of_nested_sequences():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    msg = DiagnosticArray(status=[DiagnosticStatus(name='a', values=[KeyValue(key='k', value='v: 1')])])
    doc = yaml.safe_load(to_yaml(msg))
    assert doc['status'][0]['name'] == 'a' and doc['status'][0]['values'][0] == {'key': 'k', 'value': 'v: 1'}
