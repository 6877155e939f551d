"""The lockstep loop's messages as their serialised bytes: nav_msgs/Odometry and geometry_msgs/AccelStamped.

Every step of the loop is one /odom and one /cmd_accel. Through rclpy's typed path, a nav_msgs/Odometry
is built field by field as Python objects on every take (seven nested messages and two 36-double
covariance arrays) and converted back on every publish. Between two processes that costs more than the
rest of the round trip: a ping-pong of Odometry / AccelStamped measured 440-580 us per round trip and
210-310 us of CPU per process typed, 245-253 us and 125-135 us as bytes (docs/PERFORMANCE.md). The nodes
therefore publish and take these two messages serialised (``publish(bytes)``, ``raw=True``
subscriptions) and read or write only the fields the loop uses, at their offsets in the CDR stream. The
wire carries the same standard messages: any ROS tool sees a normal /odom.

The layout is the OMG CDR (XCDR1) of the ROS 2 middleware: a 4-byte encapsulation header
(``00 01 00 00``: plain CDR, little endian), then the fields in order, each aligned to its own size
counted from the end of that header; a string is a uint32 length (its NUL included) and the bytes. A
writer checks its offsets against rclpy's own serialisation when it is built; a reader falls back to
rclpy's deserialisation for any other encapsulation (big endian, XCDR2), so a foreign publisher is
understood as before.
"""
from __future__ import annotations

import struct

from rclpy.serialization import deserialize_message, serialize_message

CDR_LE = b'\x00\x01'                # plain CDR, little endian: what Fast DDS writes on x86 and ARM
_HEAD = 4                           # the encapsulation header; CDR alignment counts from its end
_STAMP = struct.Struct('<iI')       # builtin_interfaces/Time: int32 sec, uint32 nanosec
_U32 = struct.Struct('<I')
_XY = struct.Struct('<dd')
_COV = 36 * 8                       # a float64[36] covariance

# offsets, after the header's strings, from the first double of the message (aligned to 8)
_ODOM_POSE = 0                      # pose.pose.position x, y (z, then orientation x, y, z, w follow)
_ODOM_TWIST = 7 * 8 + _COV          # twist.twist.linear x, y: after the pose and its covariance
_ODOM_END = _ODOM_TWIST + 6 * 8 + _COV
_ACCEL_END = 6 * 8                  # accel.linear x, y, z, accel.angular x, y, z


class WireError(ValueError):
    """Bytes that are not the message they claim to be."""


def _align(offset: int, size: int) -> int:
    """``offset`` rounded up to a multiple of ``size``, counted from the end of the encapsulation header."""
    return _HEAD + ((offset - _HEAD + size - 1) & -size)


def _string_spans(data, count: int) -> tuple[list[tuple[int, int, int]], int]:
    """The ``count`` strings after the stamp, as (end of what came before, start of the string's bytes,
    its length with the NUL) in absolute offsets, and the end of the last one."""
    end = _HEAD + _STAMP.size
    spans = []
    for _ in range(count):
        start = _align(end, 4)
        if start + 4 > len(data):
            raise WireError('truncated')
        (n,) = _U32.unpack_from(data, start)
        if start + 4 + n > len(data):
            raise WireError('truncated string')
        spans.append((end, start + 4, n))
        end = start + 4 + n
    return spans, end


def _strings(data, count: int) -> tuple[list[str], int]:
    """The ``count`` strings after the stamp, and the offset of the first double after them."""
    spans, end = _string_spans(data, count)
    return [bytes(data[s:s + n]).rstrip(b'\x00').decode() for _, s, n in spans], _align(end, 8)


#: the headers last parsed, per string count: (message length, the bytes from the stamp's end to the first
#: double, the strings, that offset); a publisher's messages repeat their frame ids, so their strings are
#: parsed once, not on every take (a few robots' publishers: a few entries)
_SEEN: dict[int, list[tuple[int, bytes, list[str], int]]] = {1: [], 2: []}
_SEEN_MAX = 16


def _header_strings(data, count: int) -> tuple[list[str], int]:
    """:func:`_strings` of ``data``, from :data:`_SEEN` where its header bytes and length are one seen
    before (the same bytes parse to the same strings and offset)."""
    seen = _SEEN[count]
    size = len(data)
    for length, region, strings, base in seen:
        if length == size and data[_HEAD + _STAMP.size:base] == region:
            return strings, base
    strings, base = _strings(data, count)
    if len(seen) >= _SEEN_MAX:
        del seen[0]
    seen.append((size, bytes(data[_HEAD + _STAMP.size:base]), strings, base))
    return strings, base


def _template(msg, strings: int, tail: int) -> tuple[bytearray, int]:
    """rclpy's serialisation of ``msg`` with its alignment padding zeroed (the serialiser leaves whatever
    was in memory there), and the offset in it of the first double after the header's ``strings``."""
    buf = bytearray(serialize_message(msg))
    if buf[:2] != CDR_LE:
        raise WireError(f'{type(msg).__name__} serialises with encapsulation {bytes(buf[:4]).hex()}, not plain CDR')
    spans, end = _string_spans(buf, strings)
    doubles = _align(end, 8)
    for before, start, _ in spans:               # the padding before each string's length
        buf[before:start - 4] = bytes(start - 4 - before)
    buf[end:doubles] = bytes(doubles - end)       # and before the first double
    if len(buf) != doubles + tail:
        raise WireError(f'{type(msg).__name__} serialises with an unexpected layout ({len(buf)} bytes)')
    return buf, doubles


