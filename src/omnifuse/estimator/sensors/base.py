"""What the sensor units share, and the interface the pipeline drives them through."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from omnifuse.estimator.core import FilterCore
from omnifuse.estimator.counters import SLOT_HEALTH, Counters
from omnifuse.estimator.health import Health
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import GYRO_BIAS, OMEGA, YAW

GYRO_FRESH_NS = 100_000_000  # a gyro reading older than this is not used to judge the tracks or a twist source
REST_FRESH_NS = 100_000_000  # a zero-velocity update older than this no longer says the body is at rest
# an applied zero-rotation/zero-velocity update older than this no longer holds the yaw's walk off (tracks that
# stop arriving: the configured walk is back for the next prediction; docs/estimator.md, Arbitration rule 9)
WALK_OFF_FRESH_NS = 100_000_000


class SensorUnit(Protocol):
    """One sensor's measurement model, noise policy, gate, counters and diagnostics.

    The pipeline hands it each measurement of its role in stamp order; the unit checks and converts it, and
    only a usable one moves the filter's time (``shared.advance(stamp)``) and updates the core.
    """

    role: str

    def apply(self, stamp: int, msg: Any) -> bool:
        """Check, predict to ``stamp``, update; True when the measurement was used."""

    def restart(self) -> None:
        """The clock restarted (a backward time jump): forget what depends on time."""


class GyroReading:
    """The latest gyro rate the filter accepted (the tracks' slip, a twist source's disagreement and the at-rest
    gates compare with it)."""

    __slots__ = ("rate", "stamp_ns")

    def __init__(self) -> None:
        self.stamp_ns: int | None = None
        self.rate = 0.0

    def fresh(self, stamp: int) -> bool:
        """There is one, at most ``GYRO_FRESH_NS`` before ``stamp``."""
        return self.stamp_ns is not None and stamp - self.stamp_ns <= GYRO_FRESH_NS


class Shared:
    """The filter core and the state the sensor units share.

    ``advance(stamp)`` (set by the pipeline) emits what is due before ``stamp`` and predicts the core to it;
    ``advance_dt(stamp)`` the same for a unit whose compiled step predicts itself: in the pipeline's common case
    (nothing due, no recording) it only moves the clock and returns the dt [s] to predict by, else it advances
    and returns 0.0.
    """

    def __init__(self, core: FilterCore, settings: FilterSettings, counters: Counters) -> None:
        self.core = core
        self.settings = settings
        self.counters = counters
        # the compiled core: the units keep their per-message diagnostics in counters.slots (Counters.use_slots)
        self.compiled = getattr(core, "kind", "") == "ekf" and core.backend == "numba"  # type: ignore[attr-defined]
        if self.compiled:
            counters.use_slots()
        self.diagnostics = counters.diagnostics  # the slotted ones (Counters.slot_names) in counters.slots
        self.slots = counters.slots
        self.gyro = GyroReading()
        self.health = Health(counters.diagnostics, settings.health_faulted_s, counters.slots, SLOT_HEALTH)
        self.advance: Callable[[int], None] = lambda stamp: None
        self.advance_dt: Callable[[int], float] = self._advance_dt
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        # the stamp of the last ACCEPTED zero-velocity update, None once the tracks move, the update is gated
        # (a body pushed with its tracks still) or the clock restarts (set by the tracks unit)
        self.rest_ns: int | None = None
        # the omega walk's prior density [(rad/s^2)^2/s] while it is measured from the gyro (sensors/omega_walk.py,
        # set by the IMU unit), else None: without a fresh gyro reading there is no evidence, and the tracks
        # unit predicts with the prior (omega_prior)
        self.omega_prior2: float | None = None
        # the stamp of the last joint-state message that switched the yaw's own walk off (core.q[YAW] = 0: its
        # zero-rotation or zero-velocity update applied with a fresh gyro), None while it is on (set by the tracks
        # unit); the pipeline restores the configured walk once it is older than WALK_OFF_FRESH_NS
        self.walk_off_ns: int | None = None
        self.yaw_walk2 = settings.yaw_noise_rad_rthz**2  # the configured walk (its density squared)
        # the IMU unit's omega walk (sensors/omega_walk.py's array, None without an IMU): the pipeline lapses its
        # hold (Arbitration rule 10) before a prediction, where walk_stale runs (omega_walk.hold_stale)
        self.omega_walk: Any = None

    def _advance_dt(self, stamp: int) -> float:
        self.advance(stamp)
        return 0.0

    def omega_prior(self, stamp: int) -> None:
        """Before a prediction to ``stamp`` by a unit other than the gyro's: without a gyro reading within
        ``GYRO_FRESH_NS`` the omega walk's density measured from the gyro says nothing; the prior is used."""
        prior = self.omega_prior2
        if prior is None:
            return
        g = self.gyro.stamp_ns
        if (g is None or stamp - g > GYRO_FRESH_NS) and self.core.q[OMEGA] != prior:
            self.core.q[OMEGA] = prior

    def walk_stale(self, stamp: int) -> None:
        """Before a prediction to ``stamp``: the yaw's walk switched off by a joint-state message more than
        ``WALK_OFF_FRESH_NS`` before it (or before a restarted clock) is restored to the configured one."""
        off = self.walk_off_ns
        if off is not None and not 0 <= stamp - off <= WALK_OFF_FRESH_NS:
            self.core.q[YAW] = self.yaw_walk2  # type: ignore[attr-defined]
            self.walk_off_ns = None

    def at_rest(self, stamp: int) -> bool:
        """The body is at rest at ``stamp``: a zero-velocity update was accepted at most ``REST_FRESH_NS``
        before it and nothing since said otherwise (tracks that stop arriving stop the rest too)."""
        rest = self.rest_ns
        return rest is not None and 0 <= stamp - rest <= REST_FRESH_NS

    def warn(self, key: str, text: str) -> None:
        """Add a warning once per ``key``."""
        if key not in self._warned:
            self._warned.add(key)
            self.warnings.append(text)

    def sees_rotation(self, rate: float, gate_nis: float, sigma_radps: float = 0.0) -> bool:
        """True when the gyro ``rate``, bias-corrected, says the body turns (beyond the NIS ``gate_nis``; 0 =
        never): (rate - b_g)^2 > gate (sigma_gyro^2 + P_bg + sigma^2)."""
        if gate_nis <= 0.0:
            return False
        core = self.core
        omega = rate - float(core.x[GYRO_BIAS])
        var = self.settings.gyro_sigma_radps**2 + core.P[GYRO_BIAS, GYRO_BIAS] + sigma_radps**2
        return omega * omega > gate_nis * var

    def fresh_gyro_sees_rotation(self, stamp: int, gate_nis: float, sigma_radps: float) -> bool:
        """:meth:`sees_rotation` of the latest accepted gyro reading, if it is fresh at ``stamp``."""
        g = self.gyro
        return g.fresh(stamp) and self.sees_rotation(g.rate, gate_nis, sigma_radps)


def gate_nis(mahalanobis: float) -> float:
    """NIS threshold of a Mahalanobis gate (0 = off)."""
    return mahalanobis * mahalanobis
