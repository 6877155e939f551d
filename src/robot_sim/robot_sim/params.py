"""Parameters of the robot_sim node (ROS-free; see hnav_ros.params)."""
from hnav_ros.params import AUTOSTART, ParamSpec

PARAMS = (
    ParamSpec('dt', 0.1, 'Integration step (s) of the exact constant-acceleration update.', range=(1e-4, 1.0)),
    ParamSpec('a_max', 1.0, 'Largest acceleration norm (m/s^2); commands are clipped to it.',
              range=(1e-3, 100.0)),
    ParamSpec('robot_radius', 0.2, 'Robot radius (m): obstacles are inflated by it for collisions.',
              range=(0.0, 10.0)),
    ParamSpec('goal_radius', 0.4, 'A trial ends at the goal when the swept path enters this disc (m).',
              range=(0.01, 100.0)),
    ParamSpec('max_steps', 1500, 'Steps before a trial ends with a timeout.', range=(1, 10_000_000)),
    ParamSpec('clock_mode', 'lockstep', 'lockstep: advance one dt per answered /odom; realtime: wall '
              'timer at real_time_factor/dt with zero-order hold and a braking watchdog.',
              choices=('lockstep', 'realtime')),
    ParamSpec('real_time_factor', 1.0, 'Realtime mode: sim seconds per wall second.', range=(0.01, 100.0)),
    ParamSpec('watchdog_timeout', 0.15, 'Realtime mode: hold the last command at most this long (wall s), then '
              'brake to a stop; 0.15 s starts braking within 2 control periods at dt 0.1.', range=(0.001, 60.0)),
    ParamSpec('odom_resend_timeout', 0.5, 'Lockstep mode: re-publish the unanswered /odom (same stamp) after this '
              'long without its command (wall s): a lost /odom or /cmd_accel never deadlocks the loop.',
              range=(0.01, 60.0)),
    ParamSpec('frame_id', 'map', 'Frame of /odom poses.'),
    ParamSpec('child_frame_id', 'base_link', 'Child frame of /odom (the robot never rotates).'),
    AUTOSTART,
)
