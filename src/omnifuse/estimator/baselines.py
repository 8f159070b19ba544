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
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM, Imu, Message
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
    reckoner = _DeadReckoner(vehicle, yaw_source)
    velocity_role = ROLE_JOINT_STATES if vehicle.tracks else ROLE_WHEEL_ODOM
    for role, msg in sorted(messages, key=lambda rm: rm[1].stamp_ns):
        if role == ROLE_IMU:
            reckoner.imu(msg)  # type: ignore[arg-type]
        elif role == velocity_role:
            reckoner.velocity(msg)
    return Trajectory.from_lists(reckoner.stamps, reckoner.xs, reckoner.ys, reckoner.yaws)


class _DeadReckoner:
    """The state of one dead reckoning: the pose, the yaw source's bookkeeping, the poses so far."""

    def __init__(self, vehicle: Vehicle, yaw_source: str) -> None:
        self.vehicle = vehicle
        self.source = yaw_source
        self.joints = JointDecoder(vehicle) if vehicle.tracks else None
        mount = (quat_from_rpy(*(math.radians(a) for a in vehicle.imu.rotation_rpy_deg)) if vehicle.imu is not None
                 else (0.0, 0.0, 0.0, 1.0))
        self.decoder = ImuDecoder(mount)
        self.use_gyro = yaw_source in ("encoders+gyro", "encoders+gyro_standstill", "encoders+gyro+imu_cf")
        self.use_bias = yaw_source in ("encoders+gyro_standstill", "encoders+gyro+imu_cf")
        self.use_absolute = yaw_source in ("encoders+imu_yaw", "encoders+gyro+imu_cf")
        self.bias = StandstillBias()
        self.complementary = Complementary()
        self.x = self.y = self.yaw = 0.0
        self.gyro_yaw = 0.0                  # the gyro alone (bias-corrected), for the complementary filter's test
        self.yaw_offset: float | None = None
        self.gyro_t: int | None = None
        self.gyro_rate = 0.0
        self.t_last: int | None = None
        self.stamps: list[int] = []
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.yaws: list[float] = []

    def imu(self, msg: Imu) -> None:
        """The gyro (integrated, bias-corrected where the source says so) and the absolute yaw."""
        if self.use_gyro:
            rate, _, reason = self.decoder.gyro_z(msg)
            if not reason:
                if self.gyro_t is not None and not (self.use_bias and self.bias.still):
                    bias = self.bias.bias if self.use_bias else 0.0
                    step = (self.gyro_rate - bias) * (msg.stamp_ns - self.gyro_t) * 1e-9
                    self.yaw = wrap_angle(self.yaw + step)
                    self.gyro_yaw += step
                if self.use_bias:
                    self.bias.gyro(msg.stamp_ns, rate)
                self.gyro_t, self.gyro_rate = msg.stamp_ns, rate
        if self.use_absolute and len(msg.orientation_covariance) and msg.orientation_covariance[0] != -1.0:
            value, _, reason = self.decoder.base_yaw(msg)
            if not reason:
                if self.yaw_offset is None:
                    self.yaw_offset = wrap_angle(value - self.yaw)
                absolute = wrap_angle(value - self.yaw_offset)
                if self.source == "encoders+imu_yaw":
                    self.yaw = absolute
                else:
                    self.yaw = self.complementary.update(self.yaw, absolute, self.gyro_yaw, msg.stamp_ns)

    def velocity(self, msg: Message) -> None:
        """The body velocity (tracks' least squares or the twist source): the pose moves, one pose recorded."""
        twist = _body_twist(self.vehicle, self.joints, msg)
        if twist is None:
            return
        t = msg.stamp_ns
        if self.use_bias:
            self.bias.velocity(t, math.hypot(twist[0], twist[1]) < STANDSTILL_SPEED_MPS
                               and abs(twist[2]) < STANDSTILL_RATE_RADPS)
        if self.t_last is not None and t > self.t_last:
            dt = (t - self.t_last) * 1e-9
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            self.x += dt * (c * twist[0] - s * twist[1])
            self.y += dt * (s * twist[0] + c * twist[1])
            if self.source == "encoders":
                self.yaw = wrap_angle(self.yaw + dt * twist[2])
        self.t_last = t
        self.stamps.append(t)
        self.xs.append(self.x)
        self.ys.append(self.y)
        self.yaws.append(self.yaw)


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
