"""Parameters of the robot_sim node (ROS-free; see hnav_ros.params).

The ones that are :class:`robot_sim.dynamics.SimParams` fields take their default and range from the
field (``ParamSpec.of``): one source for the node and the dataclass.
"""
from hnav_ros.params import AUTOSTART, ParamSpec

from .dynamics import SimParams

PARAMS = (
    ParamSpec.of(SimParams, 'dt', 'Integration step (s) of the exact constant-acceleration update.'),
    ParamSpec.of(SimParams, 'a_max', 'Largest acceleration norm (m/s^2); commands are clipped to it.'),
    ParamSpec.of(SimParams, 'robot_radius', 'Robot radius (m): obstacles are inflated by it for collisions.'),
    ParamSpec.of(SimParams, 'goal_radius', 'A trial ends at the goal when the swept path enters this disc (m).'),
    ParamSpec.of(SimParams, 'max_steps', 'Steps before a trial ends with a timeout.'),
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
