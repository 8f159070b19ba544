"""The omnifuse UDP datagram format, version 1: measurements in from a microcontroller, the estimate back out.

One datagram carries one message. Everything is little-endian, packed (no padding), IEEE-754 doubles; the
byte-by-byte layout with a C sketch for firmware authors is in ``docs/live.md``. In short::

    header (20 bytes)  magic "OF" | version u8 = 1 | type u8 | seq u32 | stamp_ns i64 | payload_len u16 | flags u16
    [frame block]      if FLAG_FRAMES: count u8, then count x (len u8, UTF-8 bytes)
    body               per type, see below

=====  ===============  =====================================================================================
type   role             body
=====  ===============  =====================================================================================
1      joint_states     count u8, 3 reserved bytes; [names: count x (len u8, bytes)] if FLAG_JOINT_NAMES;
                        [position f64 x count] if FLAG_POSITION; [velocity f64 x count] if FLAG_VELOCITY.
                        Without FLAG_JOINT_NAMES joint i is the vehicle description's track i.
2      imu              orientation xyzw, orientation cov, gyro xyz, gyro cov, accel xyz, accel cov (f64);
                        covariances are 3 diagonal values, or 9 row-major with FLAG_FULL_COVARIANCE.
                        FLAG_NO_ORIENTATION: the IMU gives no orientation (ROS: covariance[0] = -1).
3      wheel_odom       twist v_x v_y v_z w_x w_y w_z (f64), covariance 6 diagonal or 36 (FLAG_FULL_COVARIANCE)
4      estimate         x, y, yaw, v_x, v_y, omega, pose cov 3x3 (x, y, yaw), twist cov 3x3 (f64, row-major)
=====  ===============  =====================================================================================

Validation is strict: anything that is not exactly a well-formed version-1 datagram with finite, in-range
values raises :class:`DatagramError`, whose ``kind`` (one of :data:`ERROR_KINDS`) the receiver counts before
dropping the datagram. Decoding never raises anything else, whatever the bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator import Estimate
from omnifuse.geometry import quat_norm
from omnifuse.messages import (
    NO_ORIENTATION9,
    ROLE_ESTIMATE,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_WHEEL_ODOM,
    ZERO36,
    Imu,
    JointState,
    Odometry,
)

MAGIC = b"OF"
VERSION = 1

TYPE_JOINT_STATE = 1
TYPE_IMU = 2
TYPE_WHEEL_TWIST = 3
TYPE_ESTIMATE = 4
TYPE_OF_ROLE = {ROLE_JOINT_STATES: TYPE_JOINT_STATE, ROLE_IMU: TYPE_IMU, ROLE_WHEEL_ODOM: TYPE_WHEEL_TWIST,
                ROLE_ESTIMATE: TYPE_ESTIMATE}
ROLE_OF_TYPE = {t: r for r, t in TYPE_OF_ROLE.items()}

FLAG_FRAMES = 1 << 0            # a frame-name block follows the header
FLAG_FULL_COVARIANCE = 1 << 1   # imu: 3x3 covariances; wheel_odom: 6x6
FLAG_NO_ORIENTATION = 1 << 2    # imu: no orientation (covariance[0] = -1)
FLAG_JOINT_NAMES = 1 << 3       # joint_states: names inline instead of the vehicle's track order
FLAG_POSITION = 1 << 4          # joint_states: motor angles present
FLAG_VELOCITY = 1 << 5          # joint_states: motor rates present
_ALLOWED_FLAGS = {
    TYPE_JOINT_STATE: FLAG_FRAMES | FLAG_JOINT_NAMES | FLAG_POSITION | FLAG_VELOCITY,
    TYPE_IMU: FLAG_FRAMES | FLAG_FULL_COVARIANCE | FLAG_NO_ORIENTATION,
    TYPE_WHEEL_TWIST: FLAG_FRAMES | FLAG_FULL_COVARIANCE,
    TYPE_ESTIMATE: 0,
}
_FRAME_COUNT = {TYPE_JOINT_STATE: 1, TYPE_IMU: 1, TYPE_WHEEL_TWIST: 2}

HEADER = struct.Struct("<2sBBIqHH")
HEADER_SIZE = HEADER.size  # 20
MAX_DATAGRAM = 1472  # one Ethernet frame's UDP payload: never fragmented
MAX_JOINTS = 32
MAX_NAME_BYTES = 63
SEQ_MODULO = 1 << 32
MAX_STAMP_NS = (1 << 31) * 1_000_000_000 - 1  # a ROS 2 stamp: int32 seconds (builtin_interfaces/Time), ~2038

# Ranges (SI): beyond these a value is a corrupt datagram, not a measurement.
MAX_MOTOR_ANGLE_RAD = 1e9
MAX_MOTOR_RATE_RADPS = 1e5
MAX_GYRO_RADPS = 200.0
MAX_ACCEL_MPS2 = 2000.0
MAX_SPEED_MPS = 100.0
MAX_POSITION_M = 1e7
QUAT_NORM_TOLERANCE = 1e-2

ERROR_KINDS = ("bad_magic", "unsupported_version", "unknown_type", "malformed", "oversized", "out_of_range")

_U8 = struct.Struct("<B")
_JOINT_HEAD = struct.Struct("<B3x")
_IMU_DIAG = struct.Struct("<19d")
_IMU_FULL = struct.Struct("<37d")
_TWIST_DIAG = struct.Struct("<12d")
_TWIST_FULL = struct.Struct("<42d")
_ESTIMATE = struct.Struct("<24d")


class DatagramError(OmnifuseError):
    """A datagram that is not a valid version-1 omnifuse datagram; ``kind`` is one of :data:`ERROR_KINDS`."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"datagram {kind}: {message}")
        self.kind = kind


