"""Run one pipeline over decoded messages and keep what the objectives need: the one function a trial calls.

:func:`run_messages` is ``omnifuse.replay.replay_messages`` (the one replay path) with a sink that keeps what the
objectives need; everything else in :mod:`omnifuse.tune` sees only its :class:`RunResult`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from omnifuse.estimator import Estimate
from omnifuse.io.sinks import PoseRecorder
from omnifuse.messages import Message
from omnifuse.metrics import Trajectory
from omnifuse.replay import replay_messages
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


class _NisSink:
    """Collects the estimated poses and every update's NIS from the estimates' diagnostics.

    ``nis/<sensor>`` holds the NIS of that sensor's last update, copied into every estimate; a value that
    differs from the one in the estimate before is a new update, so each update is counted once (an exact
    repeat of a float NIS by a different update has probability zero in practice).
    """

    def __init__(self, vehicle: Vehicle) -> None:
        self.poses = PoseRecorder()
        dof = nis_dof(vehicle)
        self.stats = {s: NisStats(dof[s]) for s in NIS_SENSORS}
        self._keys = [(s, f"nis/{s}") for s in NIS_SENSORS]
        self._last = dict.fromkeys(NIS_SENSORS, 0.0)  # the pipeline starts every NIS at 0.0 before the first update

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def on_estimate(self, est: Estimate) -> None:
        self.poses.add(est.stamp_ns, est.x, est.y, est.yaw)
        diag = est.diagnostics
        last = self._last
        for sensor, key in self._keys:
            value = diag.get(key)
            if value is not None and value != last[sensor]:
                last[sensor] = value
                self.stats[sensor].add(value)
                if sensor == "imu_yaw":
                    self.stats[sensor].add_scalar_nll(value, diag.get("innovation/imu_yaw", 0.0))

    def close(self) -> None:
        pass


def run_messages(messages: Iterable[tuple[str, Message]], vehicle: Vehicle, config: Any) -> RunResult:
    """One replay of ``messages`` (``omnifuse.replay.replay_messages``, the path every replay takes; the ground
    truth never reaches the estimator) with a sink that keeps the poses and the NIS per sensor."""
    sink = _NisSink(vehicle)
    result = replay_messages(messages, vehicle, config, sinks=[sink], metrics=False, source="tune")
    return RunResult(sink.poses.trajectory(), {s: v for s, v in sink.stats.items() if v.count},
                     result.summary["pipeline"])
