"""The hand-written CDR codec produces rosbags' bytes exactly and decodes them back field for field."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from logs_rosbags import TYPESTORE, from_rosbags, to_rosbags

from omnifuse.io import cdr
from omnifuse.io.ros2_types import TYPE_OF_CLASS
from omnifuse.messages import (
    NO_ORIENTATION9,
    ZERO9,
    Imu,
    JointState,
    NavSatFix,
    NavSatStatus,
    Odometry,
    TFMessage,
    TransformStamped,
)

CASES = [
    Imu(1_700_000_000_123_456_789, "imu_link", (0.1, 0.2, 0.3, 0.9), tuple(float(i) for i in range(9)),
        (0.01, -0.02, 0.5), ZERO9, (0.1, 0.2, 9.81), tuple(float(i) / 7 for i in range(9))),
    Imu(5, "", (0.0, 0.0, 0.0, 1.0), NO_ORIENTATION9, (0.0, 0.0, 0.0), ZERO9, (0.0, 0.0, 0.0), ZERO9),
    JointState(42, ("track_1", "track_22", "t3"), (1.0, 2.0, 3.0), (0.5, -0.5, 0.25), ()),
    JointState(42, ("a",), (), (7.0,), (), "base"),
    JointState(0, (), (), (), ()),
    JointState(-1_500_000_000, ("odd_len",), (1.5,), (), (2.5,), "f"),
    Odometry(99, "odom", "base_link", (1.0, 2.0, 0.0), (0.0, 0.0, 0.38, 0.92), tuple(float(i) for i in range(36)),
             (0.3, 0.1, 0.0), (0.0, 0.0, 0.2), tuple(float(-i) for i in range(36))),
    Odometry(1, "o", "", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0,) * 36, (0.0,) * 3, (0.0,) * 3, (0.0,) * 36),
    TFMessage((TransformStamped(7, "odom", "base_link", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
               TransformStamped(8, "base_link", "imu_link_x", (0.1, 0.0, 0.2), (0.0, 0.7, 0.0, 0.7)))),
    TFMessage(()),
    NavSatFix(1_700_000_000_5, "gps", NavSatStatus(0, 1), 49.0069, 8.4037, 115.25,
              (2.25, 0.0, 0.0, 0.0, 2.25, 0.0, 0.0, 0.0, 9.0), 2),
    NavSatFix(3, "gps_link", NavSatStatus(-1, 15), float("nan"), -122.5, -3.0, (0.0,) * 9, 0),
    NavSatFix(4, "", NavSatStatus(2, 0), -33.9, 151.2, 0.0, tuple(float(i) for i in range(9)), 3),
]


def _same(a, b) -> bool:
    """Equal field for field, NaN equal to NaN (a fix without a position has NaN latitude)."""
    return repr(a) == repr(b)


@pytest.mark.parametrize("msg", CASES, ids=lambda m: type(m).__name__)
def test_encode_gives_rosbags_bytes_and_decodes_back(msg):
    ros_type = TYPE_OF_CLASS[type(msg)]
    expected = bytes(TYPESTORE.serialize_cdr(to_rosbags(msg), ros_type))
    assert cdr.encode(msg) == expected
    assert _same(cdr.decode(ros_type, expected), msg)
    assert _same(from_rosbags(TYPESTORE.deserialize_cdr(cdr.encode(msg), ros_type)), msg)


names = st.lists(st.text(max_size=9), max_size=5).map(tuple)
floats = st.lists(st.floats(allow_nan=False), max_size=5).map(tuple)


@settings(max_examples=150, deadline=None)
@given(stamp=st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1), frame=st.text(max_size=12), name=names,
       position=floats, velocity=floats, effort=floats)
def test_joint_state_round_trip_matches_rosbags(stamp, frame, name, position, velocity, effort):
    msg = JointState(stamp, name, position, velocity, effort, frame)
    data = cdr.encode(msg)
    assert data == bytes(TYPESTORE.serialize_cdr(to_rosbags(msg), "sensor_msgs/msg/JointState"))
    assert cdr.decode("sensor_msgs/msg/JointState", data) == msg


def test_big_endian_cdr_decodes():
    msg = CASES[0]
    data = bytes(TYPESTORE.serialize_cdr(to_rosbags(msg), "sensor_msgs/msg/Imu", little_endian=False))
    assert data[:2] == b"\x00\x00"
    assert cdr.decode("sensor_msgs/msg/Imu", data) == msg


@pytest.mark.parametrize("msg", CASES, ids=lambda m: type(m).__name__)
def test_truncated_message_is_a_clear_error(msg):
    ros_type = TYPE_OF_CLASS[type(msg)]
    data = cdr.encode(msg)
    for cut in range(len(data)):
        with pytest.raises(cdr.CdrError):
            cdr.decode(ros_type, data[:cut])


def test_unknown_type_is_refused():
    with pytest.raises(cdr.CdrError, match="does not decode"):
        cdr.decode("std_msgs/msg/String", b"\x00\x01\x00\x00")


def test_stamp_beyond_int32_seconds_is_a_clear_error():
    with pytest.raises(cdr.CdrError, match="int32 seconds"):
        cdr.encode(JointState(2**31 * 10**9, ("a",), (), (1.0,)))


_FLOAT = st.floats(allow_nan=False, width=64) | st.sampled_from([0.0, -0.0, 1e-300, float("inf")])
_FRAME = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=9)


@settings(max_examples=150, deadline=None)
@given(frame=_FRAME, child=_FRAME, stamp=st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1),
       values=st.lists(_FLOAT, min_size=27, max_size=27))
def test_planar_pose_encoder_gives_the_generic_encoders_bytes(frame, child, stamp, values):
    """The estimate's fast path (PlanarPoseEncoder) packs what encode_odometry and encode_tf_message do, for
    frame names of every length (the alignment of the doubles after them) and signed zeros."""
    x, y, *rest = values
    q, pose, twist, twist_cov = tuple(rest[:4]), rest[4:13], rest[13:16], rest[16:25]

    def six(c):  # the 3x3 over (x, y, yaw) as the 6x6 over (x, y, z, roll, pitch, yaw)
        z = 0.0
        return (c[0], c[1], z, z, z, c[2], c[3], c[4], z, z, z, c[5], *(z,) * 18, c[6], c[7], z, z, z, c[8])

    encoder = cdr.PlanarPoseEncoder(frame, child)
    odom = Odometry(stamp, frame, child, (x, y, 0.0), q, six(pose), (twist[0], twist[1], 0.0),
                    (0.0, 0.0, twist[2]), six(twist_cov))
    assert encoder.odometry(stamp, x, y, q, pose, twist, twist_cov) == cdr.encode(odom)
    tf = TFMessage((TransformStamped(stamp, frame, child, (x, y, 0.0), q),))
    assert encoder.transform(stamp, x, y, q) == cdr.encode(tf)


def test_planar_pose_encoder_refuses_a_stamp_beyond_int32_seconds():
    with pytest.raises(cdr.CdrError, match="int32 seconds"):
        cdr.PlanarPoseEncoder("odom", "base_link").transform(2**31 * 10**9, 0.0, 0.0, (0.0, 0.0, 0.0, 1.0))


def _outcome(decode, data):
    """What a decoder makes of ``data``: the message's repr (NaN equal to NaN), or the exception's type."""
    try:
        return repr(decode(data))
    except Exception as exc:  # the type is compared
        return type(exc).__name__


_HOT = {"imu": (cdr.decode_imu, cdr._decode_imu_generic), "joint": (cdr.decode_joint_state,
                                                                       cdr._decode_joint_state_generic)}
_ANY_FLOAT = st.floats(width=64)
_imus = st.builds(Imu, st.integers(0, 2**31 * 10**9 - 1), _FRAME, st.tuples(*[_ANY_FLOAT] * 4),
                  st.tuples(*[_ANY_FLOAT] * 9), st.tuples(*[_ANY_FLOAT] * 3), st.tuples(*[_ANY_FLOAT] * 9),
                  st.tuples(*[_ANY_FLOAT] * 3), st.tuples(*[_ANY_FLOAT] * 9))
_joints = st.builds(JointState, st.integers(0, 2**31 * 10**9 - 1), names,
                    st.lists(_ANY_FLOAT, max_size=4).map(tuple), st.lists(_ANY_FLOAT, max_size=4).map(tuple),
                    st.lists(_ANY_FLOAT, max_size=2).map(tuple), _FRAME)


@st.composite
def _hostile(draw: st.DrawFn) -> tuple[str, list[bytes]]:
    """Messages of one hot type in a row, a few layouts mixed (so the last layout meets another one), some big
    endian, some cut short, some with a byte changed (a length, a name, the header) or bytes added."""
    kind = draw(st.sampled_from(sorted(_HOT)))
    layouts = draw(st.lists(_imus if kind == "imu" else _joints, min_size=1, max_size=3))
    out = []
    for _ in range(draw(st.integers(1, 12))):
        msg = draw(st.sampled_from(layouts))
        data = bytearray(cdr.encode(msg))
        if draw(st.integers(0, 4)) == 0:
            ros_type = "sensor_msgs/msg/Imu" if kind == "imu" else "sensor_msgs/msg/JointState"
            data = bytearray(TYPESTORE.serialize_cdr(to_rosbags(msg), ros_type, little_endian=False))
        change = draw(st.integers(0, 5))
        if change == 1:
            del data[draw(st.integers(0, len(data))):]
        elif change == 2:
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        elif change == 3:
            data += bytes(draw(st.integers(1, 9)))
        out.append(bytes(data))
    return kind, out


@settings(max_examples=300, deadline=None)
@given(_hostile())
def test_the_one_struct_decoders_give_what_the_generic_ones_give(case):
    """decode_imu and decode_joint_state (one struct per learnt layout) against the generic decoders they fall
    back to, message for message: the same message to the bit, or the same error."""
    kind, messages = case
    fast, generic = _HOT[kind]
    for data in messages:
        for buffer in (data, memoryview(data)):
            assert _outcome(fast, buffer) == _outcome(generic, buffer)


def _bits(msg) -> tuple:
    """A message field for field, floats as their bytes (NaN payloads and signed zeros count)."""
    import dataclasses
    import struct

    def one(v):
        if isinstance(v, float):
            return struct.pack("<d", v)
        if isinstance(v, tuple):
            return tuple(one(x) for x in v)
        return v

    return tuple(one(getattr(msg, f.name)) for f in dataclasses.fields(msg))


@st.composite
def _runs(draw: st.DrawFn) -> tuple[str, list[bytes], bool]:
    """A run of one hot type that repeats one layout (what a log's chunk holds), some with a float field the same
    in every message, and maybe a few hostile ones among them (another layout, big endian, cut, a byte changed,
    bytes added); whether the run is clean."""
    kind = draw(st.sampled_from(sorted(_HOT)))
    first = draw(_imus if kind == "imu" else _joints)
    hostile = draw(st.booleans())
    out = []
    for k in range(draw(st.integers(8, 24))):
        if kind == "imu":
            same = draw(st.booleans())
            msg = Imu(first.stamp_ns // 2 + k, first.frame_id, draw(st.tuples(*[_ANY_FLOAT] * 4)),
                      first.orientation_covariance if same else draw(st.tuples(*[_ANY_FLOAT] * 9)),
                      draw(st.tuples(*[_ANY_FLOAT] * 3)), first.angular_velocity_covariance,
                      first.linear_acceleration, first.linear_acceleration_covariance)
        else:
            msg = JointState(first.stamp_ns // 2 + 7 * k, first.name,
                             tuple(draw(_ANY_FLOAT) for _ in first.position), first.velocity,
                             tuple(draw(_ANY_FLOAT) for _ in first.effort), first.frame_id)
        data = bytearray(cdr.encode(msg))
        if hostile and k and draw(st.integers(0, 5)) == 0:
            change = draw(st.integers(0, 4))
            if change == 0:
                data = bytearray(cdr.encode(draw(_imus if kind == "imu" else _joints)))
            elif change == 1:
                del data[draw(st.integers(0, len(data) - 1)):]
            elif change == 2:
                data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
            elif change == 3:
                data += bytes(draw(st.integers(1, 9)))
            else:
                ros_type = "sensor_msgs/msg/Imu" if kind == "imu" else "sensor_msgs/msg/JointState"
                data = bytearray(TYPESTORE.serialize_cdr(to_rosbags(msg), ros_type, little_endian=False))
        out.append(bytes(data))
    return kind, out, not hostile


@settings(max_examples=200, deadline=None)
@given(_runs())
def test_the_bulk_decoders_give_what_one_by_one_gives(case):
    """cdr_bulk's decode_imus and decode_joint_states (many messages of the last layout at once) against
    decoding the same bytes one by one: where they take a run, the same messages to the bit; a clean run they
    take; one with a message that is not of the layout (or does not decode) they leave to the caller."""
    from omnifuse.io import cdr_bulk

    kind, messages, clean = case
    fast, generic = _HOT[kind]
    bulk = cdr_bulk.decode_imus if kind == "imu" else cdr_bulk.decode_joint_states
    fast(messages[0])  # the layout learnt, as the reader has it from the messages before
    for datas in (messages, [memoryview(d) for d in messages]):
        got = bulk(datas)
        one = [_outcome(generic, d) for d in datas]
        if clean:
            assert got is not None
        if got is not None:
            assert [repr(m) for m in got] == one
            assert [_bits(m) for m in got] == [_bits(generic(d)) for d in datas]
        else:
            assert not clean
