"""The pipeline's counts and the diagnostics dict that every sensor unit writes into.

One object replaces the per-sensor copies of "count the gated update, then copy the count into the
diagnostics": a unit reports an update's NIS and whether its gate let it through (:meth:`Counters.result`), or
a measurement it gated before updating (:meth:`Counters.gate`); the summary reads the same counts.
"""

from __future__ import annotations

GATED = ("tracks", "gyro", "imu_yaw", "wheel_odom", "zero_velocity", "zero_rotation")
"""Every gated measurement's name: ``summary()["gated"]`` keys, ``nis/<name>`` and ``gated/<name>`` diagnostics."""
_NIS = {name: "nis/" + name for name in GATED}  # built once: the names are written on every update
_GATED = {name: "gated/" + name for name in GATED}


class Counters:
    """Counts per role or sensor (received, applied, rejected by reason, gated, covariance replaced) and the
    diagnostics of the latest updates (``Estimate.diagnostics`` is a copy of :attr:`diagnostics`)."""

    def __init__(self) -> None:
        self.diagnostics: dict[str, float] = {}
        self.received: dict[str, int] = {}
        self.applied: dict[str, int] = {}
        self.rejected: dict[str, dict[str, int]] = {}
        self.gated = dict.fromkeys(GATED, 0)
        self.covariance_replaced: dict[str, int] = {}
        self.ignored = 0

    def reject(self, sensor: str, reason: str) -> None:
        """A measurement of ``sensor`` skipped for ``reason`` (a short stable name, see ``estimator.inputs``)."""
        by = self.rejected.setdefault(sensor, {})
        by[reason] = by.get(reason, 0) + 1

    def replaced(self, sensor: str) -> None:
        """A message without a usable covariance: the configured noise was used."""
        self.covariance_replaced[sensor] = self.covariance_replaced.get(sensor, 0) + 1

    def gate(self, sensor: str) -> None:
        """One measurement of ``sensor`` rejected by its gate (counted, and shown as ``gated/<sensor>``)."""
        n = self.gated[sensor] + 1
        self.gated[sensor] = n
        self.diagnostics[_GATED[sensor]] = float(n)

    def result(self, sensor: str, nis: float, ok: bool) -> bool:
        """An update's outcome: its NIS as ``nis/<sensor>``, counted as gated unless ``ok``; returns ``ok``."""
        self.diagnostics[_NIS[sensor]] = nis
        if not ok:
            self.gate(sensor)
        return ok

    def rejected_total(self) -> int:
        """All rejections, every sensor and reason."""
        return sum(sum(v.values()) for v in self.rejected.values())
