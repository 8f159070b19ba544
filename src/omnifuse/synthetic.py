"""A small seeded synthetic generator: truth and sensor streams for any vehicle, without MuJoCo.

It drives a vehicle through a plan of commanded body twists and produces what its sensors would log, as
``(role, msg)`` pairs of :mod:`omnifuse.messages` objects in stamp order, plus the truth on
``ROLE_GROUND_TRUTH``. The sensor models carry the effects the estimator has to handle:

- tracks: the encoders measure the *commanded* track speeds ``s = A @ (v_x_cmd, v_y_cmd, omega_cmd)``
  (docs/contract.md's constraint, ``omnifuse.kinematics.constraint_matrix``) plus white noise (none on a track at
  standstill: its encoder counts nothing); the body achieves
  only ``k * omega_cmd`` of the commanded yaw rate (rotation slip, ``rotation_slip_factor`` k: about 0.40 at
  45/135 and 0.77 at 30/150 in MuJoCo) and, while turning, loses ``translation_slip_per_radps * |omega_cmd|``
  of its commanded translation (translation slip while turning);
- IMU: gyro = true rate + constant z bias + noise; orientation = true attitude in the IMU's own world frame,
  whose yaw differs from ``odom`` by ``imu_yaw_offset_deg``, plus noise, plus magnetic disturbance segments
  (offsets added for seconds); accelerometer = body acceleration plus gravity; everything in the IMU's frame
  (``vehicle.imu`` mounting);
- a body-twist source (nav_msgs/Odometry on ROLE_WHEEL_ODOM) for robots without tracks (or on request);
- outages: any role silent for a time window.

Everything is a pure function of the spec and its seed: the same spec gives the same messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from omnifuse.geometry import quat_from_rpy, quat_multiply, quat_to_matrix
from omnifuse.kinematics import constraint_matrix, track_speeds_to_motor_rates
from omnifuse.messages import (
    ROLE_GROUND_TRUTH,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_WHEEL_ODOM,
    Imu,
    JointState,
    Message,
    Odometry,
)
from omnifuse.vehicle import Vehicle

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class Segment:
    """Hold a commanded body twist (v_x [m/s], v_y [m/s], omega [rad/s]) in base_link for ``duration_s``."""

    duration_s: float
    v_x: float = 0.0
    v_y: float = 0.0
    omega: float = 0.0


@dataclass(frozen=True, slots=True)
class Disturbance:
    """An offset of ``offset_deg`` added to the IMU's yaw from ``start_s`` for ``duration_s`` (steel nearby)."""

    start_s: float
    duration_s: float
    offset_deg: float


@dataclass(frozen=True, slots=True)
class Outage:
    """No messages of ``role`` from ``start_s`` for ``duration_s``."""

    role: str
    start_s: float
    duration_s: float


@dataclass(frozen=True, slots=True)
class SyntheticSpec:
    """Everything that defines a synthetic run. Units in the names; angles a human types in degrees."""

    vehicle: Vehicle
    plan: tuple[Segment, ...]
    seed: int = 0
    joint_rate_hz: float = 50.0
    imu_rate_hz: float = 100.0
    wheel_odom_rate_hz: float = 50.0
    truth_rate_hz: float = 50.0
    sim_dt_s: float = 0.002
    command_time_constant_s: float = 0.2      # first-order lag from the plan's steps to the commanded twist
    track_speed_sigma_mps: float = 0.005
    gyro_sigma_radps: float = 0.003
    gyro_bias_radps: float = 0.01
    accel_sigma_mps2: float = 0.05
    imu_yaw_sigma_deg: float = 0.5
    imu_yaw_offset_deg: float = 37.0          # the IMU world frame's yaw in odom (never 0 in real life)
    tilt_amplitude_deg: float = 0.0           # slow roll/pitch rocking of the body (tests tilt-aware yaw)
    rotation_slip_factor: float = 1.0         # k: achieved / commanded yaw rate
    translation_slip_per_radps: float = 0.0   # fraction of translation lost per rad/s of commanded yaw rate
    disturbances: tuple[Disturbance, ...] = ()
    outages: tuple[Outage, ...] = ()
    wheel_odom: bool | None = None            # None: only for a vehicle without tracks
    wheel_odom_sigma_mps: float = 0.01
    wheel_odom_sigma_radps: float = 0.01
    imu_orientation: bool = True              # False: covariance[0] = -1 (no orientation), as ROS says
    start_ns: int = 1_000_000_000


