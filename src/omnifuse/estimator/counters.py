"""The pipeline's counts and the diagnostics dict that every sensor unit writes into.

One object replaces the per-sensor copies of "count the gated update, then copy the count into the
diagnostics": a unit reports an update's NIS and whether its gate let it through (:meth:`Counters.result`), or
a measurement it gated before updating (:meth:`Counters.gate`); the summary reads the same counts.

Slots: what the IMU's compiled step books on every message lives in one float array, :attr:`Counters.slots`
(layout :data:`S_*`), which the step writes in the same call as its arithmetic: the diagnostics
:data:`SLOT_DIAGNOSTICS` (their keys stay in :attr:`Counters.diagnostics`, in their place, with a stale value:
read them with :meth:`Counters.diagnostics_now`, or an estimate's ``diagnostics``), the covariance replacements of
``imu_gyro`` and ``imu_orientation`` (:data:`SLOT_REPLACED`; :attr:`Counters.covariance_replaced` adds them), the
gated IMU yaws (:data:`SLOT_GATED`, :attr:`Counters.gated`) and the health of the gyro and of the IMU yaw
(:data:`SLOT_HEALTH`, ``health.H_*`` blocks), and with the compiled core the tracks' health
(:data:`S_HEALTH_TRACKS`) and the at-rest unit's state (:data:`S_REST`: b_rest, the yaw evidence, the gyro's
noise; ``sensors.at_rest.SlotAtRestUnit``). Python code writes them through the same methods as any other
(:meth:`Counters.result`, :meth:`Counters.replaced`, :meth:`Counters.gate`, ``Health.report``) or into
:attr:`Counters.slots` (a slotted diagnostic's value, never into the dict). The first count of a slotted sensor
takes its place in a dict's order from Python (:meth:`Counters.replaced_first`, :meth:`Counters.gated_first`; a
compiled step flags it), so summaries and diagnostics keep the order they had.
"""

from __future__ import annotations

import numpy as np

from omnifuse.estimator.health import NH
from omnifuse.estimator.sensors.yaw_evidence import NREST

# the slots (float64; the health blocks' int fields through the int64 view)
S_NIS_GYRO, S_INNOVATION_IMU_YAW, S_SLOPE_IMU_YAW, S_LIMIT_IMU_YAW, S_CONSISTENT_IMU_YAW, S_NIS_IMU_YAW = range(6)
S_OMEGA_WALK = 6
S_GATED_IMU_YAW = 7  # the count of gated IMU yaws: the diagnostic gated/imu_yaw and summary()["gated"]["imu_yaw"]
NS_DIAGNOSTICS = 8
SLOT_DIAGNOSTICS = ("nis/gyro", "innovation/imu_yaw", "imu_yaw/slope_deg_per_s", "imu_yaw/slope_limit_deg_per_s",
                    "imu_yaw/consistent", "nis/imu_yaw", "gyro/omega_walk_radps2_rthz", "gated/imu_yaw")
"""The diagnostics kept in the slots 0 .. :data:`NS_DIAGNOSTICS` - 1, in this order."""
S_REPLACED_GYRO, S_REPLACED_ORIENTATION = 8, 9
SLOT_REPLACED = {"imu_gyro": S_REPLACED_GYRO, "imu_orientation": S_REPLACED_ORIENTATION}
SLOT_GATED = {"imu_yaw": S_GATED_IMU_YAW}
S_HEALTH_GYRO = 10
S_HEALTH_IMU_YAW = S_HEALTH_GYRO + NH
SLOT_HEALTH = {"gyro": S_HEALTH_GYRO, "imu_yaw": S_HEALTH_IMU_YAW}
S_HEALTH_TRACKS = S_HEALTH_IMU_YAW + NH  # the tracks' health with the compiled core (TracksUnit: Health.slot)
S_REST = S_HEALTH_TRACKS + NH  # the at-rest unit's block (sensors/yaw_evidence.py: EV_*, GN_*, AR_*)
NSLOTS = S_REST + NREST
_SLOT_NIS = {"gyro": S_NIS_GYRO, "imu_yaw": S_NIS_IMU_YAW}

GATED = ("tracks", "gyro", "imu_yaw", "wheel_odom", "zero_velocity", "zero_rotation")
"""Every gated measurement's name: ``summary()["gated"]`` keys, ``nis/<name>`` and ``gated/<name>`` diagnostics."""
# built once: the names are written on every update (None: the NIS is slotted, _SLOT_NIS)
_NIS = {name: None if name in _SLOT_NIS else "nis/" + name for name in GATED}
_GATED = {name: "gated/" + name for name in GATED}


