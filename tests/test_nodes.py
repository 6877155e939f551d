"""Node-level behaviour: parameters, message conversions, rejections. Own context and domain per test."""
import math

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import AccelStamped, PoseStamped
from hnav_ros import qos
from hnav_ros.conversions import grid_to_msg, map_to_msg, msg_to_grid, msg_to_occupancy
from hnav_ros.ros_params import ParameterError
from harmonic_field.field_node import FieldNode
from harmonic_field.maps import OccupancyMap
from harmonic_nav.envs import load_environment
from harmonic_nav.runner import start_graph
from mixing_policy.policy_node import PolicyNode
from robot_sim.sim_node import SimNode
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import Float32MultiArray

pytestmark = pytest.mark.ros


def test_grid_round_trip_is_exact():
    g = np.random.default_rng(0).normal(size=(7, 9, 2)).astype(np.float32)
    msg = grid_to_msg(g)
    assert [d.label for d in msg.layout.dim] == ['rows', 'cols', 'xy']
    assert [d.stride for d in msg.layout.dim] == [7 * 9 * 2, 9 * 2, 2]
    np.testing.assert_array_equal(msg_to_grid(msg), g)
    bad = Float32MultiArray(data=[1.0, 2.0])
    with pytest.raises(ValueError):
        msg_to_grid(bad)


def test_map_round_trip():
    data = np.array([[0, 100, -1], [0, 0, 100]], np.int8)
    omap = OccupancyMap(data=data, resolution=0.05, origin=(-1.5, 2.0))
    back = OccupancyMap(*msg_to_occupancy(map_to_msg(omap)))
    np.testing.assert_array_equal(back.data, data)
    assert back.resolution == pytest.approx(0.05) and back.origin == (-1.5, 2.0)


@pytest.fixture
def context(domain_id):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate, timeout=10.0):
    import time
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_a_parameter_read_at_start_up_is_refused_at_runtime_and_k_applies_live(context):
    """Set requests used to report success for parameters nothing reads after start-up (v_max, a_max, ...):
    a silent no-op. They are refused saying so; k, the fixed policy's mix, changes the running agent."""
    node = PolicyNode(context=context, parameter_overrides=[Parameter('mode', value='idle')])
    try:
        result = node.set_parameters([Parameter('v_max', value=3.0)])[0]
        assert not result.successful and 'v_max is read when mixing_policy starts' in result.reason, result.reason
        assert 'only k can change' in result.reason and node.get_parameter('v_max').value == 0.0
        assert node.set_parameters([Parameter('v_max', value=0.0)])[0].successful     # the same value: nothing to do
        assert node.set_parameters([Parameter('k', value=0.7)])[0].successful
        assert node.p['k'] == 0.7
        from mixing_policy.agent import FixedMixAgent
        node.idle_agent = FixedMixAgent(controller=None, k=0.7)           # as configure builds it with the grids
        assert node.set_parameters([Parameter('k', value=0.2)])[0].successful
        assert node.idle_agent.k == 0.2 and node.p['k'] == 0.2
    finally:
        node.destroy_node()
    sim = SimNode(context=context)
    try:
        result = sim.set_parameters([Parameter('a_max', value=0.5)])[0]
        assert not result.successful and 'a_max is read when robot_sim starts' in result.reason
        assert 'only' not in result.reason and sim.get_parameter('a_max').value == 1.0
    finally:
        sim.destroy_node()


def test_out_of_range_parameter_is_refused_at_start_and_at_runtime(context):
    with pytest.raises(ParameterError, match='k'):
        PolicyNode(context=context, parameter_overrides=[Parameter('k', value=1.5)])
    with pytest.raises(ParameterError, match='governor'):
        PolicyNode(context=context, parameter_overrides=[Parameter('governor', value='sometimes')])
    node = PolicyNode(context=context)
    try:
        result = node.set_parameters([Parameter('k', value=-0.5)])[0]
        assert not result.successful and result.reason
        result = node.set_parameters([Parameter('governor', value='nope')])[0]
        assert not result.successful and 'governor' in result.reason
        assert node.set_parameters([Parameter('k', value=0.25)])[0].successful
    finally:
        node.destroy_node()


def test_field_node_rejects_bad_goal_and_keeps_current(context):
    env = load_environment('two_room')
    node = FieldNode(context=context, parameter_overrides=[
        Parameter('map_yaml', value=str(env.map_yaml)), Parameter('goal', value=list(env.goal))])
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    try:
        before = node.fields
        for x, y in ((0.0, 0.0), (1e3, 3.0), (12.0, 4.0)):   # border wall, off the map, dividing wall
            msg = PoseStamped()
            msg.pose.position.x, msg.pose.position.y = x, y
            node.goal_callback(msg)
            assert node.fields is before
        msg = PoseStamped()
        msg.pose.position.x, msg.pose.position.y = 18.0, 6.0
        node.goal_callback(msg)
        assert node.fields is not before and node.fields.goal_xy == (18.0, 6.0)
    finally:
        ex.shutdown()
        node.destroy_node()


@pytest.mark.parametrize('budget_gb,side_by_side', [(None, True), (0.0, False)])
def test_field_node_solves_side_by_side_within_its_memory_budget(context, budget_gb, side_by_side):
    """parallel_solve_gb reaches the solve: two_room's two fields fit in the default 1 GB side by side,
    and 0 solves them one after the other."""
    env = load_environment('two_room')
    extra = [] if budget_gb is None else [Parameter('parallel_solve_gb', value=budget_gb)]
    node = FieldNode(context=context, parameter_overrides=[
        Parameter('map_yaml', value=str(env.map_yaml)), Parameter('goal', value=list(env.goal))] + extra)
    try:
        memory = node.fields.stats['memory']
        assert memory['parallel'] is side_by_side
        assert memory['parallel_bytes'] == (1e9 if budget_gb is None else budget_gb * 1e9)
    finally:
        node.destroy_node()


