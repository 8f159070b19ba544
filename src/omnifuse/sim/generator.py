"""Run a scenario in MuJoCo: control (inverse kinematics, optional heading hold), true motion, sensor readings.

:func:`simulate` steps the compiled model in chunks of whole steps between sample ticks (a tick is the largest
period dividing every sensor's period), records the true state at each tick, and returns a :class:`SimRecord`.
:func:`record_messages` turns a record into the log's ``(topic, message, log_time_ns)`` triples (CONTRACT.md
topics), and :func:`write_log` writes them to MCAP with the ``vehicle.toml`` attachment and the scenario as
metadata. MuJoCo is imported inside :func:`simulate` only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from omnifuse import __version__
from omnifuse.geometry import quat_conjugate, quat_from_rpy, quat_multiply, wrap_angle, yaw_from_quat
from omnifuse.kinematics import constraint_matrix, track_speeds_to_motor_rates
from omnifuse.messages import NO_ORIENTATION9, ZERO36, Imu, JointState, Message, Odometry
from omnifuse.sim.commands import twist_profile
from omnifuse.sim.model import compile_vehicle
from omnifuse.sim.params import params_to_dict
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import (
    STREAM_TRANSPORT,
    ImuErrors,
    arrival_times_ns,
    draw_imu_errors,
    encoder_readings,
    imu_readings,
    quat_multiply_array,
    rng_for,
    yaw_quat_array,
)

START_TIME_NS = 1_767_225_600_000_000_000   # 2026-01-01T00:00:00Z: a realistic epoch for every dataset's t = 0
Progress = Callable[[float, float], None]    # (simulated seconds done, total)
PATCH_UPDATE_S = 0.02      # friction patches are looked up at 50 Hz (rollers move ~4 mm between looks)
_SPEED_EPS = 1e-9          # m/s: a drive this close to its target is at it


@dataclass
class SimRecord:
    """The true state at every tick (times relative to t = 0, the end of settling), and the run's figures."""

    scenario: Scenario
    tick_s: float
    times_s: np.ndarray          # (n,)
    base_pos: np.ndarray         # (n, 3) world
    base_quat: np.ndarray        # (n, 4) x, y, z, w, world
    base_vel: np.ndarray         # (n, 3) base_link
    base_rate: np.ndarray        # (n, 3) base_link
    imu_quat: np.ndarray         # (n, 4) IMU frame in the world
    imu_gyro: np.ndarray         # (n, 3) IMU frame
    imu_accel: np.ndarray        # (n, 3) IMU frame, specific force
    motor_angle: np.ndarray      # (n, N) true motor angles [rad]
    track_speed: np.ndarray      # (n, N) executed track speeds [m/s]
    twist_command: np.ndarray    # (n, 3) commanded body twist (before heading hold)
    imu_errors: ImuErrors        # drawn at the IMU's samples
    imu_every: int               # ticks per IMU sample
    encoder_every: int
    ground_truth_every: int
    steps: int                   # mj_step calls in the recorded part
    wall_s: float                # wall time of the stepping loop
    min_contacts: int            # fewest active contacts seen (0 = the body left the ground at some tick)


def _steps(rate_hz: float, dt: float) -> int:
    return round(1.0 / (rate_hz * dt))