@dataclass(frozen=True, slots=True)
class Context:
    """What a decoder needs that a compact datagram leaves out: the track names and the default frame ids."""

    joint_names: tuple[str, ...] = ()
    imu_frame_id: str = "base_link"
    odom_frame_id: str = "odom"
    base_frame_id: str = "base_link"


DEFAULT_CONTEXT = Context()


@dataclass(frozen=True, slots=True)
class Datagram:
    """A decoded datagram: its header fields, the role and the message (an :class:`Estimate` for type 4)."""

    msg_type: int
    seq: int
    stamp_ns: int
    role: str
    message: JointState | Imu | Odometry | Estimate


# ---------------------------------------------------------------------------------------------------------------
# encoding


def _header(msg_type: int, seq: int, stamp_ns: int, flags: int, payload: bytes) -> bytes:
    if not 0 < stamp_ns <= MAX_STAMP_NS:
        raise DatagramError("out_of_range", f"stamp_ns {stamp_ns} must be positive and fit a ROS stamp "
                                            f"(int32 seconds, at most {MAX_STAMP_NS})")
    data = HEADER.pack(MAGIC, VERSION, msg_type, seq % SEQ_MODULO, stamp_ns, len(payload), flags) + payload
    if len(data) > MAX_DATAGRAM:
        raise DatagramError("oversized", f"{len(data)} bytes > {MAX_DATAGRAM}")
    return data


def _name_bytes(name: str) -> bytes:
    if not name.isprintable():
        raise DatagramError("malformed", f"name {name!r} has control characters")
    raw = name.encode("utf-8")
    if len(raw) > MAX_NAME_BYTES:
        raise DatagramError("out_of_range", f"name {name!r} is longer than {MAX_NAME_BYTES} bytes")
    return _U8.pack(len(raw)) + raw


def _frames(names: tuple[str, ...], defaults: tuple[str, ...]) -> tuple[int, bytes]:
    if names == defaults:
        return 0, b""
    return FLAG_FRAMES, _U8.pack(len(names)) + b"".join(_name_bytes(n) for n in names)


def _is_diagonal(cov: tuple[float, ...], n: int) -> bool:
    return all(cov[i * n + j] == 0.0 for i in range(n) for j in range(n) if i != j)


def _diag(cov: tuple[float, ...], n: int) -> list[float]:
    return [cov[i * n + i] for i in range(n)]


def encode_joint_state(msg: JointState, seq: int, ctx: Context = DEFAULT_CONTEXT) -> bytes:
    """Type 1. Uses the compact index form when ``msg.name`` is exactly ``ctx.joint_names``."""
    n = len(msg.name)
    if not 0 < n <= MAX_JOINTS:
        raise DatagramError("out_of_range", f"joint_states with {n} joints (1..{MAX_JOINTS} allowed)")
    flags, frames = _frames((msg.frame_id,), ("",))
    body = _JOINT_HEAD.pack(n)
    if tuple(msg.name) != ctx.joint_names:
        flags |= FLAG_JOINT_NAMES
        body += b"".join(_name_bytes(name) for name in msg.name)
    for flag, values, what in ((FLAG_POSITION, msg.position, "position"), (FLAG_VELOCITY, msg.velocity, "velocity")):
        if values:
            if len(values) != n:
                raise DatagramError("malformed", f"joint_states {what} has {len(values)} values for {n} names")
            flags |= flag
            body += struct.pack(f"<{n}d", *values)
    return _header(TYPE_JOINT_STATE, seq, msg.stamp_ns, flags, frames + body)


