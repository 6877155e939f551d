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
    ParamSpec('parallel_solve_gb', 1.0,
              'Solve the two fields side by side (SuperLU in two threads, CHOLMOD with the Neumann solve in a '
              'forked child) only where the estimate for both is at most this many GB; 0: always one after the '
              'other. Memory for time: the Nav2 warehouse needs 4 for it and solves in 4.2-4.9 s instead of 5.1-5.5 s, '
              'at a peak of 2.2 GB instead of 1.3 GB.',
              range=(0.0, 1e6)),
    ParamSpec('live_goal_solver', 'capacitance',
              'Re-solve for a new /goal_pose: capacitance (operators factorised once per map; potentials '
              'certified before publishing, the stagnation repair\'s streamline check right after, republished '
              'if it grows the repair), capacitance_blocking (that check before publishing), or direct '
              '(compute_fields from scratch). The first solve is always direct.',
              choices=('capacitance', 'capacitance_blocking', 'direct')),
    ParamSpec('frame_id', 'map', 'Frame of the map and the grids.'),
    AUTOSTART,
)
