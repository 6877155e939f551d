"""Integration tests that spin the three nodes in one process over real DDS (own context and domain)."""
import numpy as np
import pytest
from hnav_ros import qos
from harmonic_nav.envs import load_environment
from harmonic_nav.headless import build_world, evaluate, run_episode
from harmonic_nav.runner import run_eval, start_graph
from mixing_policy.agent import FixedMixAgent
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('env_name', ['two_room', 'horseshoe'])
@pytest.mark.parametrize('policy,k', [('dirichlet', 0.0), ('neumann', 1.0)])
def test_pure_controller_reaches_goal_from_every_star_via_ros(env_name, policy, k, domain_id):
    env = load_environment(env_name)
    results = run_eval(env, k, domain_id=domain_id)
    assert len(results) == len(env.starts) >= 4
    outcomes = [r['outcome'] for r in results]
    assert outcomes == ['goal'] * len(env.starts), f'{policy} in {env_name}: {results}'
    assert [tuple(r['start']) for r in results] == env.starts


@pytest.mark.parametrize('env_name', ['two_room', 'horseshoe'])
@pytest.mark.parametrize('policy,k', [('dirichlet', 0.0), ('neumann', 1.0)])
def test_pure_controller_reaches_goal_from_every_star_headless(env_name, policy, k):
    env = load_environment(env_name)
    results = evaluate(build_world(env), k)
    assert [r.outcome for r in results] == ['goal'] * len(env.starts), f'{policy} in {env_name}: {results}'


class Recorder:
    """Collects /odom positions and episode events of one graph."""

    def __init__(self, node):
        self.odom, self.events = [], []
        node.create_subscription(Odometry, qos.ODOM, self.on_odom, qos.RELIABLE)
        node.create_subscription(DiagnosticStatus, qos.EPISODE_EVENT, self.on_event, qos.EVENTS)

    def on_odom(self, msg):
        self.odom.append((msg.pose.pose.position.x, msg.pose.pose.position.y,
                          msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec))

    def on_event(self, msg):
        v = {kv.key: kv.value for kv in msg.values}
        self.events.append((msg.message, float(v['x']), float(v['y']), int(v['steps'])))


@pytest.mark.parametrize('env_name,k', [('two_room', 0.0), ('horseshoe', 1.0), ('two_room', 0.5)])
def test_lockstep_ros_trajectory_equals_headless(env_name, k, domain_id):
    env = load_environment(env_name)
    start = env.starts[0]
    graph = start_graph(env, ['-p', f'mixing_policy:k:={k!r}', '-p', 'mixing_policy:mode:=eval',
                              '-p', f'mixing_policy:starts:=[{start[0]!r}, {start[1]!r}]'],
                        domain_id=domain_id)
    rec = Recorder(graph.collector)
    try:
        assert graph.spin_until(lambda: graph.collector.done, 60.0), 'the ROS run did not finish'
        graph.spin_until(lambda: len(rec.events) >= 2, 2.0)
    finally:
        graph.shutdown()
    world = build_world(env)
    headless = run_episode(world.sim(), FixedMixAgent(world.controller(), k), start, record=True)
    kinds = [e[0] for e in rec.events]
    assert kinds == ['reset', headless.outcome], kinds
    ros_traj = np.array([(x, y) for x, y, _ in rec.odom] + [rec.events[-1][1:3]])
    assert rec.events[-1][3] == headless.steps
    assert ros_traj.shape == (headless.steps + 1, 2)
    np.testing.assert_allclose(ros_traj, np.array(headless.trajectory), rtol=0, atol=1e-9)
    stamps = [s for _, _, s in rec.odom]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), 'sim time must be strictly monotone'


def test_nodes_in_separate_processes(domain_id):
    env = load_environment('horseshoe')
    results = run_eval(env, 0.0, processes=True, domain_id=domain_id, timeout=120)
    assert [r['outcome'] for r in results] == ['goal'] * len(env.starts)


def test_a_second_graph_with_the_same_node_names_is_refused_and_leaves_the_first_alone(domain_id):
    """Two participants on one domain, each with a /harmonic_field (a graph, and one started beside it):
    listed twice once discovery has met them, and the refusal drops the lifecycle calls of the way down."""
    import time
    import types

    import rclpy
    from rclpy.context import Context

    from harmonic_nav.errors import RunnerError
    from harmonic_nav.runner import _refuse_beside_another, listed_twice
    contexts, nodes = [], []
    try:
        for _ in range(2):
            ctx = Context()
            rclpy.init(context=ctx, domain_id=domain_id)
            contexts.append(ctx)
            nodes.append(rclpy.create_node('harmonic_field', context=ctx))
        nodes.append(rclpy.create_node('robot_sim', context=contexts[1]))
        managed = ['harmonic_field', 'robot_sim', 'mixing_policy']
        deadline = time.monotonic() + 20
        while listed_twice(nodes[1], managed) != ['harmonic_field'] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert listed_twice(nodes[1], managed) == ['harmonic_field']
        graph = types.SimpleNamespace(collector=nodes[1], managed=list(managed), context=contexts[1])
        with pytest.raises(RunnerError, match=rf'another graph runs on ROS domain {domain_id} \(it lists '
                                              r'/harmonic_field twice\)'):
            _refuse_beside_another(graph)
        assert graph.managed == []                   # Graph.shutdown sends no transition then
        alone = types.SimpleNamespace(collector=nodes[1], managed=['robot_sim'], context=contexts[1])
        _refuse_beside_another(alone)                # one /robot_sim: nothing to refuse
        assert alone.managed == ['robot_sim']
    finally:
        for n in nodes:
            n.destroy_node()
        for ctx in contexts:
            rclpy.try_shutdown(context=ctx)


# the running graph's nodes answer the refused graph's lifecycle requests when they next spin, after its
# clients are gone: rclpy warns that the response found no one
@pytest.mark.filterwarnings('ignore:failed to send response:RuntimeWarning')
def test_a_graph_started_beside_a_running_one_is_refused_and_the_running_one_stays_active(domain_id, monkeypatch):
    """start_graph on a domain where a graph with the same node names runs: a RunnerError once its nodes
    are up, and no lifecycle request on its way down (a deactivate would reach the running graph's nodes
    too, and they would take it when they next spin). start_graph does not wait for discovery; this test
    does, by wrapping listed_twice, so that the refusal is certain here."""
    import time

    from harmonic_nav import runner
    from harmonic_nav.errors import RunnerError
    idle = ['-p', 'mixing_policy:mode:=idle']
    env = load_environment('two_room')
    running = start_graph(env, idle, domain_id=domain_id)
    try:
        real = runner.listed_twice

        def after_discovery(collector, names):
            deadline = time.monotonic() + 20
            while not real(collector, names) and time.monotonic() < deadline:
                time.sleep(0.05)
            return real(collector, names)
        monkeypatch.setattr(runner, 'listed_twice', after_discovery)
        with pytest.raises(RunnerError, match=rf'another graph runs on ROS domain {domain_id} \(it lists '
                                              r'/harmonic_field, /robot_sim, /mixing_policy twice\)'):
            start_graph(env, idle, domain_id=domain_id)
        monkeypatch.undo()
        assert {name: running.state(name) for name in running.managed} == \
            {name: 'active' for name in running.managed}
    finally:
        running.shutdown()
