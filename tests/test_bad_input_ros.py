"""Bad input, ROS half: the message handlers and parameter services of the three nodes.

Each bad message is handed to a live node's callback (in one process, own domain) and must end in a
logged rejection with the node alive and its state unchanged; parameter set requests out of range are
refused with a reason. Counted with the ROS-free half (``bad input: N cases tried, N held``).
"""
import math

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import AccelStamped, PoseStamped
from hnav_ros.conversions import grid_to_msg, map_to_msg, ns_to_time
from hnav_ros.wire import AccelWire, OdometryWire
from harmonic_field.maps import OccupancyMap
from harmonic_field.params import PARAMS as FIELD_PARAMS
from harmonic_nav.envs import load_environment
from harmonic_nav.runner import start_graph
from mixing_policy.params import PARAMS as POLICY_PARAMS
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.parameter import Parameter
from robot_sim.params import PARAMS as SIM_PARAMS
from std_msgs.msg import Float32MultiArray

pytestmark = pytest.mark.ros
IDLE = ['-p', 'mixing_policy:mode:=idle', '-p', 'robot_sim:odom_resend_timeout:=60.0']


@pytest.fixture(scope='module')
def graph():
    import os
    g = start_graph(load_environment('two_room'), IDLE, domain_id=90 + os.getpid() % 10)
    nodes = {n.get_name(): n for n in g.nodes}
    assert g.spin_until(lambda: nodes['mixing_policy'].controller is not None and nodes['robot_sim'].sim is not None,
                        60)
    yield g, nodes
    g.shutdown()


def alive(g, nodes):
    g.spin_until(lambda: False, 0.1)
    return all(g.state(n) == 'active' for n in nodes)


def test_sim_command_handler(graph, bad_input):
    g, nodes = graph
    sim = nodes['robot_sim']
    start = load_environment('two_room').starts[0]
    sim.reset(start, (0.0, 0.0))
    stamp = ns_to_time(sim.last_odom_ns)
    wire = AccelWire()
    for what, (ax, ay) in (('NaN', (math.nan, 0.0)), ('inf', (0.0, math.inf)), ('-inf, NaN', (-math.inf, math.nan))):
        with bad_input.case(f'/cmd_accel {what}'):
            before = sim.stats['rejected_commands'], sim.sim.steps, tuple(sim.sim.pos)
            msg = AccelStamped()
            msg.header.stamp = stamp
            msg.accel.linear.x, msg.accel.linear.y = ax, ay
            sim.cmd_callback(msg)
            sim.cmd_callback(wire.encode((stamp.sec, stamp.nanosec), 'map', ax, ay))    # as the wire brings it
            assert sim.stats['rejected_commands'] == before[0] + 2
            assert (sim.sim.steps, tuple(sim.sim.pos)) == before[1:]
    with bad_input.case('/cmd_accel bytes that are no AccelStamped (truncated)'):
        before = sim.stats['rejected_commands'], sim.sim.steps
        sim.cmd_callback(wire.encode((stamp.sec, stamp.nanosec), 'map', 0.5, 0.0)[:30])
        assert (sim.stats['rejected_commands'], sim.sim.steps) == (before[0] + 1, before[1])
    with bad_input.case('/cmd_accel 1e300 (clamped to a_max)'):
        msg = AccelStamped()
        msg.header.stamp = stamp
        msg.accel.linear.x = 1e300
        sim.cmd_callback(msg)
        assert sim.sim.steps == 1 and abs(sim.sim.vel[0] - sim.params.a_max * sim.params.dt) < 1e-12
    with bad_input.case('/cmd_accel with a stale stamp'):
        n = sim.stats['stale_commands']
        sim.cmd_callback(AccelStamped())
        assert sim.stats['stale_commands'] == n + 1 and sim.sim.steps == 1
    assert alive(g, nodes)