def encode_imu(msg: Imu, seq: int, ctx: Context = DEFAULT_CONTEXT) -> bytes:
    """Type 2. Diagonal covariances unless one of the three has off-diagonal terms."""
    flags, frames = _frames((msg.frame_id,), (ctx.imu_frame_id,))
    covs = (msg.orientation_covariance, msg.angular_velocity_covariance, msg.linear_acceleration_covariance)
    if not msg.has_orientation:
        flags |= FLAG_NO_ORIENTATION
    # The ROS "absent" marker (-1, 0, ...) is diagonal; anything else with off-diagonal terms goes in full.
    if all(_is_diagonal(c, 3) for c in covs):
        values = [*msg.orientation, *_diag(covs[0], 3), *msg.angular_velocity, *_diag(covs[1], 3),
                  *msg.linear_acceleration, *_diag(covs[2], 3)]
        body = _IMU_DIAG.pack(*values)
    else:
        flags |= FLAG_FULL_COVARIANCE
        body = _IMU_FULL.pack(*msg.orientation, *covs[0], *msg.angular_velocity, *covs[1],
                              *msg.linear_acceleration, *covs[2])
    return _header(TYPE_IMU, seq, msg.stamp_ns, flags, frames + body)


def encode_wheel_twist(msg: Odometry, seq: int, ctx: Context = DEFAULT_CONTEXT) -> bytes:
    """Type 3: the twist of an Odometry and its covariance (the pose is not sent: the pipeline uses the twist)."""
    flags, frames = _frames((msg.frame_id, msg.child_frame_id), (ctx.odom_frame_id, ctx.base_frame_id))
    if _is_diagonal(msg.twist_covariance, 6):
        body = _TWIST_DIAG.pack(*msg.linear, *msg.angular, *_diag(msg.twist_covariance, 6))
    else:
        flags |= FLAG_FULL_COVARIANCE
        body = _TWIST_FULL.pack(*msg.linear, *msg.angular, *msg.twist_covariance)
    return _header(TYPE_WHEEL_TWIST, seq, msg.stamp_ns, flags, frames + body)


def encode_estimate(estimate: Estimate, seq: int) -> bytes:
    """Type 4: the estimate for the robot's controller (diagnostics stay on the host)."""
    values = [estimate.x, estimate.y, estimate.yaw, *np.asarray(estimate.twist, float).ravel().tolist(),
              *np.asarray(estimate.pose_covariance, float).ravel().tolist(),
              *np.asarray(estimate.twist_covariance, float).ravel().tolist()]
    return _header(TYPE_ESTIMATE, seq, estimate.stamp_ns, 0, _ESTIMATE.pack(*values))


def encode(role: str, msg: JointState | Imu | Odometry | Estimate, seq: int, ctx: Context = DEFAULT_CONTEXT) -> bytes:
    """Encode a message of one of the roles in :data:`TYPE_OF_ROLE`."""
    if role == ROLE_JOINT_STATES and isinstance(msg, JointState):
        return encode_joint_state(msg, seq, ctx)
    if role == ROLE_IMU and isinstance(msg, Imu):
        return encode_imu(msg, seq, ctx)
    if role == ROLE_WHEEL_ODOM and isinstance(msg, Odometry):
        return encode_wheel_twist(msg, seq, ctx)
    if role == ROLE_ESTIMATE and isinstance(msg, Estimate):
        return encode_estimate(msg, seq)
    raise DatagramError("unknown_type", f"no datagram type for role {role!r} with {type(msg).__name__}")


# ---------------------------------------------------------------------------------------------------------------
# decoding


