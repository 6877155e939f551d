"""ManagedNode.destroy_node: the node leaves the ROS graph at once, even while something still refers to it."""
import time

import pytest

pytestmark = pytest.mark.ros


def test_a_destroyed_managed_node_leaves_the_graph_while_still_referenced(domain_id):
    """rclpy's LifecycleNode leaves its state machine, which holds the node's handle, to the garbage
    collector: a destroyed node that a test or a runner still held stayed on the domain, and a graph started
    again in the same process found its own robots' namespaces in use."""
    import rclpy
    from hnav_ros.lifecycle import ManagedNode
    from rclpy.executors import SingleThreadedExecutor
    mine, theirs = rclpy.Context(), rclpy.Context()
    for c in (mine, theirs):
        rclpy.init(context=c, domain_id=domain_id)
    node = ManagedNode('destroy_probe', namespace='/probe', context=mine)
    watcher = rclpy.create_node('destroy_watcher', context=theirs)
    ex = SingleThreadedExecutor(context=theirs)
    ex.add_node(watcher)

    def seen() -> bool:
        ex.spin_once(timeout_sec=0.05)
        return ('destroy_probe', '/probe') in watcher.get_node_names_and_namespaces()

    def within(s, predicate) -> bool:
        deadline = time.monotonic() + s
        while time.monotonic() < deadline:
            if predicate():
                return True
        return False
    try:
        assert within(15.0, seen), 'the watcher never discovered the node'
        node.destroy_node()                      # ``node`` still refers to it
        assert within(10.0, lambda: not seen()), 'the destroyed node is still on the domain'
    finally:
        ex.shutdown()
        watcher.destroy_node()
        for c in (mine, theirs):
            rclpy.try_shutdown(context=c)
