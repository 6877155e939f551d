"""Parameters of the harmonic_field node (ROS-free; the ParamSpec type is hnav_ros.params)."""
from hnav_ros.params import AUTOSTART, ParamSpec

#: harmonic_field node
PARAMS = (
    ParamSpec('map_yaml', '', 'Nav2 map_server YAML file of the map (absolute path).'),
    ParamSpec('goal', [0.0, 0.0], 'Goal position [x, y] in metres, map frame.'),
    ParamSpec('goal_radius', 0.4, 'Radius of the goal region (m); Dirichlet/Neumann value 0 there.',
              range=(0.01, 100.0)),
    ParamSpec('robot_radius', 0.2, 'Obstacles are inflated by this radius (m): configuration space.',
              range=(0.0, 10.0)),
    ParamSpec('solver', 'direct', 'Laplace solver: sparse direct factorisation or the SOR reference.',
              choices=('direct', 'sor')),
    ParamSpec('live_goal_solver', 'capacitance',
              'Re-solve for a new /goal_pose: capacitance (operators factorised once per map; potentials '
              'certified before publishing, the stagnation repair\'s streamline check right after, republished '
              'if it grows the repair), capacitance_blocking (that check before publishing), or direct '
              '(compute_fields from scratch). The first solve is always direct.',
              choices=('capacitance', 'capacitance_blocking', 'direct')),
    ParamSpec('frame_id', 'map', 'Frame of the map and the grids.'),
    AUTOSTART,
)