def test_initialpose_in_contact_is_rejected(graph, bad_input):
    """/initialpose at a point whose cell is free but which touches the inflated wall: the sim refuses it
    (its first step would be a crash), stays inactive, and the graph stays up."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    g, nodes = graph
    sim = nodes['robot_sim']
    start = load_environment('two_room').starts[0]
    grid = sim.sim.grid
    clear, x = float(start[0]), float(start[0])
    while not grid.in_contact((x, start[1])):       # walk left into the inflated wall ...
        x -= 0.05
    for _ in range(60):                             # ... and bisect to its contact boundary
        mid = 0.5 * (clear + x)
        clear, x = (mid, x) if not grid.in_contact((mid, start[1])) else (clear, mid)
    assert grid.in_contact((x, start[1])) and not grid.point_blocked((x, start[1]))
    sim.reset(start, (0.0, 0.0))
    assert sim.active
    with bad_input.case('/initialpose touching an inflated wall'):
        msg = PoseWithCovarianceStamped()
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, float(start[1])
        sim.initialpose_callback(msg)
        assert not sim.active
        assert tuple(sim.sim.pos) == (float(start[0]), float(start[1]))      # the old state is kept
    for what, pos, vel in (('/initialpose at x = 1e308', (1e308, 3.0), None),
                           ('/sim/set_state at y = -1e308', (3.0, -1e308), (0.0, 0.0))):
        sim.reset(start, (0.0, 0.0))
        with bad_input.case(what):          # a finite point whose cell index is not: it killed the sim
            msg = PoseWithCovarianceStamped() if vel is None else Odometry()
            msg.pose.pose.position.x, msg.pose.pose.position.y = pos
            (sim.initialpose_callback if vel is None else sim.set_state_callback)(msg)
            assert not sim.active
            assert tuple(sim.sim.pos) == (float(start[0]), float(start[1]))
    with bad_input.case('/sim/set_state at 1e308 m/s'):      # accepted (the sim has no speed cap): a crash
        msg = Odometry()
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(start[0]), float(start[1])
        msg.twist.twist.linear.x = 1e308
        sim.set_state_callback(msg)
        assert sim.active
        sim.advance(np.zeros(2))
        assert not sim.active and sim.stats['crashes'] >= 1
    assert alive(g, nodes)


def test_sim_and_policy_map_handlers(graph, bad_input):
    g, nodes = graph
    sim, policy = nodes['robot_sim'], nodes['mixing_policy']
    omap, blocked, info = sim.omap, sim.blocked, policy.map_info
    bad = OccupancyGrid()
    bad.info.width, bad.info.height, bad.info.resolution = 10, 10, 0.1
    bad.data = [0] * 7
    with bad_input.case('/map with 7 cells for 10x10'):
        sim.map_callback(bad)
        assert sim.omap is omap and sim.blocked is blocked
    rotated = map_to_msg(OccupancyMap(np.zeros((4, 4), np.int8), 0.1, (0.0, 0.0)))
    rotated.info.origin.orientation.z, rotated.info.origin.orientation.w = 0.7071, 0.7071
    with bad_input.case('/map rotated'):
        sim.map_callback(rotated)
        assert sim.omap is omap
    small = map_to_msg(OccupancyMap(np.zeros((8, 8), np.int8), 0.1, (0.0, 0.0)))
    with bad_input.case('/map of another size than the grids (policy waits, keeps its controller)'):
        ctl = policy.controller
        policy.map_callback(small)
        assert policy.controller is ctl
        policy.map_callback(map_to_msg(omap))                 # and the right one again
        assert policy.map_info == info
    assert alive(g, nodes)


def test_policy_grid_and_odometry_handlers(graph, bad_input):
    g, nodes = graph
    policy = nodes['mixing_policy']
    ctl = policy.controller
    grids = dict(policy.grids)
    cases = {
        'gradient grid of another size than /map': grid_to_msg(np.zeros((5, 7, 2), np.float32)),
        'gradient grid with NaN': grid_to_msg(np.where(np.ones_like(grids['dirichlet'], bool), np.nan,
                                                       grids['dirichlet']).astype(np.float32)),
        'gradient grid whose layout lies': Float32MultiArray(data=[1.0, 2.0, 3.0]),
    }
    for what, msg in cases.items():
        with bad_input.case(what):
            policy.grid_callback('dirichlet', msg)
            # the controller in use is untouched; a grid of another size waits for its /map (a new map's
            # grids and /map arrive separately), a broken one is not even kept
            assert policy.controller is ctl
            if what != 'gradient grid of another size than /map':
                assert np.array_equal(policy.grids['dirichlet'], grids['dirichlet'])
            policy.grids = dict(grids)
    sent = []
    real = policy.cmd_pub.publish
    policy.cmd_pub.publish = sent.append
    try:
        for what, (x, y, vx, vy) in (('NaN position', (math.nan, 2.0, 0.0, 0.0)),
                                     ('inf velocity', (2.0, 2.0, math.inf, 0.0)),
                                     ('NaN everywhere', (math.nan,) * 4)):
            with bad_input.case(f'/odom {what}'):
                msg = Odometry()
                msg.header.stamp.sec = 12345
                msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
                msg.twist.twist.linear.x, msg.twist.twist.linear.y = vx, vy
                policy.odom_callback(msg)
                policy.odom_callback(OdometryWire('map', 'base_link').encode(12345 * 10**9, x, y, vx, vy))
                assert not sent, 'a non-finite state was answered'
        with bad_input.case('/odom bytes that are no Odometry (truncated)'):
            policy.odom_callback(OdometryWire('map', 'base_link').encode(12345 * 10**9, 2.0, 2.0, 0.0, 0.0)[:100])
            assert not sent, 'a truncated /odom was answered'
        with bad_input.case('/odom far off the map (a bounded command)'):
            msg = Odometry()
            msg.header.stamp.sec = 12346
            msg.pose.pose.position.x = 1e6
            policy.odom_callback(msg)
            assert len(sent) == 1
            stamp, _, (ax, ay) = AccelWire.decode(sent[0])
            assert stamp == (12346, 0) and math.hypot(ax, ay) <= 1.0 + 1e-9
    finally:
        policy.cmd_pub.publish = real
    assert alive(g, nodes)


def test_field_goal_handler(graph, bad_input):
    g, nodes = graph
    field = nodes['harmonic_field']
    before = field.fields
    for what, (x, y) in (('in the border wall', (0.0, 0.0)), ('off the map', (1e3, 3.0)),
                         ('in the dividing wall', (12.0, 4.0)), ('NaN', (math.nan, 3.0)), ('inf', (math.inf, 3.0)),
                         # finite, but its cell index is not: it killed the node (OverflowError)
                         ('at x = 1e308', (1e308, 3.0)), ('at y = -1e308', (3.0, -1e308))):
        with bad_input.case(f'/goal_pose {what}'):
            msg = PoseStamped()
            msg.header.frame_id = 'map'
            msg.pose.position.x, msg.pose.position.y = x, y
            field.goal_callback(msg)
            assert field.fields is before
    with bad_input.case('/goal_pose in another frame'):
        msg = PoseStamped()
        msg.header.frame_id = 'odom_of_another_robot'
        msg.pose.position.x, msg.pose.position.y = 18.0, 6.0
        field.goal_callback(msg)
        assert field.fields is before
    assert alive(g, nodes)


@pytest.mark.parametrize('name,specs', [('harmonic_field', FIELD_PARAMS), ('robot_sim', SIM_PARAMS),
                                        ('mixing_policy', POLICY_PARAMS)])
def test_parameter_set_requests_out_of_range_are_refused_with_a_reason(graph, bad_input, name, specs):
    g, nodes = graph
    node = nodes[name]
    for spec in specs:
        if spec.choices:
            bad = ['nonsense']
        elif spec.range and not isinstance(spec.default, (list, bool)):
            lo, hi = spec.range
            bad = [type(spec.default)(hi * 2 + 1), type(spec.default)(lo - abs(lo) - 1)]
            if isinstance(spec.default, float):
                bad.append(math.nan)
        else:
            continue
        for value in bad:
            with bad_input.case(f'set {name}.{spec.name} = {value!r}'):
                before = node.get_parameter(spec.name).value
                result = node.set_parameters([Parameter(spec.name, value=value)])[0]
                assert not result.successful and result.reason, (spec.name, value)
                assert node.get_parameter(spec.name).value == before
    with bad_input.case(f'set {name}: a parameter of the wrong type'):
        spec = next(s for s in specs if isinstance(s.default, float))
        result = node.set_parameters([Parameter(spec.name, value='fast')])[0]
        assert not result.successful
    assert alive(g, nodes)
    assert rclpy.ok(context=g.context)
