"""Sensor error models (pure numpy, seeded): what the robot's encoders and IMU report given the true motion.

MuJoCo's sensor ``noise`` attribute is only metadata, so every error is added here, vectorised over a run:

* gyro: ``w_meas = w_true + b(t) + n``, ``b(t)`` = initial bias + random walk (sigma_rw * sqrt(dt) per sample),
  ``n`` white (IMU frame);
* accelerometer: specific force (gravity included, +9.81 m/s^2 along up at rest) + bias + white noise;
* absolute orientation: ``q_meas = Rz(psi_err) * Rxy(noise) * q_true`` in the IMU's world frame, with
  ``psi_err`` = constant unknown offset + slow drift + magnetic-disturbance segments + white noise;
* encoders: motor angle quantised to whole counts (``counts_per_rev`` at the motor), rate from the count
  difference over the sample period (as firmware does), optional extra rate noise;
* transport: each message arrives ``latency + Exp(jitter)`` after its stamp (the log time), first in first out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.sim.commands import smoothstep
from omnifuse.sim.scenario import EncoderSettings, ImuSettings

STREAM_GYRO, STREAM_ACCEL, STREAM_ORIENT, STREAM_ENCODER, STREAM_TRANSPORT = range(1, 6)


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """Independent random stream ``stream`` of a run's ``seed`` (changing one sensor leaves the others alone)."""
    return np.random.default_rng([seed, stream])


