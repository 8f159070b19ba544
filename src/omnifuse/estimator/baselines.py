"""Dead-reckoning baselines the EKF is measured against (pure: messages in, trajectory out).

All three take the body velocity from the encoders (the tracks' least-squares forward kinematics,
``omnifuse.kinematics.forward``; for a robot without tracks, the twist source) and integrate it in odom; they
differ only in where the yaw comes from:

- ``encoders``: the tracks' own yaw rate, integrated (no slip model);
- ``encoders+imu_yaw``: the IMU's absolute yaw, relative to its first reading (as the EKF aligns it);
- ``encoders+gyro``: the gyro z rate integrated (no bias estimate).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from omnifuse.estimator.inputs import ImuDecoder, JointDecoder, decode_twist
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.kinematics import forward
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM, Message
from omnifuse.metrics import Trajectory
from omnifuse.vehicle import Vehicle

BASELINES = ("encoders", "encoders+imu_yaw", "encoders+gyro")


def _body_twist(vehicle: Vehicle, joints: JointDecoder | None, msg: Message) -> np.ndarray | None:
    """The encoders' body twist: the tracks' least-squares forward kinematics, or the twist source's own."""
    if joints is not None:
        speeds, _ = joints.track_speeds(msg)  # type: ignore[arg-type]
        return None if speeds is None else forward(vehicle, speeds).twist
    z, _, _ = decode_twist(msg)  # type: ignore[arg-type]
    return z


def dead_reckoning(vehicle: Vehicle, messages: Iterable[tuple[str, Message]], yaw_source: str) -> Trajectory:
    """Integrate the encoders' body velocity with the yaw from ``yaw_source`` (one of :data:`BASELINES`)."""
    if yaw_source not in BASELINES:
        raise ValueError(f"unknown baseline {yaw_source!r} (one of {', '.join(BASELINES)})")
    ordered = sorted(messages, key=lambda rm: rm[1].stamp_ns)
    joints = JointDecoder(vehicle) if vehicle.tracks else None
    mount = (quat_from_rpy(*(math.radians(a) for a in vehicle.imu.rotation_rpy_deg)) if vehicle.imu is not None
             else (0.0, 0.0, 0.0, 1.0))
    imu = ImuDecoder(mount)
    velocity_role = ROLE_JOINT_STATES if vehicle.tracks else ROLE_WHEEL_ODOM
    x = y = yaw = 0.0
    t_last: int | None = None
    twist = np.zeros(3)
    yaw_offset: float | None = None
    gyro_t: int | None = None
    gyro_rate = 0.0
    stamps: list[int] = []
    xs: list[float] = []
    ys: list[float] = []
    yaws: list[float] = []
    for role, msg in ordered:
        if role == ROLE_IMU:
            if yaw_source == "encoders+gyro":
                rate, _, reason = imu.gyro_z(msg)  # type: ignore[arg-type]
                if not reason:
                    if gyro_t is not None:
                        yaw = wrap_angle(yaw + gyro_rate * (msg.stamp_ns - gyro_t) * 1e-9)
                    gyro_t, gyro_rate = msg.stamp_ns, rate
            elif yaw_source == "encoders+imu_yaw" and len(msg.orientation_covariance) and \
                    msg.orientation_covariance[0] != -1.0:  # type: ignore[union-attr]
                value, _, reason = imu.base_yaw(msg)  # type: ignore[arg-type]
                if not reason:
                    if yaw_offset is None:
                        yaw_offset = wrap_angle(value - yaw)
                    yaw = wrap_angle(value - yaw_offset)
            continue
        if role != velocity_role:
            continue
        measured = _body_twist(vehicle, joints, msg)
        if measured is None:
            continue
        twist = measured
        t = msg.stamp_ns
        if t_last is not None and t > t_last:
            dt = (t - t_last) * 1e-9
            c, s = math.cos(yaw), math.sin(yaw)
            x += dt * (c * twist[0] - s * twist[1])
            y += dt * (s * twist[0] + c * twist[1])
            if yaw_source == "encoders":
                yaw = wrap_angle(yaw + dt * twist[2])
        t_last = t
        stamps.append(t)
        xs.append(x)
        ys.append(y)
        yaws.append(yaw)
    return Trajectory.from_lists(stamps, xs, ys, yaws)
