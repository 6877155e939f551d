"""MCAP recording of every topic (hnav run --record) and replay (issue 6)."""
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import hnav
from harmonic_nav.mcap_bag import BagError, message_definition, read_bag, replay


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp('mcap')
    domain = 200 + os.getpid() % 20
    out = hnav('run', '--env', 'two_room', '--trials', '4', '--eval-every', '2', '--out', str(d / 'run'), '--quiet',
               '--rerun', 'off', '--no-figures', '--record', str(d / 'run.mcap'), '--json', domain_id=domain)
    assert out.returncode == 0, out.stderr
    return d / 'run.mcap', json.loads(out.stdout)


@pytest.mark.ros
def test_every_topic_is_recorded_and_the_counts_add_up(bag):
    path, res = bag
    summary, messages = read_bag(path)
    c = summary['counts']
    for latched in ('/map', '/harmonic/dirichlet/gradient', '/harmonic/neumann/gradient',
                    '/harmonic/dirichlet/potential', '/harmonic/neumann/potential', '/harmonic/clearance',
                    '/harmonic/goal'):
        assert c[latched] == 1, latched
    trials = 2 * len(res['stars']) + len(res['curve']) * len(res['stars']) + res['trials']
    assert c['/sim/set_state'] >= trials and c['/sim/episode_event'] == 2 * trials    # reset + its end
    from mcap_ros2.decoder import DecoderFactory
    decoders, trace_rows, steps = DecoderFactory(), 0, 0
    from mcap.reader import make_reader
    with open(path, 'rb') as fh:
        for schema, channel, message, decoded in make_reader(fh, decoder_factories=[decoders]).iter_decoded_messages(
                topics=['/mixing/trace', '/sim/episode_event', '/map']):
            if channel.topic == '/mixing/trace':
                trace_rows += decoded.layout.dim[0].size
            elif channel.topic == '/sim/episode_event':
                if decoded.message != 'reset':
                    steps += int({kv.key: kv.value for kv in decoded.values}['steps'])
            else:
                assert (decoded.info.width, decoded.info.height) == (128, 64)
    assert trace_rows == steps == c["/cmd_accel"] == c["/odom"], (trace_rows, steps, c["/cmd_accel"], c["/odom"])   # one command per odometry, nothing lost


@pytest.mark.ros
def test_two_robots_namespaced_topics_are_recorded_every_step(tmp_path, domain_id):
    """With --robots 2 the bag finds /robot_0/... and /robot_1/... and holds every robot's every step
    (the loop starts once it has matched each robot's /odom and /cmd_accel writer)."""
    import collections

    import torch
    out = hnav('run', '--env', 'two_room', '--robots', '2', '--trials', '4', '--eval-every', '4', '--out',
               str(tmp_path / 'run'), '--quiet', '--rerun', 'off', '--no-figures', '--record',
               str(tmp_path / 'run.mcap'), domain_id=domain_id)
    assert out.returncode == 0, out.stderr
    steps = collections.Counter()
    for r in torch.load(tmp_path / 'run' / 'checkpoint.pt', weights_only=False)['records']:
        steps[r['robot']] += r['steps']
    c = read_bag(tmp_path / 'run.mcap')[0]['counts']
    for robot in (0, 1):
        assert c[f'/robot_{robot}/odom'] == c[f'/robot_{robot}/cmd_accel'] == steps[robot] > 0, (robot, c, steps)


