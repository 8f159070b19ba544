"""The simulator's log: messages per docs/contract.md (with sensor errors and transport), metadata, MCAP writing.

:class:`MessageStream` turns a run's records (whole or in blocks) into ``(topic, message, log_time_ns)``;
:func:`write_log` steps a scenario block by block and writes its MCAP through
:class:`omnifuse.io.mcap_writer.LogWriter` with the ``vehicle.toml`` attachment and the scenario as metadata.
"""

from __future__ import annotations

import bisect
import math
import time
from itertools import compress, repeat
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from omnifuse import __version__
from omnifuse.geometry import yaw_from_quat
from omnifuse.messages import (
    NO_ORIENTATION9,
    ZERO36,
    Imu,
    JointState,
    Message,
    Odometry,
    TFMessage,
    TransformStamped,
)
from omnifuse.sim.control import imu_mount_quat
from omnifuse.sim.generator import Progress, SimRecord, ground_truth_in_odom, simulate_blocks
from omnifuse.sim.params import params_to_dict
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import (
    STREAM_ENCODER,
    STREAM_TRANSPORT,
    arrival_times_ns,
    encoder_readings,
    imu_readings,
    rng_for,
)

START_TIME_NS = 1_767_225_600_000_000_000   # 2026-01-01T00:00:00Z: a realistic epoch for every dataset's t = 0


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
        self._pending: list[tuple[str, Message, int]] = self._static_transforms()
        self._frame = scenario.vehicle.imu.frame_id if scenario.vehicle.imu else "base_link"
        rp, yw = math.radians(imu.roll_pitch_noise_deg) ** 2, math.radians(imu.yaw_noise_deg) ** 2
        self._orient_cov = _diag9((rp, rp, yw)) if imu.orientation else NO_ORIENTATION9
        self._gyro_cov = _diag9((imu.gyro_noise_radps ** 2,) * 3)
        self._accel_cov = _diag9((imu.accel_noise_mps2 ** 2,) * 3)

    def _static_transforms(self) -> list[tuple[str, Message, int]]:
        """/tf_static base_link -> the IMU's frame, when the vehicle declares an [imu] mounting (for ROS tools)."""
        mount = self.scenario.vehicle.imu
        if mount is None:
            return []
        transform = TransformStamped(START_TIME_NS, "base_link", mount.frame_id,
                                     tuple(self.scenario.physics.imu_position_m), imu_mount_quat(self.scenario))
        return [(self.topics.tf_static, TFMessage((transform,)), START_TIME_NS)]

    def _arrivals(self, key: str, stamps: np.ndarray, latency_s: float, jitter_s: float,
                  rng: np.random.Generator) -> list[int]:
        arrivals = np.maximum(arrival_times_ns(stamps, latency_s, jitter_s, rng), self._last_arrival[key])
        if len(arrivals):
            self._last_arrival[key] = int(arrivals[-1])
        return arrivals.tolist()

    def _heard(self, sensor: str, times_s: np.ndarray) -> list[bool]:
        """Which samples of ``sensor`` get through (False in its outages)."""
        heard = np.ones(times_s.shape, dtype=bool)
        for o in self.scenario.sensors.outages:
            if o.sensor == sensor:
                heard &= (times_s < o.start_s) | (times_s >= o.start_s + o.duration_s)
        return heard.tolist()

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
        no_orientation = (0.0, 0.0, 0.0, 1.0)
        orientations = map(tuple, imu.orientation.tolist()) if imu_s.orientation else repeat(no_orientation)
        arrivals = self._arrivals("imu", stamps[ii], imu_s.latency_s, imu_s.jitter_s, self._transport_imu)
        frame, o_cov, g_cov, a_cov = self._frame, self._orient_cov, self._gyro_cov, self._accel_cov
        # an outage drops samples after they are drawn, so the other samples do not change
        out.extend(
            (topics.imu, Imu(stamp, frame, q, o_cov, w, g_cov, a, a_cov), arrival)
            for stamp, arrival, q, w, a in compress(
                zip(stamps[ii].tolist(), arrivals, orientations, map(tuple, imu.angular_velocity.tolist()),
                    map(tuple, imu.linear_acceleration.tolist()), strict=True),
                self._heard("imu", record.times_s[ii]))
        )

        ei = slice(None, None, record.encoder_every)
        enc = encoder_readings(record.motor_angle[ei], enc_s, self._encoder_rng, previous=self._last_counts)
        self._last_counts = enc.counts[-1]
        names = sc.vehicle.track_names
        arrivals = self._arrivals("enc", stamps[ei], enc_s.latency_s, enc_s.jitter_s, self._transport_enc)
        out.extend(
            (topics.joint_states, JointState(stamp, names, position, velocity), arrival)
            for stamp, arrival, position, velocity in compress(
                zip(stamps[ei].tolist(), arrivals, map(tuple, enc.position.tolist()),
                    map(tuple, enc.velocity.tolist()), strict=True),
                self._heard("encoders", record.times_s[ei]))
        )

        gi = slice(None, None, record.ground_truth_every)
        pos, quat = ground_truth_in_odom(record)
        out.extend(
            (topics.ground_truth, Odometry(stamp, "odom", "base_link", p, q, ZERO36, v, w, ZERO36), stamp)
            for stamp, p, q, v, w in zip(stamps[gi].tolist(), map(tuple, pos[gi].tolist()),
                                         map(tuple, quat[gi].tolist()), map(tuple, record.base_vel[gi].tolist()),
                                         map(tuple, record.base_rate[gi].tolist()), strict=True)
        )
        out.sort(key=itemgetter(2))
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


_MODEL_NAMES = {"fixed": "continuous-track", "hinged": "hinged-roller"}


def scenario_metadata(scenario: Scenario) -> dict[str, dict[str, str]]:
    """MCAP metadata records: the scenario (its TOML text and effective seed) and the physical parameters."""
    physics = {k: str(v) for k, v in params_to_dict(scenario.physics).items()}
    return {
        "scenario": {"name": scenario.name, "description": scenario.description, "source": scenario.source,
                     "seed": str(scenario.seed), "duration_s": repr(scenario.duration_s),
                     "vehicle": scenario.vehicle_path, "toml": scenario.text,
                     "start_time_ns": str(START_TIME_NS)},
        "physics": physics,
        "omnifuse": {"generator": f"omnifuse.sim (MuJoCo {_MODEL_NAMES[scenario.physics.roller_model]} model)",
                     "version": __version__},
    }


class RunStats:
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
    stats = RunStats()
    stats.add(record)
    return stats.summary()


def write_log(scenario: Scenario, path: str | Path, progress: Progress | None = None,
              block_s: float = 10.0) -> dict[str, Any]:
    """Simulate ``scenario`` and write its MCAP log to ``path`` block by block (memory stays bounded however
    long the run); returns :func:`summarise` of the run plus the message count and the writing time."""
    from omnifuse.io.mcap_writer import LogWriter

    stream = MessageStream(scenario)
    count, write_s = 0, 0.0
    stats = RunStats()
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
