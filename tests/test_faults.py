"""Faults: killed and restarted nodes, lost messages. Nothing learned is lost, no trial counts twice.

Each learning run here must end with exactly the records of an uninterrupted headless run of the same
seed: a fault may cost time (a trial redone), never a change in what is learned.
"""
import os
import signal
import time

import numpy as np
import pytest
import torch
from harmonic_nav.envs import load_environment
from harmonic_nav.runner import start_graph
from harmonic_nav.training import train
from mixing_policy.session import SessionConfig

pytestmark = pytest.mark.ros
TRIALS, EVAL_EVERY, SEED = 8, 4, 5


def learn_args(ckpt):
    return ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:trials:={TRIALS}',
            '-p', f'mixing_policy:eval_every:={EVAL_EVERY}', '-p', f'mixing_policy:seed:={SEED}',
            '-p', f'mixing_policy:checkpoint:={ckpt}', '-p', 'mixing_policy:stall_timeout:=2.0']


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    """The records of an uninterrupted headless run of the same seed."""
    out = tmp_path_factory.mktemp('ref')
    train(load_environment('two_room'), out, SessionConfig(trials=TRIALS, eval_every=EVAL_EVERY, seed=SEED),
          headless=True, quiet=True, k_map=False)
    return torch.load(out / 'checkpoint.pt', weights_only=False)['records']


def learned(graph, n):
    return sum(t.get('kind') == 'learn' for t in graph.collector.trials) >= n


def finish(graph, timeout=300):
    col = graph.collector
    assert graph.spin_until(lambda: col.done or bool(col.failed), timeout), f'{len(col.trials)} trials reported'
    assert not col.failed, col.failed


def check_nothing_lost(ckpt, graph, reference):
    records = torch.load(ckpt, weights_only=False)['records']
    assert [r['index'] for r in records if r['kind'] == 'learn'] == list(range(TRIALS))
    assert records == reference, 'the fault changed what was learned'
    reported = [int(t['index']) for t in graph.collector.trials]
    assert len(reported) == len(set(reported)), 'a trial was reported twice'


@pytest.mark.parametrize('victim', ['mixing_policy', 'robot_sim', 'harmonic_field'])
def test_a_killed_node_is_restarted_and_learning_goes_on_unchanged(victim, tmp_path, domain_id, reference,
                                                                    segments_of_the_killed):
    """SIGKILL one node process mid-learning: the runner restarts it, the run ends as if nothing happened."""
    ckpt = tmp_path / 'checkpoint.pt'
    graph = start_graph(load_environment('two_room'), learn_args(ckpt), processes=True, domain_id=domain_id)
    try:
        assert graph.spin_until(lambda: learned(graph, 2), 300)
        i = [name for name, _ in graph.commands].index(victim)
        os.kill(graph.procs[i].pid, signal.SIGKILL)
        graph.procs[i].wait()
        finish(graph)
        assert graph.restarts == {victim: 1}
    finally:
        graph.shutdown()
    check_nothing_lost(ckpt, graph, reference)


def test_lost_odometry_and_commands_never_deadlock_the_lockstep_loop(tmp_path, domain_id, reference):
    """Drop /odom and /cmd_accel messages at the publisher: the resend rule heals every loss, same records."""
    ckpt = tmp_path / 'checkpoint.pt'
    graph = start_graph(load_environment('two_room'), learn_args(ckpt) +
                        ['-p', 'robot_sim:odom_resend_timeout:=0.2'], domain_id=domain_id)
    sim = next(n for n in graph.nodes if n.get_name() == 'robot_sim')
    policy = next(n for n in graph.nodes if n.get_name() == 'mixing_policy')
    dropped = {'odom': 0, 'cmd': 0}

    def lossy(pub, key, every):
        real = pub.publish
        count = [0]

        def publish(msg):
            count[0] += 1
            if count[0] % every == 0 and dropped[key] < 12:
                dropped[key] += 1
                return
            real(msg)
        pub.publish = publish
    lossy(sim.odom_pub, 'odom', 97)
    lossy(policy.cmd_pub, 'cmd', 89)
    try:
        finish(graph)
    finally:
        graph.shutdown()
    assert dropped == {'odom': 12, 'cmd': 12}
    assert sim.stats['odom_resends'] >= 24
    check_nothing_lost(ckpt, graph, reference)


