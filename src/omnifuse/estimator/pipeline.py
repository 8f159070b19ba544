"""The one pipeline shared by replay and live: measurements in (any order), estimates out.

PLACEHOLDER (foundation): dead reckoning from the tracks' forward kinematics with gyro yaw rate, so that the
log, simulation and live layers can be built against the final API. The estimator issue replaces the inside
with the EKF; the API below stays:

    pipeline = Pipeline(vehicle, config)
    for role, msg in source:                 # role: omnifuse.messages.ROLE_*
        for estimate in pipeline.push(role, msg):
            sink(estimate)
    for estimate in pipeline.finish():       # drains the reordering window
        sink(estimate)
    pipeline.summary()                       # JSON-able counts: processed, rejected, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnifuse.config import Config
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.kinematics import forward, motor_rates_to_track_speeds
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, Imu, JointState, Message, Odometry
from omnifuse.vehicle import Vehicle


@dataclass(slots=True)
class Estimate:
    """The estimated state at ``stamp_ns``: pose of base_link in odom, body twist, both covariances.

    ``pose_covariance`` is 3x3 over (x, y, yaw); ``twist_covariance`` 3x3 over (v_x, v_y, omega).
    ``diagnostics`` holds named scalars (innovations, slip indicators, gating events) for plots.
    """

    stamp_ns: int
    x: float
    y: float
    yaw: float
    twist: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    diagnostics: dict[str, float] = field(default_factory=dict)

    def to_odometry(self, frame_id: str = "odom", child_frame_id: str = "base_link") -> Odometry:
        """The estimate as nav_msgs/Odometry (/omnifuse/odom), 6x6 covariances over (x, y, z, roll, pitch, yaw)."""
        pose6 = np.zeros((6, 6))
        idx = [0, 1, 5]
        pose6[np.ix_(idx, idx)] = self.pose_covariance
        twist6 = np.zeros((6, 6))
        twist6[np.ix_(idx, idx)] = self.twist_covariance
        return Odometry(
            stamp_ns=self.stamp_ns, frame_id=frame_id, child_frame_id=child_frame_id,
            position=(self.x, self.y, 0.0), orientation=quat_from_rpy(0.0, 0.0, self.yaw),
            pose_covariance=tuple(pose6.ravel().tolist()),
            linear=(float(self.twist[0]), float(self.twist[1]), 0.0), angular=(0.0, 0.0, float(self.twist[2])),
            twist_covariance=tuple(twist6.ravel().tolist()),
        )


class Pipeline:
    """Orders measurements by stamp and feeds the estimator (placeholder: dead reckoning)."""

    def __init__(self, vehicle: Vehicle, config: Config | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or Config()
        self._t_ns: int | None = None
        self._pose = np.zeros(3)
        self._twist = np.zeros(3)
        self._gyro_z: float | None = None
        self._counts: dict[str, int] = {}

    def push(self, role: str, msg: Message) -> list[Estimate]:
        self._counts[role] = self._counts.get(role, 0) + 1
        if role == ROLE_IMU and isinstance(msg, Imu):
            self._gyro_z = msg.angular_velocity[2]
            return []
        if role != ROLE_JOINT_STATES or not isinstance(msg, JointState):
            return []
        by_name = dict(zip(msg.name, msg.velocity, strict=False))
        if any(name not in by_name for name in self.vehicle.track_names):
            return []
        speeds = motor_rates_to_track_speeds([by_name[n] for n in self.vehicle.track_names], self.vehicle)
        body = forward(self.vehicle, speeds, self.config.filter.track_speed_sigma_mps)
        twist = body.twist.copy()
        if self._gyro_z is not None and math.isfinite(self._gyro_z):
            twist[2] = self._gyro_z
        if self._t_ns is not None:
            dt = (msg.stamp_ns - self._t_ns) * 1e-9
            if dt > 0:
                c, s = math.cos(self._pose[2]), math.sin(self._pose[2])
                self._pose += dt * np.array([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]])
                self._pose[2] = wrap_angle(self._pose[2])
        self._t_ns = msg.stamp_ns
        self._twist = twist
        return [Estimate(msg.stamp_ns, *self._pose.tolist(), twist, np.eye(3) * 1e-4, body.covariance)]

    def finish(self) -> list[Estimate]:
        return []

    def summary(self) -> dict[str, Any]:
        return {"received": dict(self._counts)}
