"""Input checks and conversion: messages in, measurements (SI, base_link) out, or the reason they were skipped.

Bad values never reach the state. Each decoder returns ``(value, reason)``: ``reason`` is "" when the value is
usable, else a short stable name counted in the pipeline's summary (``not_finite``, ``wrong_length``,
``unknown_names``, ``zero_quaternion``, ``non_unit_quaternion``, ...). A covariance that is negative, NaN or all
zero (common in real drivers) gives ``None`` as its variance: the configured noise applies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from omnifuse.geometry import quat_conjugate, quat_multiply, quat_to_matrix, yaw_from_quat
from omnifuse.kinematics import motor_rate_to_track_speed
from omnifuse.messages import Imu, JointState, Odometry
from omnifuse.vehicle import Vehicle

_isfinite = math.isfinite
_NO_NAMES = tuple(["no message has this names object"])  # JointDecoder.plain_names before any (never None: a
# message whose name is None must not pass as the last one's names)


def variance(cov: Sequence[float], index: int) -> float | None:
    """cov[index] if it is a usable variance (finite, > 0, and the matrix is not all zero), else None."""
    try:
        v = cov[index]
    except IndexError:
        return None
    if not _isfinite(v) or v <= 0.0:
        return None
    return float(v)


class JointDecoder:
    """sensor_msgs/JointState -> track speeds s_n [m/s] in the vehicle's track order (paper Eqs. 1-2).

    Motor rates come from ``velocity``; where it is empty, from the change of ``position`` (motor angle) since
    the previous message. Joints that are not tracks are ignored; a missing track joint is ``unknown_names``.
    """

    def __init__(self, vehicle: Vehicle) -> None:
        self.track_names = vehicle.track_names
        self.scale = np.array([motor_rate_to_track_speed(1.0, t) for t in vehicle.tracks])
        self._index: dict[tuple[str, ...], tuple[int, ...] | None] = {}
        self._last_angles: tuple[int, list[float]] | None = None
        self._identity = tuple(range(len(self.track_names)))
        # the names tuple of the last message whose joints were the tracks alone, in the vehicle's order (a
        # decoder hands the same tuple object while the names stay the same: then nothing needs looking up;
        # the tracks unit's compiled path checks it too)
        self.plain_names: tuple[str, ...] = _NO_NAMES

    def _indices(self, names: tuple[str, ...]) -> tuple[int, ...] | None:
        idx = self._index.get(names, False)
        if idx is False:
            where = {n: i for i, n in enumerate(names)}
            idx = None if len(where) != len(names) or any(n not in where for n in self.track_names) else tuple(
                where[n] for n in self.track_names)
            if len(self._index) > 64:
                self._index.clear()
            self._index[names] = idx
        return idx  # type: ignore[return-value]

    def track_speeds(self, msg: JointState) -> tuple[np.ndarray | None, str]:
        rates, reason = self.motor_rates(msg)
        if rates is None:
            return None, reason
        return rates * self.scale, ""

    def motor_rates(self, msg: JointState) -> tuple[np.ndarray | None, str]:
        """The track motors' rates [rad/s] in the vehicle's track order (times :attr:`scale`: the track speeds),
        or None and the reason."""
        vel = msg.velocity
        names = msg.name
        if names is self.plain_names and len(vel) == len(names):
            # the same (immutable) names as the last message, the tracks alone in order: the common case
            if not _isfinite(sum(vel)):
                return None, "not_finite"
            return np.array(vel, dtype=float), ""
        names = tuple(names)
        idx = self._index.get(names) or self._indices(names)
        if idx is None:
            return None, "unknown_names"
        n = len(names)
        plain = n == len(idx) and idx == self._identity
        self.plain_names = names if plain and type(msg.name) is tuple else _NO_NAMES
        if len(vel) == n:
            # the tracks alone, in the vehicle's order (the common case): no reordering
            rates = vel if plain else [vel[i] for i in idx]
            if not _isfinite(sum(rates)):  # NaN and inf propagate through the sum
                return None, "not_finite"
            return np.array(rates, dtype=float), ""
        if len(vel) != 0 or len(msg.position) != n:
            return None, "wrong_length"
        angles = [msg.position[i] for i in idx]
        if not all(_isfinite(a) for a in angles):
            return None, "not_finite"
        last, self._last_angles = self._last_angles, (msg.stamp_ns, angles)
        if last is None or msg.stamp_ns <= last[0]:
            return None, "no_rate_yet"
        dt = (msg.stamp_ns - last[0]) * 1e-9
        return (np.array(angles) - np.array(last[1])) / dt, ""


class ImuDecoder:
    """sensor_msgs/Imu in the IMU's frame -> gyro z rate and tilt-aware yaw of base_link, via the mounting.

    The mounting ``q_bi`` is the IMU frame's orientation in base_link (``vehicle.imu`` or /tf_static). Then the
    base's rate is ``R_bi @ omega_imu`` and base_link's orientation in the IMU's world frame is
    ``q_wb = q_wi * q_bi^-1``, whose yaw (heading of base_link's x axis on the horizontal plane) is used.
    """

    def __init__(self, q_bi: Sequence[float] = (0.0, 0.0, 0.0, 1.0), norm_tolerance: float = 0.01) -> None:
        self.norm_tolerance = norm_tolerance
        self.set_mount(q_bi)

    def set_mount(self, q_bi: Sequence[float]) -> None:
        self._last_rate_cov: Sequence[float] | None = None
        self._last_rate_var: float | None = None
        self.q_bi = tuple(float(c) for c in q_bi)
        self.q_ib = quat_conjugate(self.q_bi)
        self.r_bi = quat_to_matrix(self.q_bi)
        self.row_z = tuple(float(c) for c in self.r_bi[2])

    def gyro_z(self, msg: Imu) -> tuple[float, float | None, str]:
        """(omega_z in base_link [rad/s], its variance or None, reason)."""
        w = msg.angular_velocity
        if len(w) != 3 or not _isfinite(w[0] + w[1] + w[2]):
            return 0.0, None, "not_finite"
        r0, r1, r2 = self.row_z
        rate = r0 * w[0] + r1 * w[1] + r2 * w[2]
        return rate, self.rate_variance(msg.angular_velocity_covariance), ""

    def rate_variance(self, cov: Sequence[float]) -> float | None:
        """The variance of the base z rate from the message's angular_velocity_covariance, or None."""
        if cov != self._last_rate_cov:  # drivers repeat the same covariance: convert it once
            self._last_rate_cov, self._last_rate_var = cov, self._rate_variance(cov)
        return self._last_rate_var

    def _rate_variance(self, cov: Sequence[float]) -> float | None:
        """Variance of the base z rate, r^T C r with r = R_bi's z row, or None for an unusable covariance."""
        if len(cov) != 9 or not all(_isfinite(c) for c in cov) or cov[0] < 0 or cov[4] < 0 or cov[8] <= 0:
            return None
        r = self.row_z
        var = sum(r[i] * r[j] * cov[3 * i + j] for i in range(3) for j in range(3))
        return var if var > 0.0 else None

    def base_yaw(self, msg: Imu) -> tuple[float, float | None, str]:
        """(yaw of base_link in the IMU's world frame [rad], its variance or None, reason)."""
        q = msg.orientation
        if len(q) != 4 or not _isfinite(q[0] + q[1] + q[2] + q[3]):  # NaN and inf propagate through the sum
            return 0.0, None, "not_finite"
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if norm < 1e-6:
            return 0.0, None, "zero_quaternion"
        if abs(norm - 1.0) > self.norm_tolerance:
            return 0.0, None, "non_unit_quaternion"
        qn = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
        yaw = yaw_from_quat(quat_multiply(qn, self.q_ib))
        return yaw, variance(msg.orientation_covariance, 8), ""

    def accel_base(self, msg: Imu) -> np.ndarray | None:
        """Specific force in base_link [m/s^2] (gravity included), or None when not finite."""
        a = msg.linear_acceleration
        try:
            if len(a) != 3 or not all(_isfinite(c) for c in a):
                return None
        except TypeError:
            return None
        return self.r_bi @ np.asarray(a, dtype=float)


def decode_twist(msg: Odometry) -> tuple[np.ndarray | None, list[float | None], str]:
    """nav_msgs/Odometry -> (v_x, v_y, omega) in child_frame_id (base_link), per-component variances, reason."""
    vals = (msg.linear[0], msg.linear[1], msg.angular[2])
    if not all(_isfinite(v) for v in vals):
        return None, [None, None, None], "not_finite"
    cov = msg.twist_covariance
    if len(cov) != 36 or not any(c != 0.0 for c in cov):
        return np.array(vals), [None, None, None], ""
    return np.array(vals), [variance(cov, 0), variance(cov, 7), variance(cov, 35)], ""


class GravityCheck:
    """At rest, the accelerometer (after the mounting rotation) must read gravity along base_link +z.

    Averages the specific force over ``samples`` quiet readings (|gyro| < 0.05 rad/s and |a| within 0.5 m/s^2
    of g) and gives a warning text when its direction is more than ``limit_deg`` from +z.
    """

    QUIET_RADPS = 0.05  # a quiet reading's gyro rate, at most [rad/s]

    def __init__(self, limit_deg: float, samples: int = 50) -> None:
        self.limit_deg = limit_deg
        self.samples = samples
        self._sum = np.zeros(3)
        self._n = 0
        self.done = False
        self.angle_deg: float | None = None

    def add(self, accel_base: np.ndarray, gyro_rate: float) -> str | None:
        if self.done:
            return None
        if abs(gyro_rate) > self.QUIET_RADPS or abs(float(np.linalg.norm(accel_base)) - 9.80665) > 0.5:
            return None
        self._sum += accel_base
        self._n += 1
        if self._n < self.samples:
            return None
        self.done = True
        mean = self._sum / self._n
        self.angle_deg = math.degrees(math.acos(max(-1.0, min(1.0, mean[2] / float(np.linalg.norm(mean))))))
        if self.angle_deg > self.limit_deg:
            return (f"imu: gravity at rest points {self.angle_deg:.0f} deg away from base_link +z after the mounting "
                    f"rotation (mean specific force {np.round(mean, 2).tolist()} m/s^2): check the vehicle's [imu] "
                    "rotation_rpy_deg or /tf_static")
        return None