def quat_multiply_array(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton product of (n, 4) quaternions (x, y, z, w); same formula as geometry.quat_multiply."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=1)


def yaw_quat_array(yaw: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of rotations by ``yaw`` about z."""
    z = np.zeros_like(yaw)
    return np.stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)


@dataclass(frozen=True, slots=True)
class ImuErrors:
    """Pre-drawn IMU errors at the IMU's sample times (so heading hold can read the same noisy yaw online)."""

    gyro_bias: np.ndarray        # (n, 3) rad/s
    gyro_noise: np.ndarray       # (n, 3) rad/s
    accel_error: np.ndarray      # (n, 3) m/s^2 (bias + noise)
    tilt_error: np.ndarray       # (n, 2) rad, small rotations about the world x and y axes
    yaw_error: np.ndarray        # (n,) rad: offset + drift + disturbance + noise

    def rows(self, index: slice) -> ImuErrors:
        """The errors of a range of samples (one block of a run)."""
        return ImuErrors(self.gyro_bias[index], self.gyro_noise[index], self.accel_error[index],
                         self.tilt_error[index], self.yaw_error[index])

    def orientation_error(self) -> np.ndarray:
        """(n, 4) world-frame error rotations ``Rz(yaw_error) * Rxy(tilt_error)``."""
        ex, ey = self.tilt_error.T
        angle = np.hypot(ex, ey)
        safe = np.where(angle > 0, angle, 1.0)
        s = np.sin(angle / 2) / safe
        tilt = np.stack([ex * s, ey * s, np.zeros_like(ex), np.cos(angle / 2)], axis=1)
        return quat_multiply_array(yaw_quat_array(self.yaw_error), tilt)


def disturbance_yaw(settings: ImuSettings, times_s: np.ndarray) -> np.ndarray:
    """Yaw error [rad] of the magnetic-disturbance segments (smooth onset and release over ``ramp_s``)."""
    out = np.zeros_like(times_s)
    for d in settings.magnetic_disturbances:
        ramp = max(d.ramp_s, 1e-9)
        rise = smoothstep((times_s - d.start_s) / ramp)
        fall = 1.0 - smoothstep((times_s - (d.start_s + d.duration_s - ramp)) / ramp)
        out += math.radians(d.yaw_error_deg) * np.minimum(rise, fall)
    return out


def draw_imu_errors(settings: ImuSettings, times_s: np.ndarray, seed: int) -> ImuErrors:
    n = times_s.size
    dt = 1.0 / settings.rate_hz
    g = rng_for(seed, STREAM_GYRO)
    walk = g.normal(0.0, settings.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(dt), (n, 3))
    walk[0] = 0.0
    gyro_bias = np.asarray(settings.gyro_bias_radps) + np.cumsum(walk, axis=0)
    gyro_noise = g.normal(0.0, settings.gyro_noise_radps, (n, 3))
    a = rng_for(seed, STREAM_ACCEL)
    accel_error = np.asarray(settings.accel_bias_mps2) + a.normal(0.0, settings.accel_noise_mps2, (n, 3))
    o = rng_for(seed, STREAM_ORIENT)
    tilt = o.normal(0.0, math.radians(settings.roll_pitch_noise_deg), (n, 2))
    yaw = (math.radians(settings.yaw_offset_deg)
           + math.radians(settings.yaw_drift_deg_per_min) / 60.0 * times_s
           + disturbance_yaw(settings, times_s)
           + o.normal(0.0, math.radians(settings.yaw_noise_deg), n))
    return ImuErrors(gyro_bias=gyro_bias, gyro_noise=gyro_noise, accel_error=accel_error, tilt_error=tilt,
                     yaw_error=yaw)


@dataclass(frozen=True, slots=True)
class ImuReadings:
    orientation: np.ndarray      # (n, 4) x, y, z, w: the IMU frame in the IMU's world frame
    angular_velocity: np.ndarray  # (n, 3) rad/s, IMU frame
    linear_acceleration: np.ndarray  # (n, 3) m/s^2, IMU frame, gravity included


def imu_readings(true_quat: np.ndarray, true_gyro: np.ndarray, true_accel: np.ndarray,
                 errors: ImuErrors) -> ImuReadings:
    """Apply drawn errors to the true IMU-frame rate and specific force and the IMU frame's world orientation."""
    q = quat_multiply_array(errors.orientation_error(), true_quat)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0   # one hemisphere (w >= 0), as most IMUs report
    return ImuReadings(orientation=q, angular_velocity=true_gyro + errors.gyro_bias + errors.gyro_noise,
                       linear_acceleration=true_accel + errors.accel_error)


@dataclass(frozen=True, slots=True)
class EncoderReadings:
    counts: np.ndarray     # (n, N) whole counts
    position: np.ndarray   # (n, N) motor angle [rad], whole counts
    velocity: np.ndarray   # (n, N) motor rate [rad/s]


def encoder_readings(motor_angle: np.ndarray, settings: EncoderSettings, rng: np.random.Generator,
                     previous: np.ndarray | None = None) -> EncoderReadings:
    """Quantise true motor angles (n, N) [rad] sampled at ``settings.rate_hz`` and derive the rates.

    ``previous`` is the count of the sample before the first (a block of a longer run); without it the first
    rate is 0 (the run starts at rest).
    """
    per_count = 2.0 * math.pi / settings.counts_per_rev
    counts = np.floor(motor_angle / per_count)
    before = counts[:1] if previous is None else np.asarray(previous)[None, :]
    velocity = np.diff(np.vstack([before, counts]), axis=0) * per_count * settings.rate_hz
    if settings.velocity_noise_radps > 0:
        velocity += rng.normal(0.0, settings.velocity_noise_radps, velocity.shape)
    return EncoderReadings(counts=counts, position=counts * per_count, velocity=velocity)


def arrival_times_ns(stamps_ns: np.ndarray, latency_s: float, jitter_s: float,
                     rng: np.random.Generator) -> np.ndarray:
    """Log (arrival) times [ns] of one sensor's messages: stamp + latency + exponential jitter, in order.

    One sensor's link is first in, first out, so a message never arrives before the one sent before it.
    """
    n = len(stamps_ns)
    jitter = rng.exponential(jitter_s, n) if jitter_s > 0 else np.zeros(n)
    arrival = np.asarray(stamps_ns, dtype=np.int64) + np.round((latency_s + jitter) * 1e9).astype(np.int64)
    return np.maximum.accumulate(arrival)
