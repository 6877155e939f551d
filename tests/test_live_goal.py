"""A goal change in a running graph (issue 6): the fields are re-solved and the robot reaches the new goal."""
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from hnav_ros import qos
from hnav_ros.conversions import msg_to_grid
from nav_msgs.msg import Odometry
from std_msgs.msg import Float32MultiArray

from harmonic_field.field_node import FieldNode
from harmonic_nav.envs import load_environment
from harmonic_nav.runner import start_graph

pytestmark = pytest.mark.ros


def test_robot_heads_to_a_goal_given_while_it_drives(domain_id):
    env = load_environment('two_room')
    graph = start_graph(env, ['-p', 'mixing_policy:mode:=idle', '-p', 'robot_sim:clock_mode:=realtime',
                              '-p', 'robot_sim:real_time_factor:=4.0'], domain_id=domain_id)
    node = graph.collector
    events = []
    node.create_subscription(DiagnosticStatus, qos.EPISODE_EVENT, events.append, qos.EVENTS)
    goals = []
    node.create_subscription(PoseStamped, qos.ACTIVE_GOAL, goals.append, qos.LATCHED)
    sent = {'dirichlet': [], 'clearance': []}  # what the field node publishes on two of its latched topics
    node.create_subscription(Float32MultiArray, qos.GRADIENT['dirichlet'], sent['dirichlet'].append, qos.LATCHED)
    node.create_subscription(Float32MultiArray, qos.CLEARANCE, sent['clearance'].append, qos.LATCHED)
    odom = []                                    # the sim publishes /odom only in a trial, from its reset on
    node.create_subscription(Odometry, qos.ODOM, odom.append, qos.RELIABLE)
    start_pub = node.create_publisher(PoseWithCovarianceStamped, qos.INITIAL_POSE, qos.RELIABLE)
    goal_pub = node.create_publisher(PoseStamped, qos.GOAL_POSE, qos.RELIABLE)
    try:
        assert graph.spin_until(lambda: start_pub.get_subscription_count() and goal_pub.get_subscription_count()
                                and goals, 30)
        start = PoseWithCovarianceStamped()
        start.header.frame_id = 'map'
        start.pose.pose.position.x, start.pose.pose.position.y = 2.0, 2.0
        start.pose.pose.orientation.w = 1.0
        start_pub.publish(start)
        assert graph.spin_until(lambda: any(e.message == 'reset' for e in events), 10)

        def driving():                           # 2 m on its way towards (21, 3), the first goal
            return bool(odom) and np.hypot(odom[-1].pose.pose.position.x - 2.0, odom[-1].pose.pose.position.y - 2.0) >= 2.0

        assert graph.spin_until(driving, 30), 'the robot never drove 2 m from its start'
        assert not any(e.message in ('goal', 'crash', 'timeout') for e in events)
        new = PoseStamped()
        new.header.frame_id = 'map'
        new.pose.position.x, new.pose.position.y = 4.0, 10.0          # back in the left room, up
        new.pose.orientation.w = 1.0
        t0 = time.monotonic()
        goal_pub.publish(new)
        assert graph.spin_until(lambda: goals[-1].pose.position.y == 10.0, 10), 'the field node never re-solved'
        solve_s = time.monotonic() - t0
        field = next(n for n in graph.nodes if isinstance(n, FieldNode))
        info = field.fields.stats['resolve']              # re-solved by the capacitance system, certified
        assert info['method'] == 'capacitance' and info['fallback'] is None, info
        assert graph.spin_until(lambda: field.fields.stats['resolve'].get('streamlines') == 'verified', 10)
        assert graph.spin_until(lambda: any(e.message in ('goal', 'crash', 'timeout') for e in events), 60)
        end = next(e for e in events if e.message in ('goal', 'crash', 'timeout'))
        v = {kv.key: kv.value for kv in end.values}
        assert end.message == 'goal', v
        assert np.hypot(float(v['x']) - 4.0, float(v['y']) - 10.0) <= 0.4 + 1e-6
        assert solve_s < 5.0
        # the new goal's Dirichlet directions were sent; the clearance of the same map was not sent again,
        # and the one latched at start-up is the new fields' own
        assert len(sent['dirichlet']) == 2 and len(sent['clearance']) == 1, {k: len(v) for k, v in sent.items()}
        np.testing.assert_array_equal(msg_to_grid(sent['dirichlet'][-1]), field.fields.dir_dirichlet)
        np.testing.assert_array_equal(msg_to_grid(sent['clearance'][0]), field.fields.clearance)
    finally:
        graph.shutdown()