@dataclass(slots=True)
class SyntheticRun:
    """The generated streams: ``messages`` in stamp order (truth included), and the truth sampled at
    ``sim_dt_s`` (``truth_t_s``, ``truth_pose`` (n, 3) as x, y, yaw in odom, ``truth_twist`` (n, 3))."""

    spec: SyntheticSpec
    messages: list[tuple[str, Message]]
    truth_t_s: np.ndarray
    truth_pose: np.ndarray
    truth_twist: np.ndarray
    truth_gyro_bias_radps: float = 0.0
    extras: dict[str, float] = field(default_factory=dict)

    def inputs(self) -> list[tuple[str, Message]]:
        """The sensor messages only (no ground truth)."""
        return [(r, m) for r, m in self.messages if r != ROLE_GROUND_TRUTH]

    def truth(self) -> list[Odometry]:
        return [m for r, m in self.messages if r == ROLE_GROUND_TRUTH]  # type: ignore[misc]


def _commanded(plan: tuple[Segment, ...], dt: float, tau: float) -> np.ndarray:
    """The plan's steps through a first-order lag: commanded twist (n, 3) at every sim step."""
    steps = [np.tile((s.v_x, s.v_y, s.omega), (max(1, round(s.duration_s / dt)), 1)) for s in plan]
    target = np.concatenate(steps)
    out = np.empty_like(target)
    alpha = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
    cur = np.zeros(3)
    for i, t in enumerate(target):
        cur = cur + alpha * (t - cur)
        out[i] = cur
    return out


def _in_any(t: float, windows: list[tuple[float, float]]) -> bool:
    return any(a <= t < a + d for a, d in windows)


