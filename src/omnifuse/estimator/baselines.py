"""Dead-reckoning baselines the EKF is measured against (pure: messages in, trajectory out).

All take the body velocity from the encoders (the tracks' least-squares forward kinematics,
``omnifuse.kinematics.forward``; for a robot without tracks, the twist source, e.g. wheel odometry) and
integrate it in odom; they differ only in where the yaw comes from:

- ``encoders``: the tracks' own yaw rate, integrated (no slip model);
- ``encoders+imu_yaw``: the IMU's absolute yaw, relative to its first reading (as the EKF aligns it);
- ``encoders+gyro``: the gyro z rate integrated (no bias estimate);
- ``encoders+gyro_standstill``: the gyro z rate minus a bias re-estimated at every standstill of at least
  :data:`STANDSTILL_MIN_S` (the mean rate over that standstill; the yaw is held while standing);
- ``encoders+gyro+imu_cf``: the standstill-corrected gyro pulled toward the IMU's absolute yaw by a
  complementary filter of time constant :data:`CF_TIME_CONSTANT_S`, skipping IMU samples whose difference to
  the gyro's yaw moved more than :data:`CF_MAX_CHANGE_DEG` in the last :data:`CF_WINDOW_S` (a disturbance).

A standstill is a velocity sample whose speed is below :data:`STANDSTILL_SPEED_MPS` and whose own yaw rate is
below :data:`STANDSTILL_RATE_RADPS`: the wheels or tracks report (nearly) nothing. A vehicle creeping at a few
mm/s is moving (the Jackal log in datasets/real/ turns at 0.04 rad/s while its wheels report 4 mm/s).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

import numpy as np

from omnifuse.estimator.inputs import ImuDecoder, JointDecoder, decode_twist
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.kinematics import forward
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM, Message
from omnifuse.metrics import Trajectory
from omnifuse.vehicle import Vehicle

BASELINES = ("encoders", "encoders+imu_yaw", "encoders+gyro", "encoders+gyro_standstill", "encoders+gyro+imu_cf")

STANDSTILL_MIN_S = 0.3
"""A standstill this long or longer re-estimates the gyro bias."""
STANDSTILL_SPEED_MPS = 0.001
STANDSTILL_RATE_RADPS = 0.001
CF_TIME_CONSTANT_S = 60.0
"""Time constant of the pull toward the IMU's absolute yaw."""
CF_WINDOW_S = 5.0
CF_MAX_CHANGE_DEG = 1.5
"""An IMU sample is skipped when the gyro-vs-IMU difference moved more than this in the last window."""
CF_SMOOTHING_S = 0.5
"""Low-pass time constant of that difference (IMU yaw noise is not movement)."""


