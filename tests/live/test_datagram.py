"""The UDP datagram codec: exact round trips, strict rejection of bad datagrams, random bytes never crash."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnifuse.estimator import Estimate
from omnifuse.live import datagram as dg
from omnifuse.messages import NO_ORIENTATION9, ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM, Imu, JointState, Odometry

NAMES = ("track_1", "track_2", "track_3", "track_4")
CTX = dg.Context(joint_names=NAMES, imu_frame_id="imu_link")

stamps = st.integers(min_value=1, max_value=dg.MAX_STAMP_NS)
seqs = st.integers(min_value=0, max_value=(1 << 32) - 1)


def finite(limit: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=-limit, max_value=limit, allow_nan=False, allow_infinity=False)


variances = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
names = st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=0x2FF, exclude_categories=("Cc", "Cf", "Zs")),
                min_size=1, max_size=20)


@st.composite
def joint_states(draw: st.DrawFn) -> JointState:
    use_vehicle = draw(st.booleans())
    joint_names = NAMES if use_vehicle else tuple(draw(st.lists(names, min_size=1, max_size=8, unique=True)))
    n = len(joint_names)
    position = tuple(draw(st.lists(finite(1e9), min_size=n, max_size=n))) if draw(st.booleans()) else ()
    velocity = tuple(draw(st.lists(finite(1e5), min_size=n, max_size=n))) if draw(st.booleans()) else ()
    frame_id = draw(st.sampled_from(["", "base_link"]))
    return JointState(draw(stamps), joint_names, position, velocity, frame_id=frame_id)


@st.composite
def unit_quats(draw: st.DrawFn) -> tuple[float, float, float, float]:
    v = draw(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4))
    norm = math.sqrt(sum(x * x for x in v))
    if norm < 1e-3:
        return (0.0, 0.0, 0.0, 1.0)
    return tuple(x / norm for x in v)  # type: ignore[return-value]


@st.composite
def covariance(draw: st.DrawFn, n: int) -> tuple[float, ...]:
    diag = draw(st.lists(variances, min_size=n, max_size=n))
    cov = [0.0] * (n * n)
    for i, v in enumerate(diag):
        cov[i * n + i] = v
    if draw(st.booleans()):  # a symmetric off-diagonal term
        cov[1] = cov[n] = draw(finite(10.0))
    return tuple(cov)


@st.composite
def imus(draw: st.DrawFn) -> Imu:
    has_orientation = draw(st.booleans())
    return Imu(
        stamp_ns=draw(stamps), frame_id=draw(st.sampled_from(["imu_link", "other_imu"])),
        orientation=draw(unit_quats()),
        orientation_covariance=draw(covariance(3)) if has_orientation else NO_ORIENTATION9,
        angular_velocity=tuple(draw(st.lists(finite(200), min_size=3, max_size=3))),
        angular_velocity_covariance=draw(covariance(3)),
        linear_acceleration=tuple(draw(st.lists(finite(2000), min_size=3, max_size=3))),
        linear_acceleration_covariance=draw(covariance(3)),
    )


@st.composite
def twists(draw: st.DrawFn) -> Odometry:
    return Odometry(
        stamp_ns=draw(stamps), frame_id=draw(st.sampled_from(["odom", "wheel_odom"])), child_frame_id="base_link",
        position=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0), pose_covariance=(0.0,) * 36,
        linear=tuple(draw(st.lists(finite(100), min_size=3, max_size=3))),
        angular=tuple(draw(st.lists(finite(200), min_size=3, max_size=3))),
        twist_covariance=draw(covariance(6)),
    )


@given(joint_states(), seqs)
def test_joint_state_round_trip_is_exact(msg: JointState, seq: int) -> None:
    out = dg.decode(dg.encode_joint_state(msg, seq, CTX), CTX)
    assert (out.seq, out.role, out.stamp_ns) == (seq, ROLE_JOINT_STATES, msg.stamp_ns)
    assert out.message == msg


@given(imus(), seqs)
def test_imu_round_trip_is_exact(msg: Imu, seq: int) -> None:
    out = dg.decode(dg.encode_imu(msg, seq, CTX), CTX)
    assert out.role == ROLE_IMU
    assert out.message == msg


@given(twists(), seqs)
def test_wheel_twist_round_trip_is_exact(msg: Odometry, seq: int) -> None:
    assert dg.decode(dg.encode_wheel_twist(msg, seq, CTX), CTX).message == msg


@given(stamps, st.lists(finite(1e3), min_size=6, max_size=6), st.floats(-3.2, 3.2))
def test_estimate_round_trip_is_exact(stamp: int, values: list[float], yaw: float) -> None:
    est = Estimate(stamp, values[0], values[1], yaw, np.array(values[3:6]) / 100, np.diag([1e-4, 2e-4, 3e-4]),
                   np.diag([1.0, 2.0, 3.0]))
    out = dg.decode(dg.encode_estimate(est, 7)).message
    assert isinstance(out, Estimate)
    assert (out.stamp_ns, out.x, out.y, out.yaw) == (est.stamp_ns, est.x, est.y, est.yaw)
    np.testing.assert_array_equal(out.twist, est.twist)
    np.testing.assert_array_equal(out.pose_covariance, est.pose_covariance)
    np.testing.assert_array_equal(out.twist_covariance, est.twist_covariance)


def test_compact_joint_state_is_the_documented_size() -> None:
    msg = JointState(5, NAMES, (0.1,) * 4, (2.0,) * 4)
    data = dg.encode_joint_state(msg, 1, CTX)
    assert len(data) == 20 + 4 + 64  # header, count + reserved, 8 doubles
    assert data[:4] == b"OF\x01\x01"
    assert struct.unpack_from("<IqHH", data, 4) == (1, 5, 68, dg.FLAG_POSITION | dg.FLAG_VELOCITY)


def _valid() -> bytes:
    return dg.encode_joint_state(JointState(5, NAMES, (), (1.0, 2.0, 3.0, 4.0)), 1, CTX)


@pytest.mark.parametrize(("mutate", "kind"), [
    (lambda d: b"XX" + d[2:], "bad_magic"),
    (lambda d: d[:2] + b"\x02" + d[3:], "unsupported_version"),
    (lambda d: d[:3] + b"\x09" + d[4:], "unknown_type"),
    (lambda d: d[:-1], "malformed"),
    (lambda d: d + b"\x00", "malformed"),
    (lambda d: d[:10], "malformed"),
    (lambda d: d + b"\x00" * 2000, "oversized"),
    (lambda d: d[:18] + struct.pack("<H", 0x8000 | dg.FLAG_VELOCITY) + d[20:], "malformed"),
    (lambda d: d[:8] + struct.pack("<q", 0) + d[16:], "out_of_range"),
    (lambda d: d[:8] + struct.pack("<q", -5) + d[16:], "out_of_range"),
    (lambda d: d[:8] + struct.pack("<q", 2**62) + d[16:], "out_of_range"),  # issue 13: stopped the recorder
    (lambda d: d[:8] + struct.pack("<q", dg.MAX_STAMP_NS + 1) + d[16:], "out_of_range"),
    (lambda d: d[:-8] + struct.pack("<d", math.nan), "out_of_range"),
    (lambda d: d[:-8] + struct.pack("<d", 1e6), "out_of_range"),
])
def test_bad_datagrams_raise_their_kind(mutate, kind: str) -> None:
    with pytest.raises(dg.DatagramError) as info:
        dg.decode(mutate(_valid()), CTX)
    assert info.value.kind == kind


def test_index_form_needs_the_vehicles_track_count() -> None:
    with pytest.raises(dg.DatagramError, match="vehicle has 3 tracks"):
        dg.decode(_valid(), dg.Context(joint_names=NAMES[:3]))


def test_imu_quaternion_must_be_unit() -> None:
    imu = Imu(1, "imu_link", (0.0, 0.0, 0.0, 1.0), (0.0,) * 9, (0.0,) * 3, (0.0,) * 9, (0.0, 0.0, 9.81), (0.0,) * 9)
    data = bytearray(dg.encode_imu(imu, 0, CTX))
    struct.pack_into("<d", data, 20 + 24, 0.5)  # w = 0.5
    with pytest.raises(dg.DatagramError, match="norm") as info:
        dg.decode(bytes(data), CTX)
    assert info.value.kind == "out_of_range"


def test_encoding_refuses_what_it_cannot_send() -> None:
    with pytest.raises(dg.DatagramError) as info:
        dg.encode_joint_state(JointState(1, tuple(f"j{i}" for i in range(40)), (), (0.0,) * 40), 0)
    assert info.value.kind == "out_of_range"


@settings(max_examples=3000)
@given(st.binary(max_size=400))
def test_random_bytes_never_crash(data: bytes) -> None:
    try:
        dg.decode(data, CTX)
    except dg.DatagramError as exc:
        assert exc.kind in dg.ERROR_KINDS


messages = st.one_of(st.tuples(st.just(ROLE_JOINT_STATES), joint_states()), st.tuples(st.just(ROLE_IMU), imus()),
                     st.tuples(st.just(ROLE_WHEEL_ODOM), twists()))


@settings(max_examples=1500)
@given(messages, st.data())
def test_corrupted_valid_datagrams_never_crash(role_msg: tuple, data: st.DataObject) -> None:
    role, msg = role_msg
    raw = bytearray(dg.encode(role, msg, 3, CTX))
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    try:
        out = dg.decode(bytes(raw), CTX)
    except dg.DatagramError as exc:
        assert exc.kind in dg.ERROR_KINDS
        return
    assert out.role in (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM)


def test_sizes_match_the_c_structs_in_docs_live_md() -> None:
    imu = Imu(1, "imu_link", (0.0, 0.0, 0.0, 1.0), (0.0,) * 9, (0.0,) * 3, (0.0,) * 9, (0.0, 0.0, 9.81), (0.0,) * 9)
    twist = Odometry(1, "odom", "base_link", (0.0,) * 3, (0.0, 0.0, 0.0, 1.0), (0.0,) * 36, (0.1, 0.0, 0.0),
                     (0.0, 0.0, 0.2), (0.0,) * 36)
    est = Estimate(1, 0.0, 0.0, 0.0, np.zeros(3), np.eye(3), np.eye(3))
    assert len(dg.encode_imu(imu, 0, CTX)) == 172
    assert len(dg.encode_wheel_twist(twist, 0, CTX)) == 116
    assert len(dg.encode_estimate(est, 0)) == 212