def generate(spec: SyntheticSpec) -> SyntheticRun:
    """Run the plan and sample every sensor: truth by Euler integration at ``sim_dt_s``."""
    rng = np.random.default_rng(spec.seed)
    veh = spec.vehicle
    dt = spec.sim_dt_s
    cmd = _commanded(spec.plan, dt, spec.command_time_constant_s)
    n = len(cmd)
    t = np.arange(n) * dt
    slip_t = 1.0 - spec.translation_slip_per_radps * np.abs(cmd[:, 2])
    body = np.column_stack([cmd[:, 0] * slip_t, cmd[:, 1] * slip_t, spec.rotation_slip_factor * cmd[:, 2]])
    pose = np.zeros((n, 3))
    for i in range(1, n):
        x, y, yaw = pose[i - 1]
        vx, vy, w = body[i - 1]
        c, s = math.cos(yaw), math.sin(yaw)
        pose[i] = (x + dt * (c * vx - s * vy), y + dt * (s * vx + c * vy), yaw + dt * w)
    accel_body = np.gradient(body[:, :2], dt, axis=0)
    accel_body[:, 0] -= body[:, 2] * body[:, 1]   # a = dv/dt + omega x v (planar)
    accel_body[:, 1] += body[:, 2] * body[:, 0]

    mount_rpy = np.radians(veh.imu.rotation_rpy_deg) if veh.imu is not None else np.zeros(3)
    q_bi = quat_from_rpy(*mount_rpy)       # IMU frame in base_link
    r_bi = quat_to_matrix(q_bi)
    imu_frame = veh.imu.frame_id if veh.imu is not None else "base_link"
    offset = math.radians(spec.imu_yaw_offset_deg)
    tilt = math.radians(spec.tilt_amplitude_deg)
    dist = [(d.start_s, d.duration_s, math.radians(d.offset_deg)) for d in spec.disturbances]
    outages: dict[str, list[tuple[float, float]]] = {}
    for o in spec.outages:
        outages.setdefault(o.role, []).append((o.start_s, o.duration_s))
    use_twist = spec.wheel_odom if spec.wheel_odom is not None else veh.is_twist_source
    a_mat = constraint_matrix(veh) if veh.tracks else None
    motor_angle = np.zeros(len(veh.tracks))
    messages: list[tuple[str, Message]] = []

    def sample_times(rate: float) -> np.ndarray:
        return np.arange(0, n, max(1, round(1.0 / (rate * dt))))

    def stamp(i: int) -> int:
        return spec.start_ns + round(t[i] * 1e9)

    if a_mat is not None:
        idx = sample_times(spec.joint_rate_hz)
        last = 0
        for i in idx:
            speeds = a_mat @ cmd[i]
            motor_angle += track_speeds_to_motor_rates(a_mat @ cmd[last:i].sum(axis=0) * dt, veh) if i > last else 0
            last = i
            if _in_any(t[i], outages.get(ROLE_JOINT_STATES, [])):
                continue
            # an encoder on a motor at standstill counts nothing: no noise on a track that does not move
            moving = np.abs(speeds) > 1e-6
            noisy = speeds + rng.normal(0.0, spec.track_speed_sigma_mps, speeds.shape) * moving
            rates = track_speeds_to_motor_rates(noisy, veh)
            messages.append((ROLE_JOINT_STATES, JointState(
                stamp_ns=stamp(i), name=veh.track_names, position=tuple(motor_angle.tolist()),
                velocity=tuple(rates.tolist()))))

    gyro_var = spec.gyro_sigma_radps**2
    yaw_sigma = math.radians(spec.imu_yaw_sigma_deg)
    for i in sample_times(spec.imu_rate_hz):
        if _in_any(t[i], outages.get(ROLE_IMU, [])):
            continue
        roll = tilt * math.sin(0.7 * t[i])
        pitch = tilt * math.sin(0.45 * t[i] + 1.0)
        disturbance = sum(off for a, d, off in dist if a <= t[i] < a + d)
        yaw_world = pose[i, 2] + offset + disturbance + rng.normal(0.0, yaw_sigma)
        q_wb = quat_from_rpy(roll, pitch, yaw_world)
        q_wi = quat_multiply(q_wb, q_bi)
        rate_base = np.array([0.0, 0.0, body[i, 2] + spec.gyro_bias_radps])
        gyro = r_bi.T @ rate_base + rng.normal(0.0, spec.gyro_sigma_radps, 3)
        r_wb = quat_to_matrix(quat_from_rpy(roll, pitch, 0.0))
        f_base = np.array([accel_body[i, 0], accel_body[i, 1], 0.0]) + r_wb.T @ np.array([0.0, 0.0, GRAVITY_MPS2])
        accel = r_bi.T @ f_base + rng.normal(0.0, spec.accel_sigma_mps2, 3)
        ocov = (yaw_sigma**2 * 0.1, 0, 0, 0, yaw_sigma**2 * 0.1, 0, 0, 0, yaw_sigma**2)
        messages.append((ROLE_IMU, Imu(
            stamp_ns=stamp(i), frame_id=imu_frame, orientation=q_wi,
            orientation_covariance=tuple(float(c) for c in ocov) if spec.imu_orientation else (-1.0,) + (0.0,) * 8,
            angular_velocity=tuple(gyro.tolist()), angular_velocity_covariance=(gyro_var, 0, 0, 0, gyro_var, 0,
                                                                                 0, 0, gyro_var),
            linear_acceleration=tuple(accel.tolist()),
            linear_acceleration_covariance=tuple(float(c) for c in np.eye(3).ravel() * spec.accel_sigma_mps2**2))))

    if use_twist:
        sv, sw = spec.wheel_odom_sigma_mps, spec.wheel_odom_sigma_radps
        cov6 = np.diag([sv**2, sv**2, 1e6, 1e6, 1e6, sw**2])
        for i in sample_times(spec.wheel_odom_rate_hz):
            if _in_any(t[i], outages.get(ROLE_WHEEL_ODOM, [])):
                continue
            v = body[i] + rng.normal(0.0, 1.0, 3) * (sv, sv, sw)
            messages.append((ROLE_WHEEL_ODOM, Odometry(
                stamp_ns=stamp(i), frame_id="odom", child_frame_id="base_link", position=(0.0, 0.0, 0.0),
                orientation=(0.0, 0.0, 0.0, 1.0), pose_covariance=(0.0,) * 36, linear=(float(v[0]), float(v[1]), 0.0),
                angular=(0.0, 0.0, float(v[2])), twist_covariance=tuple(cov6.ravel().tolist()))))

    for i in sample_times(spec.truth_rate_hz):
        messages.append((ROLE_GROUND_TRUTH, Odometry(
            stamp_ns=stamp(i), frame_id="odom", child_frame_id="base_link",
            position=(float(pose[i, 0]), float(pose[i, 1]), 0.0), orientation=quat_from_rpy(0.0, 0.0, pose[i, 2]),
            pose_covariance=(0.0,) * 36, linear=(float(body[i, 0]), float(body[i, 1]), 0.0),
            angular=(0.0, 0.0, float(body[i, 2])), twist_covariance=(0.0,) * 36)))

    order = {ROLE_GROUND_TRUTH: 0, ROLE_JOINT_STATES: 1, ROLE_WHEEL_ODOM: 2, ROLE_IMU: 3}
    messages.sort(key=lambda rm: (rm[1].stamp_ns, order.get(rm[0], 9)))
    return SyntheticRun(spec=spec, messages=messages, truth_t_s=t, truth_pose=pose, truth_twist=body,
                        truth_gyro_bias_radps=spec.gyro_bias_radps)


