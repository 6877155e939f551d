"""Message <-> numpy conversions at the ROS boundary (no rclpy.init needed to use them).

Grids travel as ``std_msgs/Float32MultiArray`` on the /map grid: layout dims
``rows`` (stride rows*cols*channels), ``cols``, and, for vector grids, ``xy`` (size 2); row 0 is the
bottom of the map, exactly as in ``nav_msgs/OccupancyGrid``.
"""
from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Float32MultiArray, Float64MultiArray, MultiArrayDimension



def grid_to_msg(grid: np.ndarray, double: bool = False) -> Float32MultiArray | Float64MultiArray:
    """Pack a (rows, cols) or (rows, cols, 2) float grid into a Float32MultiArray (Float64MultiArray if ``double``).

    The potentials travel as float64: the Dirichlet potential spans hundreds of decades.
    """
    g = np.ascontiguousarray(grid, dtype=np.float64 if double else np.float32)
    if g.ndim not in (2, 3):
        raise ValueError(f'grid must be 2-D or 3-D, got shape {g.shape}')
    msg = Float64MultiArray() if double else Float32MultiArray()
    labels = ('rows', 'cols', 'xy')[:g.ndim]
    strides = np.cumprod(g.shape[::-1])[::-1]
    msg.layout.dim = [MultiArrayDimension(label=lab, size=int(n), stride=int(s))
                      for lab, n, s in zip(labels, g.shape, strides)]
    data = array.array('d' if double else 'f')
    data.frombytes(g.tobytes())
    msg.data = data
    return msg


def msg_to_grid(msg: Float32MultiArray | Float64MultiArray) -> np.ndarray:
    """Unpack a Float32/Float64MultiArray made by :func:`grid_to_msg` (read-only view, no copy)."""
    shape = tuple(int(d.size) for d in msg.layout.dim)
    dtype = np.float64 if isinstance(msg, Float64MultiArray) else np.float32
    data = np.frombuffer(msg.data, dtype=dtype) if len(msg.data) else np.zeros(0, dtype)
    if not shape or int(np.prod(shape)) != data.size:
        raise ValueError(f'{type(msg).__name__} layout {shape} does not match its {data.size} values')
    return data.reshape(shape)


def map_to_msg(omap, frame_id: str = 'map', stamp=None) -> OccupancyGrid:
    """An ``nav_msgs/OccupancyGrid`` of any map with ``data`` (int8 rows x cols), ``resolution`` and ``origin``."""
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    rows, cols = omap.shape
    msg.info.resolution = float(omap.resolution)
    msg.info.width = cols
    msg.info.height = rows
    pose = Pose()
    pose.position.x, pose.position.y = float(omap.origin[0]), float(omap.origin[1])
    pose.orientation.w = 1.0
    msg.info.origin = pose
    data = array.array('b')
    data.frombytes(np.ascontiguousarray(omap.data, dtype=np.int8).tobytes())
    msg.data = data
    return msg


def msg_to_occupancy(msg: OccupancyGrid) -> tuple[np.ndarray, float, tuple[float, float]]:
    """``(data, resolution, origin)`` of an unrotated ``nav_msgs/OccupancyGrid``: the arguments of
    ``harmonic_field.maps.OccupancyMap``. ``data`` is a copy, rows x cols, row 0 at the bottom."""
    rows, cols = int(msg.info.height), int(msg.info.width)
    data = np.frombuffer(msg.data, dtype=np.int8) if len(msg.data) else np.zeros(0, np.int8)
    if data.size != rows * cols or rows == 0 or cols == 0:
        raise ValueError(f'OccupancyGrid has {data.size} cells for {rows}x{cols}')
    q = msg.info.origin.orientation
    if abs(q.z) > 1e-9 or abs(q.x) > 1e-9 or abs(q.y) > 1e-9:
        raise ValueError('OccupancyGrid origin must not be rotated')
    return (data.reshape(rows, cols).copy(), float(msg.info.resolution),
            (float(msg.info.origin.position.x), float(msg.info.origin.position.y)))


def ns_to_time(ns: int) -> Time:
    """Nanoseconds -> ``builtin_interfaces/Time``."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` -> nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)
