# harmonic_nav environment 'office': a 25.6 m office floor (256 x 256 cells at 0.1 m), a corridor across
# the middle and eight offices; goal in an office on the lower side. A ROS 2 parameters file (--params-file).
/**:
  ros__parameters:
    robot_radius: 0.2     # m; the field node inflates by it, the sim collides with it
    goal_radius: 0.4      # m; the goal region
    a_max: 1.0            # m/s^2
    dt: 0.1               # s; sim step and control period (lockstep)
    max_steps: 1500       # a trial times out after this many steps
harmonic_field:
  ros__parameters:
    map_yaml: maps/office.yaml
    goal: [16.0, 4.0]
    solver: direct
robot_sim:
  ros__parameters:
    clock_mode: lockstep
mixing_policy:
  ros__parameters:
    v_max: 0.0          # m/s; 0 = no cap: |a| <= a_max is the only dynamical constraint (the paper's)
    kp: 8.0
    brake_fraction: 0.8
    margin: 0.1
    governor: streamline
    starts: [3.0, 3.0, 10.0, 9.0, 22.0, 6.0, 4.0, 22.0, 12.0, 16.0, 23.0, 23.0]