class OdometryWire:
    """/odom as bytes. ``encode`` fills a template made once for the node's two frame ids with the
    stamp, position and velocity (orientation w = 1, everything else zero); ``decode`` reads stamp,
    frame id, position and velocity from any nav_msgs/Odometry."""

    def __init__(self, frame_id: str, child_frame_id: str):
        from nav_msgs.msg import Odometry
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
        msg.pose.pose.orientation.w = 1.0
        self._buf, self._base = _template(msg, 2, _ODOM_END)
        # the offsets must put the values where rclpy's serialiser reads them (checked once, odd values)
        msg.header.stamp.sec, msg.header.stamp.nanosec = -3, 123456789
        msg.pose.pose.position.x, msg.pose.pose.position.y = 1.25, -2.5
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = 0.125, -7.75
        if deserialize_message(self.encode(-3 * 10**9 + 123456789, 1.25, -2.5, 0.125, -7.75), Odometry) != msg:
            raise WireError('nav_msgs/Odometry: the wire offsets disagree with rclpy\'s serialiser')

    def encode(self, stamp_ns: int, x: float, y: float, vx: float, vy: float) -> bytes:
        buf, base = self._buf, self._base
        _STAMP.pack_into(buf, _HEAD, *divmod(stamp_ns, 1_000_000_000))
        _XY.pack_into(buf, base + _ODOM_POSE, x, y)
        _XY.pack_into(buf, base + _ODOM_TWIST, vx, vy)
        return bytes(buf)

    @staticmethod
    def decode(data: bytes) -> tuple[tuple[int, int], str, tuple[float, float], tuple[float, float]]:
        """((sec, nanosec), frame_id, (x, y), (vx, vy)) of a serialised nav_msgs/Odometry."""
        if data[:2] != CDR_LE:
            from nav_msgs.msg import Odometry
            return odometry_fields(deserialize_message(data, Odometry))
        (frame_id, _), base = _header_strings(data, 2)
        if base + _ODOM_END > len(data):
            raise WireError('truncated nav_msgs/Odometry')
        return (_STAMP.unpack_from(data, _HEAD), frame_id, _XY.unpack_from(data, base + _ODOM_POSE),
                _XY.unpack_from(data, base + _ODOM_TWIST))


def odometry_fields(msg) -> tuple[tuple[int, int], str, tuple[float, float], tuple[float, float]]:
    """:meth:`OdometryWire.decode` of bytes, or the same fields of a nav_msgs/Odometry message object."""
    if isinstance(msg, bytes):
        return OdometryWire.decode(msg)
    return ((msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id,
            (msg.pose.pose.position.x, msg.pose.pose.position.y), (msg.twist.twist.linear.x, msg.twist.twist.linear.y))


def accel_fields(msg) -> tuple[tuple[int, int], str, tuple[float, float]]:
    """:meth:`AccelWire.decode` of bytes, or the same fields of a geometry_msgs/AccelStamped message object."""
    if isinstance(msg, bytes):
        return AccelWire.decode(msg)
    return (msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id, (msg.accel.linear.x,
                                                                                  msg.accel.linear.y)


class AccelWire:
    """/cmd_accel as bytes: ``encode`` writes stamp, frame id and the linear x, y of a
    geometry_msgs/AccelStamped (the rest zero); ``decode`` reads them back."""

    def __init__(self):
        self._frame = None
        self._buf = bytearray()
        self._base = 0

    def _template(self, frame_id: str) -> None:
        from geometry_msgs.msg import AccelStamped
        msg = AccelStamped()
        msg.header.frame_id = frame_id
        self._buf, self._base = _template(msg, 1, _ACCEL_END)
        self._frame = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 999999999
        msg.accel.linear.x, msg.accel.linear.y = -0.5, 3.0625
        if deserialize_message(self.encode((7, 999999999), frame_id, -0.5, 3.0625), AccelStamped) != msg:
            raise WireError('geometry_msgs/AccelStamped: the wire offsets disagree with rclpy\'s serialiser')

    def encode(self, stamp: tuple[int, int], frame_id: str, ax: float, ay: float) -> bytes:
        if frame_id != self._frame:
            self._template(frame_id)
        buf = self._buf
        _STAMP.pack_into(buf, _HEAD, *stamp)
        _XY.pack_into(buf, self._base, ax, ay)
        return bytes(buf)

    @staticmethod
    def decode(data: bytes) -> tuple[tuple[int, int], str, tuple[float, float]]:
        """((sec, nanosec), frame_id, (ax, ay)) of a serialised geometry_msgs/AccelStamped."""
        if data[:2] != CDR_LE:
            from geometry_msgs.msg import AccelStamped
            return accel_fields(deserialize_message(data, AccelStamped))
        (frame_id,), base = _header_strings(data, 1)
        if base + _ACCEL_END > len(data):
            raise WireError('truncated geometry_msgs/AccelStamped')
        return _STAMP.unpack_from(data, _HEAD), frame_id, _XY.unpack_from(data, base)