class StandstillBias:
    """The gyro bias as the mean rate over the latest standstill of at least ``min_s`` seconds."""

    def __init__(self, min_s: float = STANDSTILL_MIN_S) -> None:
        self.min_ns = int(min_s * 1e9)
        self.bias = 0.0
        self.standstills = 0
        self._start: int | None = None
        self._sum = 0.0
        self._n = 0
        self._counted: int | None = None    # the standstill that already counted

    def velocity(self, stamp_ns: int, still: bool) -> None:
        """A velocity sample: the standstill begins, continues or ends (and then counts if long enough)."""
        if still:
            if self._start is None:
                self._start, self._sum, self._n = stamp_ns, 0.0, 0
            return
        self._start = None

    def gyro(self, stamp_ns: int, rate: float) -> None:
        """A gyro rate [rad/s]: during a standstill it joins the mean, which becomes the bias after ``min_s``."""
        if self._start is None:
            return
        self._sum += rate
        self._n += 1
        if stamp_ns - self._start >= self.min_ns:
            self.bias = self._sum / self._n
            if self._counted != self._start:
                self._counted = self._start
                self.standstills += 1

    @property
    def still(self) -> bool:
        return self._start is not None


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
    use_gyro = yaw_source in ("encoders+gyro", "encoders+gyro_standstill", "encoders+gyro+imu_cf")
    use_bias = yaw_source in ("encoders+gyro_standstill", "encoders+gyro+imu_cf")
    bias = StandstillBias()
    x = y = yaw = 0.0
    gyro_yaw = 0.0                       # the gyro alone (bias-corrected), for the complementary filter's test
    t_last: int | None = None
    twist = np.zeros(3)
    yaw_offset: float | None = None
    complementary = Complementary()
    gyro_t: int | None = None
    gyro_rate = 0.0
    stamps: list[int] = []
    xs: list[float] = []
    ys: list[float] = []
    yaws: list[float] = []
    for role, msg in ordered:
        if role == ROLE_IMU:
            if use_gyro:
                rate, _, reason = imu.gyro_z(msg)  # type: ignore[arg-type]
                if not reason:
                    if gyro_t is not None and not (use_bias and bias.still):
                        step = (gyro_rate - (bias.bias if use_bias else 0.0)) * (msg.stamp_ns - gyro_t) * 1e-9
                        yaw = wrap_angle(yaw + step)
                        gyro_yaw += step
                    if use_bias:
                        bias.gyro(msg.stamp_ns, rate)
                    gyro_t, gyro_rate = msg.stamp_ns, rate
            if yaw_source in ("encoders+imu_yaw", "encoders+gyro+imu_cf") and len(msg.orientation_covariance) and \
                    msg.orientation_covariance[0] != -1.0:  # type: ignore[union-attr]
                value, _, reason = imu.base_yaw(msg)  # type: ignore[arg-type]
                if not reason:
                    if yaw_offset is None:
                        yaw_offset = wrap_angle(value - yaw)
                    absolute = wrap_angle(value - yaw_offset)
                    if yaw_source == "encoders+imu_yaw":
                        yaw = absolute
                    else:
                        yaw = complementary.update(yaw, absolute, gyro_yaw, msg.stamp_ns)
            continue
        if role != velocity_role:
            continue
        measured = _body_twist(vehicle, joints, msg)
        if measured is None:
            continue
        twist = measured
        t = msg.stamp_ns
        if use_bias:
            bias.velocity(t, math.hypot(twist[0], twist[1]) < STANDSTILL_SPEED_MPS
                          and abs(twist[2]) < STANDSTILL_RATE_RADPS)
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


class Complementary:
    """The pull toward the IMU's absolute yaw, with the disturbance test over a sliding window.

    The gyro-vs-IMU difference is kept unwrapped and low-passed (:data:`CF_SMOOTHING_S`, so that the IMU
    yaw's sample noise does not count as movement); a sample is skipped when it moved more than
    :data:`CF_MAX_CHANGE_DEG` since :data:`CF_WINDOW_S` ago."""

    def __init__(self) -> None:
        self.window_ns = int(CF_WINDOW_S * 1e9)
        self.limit = math.radians(CF_MAX_CHANGE_DEG)
        self.history: deque[tuple[int, float]] = deque()
        self.difference: float | None = None
        self.last_ns: int | None = None
        self.skipped = 0

    def update(self, yaw: float, absolute: float, gyro_yaw: float, stamp_ns: int) -> float:
        """``yaw`` after one absolute-yaw sample (pulled by ``dt / tau`` unless the difference moved too much)."""
        raw = absolute - gyro_yaw
        previous, self.last_ns = self.last_ns, stamp_ns
        if self.difference is None or previous is None or stamp_ns <= previous:
            self.difference = raw if self.difference is None else self.difference
            self.history.append((stamp_ns, self.difference))
            return yaw
        dt = (stamp_ns - previous) * 1e-9
        unwrapped = self.difference + wrap_angle(raw - self.difference)
        self.difference += min(1.0, dt / CF_SMOOTHING_S) * (unwrapped - self.difference)
        self.history.append((stamp_ns, self.difference))
        while len(self.history) > 1 and self.history[1][0] <= stamp_ns - self.window_ns:
            self.history.popleft()
        if abs(self.difference - self.history[0][1]) > self.limit:
            self.skipped += 1
            return yaw
        gain = min(1.0, dt / CF_TIME_CONSTANT_S)
        return wrap_angle(yaw + gain * wrap_angle(absolute - yaw))