def simulate(scenario: Scenario, progress: Progress | None = None) -> SimRecord:
    """Step the scenario's vehicle through its commands; see the module docstring."""
    import mujoco

    p = scenario.physics
    vehicle = scenario.vehicle
    a_matrix = constraint_matrix(vehicle)            # raises a clear error for singular layouts
    cv = compile_vehicle(vehicle, p)
    model, data = cv.model, mujoco.MjData(cv.model)
    dt = p.timestep_s
    s = scenario.sensors
    periods = {"imu": _steps(s.imu.rate_hz, dt), "enc": _steps(s.encoders.rate_hz, dt),
               "gt": _steps(s.ground_truth_rate_hz, dt)}
    tick_steps = math.gcd(*periods.values())
    every = {k: v // tick_steps for k, v in periods.items()}
    tick = tick_steps * dt
    n = math.floor(scenario.duration_s / tick + 1e-9) + 1
    times = np.arange(n) * tick

    mujoco.mj_step(model, data, nstep=max(1, round(p.settle_s / dt)))   # settle on the ground, unrecorded

    twist_cmd = twist_profile(scenario.commands, times)
    speed_cmd = twist_cmd @ a_matrix.T
    motor_per_speed = track_speeds_to_motor_rates(np.ones(len(vehicle.tracks)), vehicle)
    alpha = 1.0 - math.exp(-tick / p.motor_time_constant_s) if p.motor_time_constant_s > 0 else 1.0
    imu_times = times[:: every["imu"]]
    errors = draw_imu_errors(s.imu, imu_times, scenario.seed)

    sl = cv.sensor_slices
    rec = np.empty((n, model.nsensordata))
    track_speed = np.empty((n, len(vehicle.tracks)))
    speeds = np.zeros(len(vehicle.tracks))
    ids, tracks, dirs = cv.roller_geoms, cv.roller_track, cv.link_velocity_in_geom
    surfacevel = model.geom_surfacevel
    patches = _patch_updater(scenario, cv, data) if scenario.patches else None
    patch_every = max(1, round(PATCH_UPDATE_S / tick))
    hold = _HeadingHold(scenario, errors, a_matrix[:, 2], every["imu"] * tick) if scenario.control.heading_hold \
        else None
    report_every = max(1, round(1.0 / tick))
    min_contacts = 10**9
    t0 = time.perf_counter()
    for k in range(n):
        rec[k] = data.sensordata
        target = speed_cmd[k]
        if hold is not None:
            if k % every["imu"] == 0:
                hold.update(k // every["imu"], rec[k, sl["imu_quat"]], twist_cmd[k, 2])
            target = target + hold.correction * hold.omega_column
        error = target - speeds
        if np.abs(error).max() > _SPEED_EPS:   # converged drives keep their surface velocities untouched
            speeds = speeds + alpha * error
            surfacevel[ids, :3] = speeds[tracks, None] * dirs
        elif error.any():
            speeds = target.copy()
            surfacevel[ids, :3] = speeds[tracks, None] * dirs
        track_speed[k] = speeds
        if patches is not None and k % patch_every == 0:
            patches()
        ncon = data.ncon
        if ncon < min_contacts:
            min_contacts = ncon
        if k + 1 < n:
            mujoco.mj_step(model, data, nstep=tick_steps)
        if progress is not None and k % report_every == 0:
            progress(times[k], scenario.duration_s)
    wall = time.perf_counter() - t0
    if progress is not None:
        progress(scenario.duration_s, scenario.duration_s)

    # motor angle at tick k: the executed speeds integrated over the chunks before it (paper Eq. 2 per track)
    motor_angle = np.zeros_like(track_speed)
    motor_angle[1:] = np.cumsum(track_speed[:-1] * motor_per_speed * tick, axis=0)

    def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
        return q[:, [1, 2, 3, 0]]

    return SimRecord(
        scenario=scenario, tick_s=tick, times_s=times,
        base_pos=rec[:, sl["base_pos"]], base_quat=wxyz_to_xyzw(rec[:, sl["base_quat"]]),
        base_vel=rec[:, sl["base_vel"]], base_rate=rec[:, sl["base_gyro"]],
        imu_quat=wxyz_to_xyzw(rec[:, sl["imu_quat"]]), imu_gyro=rec[:, sl["imu_gyro"]],
        imu_accel=rec[:, sl["imu_accel"]], motor_angle=motor_angle, track_speed=track_speed,
        twist_command=twist_cmd, imu_errors=errors, imu_every=every["imu"], encoder_every=every["enc"],
        ground_truth_every=every["gt"], steps=(n - 1) * tick_steps, wall_s=wall, min_contacts=int(min_contacts),
    )


def imu_mount_quat(scenario: Scenario) -> tuple[float, float, float, float]:
    """The IMU frame's orientation in base_link (identity without an ``[imu]`` table)."""
    imu = scenario.vehicle.imu
    rpy = imu.rotation_rpy_deg if imu else (0.0, 0.0, 0.0)
    return quat_from_rpy(*(math.radians(a) for a in rpy))


class _HeadingHold:
    """The paper's proposal: a PID on the IMU's absolute yaw holds the heading the commands integrate to.

    The reference is the first measured yaw plus the integral of the commanded omega (relative mode, so the
    IMU's unknown yaw offset cancels); the output is added to the commanded omega before inverse kinematics.
    """

    def __init__(self, scenario: Scenario, errors: ImuErrors, omega_column: np.ndarray, dt: float) -> None:
        c = scenario.control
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
        measured = quat_multiply(quat_multiply(tuple(self.errors_q[j]), (x, y, z, w)), self.mount_inv)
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


def _patch_updater(scenario: Scenario, cv: Any, data: Any) -> Callable[[], None]:
    """Set each roller's floor-pair friction from the patch it stands on (patches in odom = the start pose)."""
    model = cv.model
    base = scenario.physics.friction
    x0, y0 = data.qpos[0], data.qpos[1]
    w, x, y, z = data.qpos[3:7]
    yaw0 = yaw_from_quat((x, y, z, w))
    c, s = math.cos(yaw0), math.sin(yaw0)
    bounds = np.array([[*pt.x_m, *pt.y_m] for pt in scenario.patches])
    mus = np.array([pt.friction for pt in scenario.patches])
    ids, pair_ids = cv.roller_geoms, cv.pair_ids

    def update() -> None:
        pos = data.geom_xpos[ids]
        dx, dy = pos[:, 0] - x0, pos[:, 1] - y0
        ox, oy = c * dx + s * dy, -s * dx + c * dy
        inside = ((ox[:, None] >= bounds[:, 0]) & (ox[:, None] <= bounds[:, 1])
                  & (oy[:, None] >= bounds[:, 2]) & (oy[:, None] <= bounds[:, 3]))
        mu = np.where(inside.any(axis=1), mus[np.argmax(inside, axis=1)], base)
        model.pair_friction[pair_ids, 0] = mu

    return update


# --------------------------------------------------------------------------------------------- messages
def ground_truth_in_odom(record: SimRecord) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and orientations (n, 4, x y z w) of base_link in odom (the pose at t = 0, z up)."""
    p0 = record.base_pos[0]
    yaw0 = yaw_from_quat(record.base_quat[0])
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = record.base_pos - p0
    pos = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    quat = quat_multiply_array(yaw_quat_array(np.full(len(d), -yaw0)), record.base_quat)
    return pos, quat


def _diag9(values: tuple[float, float, float]) -> tuple[float, ...]:
    a, b, c = values
    return (a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c)


def record_messages(record: SimRecord, topics: Any = None) -> list[tuple[str, Message, int]]:
    """Every message of the run as ``(topic, msg, log_time_ns)``, sorted by log time (arrival).

    ``topics`` is an :class:`omnifuse.config.Topics` (default topic names when None).
    """
    if topics is None:
        import omnifuse.estimator  # noqa: F401  (omnifuse.config imported first hits a config <-> estimator cycle)
        from omnifuse.config import Topics

        topics = Topics()
    sc = record.scenario
    imu_s, enc_s = sc.sensors.imu, sc.sensors.encoders
    stamps = START_TIME_NS + np.round(record.times_s * 1e9).astype(np.int64)
    transport = rng_for(sc.seed, STREAM_TRANSPORT)
    out: list[tuple[str, Message, int]] = []

    ii = slice(None, None, record.imu_every)
    imu = imu_readings(record.imu_quat[ii], record.imu_gyro[ii], record.imu_accel[ii], record.imu_errors)
    frame = sc.vehicle.imu.frame_id if sc.vehicle.imu else "base_link"
    rp, yw = math.radians(imu_s.roll_pitch_noise_deg) ** 2, math.radians(imu_s.yaw_noise_deg) ** 2
    orient_cov = _diag9((rp, rp, yw)) if imu_s.orientation else NO_ORIENTATION9
    gyro_cov = _diag9((imu_s.gyro_noise_radps ** 2,) * 3)
    accel_cov = _diag9((imu_s.accel_noise_mps2 ** 2,) * 3)
    imu_stamps = stamps[ii]
    arrivals = arrival_times_ns(imu_stamps, imu_s.latency_s, imu_s.jitter_s, transport)
    no_orientation = (0.0, 0.0, 0.0, 1.0)
    orientations = [tuple(q) for q in imu.orientation.tolist()] if imu_s.orientation else None
    rates, accels = imu.angular_velocity.tolist(), imu.linear_acceleration.tolist()
    for k, (stamp, arrival) in enumerate(zip(imu_stamps.tolist(), arrivals.tolist(), strict=True)):
        msg = Imu(stamp_ns=stamp, frame_id=frame, orientation=orientations[k] if orientations else no_orientation,
                  orientation_covariance=orient_cov, angular_velocity=tuple(rates[k]),
                  angular_velocity_covariance=gyro_cov, linear_acceleration=tuple(accels[k]),
                  linear_acceleration_covariance=accel_cov)
        out.append((topics.imu, msg, arrival))

    ei = slice(None, None, record.encoder_every)
    enc = encoder_readings(record.motor_angle[ei], enc_s, sc.seed)
    names = sc.vehicle.track_names
    enc_stamps = stamps[ei]
    arrivals = arrival_times_ns(enc_stamps, enc_s.latency_s, enc_s.jitter_s, transport)
    for stamp, arrival, position, velocity in zip(enc_stamps.tolist(), arrivals.tolist(), enc.position.tolist(),
                                                  enc.velocity.tolist(), strict=True):
        out.append((topics.joint_states, JointState(stamp_ns=stamp, name=names, position=tuple(position),
                                                    velocity=tuple(velocity)), arrival))

    gi = slice(None, None, record.ground_truth_every)
    pos, quat = ground_truth_in_odom(record)
    for stamp, p, q, v, w in zip(stamps[gi].tolist(), pos[gi].tolist(), quat[gi].tolist(),
                                 record.base_vel[gi].tolist(), record.base_rate[gi].tolist(), strict=True):
        msg = Odometry(stamp_ns=stamp, frame_id="odom", child_frame_id="base_link", position=tuple(p),
                       orientation=tuple(q), pose_covariance=ZERO36, linear=tuple(v), angular=tuple(w),
                       twist_covariance=ZERO36)
        out.append((topics.ground_truth, msg, stamp))
    out.sort(key=lambda item: item[2])
    return out


def scenario_metadata(scenario: Scenario) -> dict[str, dict[str, str]]:
    """MCAP metadata records: the scenario (its TOML text and effective seed) and the physical parameters."""
    physics = {k: str(v) for k, v in params_to_dict(scenario.physics).items()}
    return {
        "scenario": {"name": scenario.name, "description": scenario.description, "source": scenario.source,
                     "seed": str(scenario.seed), "duration_s": repr(scenario.duration_s),
                     "vehicle": scenario.vehicle_path, "toml": scenario.text,
                     "start_time_ns": str(START_TIME_NS)},
        "physics": physics,
        "omnifuse": {"generator": "omnifuse.sim (MuJoCo continuous-track model)", "version": __version__},
    }


def summarise(record: SimRecord) -> dict[str, Any]:
    """JSON-able figures of a run: real-time factor, end pose in odom, path length, yaw."""
    pos, quat = ground_truth_in_odom(record)
    path = float(np.sum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)))
    sim_s = float(record.times_s[-1])
    return {
        "scenario": record.scenario.name, "seed": record.scenario.seed, "duration_s": sim_s,
        "steps": record.steps, "wall_s": record.wall_s,
        "realtime_factor": sim_s / record.wall_s if record.wall_s > 0 else None,
        "final_pose": {"x": float(pos[-1, 0]), "y": float(pos[-1, 1]), "yaw": yaw_from_quat(quat[-1])},
        "path_length_m": path, "min_contacts": record.min_contacts,
    }


def write_log(scenario: Scenario, path: str | Path, progress: Progress | None = None) -> dict[str, Any]:
    """Simulate ``scenario`` and write its MCAP log to ``path``; returns :func:`summarise` plus counts."""
    from omnifuse.io.mcap_writer import LogWriter

    record = simulate(scenario, progress)
    messages = record_messages(record)
    t0 = time.perf_counter()
    with LogWriter(path, vehicle=scenario.vehicle, metadata=scenario_metadata(scenario)) as log:
        for topic, msg, log_time in messages:
            log.write(topic, msg, log_time_ns=log_time)
    summary = summarise(record)
    summary["messages"] = len(messages)
    summary["write_s"] = time.perf_counter() - t0
    summary["output"] = str(path)
    return summary