@pytest.mark.ros
def test_rerun_reads_the_file(bag):
    path, _ = bag
    summary, _ = read_bag(path)
    out = subprocess.run([str(Path(sys.executable).with_name('rerun')), 'mcap', 'info', str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    text = out.stdout + out.stderr
    assert 'ros2' in text and str(summary['messages']) in text


@pytest.mark.ros
def test_replay_republishes_every_message(bag, domain_id):
    """Replay into a domain of its own; a listener counts the reliable, deep-queued topics."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from hnav_ros import qos
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    path, _ = bag
    summary, _ = read_bag(path)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('listener', context=ctx)
    got = []
    node.create_subscription(DiagnosticStatus, qos.EPISODE_EVENT, got.append, qos.EVENTS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    result = {}
    t = threading.Thread(target=lambda: result.update(replay(path, rate=0, domain_id=domain_id,
                                                             topics=[qos.EPISODE_EVENT, qos.MAP])))
    try:
        # the listener is up before replay starts: a participant of its own, as replay's is, sees its subscription
        probe_ctx = Context()
        rclpy.init(context=probe_ctx, domain_id=domain_id)
        probe = rclpy.create_node('probe', context=probe_ctx)
        try:
            end = time.monotonic() + 30
            while probe.count_subscribers(qos.EPISODE_EVENT) == 0:
                ex.spin_once(timeout_sec=0.05)
                assert time.monotonic() < end, 'the listener never showed up in the ROS graph'
        finally:
            probe.destroy_node()
            rclpy.try_shutdown(context=probe_ctx)
        t.start()
        end = time.monotonic() + 60
        while t.is_alive() or len(got) < summary['counts'][qos.EPISODE_EVENT]:
            ex.spin_once(timeout_sec=0.05)
            assert time.monotonic() < end, (f'replay still running or {len(got)} of '
                                            f"{summary['counts'][qos.EPISODE_EVENT]} episode events heard after 60 s")
        t.join(timeout=10)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert result[qos.EPISODE_EVENT] == summary['counts'][qos.EPISODE_EVENT]
    assert len(got) == summary['counts'][qos.EPISODE_EVENT]
    assert [m.message for m in got][:2] == ['reset', got[1].message] and got[0].message == 'reset'


@pytest.mark.ros
def test_a_corrupt_or_missing_mcap_is_one_line(tmp_path, bag):
    path, _ = bag
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    (tmp_path / 'text.mcap').write_text('not an mcap file')
    for f in (cut, tmp_path / 'text.mcap', tmp_path / 'missing.mcap'):
        out = hnav('replay', str(f))
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
        with pytest.raises(BagError):
            read_bag(f)


@pytest.mark.ros
def test_replay_of_some_topics_counts_those_and_refuses_one_it_lacks(bag, domain_id):
    path, _ = bag
    summary, _ = read_bag(path)
    out = hnav('replay', str(path), '--rate', '0', '--topics', '/clock,/sim/episode_event', domain_id=domain_id)
    assert out.returncode == 0, out.stderr
    n = summary['counts']['/clock'] + summary['counts']['/sim/episode_event']
    assert f'replaying {n} messages on 2 topics' in out.stderr, out.stderr
    assert json.loads(out.stdout)['sent'] == {t: summary['counts'][t] for t in ('/clock', '/sim/episode_event')}
    out = hnav('replay', str(path), '--topics', '/clock,/odm', domain_id=domain_id)
    assert out.returncode == 2 and out.stderr.strip().splitlines() == [
        f'hnav: error: {path} has no topic /odm (hnav replay --info lists its topics)'], out.stderr


@pytest.mark.ros  # the .msg files ship in the ros-* wheels
def test_schema_text_has_every_dependency_once():
    text = message_definition('nav_msgs/msg/Odometry')
    deps = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert len(deps) == len(set(deps))
    assert {'std_msgs/Header', 'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point',
            'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
            'geometry_msgs/Vector3', 'builtin_interfaces/Time'} == set(deps)
    with pytest.raises(BagError, match='no .msg definition'):
        message_definition('tf2_msgs/msg/TFMessage')


def test_record_refuses_an_unwritable_file_before_running(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    out = hnav('run', '--env', 'two_room', '--trials', '2', '--record', str(blocker / 'run.mcap'), '--quiet')
    assert out.returncode == 2 and 'cannot write' in out.stderr and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.ros
def test_a_stopped_bag_first_records_what_has_arrived(tmp_path, domain_id):
    """SIGINT right after a burst the bag cannot keep up with: it goes on taking what has arrived before it
    closes the file (the lockstep loop outruns it; the run ends with messages still queued for it)."""
    import signal

    import rclpy
    from hnav_ros import qos
    from hnav_ros.wire import OdometryWire
    from harmonic_nav.runner import graph_environment, stop_process
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    path = tmp_path / 'burst.mcap'
    proc = subprocess.Popen([sys.executable, '-m', 'harmonic_nav.mcap_bag', '--ros-args', '-p', f'hnav_bag:path:={path}'],
                            env=graph_environment(domain_id), stdout=subprocess.DEVNULL)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('burst', context=ctx)
    n = 800                                  # within the bag's reader history (1000): DDS itself drops none
    try:
        pub = node.create_publisher(Odometry, qos.ODOM, qos.STREAM)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline and proc.poll() is None, 'the bag did not subscribe to /odom'
            time.sleep(0.05)
        time.sleep(0.5)                      # discovery both ways: the bag's reader matched this writer
        wire = OdometryWire('map', 'base_link')
        for i in range(n):
            pub.publish(wire.encode(i, float(i), 0.0, 0.0, 0.0))
        stop_process(proc, timeout=30, sig=signal.SIGINT)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0
    summary, messages = read_bag(path)
    assert summary['counts'].get(qos.ODOM) == n
    xs = [OdometryWire.decode(data)[2][0] for topic, _, _, data, _ in messages if topic == qos.ODOM]
    assert xs == [float(i) for i in range(n)]
