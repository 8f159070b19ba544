"""Run one pipeline over decoded messages and keep what the objectives need: the one function a trial calls.

:func:`run_messages` has the shape of ``omnifuse.replay.replay_messages(messages, vehicle, config)`` so that it
can be replaced by it once that library call exists; everything else in :mod:`omnifuse.tune` sees only its
:class:`RunResult`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from omnifuse.estimator import Pipeline
from omnifuse.io.sinks import PoseRecorder
from omnifuse.messages import ROLE_GROUND_TRUTH, Message
from omnifuse.metrics import Trajectory
from omnifuse.vehicle import Vehicle

NIS_SENSORS = ("tracks", "gyro", "imu_yaw", "wheel_odom")
"""The sensors whose innovation consistency is measured (``nis/<sensor>`` in ``Estimate.diagnostics``)."""

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(slots=True)
class NisStats:
    """Sums over one sensor's updates: NIS (chi-square with ``dof`` degrees of freedom when consistent) and,
    for a scalar innovation with its value known, the Gaussian negative log-likelihood."""

    dof: int
    count: int = 0
    total: float = 0.0
    nll_count: int = 0
    nll_total: float = 0.0

    def add(self, nis: float) -> None:
        self.count += 1
        self.total += nis

    def add_scalar_nll(self, nis: float, innovation: float) -> None:
        """NLL of a 1-D innovation y with variance S = y^2 / NIS: 0.5 (ln 2 pi + ln S + NIS)."""
        if nis > 1e-12 and innovation != 0.0:
            self.nll_count += 1
            self.nll_total += 0.5 * (_LOG_2PI + math.log(innovation * innovation / nis) + nis)

    def merge(self, other: NisStats) -> None:
        self.count += other.count
        self.total += other.total
        self.nll_count += other.nll_count
        self.nll_total += other.nll_total

    @property
    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    @property
    def mean_nll(self) -> float | None:
        return self.nll_total / self.nll_count if self.nll_count else None


@dataclass(slots=True)
class RunResult:
    """What one run over one log leaves: the estimated trajectory, NIS per sensor, the pipeline's summary."""

    trajectory: Trajectory
    nis: dict[str, NisStats] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def nis_dof(vehicle: Vehicle) -> dict[str, int]:
    """Measurement dimension per sensor: one speed per track, the gyro's z rate, the IMU yaw, a planar twist."""
    return {"tracks": len(vehicle.tracks), "gyro": 1, "imu_yaw": 1, "wheel_odom": 3}


def run_messages(messages: Iterable[tuple[str, Message]], vehicle: Vehicle, config: Any) -> RunResult:
    """A fresh :class:`Pipeline` over ``messages`` (the ground truth is never pushed).

    ``nis/<sensor>`` holds the NIS of that sensor's last update, copied into every estimate; a value that
    differs from the one in the estimate before is a new update, so each update is counted once (an exact
    repeat of a float NIS by a different update has probability zero in practice).
    """
    pipeline = Pipeline(vehicle, config)
    poses = PoseRecorder()
    dof = nis_dof(vehicle)
    stats = {s: NisStats(dof[s]) for s in NIS_SENSORS}
    keys = [(s, f"nis/{s}") for s in NIS_SENSORS]
    last = dict.fromkeys(NIS_SENSORS, 0.0)  # the pipeline starts every NIS at 0.0 before the first update
    yaw_stats = stats["imu_yaw"]

    def take(batch: list) -> None:
        for est in batch:
            poses.add(est.stamp_ns, est.x, est.y, est.yaw)
            diag = est.diagnostics
            for sensor, key in keys:
                value = diag.get(key)
                if value is not None and value != last[sensor]:
                    last[sensor] = value
                    stats[sensor].add(value)
                    if sensor == "imu_yaw":
                        yaw_stats.add_scalar_nll(value, diag.get("innovation/imu_yaw", 0.0))

    push = pipeline.push
    for role, msg in messages:
        if role != ROLE_GROUND_TRUTH:
            batch = push(role, msg)
            if batch:
                take(batch)
    take(pipeline.finish())
    return RunResult(poses.trajectory(), {s: v for s, v in stats.items() if v.count}, pipeline.summary())
