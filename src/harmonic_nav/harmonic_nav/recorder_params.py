"""Parameters of the hnav_recorder node (ROS-free; see hnav_ros.params)."""
from hnav_ros.params import ParamSpec

PARAMS = (
    ParamSpec('sink', 'rrd', 'rrd, spawn, connect[=URL], serve or off (hnav run --rerun; checked at start-up).'),
    ParamSpec('path', 'recording.rrd', 'The .rrd file every sink but off writes (hnav run: runs/<name>/recording.rrd).'),
    ParamSpec('recording_id', '', 'The rerun recording id ("" = a random one).'),
    ParamSpec('stars', [], 'Star starts to mark, flat [x0, y0, x1, y1, ...] (m).'),
    ParamSpec('goal_radius', 0.4, 'Radius of the goal region drawn (m).', range=(0.0, 100.0)),
    ParamSpec('flush_every', 25, 'Send buffered steps to rerun every this many steps.', range=(1, 100000)),
    ParamSpec('first_trial', 0, 'Index of the first trial to log: 0, or for a resumed run the number of trials '
              'its checkpoint holds (trials are logged in order of index).', range=(0, 1_000_000_000)),
)
