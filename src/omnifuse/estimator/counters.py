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
SLOT_DIAGNOSTICS = ("nis/gyro", "innovation/imu_yaw", "imu_yaw/slope_deg_per_s", "imu_yaw/slope_limit_deg_per_s",
                    "imu_yaw/consistent", "nis/imu_yaw", "gyro/omega_walk_radps2_rthz", "gated/imu_yaw")
"""The IMU's diagnostics kept in the slots 0 .. 7, in this order (every pipeline's)."""
# with the compiled core (Counters.use_slots), the at-rest unit's and the tracks' too (registered by the units:
# Counters.slot_diagnostics), the tracks' innovations only for a layout of at most MAX_SLOTTED_TRACKS tracks
S_ZERO_VELOCITY, S_NIS_ZERO_VELOCITY, S_NIS_ZERO_ROTATION, S_YAW_CREEP, S_ZERO_ROTATION_SIGMA = range(8, 13)
AT_REST_DIAGNOSTICS = ("zero_velocity", "nis/zero_velocity", "nis/zero_rotation", "slip/yaw_creep_radps",
                       "slip/zero_rotation_sigma_radps")
"""The at-rest unit's diagnostics in the slots from :data:`S_ZERO_VELOCITY` on, in this order."""
S_TRACK_RESIDUAL, S_TRACK_DISAGREEMENT, S_TRACK_NOISE_SCALE, S_NIS_TRACKS = range(13, 17)
TRACKS_DIAGNOSTICS = ("slip/track_residual_mps", "slip/gyro_disagreement_radps", "slip/track_noise_scale",
                      "nis/tracks")
"""The tracks' diagnostics in the slots from :data:`S_TRACK_RESIDUAL` on (then the innovations), in this order."""
S_INNOVATIONS = 17
MAX_SLOTTED_TRACKS = 8
NS_DIAGNOSTICS = S_INNOVATIONS + MAX_SLOTTED_TRACKS
"""The slotted diagnostics' capacity: an estimate's values hold slots 0 .. NS_DIAGNOSTICS - 1."""
S_REPLACED_GYRO, S_REPLACED_ORIENTATION = NS_DIAGNOSTICS, NS_DIAGNOSTICS + 1
SLOT_REPLACED = {"imu_gyro": S_REPLACED_GYRO, "imu_orientation": S_REPLACED_ORIENTATION}
SLOT_GATED = {"imu_yaw": S_GATED_IMU_YAW}
S_HEALTH_GYRO = NS_DIAGNOSTICS + 2
S_HEALTH_IMU_YAW = S_HEALTH_GYRO + NH
SLOT_HEALTH = {"gyro": S_HEALTH_GYRO, "imu_yaw": S_HEALTH_IMU_YAW}
S_HEALTH_TRACKS = S_HEALTH_IMU_YAW + NH  # the tracks' health with the compiled core (TracksUnit: Health.slot)
S_REST = S_HEALTH_TRACKS + NH  # the at-rest unit's block (sensors/yaw_evidence.py: EV_*, GN_*, AR_*)
# the omega walk's hold (Arbitration rule 10): what the last joint-state message asks of the gyro's omega walk (> 0:
# hold its density at most at this [(rad/s^2)^2/s], -1: no hold, 0: nothing new; the IMU takes it,
# ``omega_walk.take_hold``), and the last joint-state message (int64: S_HAS_TRACKS_LAST 0: none yet, 1: it did not
# hold omega, 2: it held omega; S_TRACKS_LAST its stamp [ns])
S_OMEGA_HOLD = S_REST + NREST
S_HAS_TRACKS_LAST, S_TRACKS_LAST = S_OMEGA_HOLD + 1, S_OMEGA_HOLD + 2
NSLOTS = S_TRACKS_LAST + 1
_SLOT_NIS = {"gyro": S_NIS_GYRO, "imu_yaw": S_NIS_IMU_YAW}

GATED = ("tracks", "gyro", "imu_yaw", "wheel_odom", "zero_velocity", "zero_rotation")
"""Every gated measurement's name: ``summary()["gated"]`` keys, ``nis/<name>`` and ``gated/<name>`` diagnostics."""
# built once: the names are written on every update (None: the NIS is slotted, _SLOT_NIS)
_NIS = {name: None if name in _SLOT_NIS else "nis/" + name for name in GATED}
_GATED = {name: "gated/" + name for name in GATED}