class Counters:
    """Counts per role or sensor (received, applied, rejected by reason, gated, covariance replaced) and the
    diagnostics of the latest updates (an ``Estimate``'s ``diagnostics`` are a copy of :attr:`diagnostics` with
    the slotted ones' values, :meth:`diagnostics_now`). ``received`` is brought up to date by
    ``Pipeline.summary()`` (the pipeline counts arrivals per role in its admission records, one look-up per
    message); read it through the summary."""

    def __init__(self) -> None:
        self.diagnostics: dict[str, float] = {}
        self.slots = np.zeros(NSLOTS)
        self.received: dict[str, int] = {}
        self.applied: dict[str, int] = {}
        self.rejected: dict[str, dict[str, int]] = {}
        self._gated = dict.fromkeys(GATED, 0)  # a slotted sensor's count is in the slots (0 here)
        # counts by sensor in the order first replaced; a slotted sensor's count is in the slots (0 here)
        self._replaced: dict[str, int] = {}
        self.ignored = 0

    @property
    def covariance_replaced(self) -> dict[str, int]:
        """Messages without a usable covariance per sensor (the configured noise was used), in the order first
        replaced."""
        slots = self.slots
        return {k: n + int(slots[SLOT_REPLACED[k]]) if k in SLOT_REPLACED else n for k, n in self._replaced.items()}

    @property
    def gated(self) -> dict[str, int]:
        """Measurements rejected by their gate, per :data:`GATED` name."""
        slots = self.slots
        return {k: n + int(slots[SLOT_GATED[k]]) if k in SLOT_GATED else n for k, n in self._gated.items()}

    def gated_first(self, sensor: str) -> None:
        """The first gate of a slotted ``sensor`` happened (counted in the slots): its diagnostic's place."""
        self.diagnostics.setdefault(_GATED[sensor], 0.0)

    def replaced_first(self, sensor: str) -> None:
        """The first replacement of a slotted ``sensor`` happened (its count is in the slots): its place in
        :attr:`covariance_replaced`'s order."""
        self._replaced.setdefault(sensor, 0)

    def diagnostics_now(self) -> dict[str, float]:
        """A copy of :attr:`diagnostics` with the slotted diagnostics' current values."""
        d = dict(self.diagnostics)
        slot_values(d, self.slots[:NS_DIAGNOSTICS].tolist())
        return d

    def reject(self, sensor: str, reason: str) -> None:
        """A measurement of ``sensor`` skipped for ``reason`` (a short stable name, see ``estimator.inputs``)."""
        by = self.rejected.setdefault(sensor, {})
        by[reason] = by.get(reason, 0) + 1

    def replaced(self, sensor: str) -> None:
        """A message without a usable covariance: the configured noise was used."""
        slot = SLOT_REPLACED.get(sensor)
        if slot is None:
            self._replaced[sensor] = self._replaced.get(sensor, 0) + 1
        else:
            self._replaced.setdefault(sensor, 0)
            self.slots[slot] += 1.0

    def gate(self, sensor: str) -> None:
        """One measurement of ``sensor`` rejected by its gate (counted, and shown as ``gated/<sensor>``)."""
        slot = SLOT_GATED.get(sensor)
        if slot is None:
            n = self._gated[sensor] + 1
            self._gated[sensor] = n
            self.diagnostics[_GATED[sensor]] = float(n)
        else:
            self.diagnostics.setdefault(_GATED[sensor], 0.0)
            self.slots[slot] += 1.0

    def result(self, sensor: str, nis: float, ok: bool) -> bool:
        """An update's outcome: its NIS as ``nis/<sensor>``, counted as gated unless ``ok``; returns ``ok``."""
        key = _NIS[sensor]
        if key is not None:
            self.diagnostics[key] = nis
        else:
            self.slots[_SLOT_NIS[sensor]] = nis
        if not ok:
            self.gate(sensor)
        return ok

    def rejected_total(self) -> int:
        """All rejections, every sensor and reason."""
        return sum(sum(v.values()) for v in self.rejected.values())


def slot_values(diagnostics: dict[str, float], values: list[float]) -> None:
    """Put the slotted diagnostics' ``values`` (:data:`SLOT_DIAGNOSTICS` order) into ``diagnostics``, those
    whose key it has (a key takes its place in the dict when first written, by the unit that owns it)."""
    for name, value in zip(SLOT_DIAGNOSTICS, values, strict=True):
        if name in diagnostics:
            diagnostics[name] = value
