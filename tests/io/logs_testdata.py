"""Test logs built programmatically: exact kinematics of a simple motion (no noise), written with LogWriter."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.kinematics import inverse, track_speeds_to_motor_rates
from omnifuse.messages import ZERO9, ZERO36, Imu, JointState, Message, Odometry
from omnifuse.vehicle import Vehicle, load_vehicle

ROOT = Path(__file__).resolve().parents[2]
PAPER_VEHICLE = ROOT / "datasets" / "vehicles" / "paper-omnitrack.toml"
IMU_YAW_OFFSET = 0.7  # the IMU's world frame differs from odom's by an unknown constant


def paper_vehicle() -> Vehicle:
    return load_vehicle(PAPER_VEHICLE)


def twist_at(t: float) -> tuple[float, float, float]:
    """Forward, then sideways, then a turn on the spot, then diagonal with rotation (v_x, v_y, omega)."""
    phase = int(t // 2.0) % 4
    return [(0.3, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.5), (0.15, 0.1, 0.2)][phase]


def motion_messages(vehicle: Vehicle, duration_s: float, imu_hz: int = 200, joint_hz: int = 100,
                    truth_hz: int = 100, t0_ns: int = 1_700_000_000_000_000_000) -> Iterator[tuple[str, Message]]:
    """(topic, message) in time order for the motion of :func:`twist_at`, integrated at the IMU rate."""
    dt_ns = 1_000_000_000 // imu_hz
    x = y = yaw = 0.0
    angles = [0.0] * len(vehicle.tracks)
    names = vehicle.track_names
    steps = round(duration_s * imu_hz)
    for k in range(steps + 1):
        t = k / imu_hz
        vx, vy, om = twist_at(t)
        stamp = t0_ns + k * dt_ns
        rates = [float(r) for r in track_speeds_to_motor_rates(inverse(vehicle, vx, vy, om), vehicle)]
        yield "/imu", Imu(stamp, "base_link", quat_from_rpy(0.0, 0.0, wrap_angle(yaw + IMU_YAW_OFFSET)),
                          (0.001,) + (0.0,) * 8, (0.0, 0.0, om), ZERO9, (0.0, 0.0, 9.81), ZERO9)
        if k % (imu_hz // joint_hz) == 0:
            yield "/joint_states", JointState(stamp, names, tuple(angles), tuple(rates))
        if k % (imu_hz // truth_hz) == 0:
            yield "/ground_truth/odom", Odometry(stamp, "odom", "base_link", (x, y, 0.0),
                                                 quat_from_rpy(0.0, 0.0, yaw), ZERO36, (vx, vy, 0.0),
                                                 (0.0, 0.0, om), ZERO36)
        step = 1.0 / imu_hz
        c, s = math.cos(yaw), math.sin(yaw)
        x += step * (c * vx - s * vy)
        y += step * (s * vx + c * vy)
        yaw = wrap_angle(yaw + step * om)
        angles = [a + step * r for a, r in zip(angles, rates, strict=True)]


def write_motion_log(path: Path, duration_s: float = 8.0, vehicle: Vehicle | None = None,
                     with_vehicle: bool = True, topics: dict[str, str] | None = None, **kwargs) -> Path:
    """A log of the motion; ``topics`` renames default topics (e.g. ``{"/imu": "/my/imu"}``)."""
    vehicle = vehicle or paper_vehicle()
    rename = topics or {}
    with LogWriter(path, vehicle=vehicle if with_vehicle else None,
                   metadata={"test": {"motion": "forward, sideways, turn, diagonal"}}, **kwargs) as log:
        for topic, msg in motion_messages(vehicle, duration_s):
            log.write(rename.get(topic, topic), msg)
    return path


def write_synthetic_log(path: Path, seconds: float = 20.0, seed: int = 3, **spec_kwargs) -> Path:
    """A noisy log from ``omnifuse.synthetic`` (gyro bias, IMU yaw offset, noise) on the default topics."""
    from omnifuse.config import Topics
    from omnifuse.synthetic import Segment, SyntheticSpec, generate

    vehicle = paper_vehicle()
    plan = (Segment(seconds / 4, v_x=0.3), Segment(seconds / 4, v_y=0.2, omega=0.3),
            Segment(seconds / 4, v_x=-0.2, omega=-0.2), Segment(seconds / 4, v_x=0.1, v_y=-0.1))
    run = generate(SyntheticSpec(vehicle=vehicle, plan=plan, seed=seed, **spec_kwargs))
    topics = Topics()
    with LogWriter(path, vehicle=vehicle, metadata={"test": {"generator": "omnifuse.synthetic"}}) as log:
        for role, msg in run.messages:
            log.write(getattr(topics, role), msg)
    return path