class SimDriver:
    """The field and sim nodes without a policy node: the test itself is the controller."""

    def __init__(self, domain_id):
        self.env = load_environment('two_room')
        # no lockstep resends here: these tests count every /odom themselves
        self.graph = start_graph(self.env, ['-p', 'robot_sim:odom_resend_timeout:=60.0'], domain_id=domain_id,
                                 nodes=('field', 'sim'))
        self.sim = next(n for n in self.graph.nodes if n.get_name() == 'robot_sim')
        self.odoms = []
        node = self.graph.collector
        node.create_subscription(Odometry, qos.ODOM, self.odoms.append, qos.RELIABLE)
        self.cmd_pub = node.create_publisher(AccelStamped, qos.CMD_ACCEL, qos.RELIABLE)
        self.state_pub = node.create_publisher(Odometry, qos.SET_STATE, qos.RELIABLE)
        # every endpoint matched first (volatile QoS drops what is published before discovery)
        assert self.graph.spin_until(lambda: self.sim.sim is not None
                                     and self.state_pub.get_subscription_count() > 0
                                     and self.cmd_pub.get_subscription_count() > 0
                                     and self.sim.odom_pub.get_subscription_count() >= 1, 10)


@pytest.fixture
def driver(domain_id):
    d = SimDriver(domain_id)
    yield d
    d.graph.shutdown()


def test_sim_rejects_non_finite_commands_and_stale_stamps(driver):
    env, graph, sim, odoms = driver.env, driver.graph, driver.sim, driver.odoms
    cmd_pub, state_pub = driver.cmd_pub, driver.state_pub
    start = env.starts[0]
    req = Odometry()
    req.pose.pose.position.x, req.pose.pose.position.y = start
    state_pub.publish(req)
    assert graph.spin_until(lambda: len(odoms) == 1, 5)
    for bad in (math.nan, math.inf):
        cmd = AccelStamped()
        cmd.header.stamp = odoms[0].header.stamp
        cmd.accel.linear.x = bad
        cmd_pub.publish(cmd)
    stale = AccelStamped()
    stale.header.stamp.sec = 99
    cmd_pub.publish(stale)
    assert graph.spin_until(lambda: sim.stats['rejected_commands'] == 2 and sim.stats['stale_commands'] == 1, 5)
    assert sim.stats['steps'] == 0 and len(odoms) == 1
    good = AccelStamped()
    good.header.stamp = odoms[0].header.stamp
    good.accel.linear.x = 5.0                              # clipped to a_max
    cmd_pub.publish(good)
    assert graph.spin_until(lambda: len(odoms) == 2, 5)
    assert odoms[1].twist.twist.linear.x == pytest.approx(env.params['robot_sim']['a_max'] * 0.1)


def test_a_resent_start_of_the_running_trial_changes_nothing(driver):
    """A re-sent start request (same stamp) only re-answers; an older request arriving late is ignored."""
    env, graph, sim, odoms = driver.env, driver.graph, driver.sim, driver.odoms
    cmd_pub, state_pub = driver.cmd_pub, driver.state_pub
    start = env.starts[0]
    req = Odometry()
    req.header.stamp.sec = 7                                 # the time of the request
    req.pose.pose.position.x, req.pose.pose.position.y = start
    state_pub.publish(req)
    assert graph.spin_until(lambda: len(odoms) == 1, 5)
    cmd = AccelStamped()
    cmd.header.stamp = odoms[0].header.stamp
    cmd.accel.linear.y = 1.0
    cmd_pub.publish(cmd)
    assert graph.spin_until(lambda: len(odoms) == 2, 5)
    state_pub.publish(req)                                   # the same request re-sent, mid-trial
    assert graph.spin_until(lambda: len(odoms) == 3, 5)
    assert sim.trial == 1 and sim.sim.steps == 1, 'the running trial must not restart'
    assert odoms[2].header.stamp == odoms[1].header.stamp
    assert odoms[2].pose.pose.position.y == odoms[1].pose.pose.position.y != start[1]
    stale = Odometry()
    stale.header.stamp.sec = 3                               # an older request that arrives late
    stale.pose.pose.position.x, stale.pose.pose.position.y = env.starts[1]
    state_pub.publish(stale)
    assert graph.spin_until(lambda: sim.stats['stale_requests'] == 1, 5)
    assert sim.trial == 1 and sim.sim.steps == 1 and len(odoms) == 3


def test_a_sim_timer_event_taken_before_cleanup_publishes_nothing_after_it(context):
    """The executor can take a timer's event and run its callback after a cleanup in between destroyed the
    timer and the publishers (seen at a graph's shutdown: InvalidHandle from the diagnostics timer)."""
    from robot_sim.sim_node import SimNode
    node = SimNode(context=context)
    try:
        node.publish_diagnostics()              # configured and active: it publishes
        node.trigger_deactivate()
        node.trigger_cleanup()
        node.publish_diagnostics()              # the late timer callbacks: no destroyed handle is used
        node.realtime_tick()
        node.resend_tick()
    finally:
        node.destroy_node()
