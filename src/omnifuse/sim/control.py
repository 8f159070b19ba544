"""Control of the simulated vehicle: heading hold from the IMU (the paper's proposed PID on orientation).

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


class HeadingHold:
    """The paper's proposal: a PID on the IMU's absolute yaw holds the heading the commands integrate to.

    The reference is the first measured yaw plus the integral of the commanded omega (relative mode, so the
    IMU's unknown yaw offset cancels); the output is added to the commanded omega before inverse kinematics.
    """

    def __init__(self, scenario: Scenario, errors: ImuErrors, omega_column: np.ndarray, dt: float,
                 q_slope: np.ndarray | None = None) -> None:
        c = scenario.control
        self.q_slope = tuple(q_slope) if q_slope is not None else (0.0, 0.0, 0.0, 1.0)
        self.kp, self.ki, self.kd, self.limit = c.heading_kp, c.heading_ki, c.heading_kd, c.max_correction_radps
        self.errors_q = errors.orientation_error()
        self.mount_inv = quat_conjugate(imu_mount_quat(scenario))
        self.omega_column = omega_column
        self.dt = dt
        self.reference: float | None = None
        self.integral = 0.0
        self.last_error = 0.0
        self.correction = 0.0

    def update(self, j: int, imu_quat_wxyz: np.ndarray, omega_cmd: float) -> None:
        w, x, y, z = imu_quat_wxyz
        true = quat_multiply(self.q_slope, (x, y, z, w))
        measured = quat_multiply(quat_multiply(tuple(self.errors_q[j]), true), self.mount_inv)
        yaw = yaw_from_quat(measured)
        if self.reference is None:
            self.reference = yaw
        else:
            self.reference = wrap_angle(self.reference + omega_cmd * self.dt)
        error = wrap_angle(self.reference - yaw)
        self.integral = float(np.clip(self.integral + error * self.dt, -self.limit, self.limit))
        derivative = (error - self.last_error) / self.dt
        self.last_error = error
        self.correction = float(np.clip(self.kp * error + self.ki * self.integral + self.kd * derivative,
                                        -self.limit, self.limit))
