"""The loop's messages as bytes (hnav_ros.wire) against rclpy's own serialiser (no rclpy.init)."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))     # test the sources beside this file

from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from hnav_ros.wire import AccelWire, OdometryWire, WireError  # noqa: E402

# frame ids of every length modulo 8 (the doubles' offsets move with them), empty and non-ASCII ones
FRAMES = ['', 'm', 'map', 'odom', 'robot_0/odom', 'a' * 7, 'b' * 8, 'world_frame_xyz', 'karte_ü']


def odometry(frame, child, sec, nsec, x, y, vx, vy, rng=None) -> Odometry:
    m = Odometry()
    m.header.frame_id, m.child_frame_id = frame, child
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.pose.pose.position.x, m.pose.pose.position.y = x, y
    m.pose.pose.orientation.w = 1.0
    m.twist.twist.linear.x, m.twist.twist.linear.y = vx, vy
    if rng is not None:                 # fields the loop does not read: decoding must skip them
        m.pose.pose.position.z, m.pose.pose.orientation.z = rng.normal(size=2)
        m.pose.covariance = rng.normal(size=36)
        m.twist.twist.angular.z = rng.normal()
        m.twist.covariance = rng.normal(size=36)
    return m


@pytest.mark.parametrize('frame', FRAMES)
@pytest.mark.parametrize('child', ['', 'base_link', 'robot_3/base_footprint'])
def test_odometry_encodes_what_rclpy_deserialises_and_decodes_any(frame, child):
    rng = np.random.default_rng(len(frame) * 31 + len(child))
    wire = OdometryWire(frame, child)
    for _ in range(20):
        sec, nsec = int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 10**9))
        x, y, vx, vy = (float(v) for v in rng.normal(scale=1e3, size=4))
        data = wire.encode(sec * 10**9 + nsec, x, y, vx, vy)
        ref = serialize_message(odometry(frame, child, sec, nsec, x, y, vx, vy))
        assert len(data) == len(ref) and deserialize_message(data, Odometry) == odometry(frame, child, sec, nsec,
                                                                                           x, y, vx, vy)
        assert data == wire.encode(sec * 10**9 + nsec, x, y, vx, vy)    # padding zeroed: the same bytes
        full = serialize_message(odometry(frame, child, sec, nsec, x, y, vx, vy, rng))
        assert OdometryWire.decode(full) == ((sec, nsec), frame, (x, y), (vx, vy))


def test_odometry_keeps_every_double_bit_for_bit():
    wire = OdometryWire('map', 'base_link')
    for v in (0.1 + 0.2, -0.0, 5e-324, 1.7976931348623157e308, math.inf, -math.inf):
        (_, _, pos, vel) = OdometryWire.decode(wire.encode(0, v, -v, v, v))
        assert np.array([pos, vel]).tobytes() == np.array([(v, -v), (v, v)]).tobytes()
    (_, _, pos, _) = OdometryWire.decode(wire.encode(0, math.nan, 0.0, 0.0, 0.0))
    assert math.isnan(pos[0])


@pytest.mark.parametrize('frame', FRAMES)
def test_accel_encodes_what_rclpy_deserialises_and_decodes_any(frame):
    rng = np.random.default_rng(len(frame))
    wire = AccelWire()
    for other in (frame, 'x' + frame, frame):          # a new frame id rebuilds the template
        for _ in range(10):
            stamp = (int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 10**9)))
            ax, ay = (float(v) for v in rng.normal(size=2))
            m = AccelStamped()
            m.header.frame_id = other
            m.header.stamp.sec, m.header.stamp.nanosec = stamp
            m.accel.linear.x, m.accel.linear.y = ax, ay
            data = wire.encode(stamp, other, ax, ay)
            assert len(data) == len(serialize_message(m)) and deserialize_message(data, AccelStamped) == m
            m.accel.linear.z, m.accel.angular.x = rng.normal(size=2)
            assert AccelWire.decode(serialize_message(m)) == (stamp, other, (ax, ay))


def test_other_encapsulations_fall_back_to_rclpy():
    """A big-endian (or any non-plain-LE) stream is handed to rclpy's deserialiser: a foreign publisher is
    understood as before. Built by hand here: byte-swapped CDR of the same message."""
    import struct
    body = bytearray()
    body += struct.pack('>iI', 12, 34) + struct.pack('>I', 4) + b'map\x00'
    body += struct.pack('>I', 1) + b'\x00'
    body += b'\x00' * ((-len(body)) % 8)
    body += struct.pack('>7d', 1.5, -2.0, 0.0, 0.0, 0.0, 0.0, 1.0) + b'\x00' * 288
    body += struct.pack('>6d', 0.25, 0.75, 0.0, 0.0, 0.0, 0.0) + b'\x00' * 288
    data = b'\x00\x00\x00\x00' + bytes(body)
    assert OdometryWire.decode(data) == ((12, 34), 'map', (1.5, -2.0), (0.25, 0.75))


def test_truncated_bytes_are_refused(bad_input):
    data = OdometryWire('map', 'base_link').encode(5, 1.0, 2.0, 3.0, 4.0)
    with bad_input.case('wire: a truncated nav_msgs/Odometry'):
        for cut in (6, 14, 40, len(data) - 300):
            with pytest.raises(WireError, match='truncated'):
                OdometryWire.decode(data[:cut])
    accel = AccelWire().encode((1, 2), 'map', 1.0, 2.0)
    with bad_input.case('wire: a truncated geometry_msgs/AccelStamped'):
        with pytest.raises(WireError, match='truncated'):
            AccelWire.decode(accel[:-8])


def test_decoding_from_remembered_headers_equals_rclpy():
    """decode remembers the headers it parsed: messages of many publishers interleaved (more than it
    keeps), frame ids of one length that differ in one byte, and a truncated message after a good one of
    the same header decode as rclpy's deserialiser says, or are refused."""
    from hnav_ros import wire as wire_mod
    rng = np.random.default_rng(3)
    frames = [f'r{i}/odom' for i in range(wire_mod._SEEN_MAX + 4)] + ['mop', 'map', 'mbp']
    wires = {f: OdometryWire('map', f) for f in frames}
    for _ in range(400):
        f = frames[int(rng.integers(len(frames)))]
        x, y, vx, vy = (float(v) for v in rng.normal(size=4))
        data = wires[f].encode(int(rng.integers(0, 2**40)), x, y, vx, vy)
        got = OdometryWire.decode(data)
        m = deserialize_message(data, Odometry)
        assert got == ((m.header.stamp.sec, m.header.stamp.nanosec), 'map', (x, y), (vx, vy))
        assert m.child_frame_id == f
    good = wires['map'].encode(5, 1.0, 2.0, 3.0, 4.0)
    assert OdometryWire.decode(good)[2] == (1.0, 2.0)
    with pytest.raises(WireError, match='truncated'):
        OdometryWire.decode(good[:-300])
    for f in FRAMES:                                      # the accel header too, frame ids of every length
        a = AccelWire().encode((1, 2), f, 0.5, -0.25)
        assert AccelWire.decode(a) == ((1, 2), f, (0.5, -0.25)) == AccelWire.decode(bytes(a))
