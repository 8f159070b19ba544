"""Control of the simulated vehicle: the heading read from the IMU, heading hold (the paper's proposed PID on
orientation), and odom-frame commands turned into body twists with that heading.

Inverse kinematics itself is :func:`omnifuse.kinematics.constraint_matrix` (``s = A @ twist``), applied in
:mod:`omnifuse.sim.generator`.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.geometry import quat_conjugate, quat_from_rpy, quat_multiply, wrap_angle, yaw_from_quat
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import ImuErrors


def imu_mount_quat(scenario: Scenario) -> tuple[float, float, float, float]:
    """The IMU frame's orientation in base_link (identity without an ``[imu]`` table)."""
    imu = scenario.vehicle.imu
    rpy = imu.rotation_rpy_deg if imu else (0.0, 0.0, 0.0)
    return quat_from_rpy(*(math.radians(a) for a in rpy))


class ImuHeading:
    """The vehicle's heading as its controller reads it: base_link's yaw from the simulated IMU's absolute
    orientation (noise, drift, magnetic disturbances and the IMU's mounting included), relative to the first
    reading (relative mode: the IMU's unknown yaw offset cancels)."""

    def __init__(self, scenario: Scenario, errors: ImuErrors, q_slope: np.ndarray | None = None) -> None:
        self.q_slope = tuple(q_slope) if q_slope is not None else (0.0, 0.0, 0.0, 1.0)
        self.errors_q = errors.orientation_error()
        self.mount_inv = quat_conjugate(imu_mount_quat(scenario))
        self.first: float | None = None
        self.yaw = 0.0

    def update(self, j: int, imu_quat_wxyz: np.ndarray) -> float:
        """Read IMU sample ``j`` (the true IMU-frame orientation in MuJoCo's world, w x y z); return the heading."""
        w, x, y, z = imu_quat_wxyz
        true = quat_multiply(self.q_slope, (x, y, z, w))
        measured = yaw_from_quat(quat_multiply(quat_multiply(tuple(self.errors_q[j]), true), self.mount_inv))
        if self.first is None:
            self.first = measured
        self.yaw = wrap_angle(measured - self.first)
        return self.yaw


class HeadingHold:
    """The paper's proposal: a PID on the IMU's absolute yaw holds the heading the commands integrate to.

    The reference is the integral of the commanded omega from the first reading; the output is added to the
    commanded omega before inverse kinematics.
    """

    def __init__(self, scenario: Scenario, omega_column: np.ndarray, dt: float) -> None:
        c = scenario.control
        self.kp, self.ki, self.kd, self.limit = c.heading_kp, c.heading_ki, c.heading_kd, c.max_correction_radps
        self.omega_column = omega_column
        self.dt = dt
        self.reference: float | None = None
        self.integral = 0.0
        self.last_error = 0.0
        self.correction = 0.0

    def update(self, heading: float, omega_cmd: float) -> None:
        """One IMU sample: the measured ``heading`` [rad] and the commanded omega [rad/s]."""
        if self.reference is None:
            self.reference = heading
        else:
            self.reference = wrap_angle(self.reference + omega_cmd * self.dt)
        error = wrap_angle(self.reference - heading)
        self.integral = float(np.clip(self.integral + error * self.dt, -self.limit, self.limit))
        derivative = (error - self.last_error) / self.dt
        self.last_error = error
        self.correction = float(np.clip(self.kp * error + self.ki * self.integral + self.kd * derivative,
                                        -self.limit, self.limit))
