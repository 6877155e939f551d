"""QoS profiles and topic names of the harmonic_nav graph, in one place."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Latched: late joiners get the last message (/map, gradient grids, the active goal).
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The control loop and commands: reliable, volatile.
RELIABLE = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: The lockstep loop's writers (/odom, /cmd_accel, /clock): RELIABLE with a history deep enough that a
#: slow extra reader (the MCAP bag, a topic echo) may fall 1,000 messages behind a loop of several
#: thousand steps a second and lose nothing; the loop's own reader has one message in flight at a time.
STREAM = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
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

#: A robot's own topics: namespaced per robot when several robots run (/robot_i/odom, ...).
ROBOT_TOPICS = (ODOM, CMD_ACCEL, CLOCK, INITIAL_POSE, SET_STATE, EPISODE_EVENT, MIXING_K)


def relative(topic: str) -> str:
    """A robot topic as a relative name (resolved in the node's namespace; '/odom' in the root one)."""
    return topic.lstrip('/')


def robot_topic(topic: str, namespace: str = '') -> str:
    """The absolute name of a robot topic in ``namespace`` ('' = the root namespace).

    >>> robot_topic('/odom', 'robot_1'), robot_topic('/odom')
    ('/robot_1/odom', '/odom')
    """
    ns = namespace.strip('/')
    return f'/{ns}{topic}' if ns else topic


#: Every topic of the graph: name -> (message type, QoS its publisher offers). ``hnav run --record``
#: subscribes to all of them before the nodes start (so nothing volatile is missed), and the README's
#: topic table lists them.
TOPICS = {
    MAP: ('nav_msgs/msg/OccupancyGrid', LATCHED),
    ACTIVE_GOAL: ('geometry_msgs/msg/PoseStamped', LATCHED),
    GRADIENT['dirichlet']: ('std_msgs/msg/Float32MultiArray', LATCHED),
    GRADIENT['neumann']: ('std_msgs/msg/Float32MultiArray', LATCHED),
    POTENTIAL['dirichlet']: ('std_msgs/msg/Float64MultiArray', LATCHED),
    POTENTIAL['neumann']: ('std_msgs/msg/Float64MultiArray', LATCHED),
    CLEARANCE: ('std_msgs/msg/Float32MultiArray', LATCHED),
    GOAL_POSE: ('geometry_msgs/msg/PoseStamped', RELIABLE),
    ODOM: ('nav_msgs/msg/Odometry', STREAM),
    CMD_ACCEL: ('geometry_msgs/msg/AccelStamped', STREAM),
    CLOCK: ('rosgraph_msgs/msg/Clock', STREAM),
    INITIAL_POSE: ('geometry_msgs/msg/PoseWithCovarianceStamped', RELIABLE),
    SET_STATE: ('nav_msgs/msg/Odometry', RELIABLE),
    EPISODE_EVENT: ('diagnostic_msgs/msg/DiagnosticStatus', EVENTS),
    MIXING_K: ('std_msgs/msg/Float32', RELIABLE),
    K_MAP: ('std_msgs/msg/Float32MultiArray', LATCHED),
    TRACE: ('std_msgs/msg/Float64MultiArray', EVENTS),
    DIAGNOSTICS: ('diagnostic_msgs/msg/DiagnosticArray', EVENTS),
}
