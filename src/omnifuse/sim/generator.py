"""Run a scenario in MuJoCo: control (inverse kinematics, optional heading hold), true motion, sensor readings.

:func:`simulate` steps the compiled model in chunks of whole steps between sample ticks (a tick is the largest
period dividing every sensor's period), records the true state at each tick, and returns a :class:`SimRecord`.
:func:`record_messages` turns a record into the log's ``(topic, message, log_time_ns)`` triples (CONTRACT.md
topics), and :func:`write_log` writes them to MCAP with the ``vehicle.toml`` attachment and the scenario as
metadata. MuJoCo is imported inside :func:`simulate` only.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from omnifuse import __version__
from omnifuse.geometry import quat_conjugate, quat_from_rpy, quat_multiply, quat_to_matrix, wrap_angle, yaw_from_quat
from omnifuse.kinematics import constraint_matrix, track_speeds_to_motor_rates
from omnifuse.messages import NO_ORIENTATION9, ZERO36, Imu, JointState, Message, Odometry
from omnifuse.sim.commands import twist_profile
from omnifuse.sim.model import compile_vehicle
from omnifuse.sim.params import params_to_dict
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import (
    STREAM_ENCODER,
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
GRAVITY_MPS2 = 9.81        # MuJoCo's default gravity


@dataclass
class SimRecord:
    """The true state at consecutive ticks (times relative to t = 0, the end of settling), and the run's figures.

    A record is the whole run (:func:`simulate`) or one block of it (:func:`simulate_blocks`); ``first_tick`` is
    the run's tick index of its first row and ``odom_origin`` the start pose (x, y, z, yaw) in the world, so
    blocks give the same messages as the whole run.
    """

    scenario: Scenario
    tick_s: float
    first_tick: int
    odom_origin: tuple[float, float, float, float]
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
    imu_errors: ImuErrors        # drawn at every IMU sample of the run
    imu_every: int               # ticks per IMU sample
    encoder_every: int
    ground_truth_every: int
    steps: int                   # mj_step calls in the recorded part
    wall_s: float                # wall time of the stepping loop
    min_contacts: int            # fewest active contacts seen (0 = the body left the ground at some tick)


def _steps(rate_hz: float, dt: float) -> int:
    return round(1.0 / (rate_hz * dt))


def simulate(scenario: Scenario, progress: Progress | None = None) -> SimRecord:
    """Step the scenario's vehicle through its commands and return the whole run as one record."""
    blocks = list(simulate_blocks(scenario, progress, block_s=math.inf))
    return blocks[0] if len(blocks) == 1 else concatenate(blocks)


