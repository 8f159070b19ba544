"""Run a scenario in MuJoCo: control (inverse kinematics, optional heading hold) and the true motion.

:func:`simulate_blocks` compiles the vehicle, settles it, then steps the model in chunks of whole steps between
sample ticks (a tick is the largest period dividing every sensor's period), records the true state at each
tick and yields it in blocks (:class:`SimRecord`); :func:`simulate` returns the whole run as one record.
Sensor errors and the log are :mod:`omnifuse.sim.sensors` and :mod:`omnifuse.sim.output`. MuJoCo is imported
inside :func:`simulate_blocks` only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from omnifuse.geometry import yaw_from_quat
from omnifuse.kinematics import constraint_matrix, track_speeds_to_motor_rates
from omnifuse.sim.commands import twist_profile
from omnifuse.sim.control import HeadingHold, ImuHeading
from omnifuse.sim.model import compile_vehicle
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import ImuErrors, draw_imu_errors, quat_multiply_array, yaw_quat_array
from omnifuse.sim.terrain import GRAVITY_MPS2, PATCH_UPDATE_S, patch_updater, slope_rotation, to_gravity_frame

Progress = Callable[[float, float], None]    # (simulated seconds done, total)
_SPEED_EPS = 1e-9          # m/s: a drive this close to its target is at it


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
    twist_command: np.ndarray    # (n, 3) commanded twist (before heading hold; in odom with command_frame odom)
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
    first_pos, first_quat = to_gravity_frame(data.sensordata[None, sl["base_pos"]],
                                              _xyzw(data.sensordata[None, sl["base_quat"]]), q_slope, r_slope)
    origin = (*(float(v) for v in first_pos[0]), yaw_from_quat(first_quat[0]))

    motor_per_speed = track_speeds_to_motor_rates(np.ones(len(vehicle.tracks)), vehicle)
    alpha = 1.0 - math.exp(-tick / p.motor_time_constant_s) if p.motor_time_constant_s > 0 else 1.0
    errors = draw_imu_errors(s.imu, np.arange(0, n, every["imu"]) * tick, scenario.seed)
    speeds = np.zeros(len(vehicle.tracks))
    theta = np.zeros(len(vehicle.tracks))
    ids = cv.roller_geoms
    patches = patch_updater(scenario, origin, r_slope, cv.isotropic_friction) if scenario.patches else None
    patch_every = max(1, round(PATCH_UPDATE_S / tick))
    odom_frame = scenario.control.command_frame == "odom"
    heading = ImuHeading(scenario, errors, q_slope) if scenario.control.heading_hold or odom_frame else None
    hold = HeadingHold(scenario, a_matrix[:, 2], every["imu"] * tick) if scenario.control.heading_hold else None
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
            if heading is not None and k % every["imu"] == 0:
                heading.update(k // every["imu"], rec[i, sl["imu_quat"]])
                if hold is not None:
                    hold.update(heading.yaw, twist_cmd[i, 2])
            if odom_frame:   # the commanded (v_x, v_y) is in odom: turn it into base_link by the IMU heading
                c, s_ = math.cos(heading.yaw), math.sin(heading.yaw)
                vx, vy = twist_cmd[i, 0], twist_cmd[i, 1]
                target = a_matrix @ np.array([c * vx + s_ * vy, -s_ * vx + c * vy, twist_cmd[i, 2]])
            else:
                target = speed_cmd[i]
            if hold is not None:
                target = target + hold.correction * hold.omega_column
            error = target - speeds
            if np.abs(error).max() > _SPEED_EPS:   # converged drives keep their surface velocities untouched
                speeds = speeds + alpha * error
                cv.set_track_speeds(data, speeds)
            elif error.any():
                speeds = target.copy()
                cv.set_track_speeds(data, speeds)
            track_speed[i] = speeds
            if patches is not None and k % patch_every == 0:
                patches(data.geom_xpos[ids], model.pair_friction, cv.pair_ids)
            ncon = data.ncon
            if ncon < min_contacts:
                min_contacts = ncon
            if k + 1 < n:
                mujoco.mj_step(model, data, nstep=tick_steps)
                cv.after_step(data)
            if progress is not None and k % report_every == 0:
                progress(times[i], scenario.duration_s)
        wall = time.perf_counter() - t0
        # motor angle at tick k: the executed speeds integrated over the chunks before it (paper Eq. 2 per track)
        increments = track_speed * motor_per_speed * tick
        motor_angle = theta + np.concatenate([np.zeros((1, len(theta))), np.cumsum(increments[:-1], axis=0)])
        theta = motor_angle[-1] + increments[-1]
        base_pos, base_quat = to_gravity_frame(rec[:, sl["base_pos"]], _xyzw(rec[:, sl["base_quat"]]),
                                                q_slope, r_slope)
        _, imu_quat = to_gravity_frame(None, _xyzw(rec[:, sl["imu_quat"]]), q_slope, r_slope)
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


def concatenate(blocks: list[SimRecord]) -> SimRecord:
    """Consecutive blocks of one run as one record."""
    first = blocks[0]
    arrays = {name: np.concatenate([getattr(b, name) for b in blocks])
              for name in ("times_s", "base_pos", "base_quat", "base_vel", "base_rate", "imu_quat", "imu_gyro",
                           "imu_accel", "motor_angle", "track_speed", "twist_command")}
    return replace(first, **arrays, steps=sum(b.steps for b in blocks), wall_s=sum(b.wall_s for b in blocks),
                   min_contacts=min(b.min_contacts for b in blocks))


def ground_truth_in_odom(record: SimRecord) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and orientations (n, 4, x y z w) of base_link in odom (the pose at t = 0, z up)."""
    x0, y0, z0, yaw0 = record.odom_origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = record.base_pos - np.array([x0, y0, z0])
    pos = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    quat = quat_multiply_array(yaw_quat_array(np.full(len(d), -yaw0)), record.base_quat)
    return pos, quat
