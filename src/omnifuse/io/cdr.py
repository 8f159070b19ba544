"""ROS 2 CDR (XCDR1, as ``ros2 bag`` writes it) for the types of :mod:`omnifuse.io.ros2_types`, to and from
:mod:`omnifuse.messages`.

Hand-written with precompiled ``struct`` formats for the fixed layouts: four of these types are all omnifuse reads
on its hot path (NavSatFix only as a reference), and a direct decoder is several times faster than a generic one
(see tools/bench_replay.py).
The bytes are identical to rosbags' and rclcpp's serialisation (tests/io/test_cdr.py checks against rosbags
and mcap-ros2-support).

Layout rules (OMG CDR): a 4-byte encapsulation header (``00 01`` little endian, ``00 00`` big endian, two option
bytes), then fields in order, each primitive aligned to its size relative to the end of the header; a string is a
uint32 length including its NUL, the bytes and the NUL; a sequence is a uint32 count then the elements (aligned
only when there is at least one).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.io.ros2_types import IMU, JOINT_STATE, NAV_SAT_FIX, ODOMETRY, TF_MESSAGE
from omnifuse.messages import (
    Imu,
    JointState,
    Message,
    NavSatFix,
    NavSatStatus,
    Odometry,
    TFMessage,
    TransformStamped,
)

_HEADER_LE = b"\x00\x01\x00\x00"
_NS = 1_000_000_000


class CdrError(OmnifuseError):
    """A message whose bytes do not decode as the type its channel names."""


# ----------------------------------------------------------------------------------------------------- encoding
def stamp_fields(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time; :class:`CdrError` beyond int32 seconds."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not -(2**31) <= sec < 2**31:
        raise CdrError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 seconds)")
    return sec, nanosec


def _pad(out: bytearray, size: int) -> None:
    rem = (len(out) - 4) % size
    if rem:
        out += b"\x00" * (size - rem)


def _put_string(out: bytearray, text: str) -> None:
    _pad(out, 4)
    raw = text.encode()
    out += struct.pack("<I", len(raw) + 1)
    out += raw
    out += b"\x00"


def _put_header(out: bytearray, stamp_ns: int, frame_id: str) -> None:
    out += struct.pack("<iI", *stamp_fields(stamp_ns))
    _put_string(out, frame_id)


def _put_doubles(out: bytearray, values: tuple[float, ...] | list[float], fmt: str) -> None:
    _pad(out, 8)
    out += struct.pack(fmt, *values)


def _put_double_seq(out: bytearray, values: tuple[float, ...]) -> None:
    _pad(out, 4)
    out += struct.pack("<I", len(values))
    if values:
        _put_doubles(out, values, f"<{len(values)}d")


def encode_imu(msg: Imu) -> bytes:
    out = bytearray(_HEADER_LE)
    _put_header(out, msg.stamp_ns, msg.frame_id)
    _put_doubles(out, (*msg.orientation, *msg.orientation_covariance, *msg.angular_velocity,
                       *msg.angular_velocity_covariance, *msg.linear_acceleration,
                       *msg.linear_acceleration_covariance), "<37d")
    return bytes(out)


def encode_joint_state(msg: JointState) -> bytes:
    out = bytearray(_HEADER_LE)
    _put_header(out, msg.stamp_ns, msg.frame_id)
    _pad(out, 4)
    out += struct.pack("<I", len(msg.name))
    for name in msg.name:
        _put_string(out, name)
    _put_double_seq(out, msg.position)
    _put_double_seq(out, msg.velocity)
    _put_double_seq(out, msg.effort)
    return bytes(out)


def encode_odometry(msg: Odometry) -> bytes:
    out = bytearray(_HEADER_LE)
    _put_header(out, msg.stamp_ns, msg.frame_id)
    _put_string(out, msg.child_frame_id)
    _put_doubles(out, (*msg.position, *msg.orientation, *msg.pose_covariance, *msg.linear, *msg.angular,
                       *msg.twist_covariance), "<85d")
    return bytes(out)


def encode_tf_message(msg: TFMessage) -> bytes:
    out = bytearray(_HEADER_LE)
    out += struct.pack("<I", len(msg.transforms))
    for tf in msg.transforms:
        _pad(out, 4)
        _put_header(out, tf.stamp_ns, tf.frame_id)
        _put_string(out, tf.child_frame_id)
        _put_doubles(out, (*tf.translation, *tf.rotation), "<7d")
    return bytes(out)


def encode_nav_sat_fix(msg: NavSatFix) -> bytes:
    out = bytearray(_HEADER_LE)
    _put_header(out, msg.stamp_ns, msg.frame_id)
    out += struct.pack("<b", msg.status.status)
    _pad(out, 2)
    out += struct.pack("<H", msg.status.service)
    _put_doubles(out, (msg.latitude, msg.longitude, msg.altitude, *msg.position_covariance), "<12d")
    out += struct.pack("<B", msg.position_covariance_type)
    return bytes(out)


_PLANAR_COVARIANCE = "2d24xd" "2d24xd" "144x" "2d24xd"
"""A 6x6 covariance over (x, y, z, roll, pitch, yaw) of which only the (x, y, yaw) block is set: its nine values,
the zeros as pad bytes (0.0 is eight zero bytes)."""


class PlanarPoseEncoder:
    """nav_msgs/Odometry and tf2_msgs/TFMessage bytes of planar poses between two fixed frames, one precompiled
    ``struct`` pack per message (an estimate's /omnifuse/odom and /tf on the replay's output path).

    The bytes are :func:`encode_odometry`'s and :func:`encode_tf_message`'s of the same messages (z, roll, pitch
    and their covariances zero; tests/io/test_cdr.py compares them): the block of frame names between the stamp
    and the doubles comes from those encoders once, and the zeros are pad bytes. ``odometry_format`` and
    ``transform_format`` are the two ``struct`` formats, whose values are ``odometry_head`` (or
    ``transform_head``), the stamp's seconds and nanoseconds, the frame names, then the floats of
    :meth:`odometry` (or :meth:`transform`) in order: a writer that packs the message records itself
    (:class:`omnifuse.io.mcap_writer.MessageGroup`) uses them.
    """

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        zero = (0.0,) * 36
        odom = encode_odometry(Odometry(0, frame_id, child_frame_id, (0.0,) * 3, (0.0,) * 4, zero, (0.0,) * 3,
                                        (0.0,) * 3, zero))
        names = odom[12:-85 * 8]
        self.odometry_format = (f"<4siI{len(names)}s" "2d8x4d" + _PLANAR_COVARIANCE + "2d8x16xd"
                                + _PLANAR_COVARIANCE)
        self._odometry = struct.Struct(self.odometry_format)
        self.odometry_head = odom[:4]
        self.odometry_names = names
        tf = encode_tf_message(TFMessage((TransformStamped(0, frame_id, child_frame_id, (0.0,) * 3, (0.0,) * 4),)))
        tf_names = tf[16:-7 * 8]
        self.transform_format = f"<8siI{len(tf_names)}s2d8x4d"
        self._transform = struct.Struct(self.transform_format)
        self.transform_head = tf[:8]
        self.transform_names = tf_names

    def odometry(self, stamp_ns: int, x: float, y: float, orientation: tuple[float, float, float, float],
                 pose_covariance: list[float], twist: list[float], twist_covariance: list[float]) -> bytes:
        """Pose (x, y, orientation), twist (v_x, v_y, omega); both covariances row-major 3x3 over (x, y, yaw)."""
        vx, vy, omega = twist
        return self._odometry.pack(self.odometry_head, *stamp_fields(stamp_ns), self.odometry_names, x, y, *orientation,
                                   *pose_covariance, vx, vy, omega, *twist_covariance)

    def transform(self, stamp_ns: int, x: float, y: float, rotation: tuple[float, float, float, float]) -> bytes:
        """A TFMessage of one transform: translation (x, y, 0), ``rotation``."""
        return self._transform.pack(self.transform_head, *stamp_fields(stamp_ns), self.transform_names, x, y, *rotation)


_ENCODERS: dict[type, Callable] = {
    Imu: encode_imu, JointState: encode_joint_state, Odometry: encode_odometry, TFMessage: encode_tf_message,
    NavSatFix: encode_nav_sat_fix,
}


def encode(msg: Message) -> bytes:
    """The CDR bytes (little endian, with the encapsulation header) of a message dataclass."""
    try:
        return _ENCODERS[type(msg)](msg)
    except KeyError:
        raise TypeError(f"cannot encode {type(msg).__name__} as a ROS 2 message") from None


# ----------------------------------------------------------------------------------------------------- decoding
class _Formats:
    """Precompiled structs for one byte order."""

    def __init__(self, order: str) -> None:
        self.head = struct.Struct(order + "iII")      # stamp sec, nanosec, frame_id length
        self.u32 = struct.Struct(order + "I")
        self.imu = struct.Struct(order + "37d")
        self.odom = struct.Struct(order + "85d")
        self.tf = struct.Struct(order + "7d")
        self.i8 = struct.Struct(order + "b")
        self.u16 = struct.Struct(order + "H")
        self.nav_fix = struct.Struct(order + "12dB")
        self.order = order
        self.doubles: dict[int, struct.Struct] = {}

    def double_array(self, n: int) -> struct.Struct:
        known = self.doubles.get(n)
        if known is None:
            known = struct.Struct(f"{self.order}{n}d")
            if len(self.doubles) < 64:
                self.doubles[n] = known
        return known


_LE = _Formats("<")
_BE = _Formats(">")


def _formats(data: bytes | memoryview) -> _Formats:
    kind = data[1] if len(data) >= 4 else -1
    if kind == 1:
        return _LE
    if kind == 0:
        return _BE
    raise CdrError(f"not a CDR message (encapsulation header {bytes(data[:4]).hex() or 'missing'})")


def _align(pos: int, size: int) -> int:
    rem = (pos - 4) % size
    return pos + size - rem if rem else pos


def _string_at(f: _Formats, data: bytes | memoryview, pos: int) -> tuple[str, int]:
    pos = _align(pos, 4)
    (n,) = f.u32.unpack_from(data, pos)
    pos += 4
    end = pos + n
    if n == 0 or end > len(data):
        raise CdrError("string runs past the end of the message")
    return bytes(data[pos:end - 1]).decode("utf-8", "replace"), end


def _header_at(f: _Formats, data: bytes | memoryview, pos: int) -> tuple[int, str, int]:
    """(stamp_ns, frame_id, next position) of a std_msgs/Header at ``pos`` (4-aligned)."""
    sec, nanosec, n = f.head.unpack_from(data, pos)
    start = pos + 12
    end = start + n
    if n == 0 or end > len(data):
        raise CdrError("frame_id runs past the end of the message")
    return sec * _NS + nanosec, bytes(data[start:end - 1]).decode("utf-8", "replace"), end


def _double_seq_at(f: _Formats, data: bytes | memoryview, pos: int) -> tuple[tuple[float, ...], int]:
    rem = (pos - 4) & 3
    if rem:
        pos += 4 - rem
    (n,) = f.u32.unpack_from(data, pos)
    pos += 4
    if n == 0:
        return (), pos
    if (pos - 4) & 7:
        pos += 4
    end = pos + 8 * n
    if end > len(data):
        raise CdrError("float64 sequence runs past the end of the message")
    return f.double_array(n).unpack_from(data, pos), end


def _decode_imu_generic(data: bytes | memoryview) -> Imu:
    f = _formats(data)
    stamp_ns, frame_id, pos = _header_at(f, data, 4)
    v = f.imu.unpack_from(data, _align(pos, 8))
    return Imu(stamp_ns, frame_id, v[0:4], v[4:13], v[13:16], v[16:25], v[25:28], v[28:37])


_last_names: list = [None, b"", ()]  # byte order, the name block's bytes, the names: joint names rarely change


def _decode_joint_state_generic(data: bytes | memoryview) -> JointState:
    f = _formats(data)
    stamp_ns, frame_id, pos = _header_at(f, data, 4)
    pos = _align(pos, 4)
    order, block, cached = _last_names
    if order is f and data[pos:pos + len(block)] == block:
        names, pos = cached, pos + len(block)
    else:
        start = pos
        (count,) = f.u32.unpack_from(data, pos)
        pos += 4
        if count > len(data):
            raise CdrError("joint name count larger than the message")
        parsed = []
        for _ in range(count):
            name, pos = _string_at(f, data, pos)
            parsed.append(name)
        names = tuple(parsed)
        _last_names[:] = [f, bytes(data[start:pos]), names]
    position, pos = _double_seq_at(f, data, pos)
    velocity, pos = _double_seq_at(f, data, pos)
    effort, pos = _double_seq_at(f, data, pos)
    return JointState(stamp_ns, names, position, velocity, effort, frame_id)


# --- the two hot types: one precompiled struct per layout -----------------------------------------------------
# A message's layout (where each field sits) depends only on its byte order and the sizes of its variable parts
# (the frame_id's length; for JointState the joint names and the three sequences' lengths), which stay the same
# message after message. decode_imu and decode_joint_state keep the layout of the last message as one struct of
# the whole message (alignment as pad bytes) and unpack it in one call; the sizes it reads back (and for
# JointState the name block's bytes) must be the ones the layout was made for, else the message goes through the
# generic decoder above, which is the reference (tests/io/test_cdr.py compares the two on hostile bytes), and its
# layout is learnt.

_MAX_LAYOUTS = 64  # layouts kept per type (a stream of ever-changing layouts stays bounded)
_frame_ids: dict[bytes, str] = {}  # frame_id bytes (with the NUL) -> the str the generic decoder makes of them


def _frame_id(raw: bytes) -> str:
    text = _frame_ids.get(raw)
    if text is None:
        text = raw[:-1].decode("utf-8", "replace")
        if len(_frame_ids) < _MAX_LAYOUTS:
            _frame_ids[raw] = text
    return text


def _pad_to(fmt: list[str], pos: int, size: int) -> int:
    """Append the pad bytes that align ``pos`` to ``size`` (relative to the end of the encapsulation header)."""
    aligned = _align(pos, size)
    if aligned > pos:
        fmt.append(f"{aligned - pos}x")
    return aligned


_SHARED_MISSES = 256  # covariance blocks not found in a layout's cache before it stops looking them up


class _ImuLayout:
    """One Imu layout: ``whole`` unpacks the message with its three covariances as raw bytes (``covs`` maps those
    to the tuples of floats, shared by every message that carries the same bytes: covariances rarely change, and
    the same bytes are the same floats, bit for bit), ``plain`` with every float (once the covariances are seen
    to change too often for the sharing to pay)."""

    __slots__ = ("covs", "frame", "kind", "last", "misses", "n", "nine", "plain", "whole")

    def __init__(self, kind: int, n: int) -> None:
        # header, sec, nanosec, frame_id length n, frame_id (n bytes with its NUL), pad, the 37 doubles
        order = "<" if kind == 1 else ">"
        fmt = [order, f"4xiII{n}s"]
        _pad_to(fmt, 16 + n, 8)
        head = "".join(fmt)
        self.kind, self.n = kind, n
        self.plain = struct.Struct(head + "37d")
        self.whole = struct.Struct(head + "4d72s3d72s3d72s")
        self.nine = struct.Struct(order + "9d")
        self.covs: dict[bytes, tuple[float, ...]] = {}
        self.misses = 0
        # the last message's frame_id and covariances, bytes and values: compared before any lookup (hashing
        # the bytes of every message would cost more)
        self.frame: tuple[bytes | None, str] = (None, "")
        self.last: list[Any] = [None, (), None, (), None, ()]

    def covariance(self, slot: int, raw: bytes) -> tuple[float, ...]:
        """The nine floats of ``raw``, a covariance's bytes unlike the last message's in its ``slot`` (0, 2, 4)."""
        values = self.covs.get(raw)
        if values is None:
            values = self.nine.unpack(raw)
            self.misses += 1
            if len(self.covs) < _MAX_LAYOUTS:
                self.covs[raw] = values
        self.last[slot:slot + 2] = raw, values
        return values


_imu_layouts: dict[tuple[int, int], _ImuLayout] = {}
_imu_last: list[_ImuLayout | None] = [None]


def decode_imu(data: bytes | memoryview) -> Imu:
    layout = _imu_last[0]
    if layout is not None and len(data) >= layout.plain.size and data[1] == layout.kind:
        if layout.misses < _SHARED_MISSES:
            v = layout.whole.unpack_from(data)
            if v[2] == layout.n:
                raw = v[3]
                last_raw, frame_id = layout.frame
                if raw != last_raw:
                    frame_id = _frame_ids.get(raw)
                    if frame_id is None:
                        frame_id = _frame_id(raw)
                    layout.frame = (raw, frame_id)
                b1, c1, b2, c2, b3, c3 = layout.last
                if v[8] != b1:
                    c1 = layout.covariance(0, v[8])
                if v[12] != b2:
                    c2 = layout.covariance(2, v[12])
                if v[16] != b3:
                    c3 = layout.covariance(4, v[16])
                return Imu(v[0] * _NS + v[1], frame_id, v[4:8], c1, v[9:12], c2, v[13:16], c3)
        else:
            v = layout.plain.unpack_from(data)
            if v[2] == layout.n:
                raw = v[3]
                frame_id = _frame_ids.get(raw)
                if frame_id is None:
                    frame_id = _frame_id(raw)
                return Imu(v[0] * _NS + v[1], frame_id, v[4:8], v[8:17], v[17:20], v[20:29], v[29:32], v[32:41])
    msg = _decode_imu_generic(data)
    kind = data[1]
    (n,) = (_LE if kind == 1 else _BE).u32.unpack_from(data, 12)
    layout = _imu_layouts.get((kind, n))
    if layout is None:
        layout = _ImuLayout(kind, n)
        if len(_imu_layouts) < _MAX_LAYOUTS:
            _imu_layouts[(kind, n)] = layout
    _imu_last[0] = layout
    return msg


class _JointLayout:
    __slots__ = ("block", "counts", "frame", "kind", "n", "names", "whole")

    def __init__(self, kind: int, n: int, block: bytes, names: tuple[str, ...], counts: tuple[int, int, int]) -> None:
        # header, sec, nanosec, frame_id length n, frame_id, pad, the name block (count and strings, as bytes),
        # then per sequence: pad, its count, and (if any) pad and the doubles
        fmt = ["<" if kind == 1 else ">", f"4xiII{n}s"]
        pos = _pad_to(fmt, 16 + n, 4)
        fmt.append(f"{len(block)}s")
        pos += len(block)
        for count in counts:
            pos = _pad_to(fmt, pos, 4) + 4
            fmt.append("I")
            if count:
                pos = _pad_to(fmt, pos, 8) + 8 * count
                fmt.append(f"{count}d")
        self.kind, self.n, self.block, self.names, self.counts = kind, n, block, names, counts
        self.whole = struct.Struct("".join(fmt))
        self.frame: tuple[bytes | None, str] = (None, "")  # the last message's frame_id: bytes, str


_joint_layouts: dict[tuple[int, int, bytes, tuple[int, int, int]], _JointLayout] = {}
_joint_last: list[_JointLayout | None] = [None]


def decode_joint_state(data: bytes | memoryview) -> JointState:
    layout = _joint_last[0]
    if layout is not None and len(data) >= layout.whole.size and data[1] == layout.kind:
        v = layout.whole.unpack_from(data)
        if v[2] == layout.n and v[4] == layout.block:
            n_pos, n_vel, n_eff = layout.counts
            at_vel = 6 + n_pos
            at_eff = at_vel + 1 + n_vel
            if v[5] == n_pos and v[at_vel] == n_vel and v[at_eff] == n_eff:
                raw = v[3]
                last_raw, frame_id = layout.frame
                if raw != last_raw:
                    frame_id = _frame_ids.get(raw)
                    if frame_id is None:
                        frame_id = _frame_id(raw)
                    layout.frame = (raw, frame_id)
                return JointState(v[0] * _NS + v[1], layout.names, v[6:at_vel], v[at_vel + 1:at_eff],
                                  v[at_eff + 1:at_eff + 1 + n_eff], frame_id)
    msg = _decode_joint_state_generic(data)
    _learn_joint_layout(data, msg)
    return msg


def _learn_joint_layout(data: bytes | memoryview, msg: JointState) -> None:
    """The layout of a message the generic decoder read: its name block found again (as that decoder walks it)."""
    kind = data[1]
    f = _LE if kind == 1 else _BE
    (n,) = f.u32.unpack_from(data, 12)
    start = pos = _align(16 + n, 4)
    (count,) = f.u32.unpack_from(data, pos)
    pos += 4
    for _ in range(count):
        _, pos = _string_at(f, data, pos)
    block = bytes(data[start:pos])
    counts = (len(msg.position), len(msg.velocity), len(msg.effort))
    key = (kind, n, block, counts)
    layout = _joint_layouts.get(key)
    if layout is None:
        layout = _JointLayout(kind, n, block, msg.name, counts)
        if len(_joint_layouts) < _MAX_LAYOUTS:
            _joint_layouts[key] = layout
    _joint_last[0] = layout


def decode_odometry(data: bytes | memoryview) -> Odometry:
    f = _formats(data)
    stamp_ns, frame_id, pos = _header_at(f, data, 4)
    child, pos = _string_at(f, data, pos)
    v = f.odom.unpack_from(data, _align(pos, 8))
    return Odometry(stamp_ns, frame_id, child, v[0:3], v[3:7], v[7:43], v[43:46], v[46:49], v[49:85])


def decode_tf_message(data: bytes | memoryview) -> TFMessage:
    f = _formats(data)
    (count,) = f.u32.unpack_from(data, 4)
    if count > len(data):
        raise CdrError("transform count larger than the message")
    pos = 8
    transforms = []
    for _ in range(count):
        stamp_ns, frame_id, pos = _header_at(f, data, _align(pos, 4))
        child, pos = _string_at(f, data, pos)
        pos = _align(pos, 8)
        v = f.tf.unpack_from(data, pos)
        pos += 56
        transforms.append(TransformStamped(stamp_ns, frame_id, child, v[0:3], v[3:7]))
    return TFMessage(tuple(transforms))


def decode_nav_sat_fix(data: bytes | memoryview) -> NavSatFix:
    f = _formats(data)
    stamp_ns, frame_id, pos = _header_at(f, data, 4)
    (status,) = f.i8.unpack_from(data, pos)
    pos = _align(pos + 1, 2)
    (service,) = f.u16.unpack_from(data, pos)
    v = f.nav_fix.unpack_from(data, _align(pos + 2, 8))
    return NavSatFix(stamp_ns, frame_id, NavSatStatus(status, service), v[0], v[1], v[2], v[3:12], v[12])


DECODERS: dict[str, Callable[[bytes | memoryview], Message]] = {
    IMU: decode_imu, JOINT_STATE: decode_joint_state, ODOMETRY: decode_odometry, TF_MESSAGE: decode_tf_message,
    NAV_SAT_FIX: decode_nav_sat_fix,
}
"""Decoder per ROS 2 type name (``sensor_msgs/msg/Imu`` spelling)."""


def decode(ros_type: str, data: bytes | memoryview) -> Message:
    """Decode CDR bytes of ``ros_type``; :class:`CdrError` when they do not fit the type."""
    try:
        decoder = DECODERS[ros_type]
    except KeyError:
        raise CdrError(f"omnifuse does not decode {ros_type}") from None
    try:
        return decoder(data)
    except struct.error as exc:
        raise CdrError(f"{ros_type}: message too short ({len(data)} bytes): {exc}") from None