def test_watchdog_brakes_within_two_control_periods_when_the_policy_dies(domain_id, segments_of_the_killed):
    """Realtime mode: SIGKILL the policy while the robot drives; the sim brakes and stops on its own."""
    import rclpy
    from geometry_msgs.msg import AccelStamped, PoseWithCovarianceStamped
    from hnav_ros import qos
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    env = load_environment('two_room')
    dt, a_max = 0.1, float(env.params['robot_sim']['a_max'])
    graph = start_graph(env, ['-p', 'robot_sim:clock_mode:=realtime', '-p', 'mixing_policy:mode:=idle',
                              '-p', 'mixing_policy:k:=0.0'], processes=True, domain_id=domain_id, supervise=False)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('watchdog_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    odom = []
    node.create_subscription(Odometry, qos.ODOM, lambda m: odom.append(
        (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.twist.twist.linear.x, m.twist.twist.linear.y,
         time.monotonic())), qos.RELIABLE)
    cmds = []
    node.create_subscription(AccelStamped, qos.CMD_ACCEL, lambda m: cmds.append(
        m.header.stamp.sec + m.header.stamp.nanosec * 1e-9), qos.RELIABLE)
    pose = node.create_publisher(PoseWithCovarianceStamped, qos.INITIAL_POSE, qos.RELIABLE)

    def spin(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            ex.spin_once(timeout_sec=0.02)
        return until()
    try:
        assert spin(60, lambda: pose.get_subscription_count() > 0 and node.count_publishers(qos.ODOM) > 0 and
                    node.count_publishers(qos.CMD_ACCEL) > 0), 'the graph did not come up'
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'map'
        msg.pose.pose.position.x, msg.pose.pose.position.y = env.starts[0]
        msg.pose.pose.orientation.w = 1.0
        for _ in range(10):                                # volatile: re-send until the trial runs
            pose.publish(msg)
            if spin(3.0, lambda: len(odom) > 0):
                break
        assert odom, 'the sim never started the trial'
        spin(2.5)                                          # the policy drives: the robot picks up speed
        policy = graph.procs[[n for n, _ in graph.commands].index('mixing_policy')]
        os.kill(policy.pid, signal.SIGKILL)
        killed = len(odom)
        spin(4.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        graph.supervise = False
        graph.procs = [p for p in graph.procs if p.poll() is None]
        graph.managed = [n for n in graph.managed if n != 'mixing_policy']
        graph.shutdown()
    assert killed > 10, 'the robot did not drive before the kill'
    t = np.array([o[0] for o in odom])
    v = np.array([[o[1], o[2]] for o in odom])
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed[killed - 1] > 0.2, 'the robot was not moving when the policy died'
    acc = np.diff(v, axis=0) / dt                          # acc[j]: the step from odom j to odom j + 1
    t_cmd = max(cmds)                                       # the stamp of the /odom the last command answered
    # braking steps after the kill: the acceleration opposes the velocity with the watchdog's magnitude
    brake = [j for j in range(len(acc)) if t[j] > t_cmd and speed[j] > 0 and np.dot(acc[j], v[j]) < 0 and
             abs(np.linalg.norm(acc[j]) - min(a_max, speed[j] / dt)) < 1e-6 * a_max]
    assert brake, 'the sim never braked'
    first = brake[0]
    # the step from t_cmd applies the last command; the sim holds it for at most watchdog_timeout (0.15 s)
    # and brakes from then on: the first braking step starts within 2 control periods of t_cmd
    periods = (t[first] - t_cmd) / dt
    assert periods <= 2 + 1e-6, f'braking began {periods:.2f} control periods after the last command'
    assert speed[-1] == 0.0, f'the robot did not stop ({speed[-1]} m/s)'
    stop = int(np.argmax(speed == 0.0))
    assert stop <= first + int(np.ceil(speed[first] / (a_max * dt))) + 1, 'braking was not at a_max'
    assert all(np.dot(acc[j], v[j]) <= 0 for j in range(first, stop)), 'the robot sped up after braking began'
