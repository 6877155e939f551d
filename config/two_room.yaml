# harmonic_nav environment 'two_room': two rooms joined by a corridor near the top of the dividing wall; goal in the right room.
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
    map_yaml: maps/two_room.yaml
    goal: [21.0, 3.0]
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
    starts: [2.0, 2.0, 6.0, 10.5, 9.0, 4.0, 16.0, 2.0, 17.0, 11.0, 24.0, 11.0]
