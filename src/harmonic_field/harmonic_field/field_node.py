"""The field node: loads a Nav2 map, solves both harmonic potentials and latches their descent grids.

Publishes (all latched, TRANSIENT_LOCAL):
  /map (nav_msgs/OccupancyGrid), /harmonic/dirichlet/gradient and /harmonic/neumann/gradient
  (std_msgs/Float32MultiArray, unit descent directions, dims rows x cols x xy),
  /harmonic/dirichlet/potential and /harmonic/neumann/potential (std_msgs/Float64MultiArray, rows x cols:
  p = 1 - phi_D, 1 on the goal and 0 at walls, and phi_N, 0 on the goal; 0 outside the free space),
  /harmonic/clearance (Float32MultiArray, metres to the nearest configuration-space obstacle),
  /harmonic/goal (geometry_msgs/PoseStamped, the goal the grids were solved for).
Subscribes: /goal_pose (geometry_msgs/PoseStamped): re-solves and republishes; a goal off the map or
  in a wall is rejected with a log line and the current goal is kept.
"""
from __future__ import annotations

import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Float32MultiArray, Float64MultiArray

from . import qos
from .conversions import grid_to_msg, map_to_msg
from .fields import FieldError, compute_fields
from .maps import MapError, load_map
from .node_main import spin_node
from .ros_params import ParamSpec, declare_parameters

PARAMS = (
    ParamSpec('map_yaml', '', 'Nav2 map_server YAML file of the map (absolute path).'),
    ParamSpec('goal', [0.0, 0.0], 'Goal position [x, y] in metres, map frame.'),
    ParamSpec('goal_radius', 0.4, 'Radius of the goal region (m); Dirichlet/Neumann value 0 there.',
              range=(0.01, 100.0)),
    ParamSpec('robot_radius', 0.2, 'Obstacles are inflated by this radius (m): configuration space.',
              range=(0.0, 10.0)),
    ParamSpec('solver', 'direct', 'Laplace solver: sparse direct factorisation or the SOR reference.',
              choices=('direct', 'sor')),
    ParamSpec('frame_id', 'map', 'Frame of the map and the grids.'),
)


class FieldNode(Node):
    """Thin adapter around :func:`harmonic_field.fields.compute_fields`."""

    def __init__(self, **kwargs):
        super().__init__('harmonic_field', **kwargs)
        self.p = declare_parameters(self, PARAMS)
        if not self.p['map_yaml']:
            raise MapError('harmonic_field: parameter map_yaml is empty (give a Nav2 map YAML file)')
        self.omap = load_map(self.p['map_yaml'])
        self.map_pub = self.create_publisher(OccupancyGrid, qos.MAP, qos.LATCHED)
        self.grid_pubs = {name: self.create_publisher(Float32MultiArray, topic, qos.LATCHED)
                          for name, topic in qos.GRADIENT.items()}
        self.potential_pubs = {name: self.create_publisher(Float64MultiArray, topic, qos.LATCHED)
                               for name, topic in qos.POTENTIAL.items()}
        self.clearance_pub = self.create_publisher(Float32MultiArray, qos.CLEARANCE, qos.LATCHED)
        self.goal_pub = self.create_publisher(PoseStamped, qos.ACTIVE_GOAL, qos.LATCHED)
        self.goal_sub = self.create_subscription(PoseStamped, qos.GOAL_POSE, self.goal_callback,
                                                 qos.RELIABLE)
        self.fields = None
        self.map_pub.publish(map_to_msg(self.omap, self.p['frame_id']))
        goal = self.p['goal']
        if len(goal) != 2:
            raise FieldError(f'harmonic_field: parameter goal must be [x, y], got {goal!r}')
        self.solve_and_publish((float(goal[0]), float(goal[1])))  # raises on a bad start-up goal

    def goal_callback(self, msg: PoseStamped) -> None:
        goal = (msg.pose.position.x, msg.pose.position.y)
        try:
            self.solve_and_publish(goal)
        except FieldError as exc:
            self.get_logger().error(f'goal rejected, keeping the current one: {exc}')

    def solve_and_publish(self, goal_xy: tuple[float, float]) -> None:
        t0 = time.perf_counter()
        fields = compute_fields(self.omap, goal_xy, goal_radius=self.p['goal_radius'],
                                robot_radius=self.p['robot_radius'], method=self.p['solver'])
        self.fields = fields
        if fields.cut_off_cells:
            self.get_logger().warning(f'{fields.cut_off_cells} free cells are not connected to the goal; '
                                      'they are treated as obstacles')
        self.grid_pubs['dirichlet'].publish(grid_to_msg(fields.dir_dirichlet))
        self.grid_pubs['neumann'].publish(grid_to_msg(fields.dir_neumann))
        self.clearance_pub.publish(grid_to_msg(fields.clearance))
        self.potential_pubs['dirichlet'].publish(grid_to_msg(fields.p_dirichlet, double=True))
        self.potential_pubs['neumann'].publish(grid_to_msg(fields.phi_neumann, double=True))
        goal = PoseStamped()
        goal.header.frame_id = self.p['frame_id']
        goal.header.stamp = self.get_clock().now().to_msg()
        goal.pose.position.x, goal.pose.position.y = float(goal_xy[0]), float(goal_xy[1])
        goal.pose.orientation.w = 1.0
        self.goal_pub.publish(goal)
        self.get_logger().info(f'fields solved for goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) in '
                               f'{time.perf_counter() - t0:.3f} s')


def main(args=None):
    spin_node(FieldNode, 'harmonic_field', args, (MapError, FieldError, ValueError))


if __name__ == '__main__':
    main()
