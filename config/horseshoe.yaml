# harmonic_nav environment 'horseshoe': U-shaped corridor around a central block; goal at the bottom of the right arm.
# A ROS 2 parameters file (--params-file). The runner resolves harmonic_field.map_yaml relative to
# this file and reads goal and starts (the paper's "stars") from here for its tables.
/**:
  ros__parameters:
    robot_radius: 0.2     # m; the field node inflates by it, the sim collides with it
    goal_radius: 0.4      # m; the goal region
    a_max: 1.0            # m/s^2
    dt: 0.1               # s; sim step and control period (lockstep)
    max_steps: 1500       # a trial times out after this many steps
harmonic_field:
  ros__parameters:
    map_yaml: maps/horseshoe.yaml
    goal: [21.5, 1.5]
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
    starts: [2.0, 1.5, 6.0, 5.0, 4.0, 11.0, 12.8, 11.0, 20.0, 10.5]