class TrackedDict(dict):  # type: ignore[type-arg]
    """The diagnostics dict of a pipeline whose units keep their per-message diagnostics in the slots
    (:meth:`Counters.use_slots`): a dict that counts its changes (:attr:`version`), so that the emitter copies it
    only when something was written since its last copy (a rare write: a gate's count, a health state, a new key;
    or every message, with a unit that writes the dict on every message: the twist source)."""

    __slots__ = ("version",)

    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.version = 0

    def __setitem__(self, key: str, value: float) -> None:
        self.version += 1
        dict.__setitem__(self, key, value)

    def __delitem__(self, key: str) -> None:
        self.version += 1
        dict.__delitem__(self, key)

    def update(self, *args: object, **kwargs: float) -> None:  # type: ignore[override]
        self.version += 1
        dict.update(self, *args, **kwargs)  # type: ignore[arg-type]

    def setdefault(self, key: str, default: float = 0.0) -> float:  # type: ignore[override]
        if key not in self:
            self.version += 1
        return dict.setdefault(self, key, default)

    def pop(self, *args: object) -> float:  # type: ignore[override]
        self.version += 1
        return dict.pop(self, *args)  # type: ignore[arg-type,no-any-return]

    def popitem(self) -> tuple[str, float]:
        self.version += 1
        return dict.popitem(self)

    def clear(self) -> None:
        self.version += 1
        dict.clear(self)

    def __ior__(self, other: object) -> TrackedDict:  # type: ignore[override,misc]
        self.version += 1
        dict.update(self, other)  # type: ignore[call-overload]
        return self


class Counters:
    """Counts per role or sensor (received, applied, rejected by reason, gated, covariance replaced) and the
    diagnostics of the latest updates (an ``Estimate``'s ``diagnostics`` are a copy of :attr:`diagnostics` with
    the slotted ones' values, :meth:`diagnostics_now`). ``received`` is brought up to date by
    ``Pipeline.summary()`` (the pipeline counts arrivals per role in its admission records, one look-up per
    message); read it through the summary."""

    def __init__(self) -> None:
        self.diagnostics: dict[str, float] = {}
        self.slots = np.zeros(NSLOTS)
        # the slotted diagnostics' names by slot (trailing unregistered slots left off; None: unregistered)
        self.slot_names: tuple[str | None, ...] = SLOT_DIAGNOSTICS
        self._nis_key = dict(_NIS)  # per sensor: its NIS diagnostic's key, None when slotted (then _nis_slot)
        self._nis_slot = dict(_SLOT_NIS)
        self.received: dict[str, int] = {}
        self.applied: dict[str, int] = {}
        self.rejected: dict[str, dict[str, int]] = {}
        self._gated = dict.fromkeys(GATED, 0)  # a slotted sensor's count is in the slots (0 here)
        # counts by sensor in the order first replaced; a slotted sensor's count is in the slots (0 here)
        self._replaced: dict[str, int] = {}
        self.ignored = 0

    def use_slots(self) -> None:
        """The units keep their per-message diagnostics in the slots (the compiled core): :attr:`diagnostics`
        becomes a :class:`TrackedDict`. Before any unit holds the dict."""
        if not isinstance(self.diagnostics, TrackedDict):
            self.diagnostics = TrackedDict(self.diagnostics)

    @property
    def slotted(self) -> bool:
        """:meth:`use_slots` was called."""
        return isinstance(self.diagnostics, TrackedDict)

    def slot_diagnostics(self, start: int, names: tuple[str, ...]) -> None:
        """The diagnostics ``names`` live in the slots from ``start`` on (a unit's, after :meth:`use_slots`;
        their keys stay in the dict where the unit placed them): their values are read from the slots, a
        ``nis/<sensor>`` of :meth:`result` written there."""
        table = list(self.slot_names) + [None] * max(0, start + len(names) - len(self.slot_names))
        for k, name in enumerate(names):
            table[start + k] = name
            sensor = name[4:] if name.startswith("nis/") else None
            if sensor in self._nis_key:
                self._nis_key[sensor] = None  # type: ignore[index]
                self._nis_slot[sensor] = start + k  # type: ignore[index]
        self.slot_names = tuple(table)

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
        names = self.slot_names
        slot_values(d, self.slots[:len(names)].tolist(), names)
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
        key = self._nis_key[sensor]
        if key is not None:
            self.diagnostics[key] = nis
        else:
            self.slots[self._nis_slot[sensor]] = nis
        if not ok:
            self.gate(sensor)
        return ok

    def rejected_total(self) -> int:
        """All rejections, every sensor and reason."""
        return sum(sum(v.values()) for v in self.rejected.values())


def slot_values(diagnostics: dict[str, float], values: list[float],
                names: tuple[str | None, ...] = SLOT_DIAGNOSTICS) -> None:
    """Put the slotted diagnostics' ``values`` (by slot; ``names``: :attr:`Counters.slot_names`) into
    ``diagnostics``, those whose key it has (a key takes its place in the dict when first written, by the unit
    that owns it)."""
    for name, value in zip(names, values, strict=False):
        if name in diagnostics:
            diagnostics[name] = value