class _Cursor:
    """Reads a payload front to back; running past its end is a malformed datagram."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes, pos: int) -> None:
        self.data = data
        self.pos = pos

    def take(self, n: int) -> bytes:
        end = self.pos + n
        if end > len(self.data):
            raise DatagramError("malformed", f"payload ends at byte {len(self.data)}, needs {end}")
        chunk = self.data[self.pos:end]
        self.pos = end
        return chunk

    def unpack(self, fmt: struct.Struct) -> tuple:
        return fmt.unpack(self.take(fmt.size))

    def doubles(self, n: int) -> tuple[float, ...]:
        return struct.unpack(f"<{n}d", self.take(8 * n))

    def name(self) -> str:
        (length,) = self.unpack(_U8)
        if length > MAX_NAME_BYTES:
            raise DatagramError("out_of_range", f"name of {length} bytes > {MAX_NAME_BYTES}")
        try:
            name = self.take(length).decode("utf-8")
        except UnicodeDecodeError:
            raise DatagramError("malformed", "name is not UTF-8") from None
        if not name.isprintable():  # control characters (NUL, escapes, newlines) go into recordings and terminals
            raise DatagramError("malformed", f"name {name!r} has control characters")
        return name


def _check(values: tuple[float, ...] | list[float], limit: float, what: str) -> None:
    for v in values:
        if not math.isfinite(v) or abs(v) > limit:
            raise DatagramError("out_of_range", f"{what} value {v!r} outside +-{limit:g}")


def _check_cov(values: tuple[float, ...], n: int, what: str, absent_marker: bool = False) -> None:
    _check(values, 1e12, what)
    start = 1 if absent_marker and values[0] == -1.0 else 0
    for i in range(start, n):
        if values[i * n + i] < 0.0:
            raise DatagramError("out_of_range", f"{what} has a negative variance {values[i * n + i]!r}")


def _full(diag: tuple[float, ...] | list[float], n: int) -> tuple[float, ...]:
    out = [0.0] * (n * n)
    for i, v in enumerate(diag):
        out[i * n + i] = float(v)
    return tuple(out)


def decode(data: bytes, ctx: Context = DEFAULT_CONTEXT) -> Datagram:
    """Decode one datagram; raises :class:`DatagramError` (and nothing else) for anything invalid."""
    if len(data) > MAX_DATAGRAM:
        raise DatagramError("oversized", f"{len(data)} bytes > {MAX_DATAGRAM}")
    if len(data) < HEADER_SIZE:
        raise DatagramError("malformed", f"{len(data)} bytes, shorter than the {HEADER_SIZE}-byte header")
    magic, version, msg_type, seq, stamp_ns, payload_len, flags = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DatagramError("bad_magic", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise DatagramError("unsupported_version", f"version {version}, this omnifuse reads {VERSION}")
    if msg_type not in ROLE_OF_TYPE:
        raise DatagramError("unknown_type", f"type {msg_type}")
    if payload_len != len(data) - HEADER_SIZE:
        raise DatagramError("malformed", f"payload_len {payload_len} but {len(data) - HEADER_SIZE} bytes follow")
    if flags & ~_ALLOWED_FLAGS[msg_type]:
        raise DatagramError("malformed", f"flags 0x{flags:04x} not defined for type {msg_type}")
    if not 0 < stamp_ns <= MAX_STAMP_NS:  # beyond: the recording (ROS int32 seconds) could not store it
        raise DatagramError("out_of_range", f"stamp_ns {stamp_ns} must be positive and at most {MAX_STAMP_NS} "
                                            "(a ROS stamp: int32 seconds)")
    cur = _Cursor(data, HEADER_SIZE)
    frames: tuple[str, ...] | None = None
    if flags & FLAG_FRAMES:
        (count,) = cur.unpack(_U8)
        if count != _FRAME_COUNT[msg_type]:
            raise DatagramError("malformed", f"{count} frame names for type {msg_type} "
                                             f"(expects {_FRAME_COUNT[msg_type]})")
        frames = tuple(cur.name() for _ in range(count))
    if msg_type == TYPE_JOINT_STATE:
        message: JointState | Imu | Odometry | Estimate = _decode_joint_state(cur, stamp_ns, flags, frames, ctx)
    elif msg_type == TYPE_IMU:
        message = _decode_imu(cur, stamp_ns, flags, frames, ctx)
    elif msg_type == TYPE_WHEEL_TWIST:
        message = _decode_wheel_twist(cur, stamp_ns, flags, frames, ctx)
    else:
        message = _decode_estimate(cur, stamp_ns)
    if cur.pos != len(data):
        raise DatagramError("malformed", f"{len(data) - cur.pos} trailing bytes after the type-{msg_type} body")
    return Datagram(msg_type, seq, stamp_ns, ROLE_OF_TYPE[msg_type], message)


def _decode_joint_state(cur: _Cursor, stamp_ns: int, flags: int, frames: tuple[str, ...] | None,
                        ctx: Context) -> JointState:
    (n,) = cur.unpack(_JOINT_HEAD)
    if not 0 < n <= MAX_JOINTS:
        raise DatagramError("out_of_range", f"joint_states with {n} joints (1..{MAX_JOINTS} allowed)")
    if flags & FLAG_JOINT_NAMES:
        names = tuple(cur.name() for _ in range(n))
        if len(set(names)) != n:
            raise DatagramError("malformed", f"joint_states names repeat: {names}")
    else:
        if n != len(ctx.joint_names):
            raise DatagramError("out_of_range", f"joint_states by track index with {n} joints, the vehicle has "
                                                f"{len(ctx.joint_names)} tracks")
        names = ctx.joint_names
    position = cur.doubles(n) if flags & FLAG_POSITION else ()
    velocity = cur.doubles(n) if flags & FLAG_VELOCITY else ()
    _check(position, MAX_MOTOR_ANGLE_RAD, "motor angle")
    _check(velocity, MAX_MOTOR_RATE_RADPS, "motor rate")
    return JointState(stamp_ns=stamp_ns, name=names, position=position, velocity=velocity,
                      frame_id=frames[0] if frames else "")


def _decode_imu(cur: _Cursor, stamp_ns: int, flags: int, frames: tuple[str, ...] | None, ctx: Context) -> Imu:
    if flags & FLAG_FULL_COVARIANCE:
        v = cur.unpack(_IMU_FULL)
        q, qc, w, wc, a, ac = v[0:4], v[4:13], v[13:16], v[16:25], v[25:28], v[28:37]
    else:
        v = cur.unpack(_IMU_DIAG)
        q, w, a = v[0:4], v[7:10], v[13:16]
        qc, wc, ac = _full(v[4:7], 3), _full(v[10:13], 3), _full(v[16:19], 3)
    absent = bool(flags & FLAG_NO_ORIENTATION)
    if absent != (qc[0] == -1.0):
        if not absent or flags & FLAG_FULL_COVARIANCE:
            raise DatagramError("malformed", "orientation covariance[0] = -1 disagrees with FLAG_NO_ORIENTATION")
        qc = NO_ORIENTATION9
    _check(q, 2.0, "orientation")
    if not absent and abs(quat_norm(q) - 1.0) > QUAT_NORM_TOLERANCE:
        raise DatagramError("out_of_range", f"orientation quaternion norm {quat_norm(q):.6f} is not 1")
    _check(w, MAX_GYRO_RADPS, "angular velocity")
    _check(a, MAX_ACCEL_MPS2, "linear acceleration")
    _check_cov(qc, 3, "orientation covariance", absent_marker=True)
    _check_cov(wc, 3, "angular velocity covariance", absent_marker=True)
    _check_cov(ac, 3, "linear acceleration covariance", absent_marker=True)
    return Imu(stamp_ns=stamp_ns, frame_id=frames[0] if frames else ctx.imu_frame_id, orientation=q,
               orientation_covariance=qc, angular_velocity=w, angular_velocity_covariance=wc,
               linear_acceleration=a, linear_acceleration_covariance=ac)


def _decode_wheel_twist(cur: _Cursor, stamp_ns: int, flags: int, frames: tuple[str, ...] | None,
                        ctx: Context) -> Odometry:
    if flags & FLAG_FULL_COVARIANCE:
        v = cur.unpack(_TWIST_FULL)
        cov = v[6:42]
    else:
        v = cur.unpack(_TWIST_DIAG)
        cov = _full(v[6:12], 6)
    _check(v[0:3], MAX_SPEED_MPS, "linear velocity")
    _check(v[3:6], MAX_GYRO_RADPS, "angular velocity")
    _check_cov(cov, 6, "twist covariance")
    frame_id, child = frames if frames else (ctx.odom_frame_id, ctx.base_frame_id)
    return Odometry(stamp_ns=stamp_ns, frame_id=frame_id, child_frame_id=child, position=(0.0, 0.0, 0.0),
                    orientation=(0.0, 0.0, 0.0, 1.0), pose_covariance=ZERO36, linear=v[0:3], angular=v[3:6],
                    twist_covariance=cov)


def _decode_estimate(cur: _Cursor, stamp_ns: int) -> Estimate:
    v = cur.unpack(_ESTIMATE)
    _check(v[0:2], MAX_POSITION_M, "position")
    _check(v[2:3], 4 * math.pi, "yaw")
    _check(v[3:5], MAX_SPEED_MPS, "linear velocity")
    _check(v[5:6], MAX_GYRO_RADPS, "yaw rate")
    _check_cov(v[6:15], 3, "pose covariance")
    _check_cov(v[15:24], 3, "twist covariance")
    return Estimate(stamp_ns=stamp_ns, x=v[0], y=v[1], yaw=v[2], twist=np.array(v[3:6]),
                    pose_covariance=np.array(v[6:15]).reshape(3, 3), twist_covariance=np.array(v[15:24]).reshape(3, 3))
