"""QoS profiles and topic names of the harmonic_nav graph, in one place."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Latched: late joiners get the last message (/map, gradient grids, the active goal).
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The control loop and commands: reliable, volatile.
RELIABLE = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Episode events and per-trial results: nothing may be dropped while a subscriber is slow.
EVENTS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)

MAP = '/map'
GOAL_POSE = '/goal_pose'
ACTIVE_GOAL = '/harmonic/goal'
GRADIENT = {'dirichlet': '/harmonic/dirichlet/gradient', 'neumann': '/harmonic/neumann/gradient'}
POTENTIAL = {'dirichlet': '/harmonic/dirichlet/potential', 'neumann': '/harmonic/neumann/potential'}
CLEARANCE = '/harmonic/clearance'
ODOM = '/odom'
CMD_ACCEL = '/cmd_accel'
CLOCK = '/clock'
INITIAL_POSE = '/initialpose'
SET_STATE = '/sim/set_state'
EPISODE_EVENT = '/sim/episode_event'
MIXING_K = '/mixing/k'
K_MAP = '/mixing/k_map'
TRACE = '/mixing/trace'
DIAGNOSTICS = '/diagnostics'