def simulate_blocks(scenario: Scenario, progress: Progress | None = None,
                    block_s: float = 10.0) -> Iterator[SimRecord]:
    """Step the scenario and yield its record in blocks of ``block_s`` simulated seconds (bounded memory)."""
    import mujoco

    p = scenario.physics
    vehicle = scenario.vehicle
    a_matrix = constraint_matrix(vehicle)            # raises a clear error for singular layouts
    cv = compile_vehicle(vehicle, p)
    model, data = cv.model, mujoco.MjData(cv.model)
    q_slope, r_slope = slope_rotation(scenario)
    if r_slope is not None:   # a slope: MuJoCo's world is the ground plane, gravity tilts in it
        model.opt.gravity[:] = r_slope.T @ np.array([0.0, 0.0, -GRAVITY_MPS2])
    dt = p.timestep_s
    s = scenario.sensors
    periods = {"imu": _steps(s.imu.rate_hz, dt), "enc": _steps(s.encoders.rate_hz, dt),
               "gt": _steps(s.ground_truth_rate_hz, dt)}
    tick_steps = math.gcd(*periods.values())
    every = {k: v // tick_steps for k, v in periods.items()}
    tick = tick_steps * dt
    n = math.floor(scenario.duration_s / tick + 1e-9) + 1
    aligned = math.lcm(*every.values())   # blocks start where every sensor samples
    per_block = n if not math.isfinite(block_s) else max(aligned, round(block_s / tick) // aligned * aligned)

    mujoco.mj_step(model, data, nstep=max(1, round(p.settle_s / dt)))   # settle on the ground, unrecorded
    sl = cv.sensor_slices
    # odom = the first recorded pose (sensordata after mj_step describes the state the step started from)
    first_pos, first_quat = _to_gravity_frame(data.sensordata[None, sl["base_pos"]],
                                              _xyzw(data.sensordata[None, sl["base_quat"]]), q_slope, r_slope)
    origin = (*(float(v) for v in first_pos[0]), yaw_from_quat(first_quat[0]))

    motor_per_speed = track_speeds_to_motor_rates(np.ones(len(vehicle.tracks)), vehicle)
    alpha = 1.0 - math.exp(-tick / p.motor_time_constant_s) if p.motor_time_constant_s > 0 else 1.0
    errors = draw_imu_errors(s.imu, np.arange(0, n, every["imu"]) * tick, scenario.seed)
    speeds = np.zeros(len(vehicle.tracks))
    theta = np.zeros(len(vehicle.tracks))
    ids, tracks, dirs = cv.roller_geoms, cv.roller_track, cv.link_velocity_in_geom
    surfacevel = model.geom_surfacevel
    patches = _patch_updater(scenario, origin, r_slope) if scenario.patches else None
    patch_every = max(1, round(PATCH_UPDATE_S / tick))
    hold = _HeadingHold(scenario, errors, a_matrix[:, 2], every["imu"] * tick, q_slope) \
        if scenario.control.heading_hold else None
    report_every = max(1, round(1.0 / tick))

    for k0 in range(0, n, per_block):
        k1 = min(n, k0 + per_block)
        times = np.arange(k0, k1) * tick
        twist_cmd = twist_profile(scenario.commands, times)
        speed_cmd = twist_cmd @ a_matrix.T
        rec = np.empty((k1 - k0, model.nsensordata))
        track_speed = np.empty((k1 - k0, len(vehicle.tracks)))
        min_contacts = 10**9
        t0 = time.perf_counter()
        for i, k in enumerate(range(k0, k1)):
            rec[i] = data.sensordata
            target = speed_cmd[i]
            if hold is not None:
                if k % every["imu"] == 0:
                    hold.update(k // every["imu"], rec[i, sl["imu_quat"]], twist_cmd[i, 2])
                target = target + hold.correction * hold.omega_column
            error = target - speeds
            if np.abs(error).max() > _SPEED_EPS:   # converged drives keep their surface velocities untouched
                speeds = speeds + alpha * error
                surfacevel[ids, :3] = speeds[tracks, None] * dirs
            elif error.any():
                speeds = target.copy()
                surfacevel[ids, :3] = speeds[tracks, None] * dirs
            track_speed[i] = speeds
            if patches is not None and k % patch_every == 0:
                patches(data.geom_xpos[ids], model.pair_friction, cv.pair_ids)
            ncon = data.ncon
            if ncon < min_contacts:
                min_contacts = ncon
            if k + 1 < n:
                mujoco.mj_step(model, data, nstep=tick_steps)
            if progress is not None and k % report_every == 0:
                progress(times[i], scenario.duration_s)
        wall = time.perf_counter() - t0
        # motor angle at tick k: the executed speeds integrated over the chunks before it (paper Eq. 2 per track)
        increments = track_speed * motor_per_speed * tick
        motor_angle = theta + np.concatenate([np.zeros((1, len(theta))), np.cumsum(increments[:-1], axis=0)])
        theta = motor_angle[-1] + increments[-1]
        base_pos, base_quat = _to_gravity_frame(rec[:, sl["base_pos"]], _xyzw(rec[:, sl["base_quat"]]),
                                                q_slope, r_slope)
        _, imu_quat = _to_gravity_frame(None, _xyzw(rec[:, sl["imu_quat"]]), q_slope, r_slope)
        yield SimRecord(
            scenario=scenario, tick_s=tick, first_tick=k0, odom_origin=origin, times_s=times,
            base_pos=base_pos, base_quat=base_quat,
            base_vel=rec[:, sl["base_vel"]], base_rate=rec[:, sl["base_gyro"]],
            imu_quat=imu_quat, imu_gyro=rec[:, sl["imu_gyro"]],
            imu_accel=rec[:, sl["imu_accel"]], motor_angle=motor_angle, track_speed=track_speed,
            twist_command=twist_cmd, imu_errors=errors, imu_every=every["imu"], encoder_every=every["enc"],
            ground_truth_every=every["gt"], steps=(k1 - k0 - (k1 == n)) * tick_steps, wall_s=wall,
            min_contacts=int(min_contacts),
        )
    if progress is not None:
        progress(scenario.duration_s, scenario.duration_s)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return q_wxyz[:, [1, 2, 3, 0]]


def slope_rotation(scenario: Scenario) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ground plane's orientation in the gravity-aligned frame (quaternion x y z w, matrix), None if flat.

    The plane rises by ``slope_deg`` along ``slope_heading_deg``: it is turned about the horizontal axis
    (-sin h, cos h, 0) by -slope, which lifts the uphill direction (cos h, sin h, 0) by the slope.
    """
    if scenario.slope_deg == 0.0:
        return None, None
    h, angle = math.radians(scenario.slope_heading_deg), -math.radians(scenario.slope_deg)
    axis = np.array([-math.sin(h), math.cos(h), 0.0])
    q = (*(axis * math.sin(angle / 2)).tolist(), math.cos(angle / 2))
    return np.array(q), quat_to_matrix(q)


def _to_gravity_frame(pos: np.ndarray | None, quat: np.ndarray, q_slope: np.ndarray | None,
                      r_slope: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray]:
    """Positions (n, 3) and orientations (n, 4) from MuJoCo's world (the ground plane) to the gravity frame."""
    if q_slope is None or r_slope is None:
        return pos, quat
    rotated = quat_multiply_array(np.broadcast_to(q_slope, quat.shape), quat)
    return (None if pos is None else pos @ r_slope.T), rotated


def concatenate(blocks: list[SimRecord]) -> SimRecord:
    """Consecutive blocks of one run as one record."""
    first = blocks[0]
    arrays = {name: np.concatenate([getattr(b, name) for b in blocks])
              for name in ("times_s", "base_pos", "base_quat", "base_vel", "base_rate", "imu_quat", "imu_gyro",
                           "imu_accel", "motor_angle", "track_speed", "twist_command")}
    return replace(first, **arrays, steps=sum(b.steps for b in blocks), wall_s=sum(b.wall_s for b in blocks),
                   min_contacts=min(b.min_contacts for b in blocks))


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


def _patch_updater(scenario: Scenario, origin: tuple[float, float, float, float],
                   r_slope: np.ndarray | None) -> Callable[..., None]:
    """Set each roller's floor-pair friction from the patch it stands on (patches in odom = the start pose)."""
    base = scenario.physics.friction
    x0, y0, _, yaw0 = origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    bounds = np.array([[*pt.x_m, *pt.y_m] for pt in scenario.patches])
    mus = np.array([pt.friction for pt in scenario.patches])

    def update(roller_pos: np.ndarray, pair_friction: np.ndarray, pair_ids: np.ndarray) -> None:
        if r_slope is not None:
            roller_pos = roller_pos @ r_slope.T
        dx, dy = roller_pos[:, 0] - x0, roller_pos[:, 1] - y0
        ox, oy = c * dx + s * dy, -s * dx + c * dy
        inside = ((ox[:, None] >= bounds[:, 0]) & (ox[:, None] <= bounds[:, 1])
                  & (oy[:, None] >= bounds[:, 2]) & (oy[:, None] <= bounds[:, 3]))
        pair_friction[pair_ids, 0] = np.where(inside.any(axis=1), mus[np.argmax(inside, axis=1)], base)

    return update


# --------------------------------------------------------------------------------------------- messages
def ground_truth_in_odom(record: SimRecord) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and orientations (n, 4, x y z w) of base_link in odom (the pose at t = 0, z up)."""
    x0, y0, z0, yaw0 = record.odom_origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = record.base_pos - np.array([x0, y0, z0])
    pos = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    quat = quat_multiply_array(yaw_quat_array(np.full(len(d), -yaw0)), record.base_quat)
    return pos, quat


def _diag9(values: tuple[float, float, float]) -> tuple[float, ...]:
    a, b, c = values
    return (a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c)


def _default_topics() -> Any:
    import omnifuse.estimator  # noqa: F401  (omnifuse.config imported first hits a config <-> estimator cycle)
    from omnifuse.config import Topics

    return Topics()


class MessageStream:
    """Turns a run's records (the whole run, or its blocks in order) into log messages.

    :meth:`messages` returns ``(topic, msg, log_time_ns)`` sorted by log time (arrival); messages that may
    still be overtaken by the next block's are held back until it comes (or ``final``). The sensors' state
    (encoder counts, random streams, FIFO transport) carries over, so blocks give exactly the whole run's log.
    ``topics`` is an :class:`omnifuse.config.Topics` (default topic names when None).
    """

    def __init__(self, scenario: Scenario, topics: Any = None) -> None:
        self.scenario = scenario
        self.topics = topics or _default_topics()
        imu = scenario.sensors.imu
        self._transport_imu = rng_for(scenario.seed, STREAM_TRANSPORT)
        self._transport_enc = rng_for(scenario.seed, STREAM_TRANSPORT + 100)
        self._encoder_rng = rng_for(scenario.seed, STREAM_ENCODER)
        self._last_counts: np.ndarray | None = None
        self._last_arrival = {"imu": 0, "enc": 0}
        self._pending: list[tuple[str, Message, int]] = []
        self._frame = scenario.vehicle.imu.frame_id if scenario.vehicle.imu else "base_link"
        rp, yw = math.radians(imu.roll_pitch_noise_deg) ** 2, math.radians(imu.yaw_noise_deg) ** 2
        self._orient_cov = _diag9((rp, rp, yw)) if imu.orientation else NO_ORIENTATION9
        self._gyro_cov = _diag9((imu.gyro_noise_radps ** 2,) * 3)
        self._accel_cov = _diag9((imu.accel_noise_mps2 ** 2,) * 3)

    def _arrivals(self, key: str, stamps: np.ndarray, latency_s: float, jitter_s: float,
                  rng: np.random.Generator) -> list[int]:
        arrivals = np.maximum(arrival_times_ns(stamps, latency_s, jitter_s, rng), self._last_arrival[key])
        if len(arrivals):
            self._last_arrival[key] = int(arrivals[-1])
        return arrivals.tolist()

    def messages(self, record: SimRecord, final: bool = True) -> list[tuple[str, Message, int]]:
        sc, topics = self.scenario, self.topics
        imu_s, enc_s = sc.sensors.imu, sc.sensors.encoders
        stamps = START_TIME_NS + np.round(record.times_s * 1e9).astype(np.int64)
        out = self._pending
        k0 = record.first_tick

        ii = slice(None, None, record.imu_every)
        j0 = k0 // record.imu_every
        errors = record.imu_errors.rows(slice(j0, j0 + len(stamps[ii])))
        imu = imu_readings(record.imu_quat[ii], record.imu_gyro[ii], record.imu_accel[ii], errors)
        orientations = [tuple(q) for q in imu.orientation.tolist()] if imu_s.orientation else None
        rates, accels = imu.angular_velocity.tolist(), imu.linear_acceleration.tolist()
        arrivals = self._arrivals("imu", stamps[ii], imu_s.latency_s, imu_s.jitter_s, self._transport_imu)
        for k, (stamp, arrival) in enumerate(zip(stamps[ii].tolist(), arrivals, strict=True)):
            msg = Imu(stamp_ns=stamp, frame_id=self._frame,
                      orientation=orientations[k] if orientations else (0.0, 0.0, 0.0, 1.0),
                      orientation_covariance=self._orient_cov, angular_velocity=tuple(rates[k]),
                      angular_velocity_covariance=self._gyro_cov, linear_acceleration=tuple(accels[k]),
                      linear_acceleration_covariance=self._accel_cov)
            out.append((topics.imu, msg, arrival))

        ei = slice(None, None, record.encoder_every)
        enc = encoder_readings(record.motor_angle[ei], enc_s, self._encoder_rng, previous=self._last_counts)
        self._last_counts = enc.counts[-1]
        names = sc.vehicle.track_names
        arrivals = self._arrivals("enc", stamps[ei], enc_s.latency_s, enc_s.jitter_s, self._transport_enc)
        for stamp, arrival, position, velocity in zip(stamps[ei].tolist(), arrivals, enc.position.tolist(),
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
        if final:
            self._pending = []
            return out
        # the next block's first stamp: nothing of it can arrive earlier (arrival >= stamp)
        cutoff = int(stamps[-1]) + round(record.tick_s * 1e9)
        split = bisect.bisect_left([item[2] for item in out], cutoff)
        self._pending = out[split:]
        return out[:split]


def record_messages(record: SimRecord, topics: Any = None) -> list[tuple[str, Message, int]]:
    """Every message of a whole-run record as ``(topic, msg, log_time_ns)``, sorted by log time (arrival)."""
    return MessageStream(record.scenario, topics).messages(record, final=True)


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


class _RunStats:
    """Figures of a run accumulated over its blocks (end pose, path length, wall time, contacts)."""

    def __init__(self) -> None:
        self.first: SimRecord | None = None
        self.last_pos: np.ndarray | None = None
        self.last_quat: np.ndarray | None = None
        self.path = 0.0
        self.steps = 0
        self.wall_s = 0.0
        self.min_contacts = 10**9
        self.end_s = 0.0

    def add(self, record: SimRecord) -> None:
        pos, quat = ground_truth_in_odom(record)
        xy = pos[:, :2] if self.last_pos is None else np.vstack([self.last_pos[None, :2], pos[:, :2]])
        self.path += float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        self.first = self.first or record
        self.last_pos, self.last_quat = pos[-1], quat[-1]
        self.steps += record.steps
        self.wall_s += record.wall_s
        self.min_contacts = min(self.min_contacts, record.min_contacts)
        self.end_s = float(record.times_s[-1])

    def summary(self) -> dict[str, Any]:
        assert self.first is not None and self.last_pos is not None and self.last_quat is not None
        sc = self.first.scenario
        return {
            "scenario": sc.name, "seed": sc.seed, "duration_s": self.end_s, "steps": self.steps,
            "wall_s": self.wall_s, "realtime_factor": self.end_s / self.wall_s if self.wall_s > 0 else None,
            "final_pose": {"x": float(self.last_pos[0]), "y": float(self.last_pos[1]),
                           "yaw": yaw_from_quat(self.last_quat)},
            "path_length_m": self.path, "min_contacts": self.min_contacts,
        }


def summarise(record: SimRecord) -> dict[str, Any]:
    """JSON-able figures of a run: real-time factor, end pose in odom, path length, yaw."""
    stats = _RunStats()
    stats.add(record)
    return stats.summary()


def write_log(scenario: Scenario, path: str | Path, progress: Progress | None = None,
              block_s: float = 10.0) -> dict[str, Any]:
    """Simulate ``scenario`` and write its MCAP log to ``path`` block by block (memory stays bounded however
    long the run); returns :func:`summarise` of the run plus the message count and the writing time."""
    from omnifuse.io.mcap_writer import LogWriter

    stream = MessageStream(scenario)
    count, write_s = 0, 0.0
    stats = _RunStats()
    with LogWriter(path, vehicle=scenario.vehicle, metadata=scenario_metadata(scenario)) as log:
        blocks = simulate_blocks(scenario, progress, block_s=block_s)
        for block in blocks:
            stats.add(block)
            t0 = time.perf_counter()
            last = block.first_tick + len(block.times_s) >= round(scenario.duration_s / block.tick_s + 1e-9) + 1
            for topic, msg, log_time in stream.messages(block, final=last):
                log.write(topic, msg, log_time_ns=log_time)
                count += 1
            write_s += time.perf_counter() - t0
    summary = stats.summary()
    summary.update(messages=count, write_s=write_s, output=str(path))
    return summary
