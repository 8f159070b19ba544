"""Estimates out: the :class:`Estimate` record, and the :class:`Emitter` that builds one from the filter core.

Every estimate emitted has finite values and positive definite pose and twist covariances; one that has not
(a filter driven into NaN by hostile input, a covariance that lost definiteness) is withheld and counted by
reason in ``summary()["estimates_withheld"]`` (:mod:`omnifuse.estimator.validity`: a finite test and
Sylvester's criterion on each 3x3 block, cheap enough to run on every estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from omnifuse.estimator.sensors.base import Shared
from omnifuse.estimator.smoother import Recording
from omnifuse.estimator.state import GYRO_BIAS, IMU_YAW_DRIFT, IMU_YAW_OFFSET, SLIP, YAW
from omnifuse.estimator.validity import OK, REASONS, estimate_problem_of_lists
from omnifuse.geometry import quat_from_rpy
from omnifuse.messages import Odometry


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
        vx, vy, omega = self.twist.tolist()
        return Odometry(
            stamp_ns=self.stamp_ns, frame_id=frame_id, child_frame_id=child_frame_id,
            position=(self.x, self.y, 0.0), orientation=quat_from_rpy(0.0, 0.0, self.yaw),
            pose_covariance=_planar_to_6x6(self.pose_covariance),
            linear=(vx, vy, 0.0), angular=(0.0, 0.0, omega),
            twist_covariance=_planar_to_6x6(self.twist_covariance),
        )


def _planar_to_6x6(cov3: np.ndarray) -> tuple[float, ...]:
    """A 3x3 covariance over (x, y, yaw) as the row-major 6x6 over (x, y, z, roll, pitch, yaw) of a ROS message,
    zeros elsewhere."""
    a, b, c, d, e, f, g, h, i = cov3.ravel().tolist()
    z = 0.0
    return (a, b, z, z, z, c,
            d, e, z, z, z, f,
            z, z, z, z, z, z,
            z, z, z, z, z, z,
            z, z, z, z, z, z,
            g, h, z, z, z, i)


class Emitter:
    """Builds estimates from the core with the state's diagnostics; withholds and counts unusable ones; keeps
    the recorded step index of each estimate when the run is recorded (for smoothing)."""

    def __init__(self, shared: Shared, recording: Recording | None) -> None:
        self.core = shared.core
        self.diagnostics = shared.diagnostics
        self._compiled_check = shared.core.kernels.estimate_problem
        n = shared.core.P.shape[1]  # flat indices of P's pose block (rows, columns 0-2) and twist block (3-5)
        self._blocks = np.array([[[r * n + c for c in range(o, o + 3)] for r in range(o, o + 3)] for o in (0, 3)])
        self.recording = recording
        self.count = 0
        self.withheld: dict[str, int] = {}
        self.emitted: list[tuple[int, Estimate]] = []

    def emit(self, stamp: int) -> Estimate | None:
        """The estimate at ``stamp`` (the core already predicted to it), or None when withheld."""
        core = self.core
        x = core.x
        P = core.P
        xs = x.tolist()  # Python floats: one conversion instead of one per element
        var = P.diagonal().tolist()
        diag = self.diagnostics
        diag["slip/rotation_factor"] = xs[SLIP]
        diag["slip/rotation_factor_sigma"] = math.sqrt(max(var[SLIP], 0.0))
        diag["gyro_bias"] = xs[GYRO_BIAS]
        diag["gyro_bias_sigma"] = math.sqrt(max(var[GYRO_BIAS], 0.0))
        diag["sigma/yaw_deg"] = math.degrees(math.sqrt(max(var[YAW], 0.0)))
        diag["imu_yaw_offset_deg"] = math.degrees(xs[IMU_YAW_OFFSET])
        diag["imu_yaw_drift_deg_per_min"] = math.degrees(xs[IMU_YAW_DRIFT]) * 60.0
        pose_covariance, twist_covariance = P.take(self._blocks)  # both 3x3 blocks in one copy (C-contiguous)
        check = self._compiled_check
        problem = check(x, P) if check is not None else estimate_problem_of_lists(
            xs, pose_covariance.ravel().tolist(), twist_covariance.ravel().tolist())
        if problem != OK:
            reason = REASONS[problem]
            self.withheld[reason] = self.withheld.get(reason, 0) + 1
            return None
        est = Estimate(stamp, xs[0], xs[1], xs[2], x[3:6].copy(), pose_covariance, twist_covariance, dict(diag))
        self.count += 1
        if self.recording is not None:
            self.emitted.append((len(self.recording), est))
        return est