# --- ready-made plans --------------------------------------------------------------------------------------

def plan_translation(speed_mps: float = 0.3) -> tuple[Segment, ...]:
    """Pure translation in several directions (no commanded rotation): forward, diagonal, sideways, back."""
    v = speed_mps
    return (Segment(2.0), Segment(8.0, v, 0.0), Segment(6.0, v * 0.7, v * 0.7), Segment(6.0, 0.0, v),
            Segment(6.0, -v, 0.0), Segment(4.0, 0.0, -v), Segment(2.0))


def plan_turning(speed_mps: float = 0.3, omega_radps: float = 0.8) -> tuple[Segment, ...]:
    """Drive, spin in place, arcs left and right, sideways while turning: a plan that turns a lot."""
    v, w = speed_mps, omega_radps
    return (Segment(2.0), Segment(5.0, v, 0.0), Segment(4.0, 0.0, 0.0, w), Segment(6.0, v, 0.0, w * 0.5),
            Segment(5.0, v, 0.0), Segment(6.0, v, 0.0, -w * 0.5), Segment(4.0, 0.0, v, -w),
            Segment(5.0, v * 0.7, -v * 0.7, 0.0), Segment(4.0, 0.0, 0.0, w), Segment(5.0, v, 0.0), Segment(2.0))


def plan_long(minutes: float = 5.0, seed: int = 0) -> tuple[Segment, ...]:
    """A long random plan (rests, translations, turns) of about ``minutes`` minutes."""
    rng = np.random.default_rng(seed)
    out = [Segment(2.0)]
    total = 2.0
    while total < minutes * 60.0:
        d = float(rng.uniform(2.0, 8.0))
        kind = rng.integers(0, 4)
        if kind == 0:
            out.append(Segment(d))
        elif kind == 1:
            a = float(rng.uniform(-math.pi, math.pi))
            out.append(Segment(d, 0.3 * math.cos(a), 0.3 * math.sin(a)))
        elif kind == 2:
            out.append(Segment(d, 0.0, 0.0, float(rng.uniform(-0.8, 0.8))))
        else:
            out.append(Segment(d, float(rng.uniform(0, 0.3)), float(rng.uniform(-0.1, 0.1)),
                               float(rng.uniform(-0.5, 0.5))))
        total += d
    out.append(Segment(2.0))
    return tuple(out)
