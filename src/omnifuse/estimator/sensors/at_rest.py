"""The at-rest pseudo-measurements the tracks make, with a zero-rotation sigma measured from evidence.

- Zero velocity: every track at rest (all |s_n| < ``zero_velocity_threshold_mps``) -> the body is at rest,
  z = (v_x, v_y, omega) = 0 with H = ``models.twist_jacobian()``; pins the gyro bias b_g. The bias after the
  last accepted zero-velocity update is kept as b_rest (where the bias is observable), with its variance.
- Zero rotation: the tracks command no yaw rate (|omega_tracks| < ``zero_rotation_threshold_radps``) -> the
  body does not yaw, z = omega = 0, with a sigma the evidence decides (:mod:`.yaw_evidence`)::

      d     = gyro - b_ref         while the tracks move without commanded rotation (each fresh gyro reading once)
      sigma = sqrt(max(zero_rotation_sigma_radps^2, V)),  V = white + mu^2 max(1, tau_c / dt)

  white: the variance of d over ``yaw_evidence_tau_s`` minus the gyro's own white noise (measured from its
  successive readings at rest only, the configured ``gyro_sigma_radps`` until then: driving straight, fast
  uncommanded yaw would count as the gyro's noise): the body's uncommanded yaw rate that the gyro sees.
  mu: the mean of d beyond 3 sigmas of its own noise and of b_ref's uncertainty, a creep (bearing drag, an
  asymmetric layout or load: about 1 deg per 4 m in the hinged-roller model), worth one sample per
  ``yaw_evidence_correlation_s``. Samples at rest are left out: there d is taken against the live bias (zero
  mean by construction), and each stop would pull a creep's mean towards 0. Until the window has filled,
  sigma = max(floor, ``yaw_evidence_unknown_sigma_radps``). So tracks whose "no rotation" agrees with the
  gyro to within its noise earn the floor's weight (far above the gyro's), and tracks the gyro contradicts
  lose it.

  b_ref is b_rest, not the live bias: the zero-rotation update itself drags the live bias towards the gyro's
  mean and would hide the creep it should reveal; b_rest's uncertainty (its P_bg plus the bias's random walk
  since, at the density the core uses, ``core.q[GYRO_BIAS]``, which the gyro unit measures between rests;
  its age survives a restarted clock) bounds what a mean can reveal. Before any zero-velocity update the
  live bias stands in, and then a creep cannot be told from a bias at all: only the white agreement decides
  (a consistent absolute yaw is then the only check on a creep). The floor ``zero_rotation_sigma_radps`` is
  the trust the tracks' "no rotation" never exceeds: the window's estimate of V has its own noise (about 6 %
  of the gyro's variance over 10 s at 100 Hz), so V near 0 is not proof of exact tracks.

Both are gated twice: first against the latest fresh gyro reading (a rotation the gyro sees, i.e. the body
pushed or carried while its tracks stand still or run straight, wins), then by their own Mahalanobis gate.

With the compiled EKF core the unit keeps its state (b_rest, the evidence, the gyro's noise) in a block of the
shared slots (``counters.S_REST``, layout ``yaw_evidence.EV_*``, ``GN_*`` and :data:`AR_*`; :class:`SlotAtRestUnit`,
the same methods on the block), and the tracks' compiled step (``tracks_kernel.tracks_apply``) makes the
zero-rotation update itself (:func:`zero_rotation_slots`: :meth:`AtRestUnit.tracks_moving`'s steps on the block,
the bookings left to :meth:`AtRestUnit.book_zero_rotation`); ``tests/estimator/test_fast_path.py`` checks the two
to the bit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from omnifuse.estimator.counters import (
    AT_REST_DIAGNOSTICS,
    S_NIS_ZERO_ROTATION,
    S_NIS_ZERO_VELOCITY,
    S_REST,
    S_YAW_CREEP,
    S_ZERO_ROTATION_SIGMA,
    S_ZERO_VELOCITY,
)
from omnifuse.estimator.ekf import update_linear
from omnifuse.estimator.jit import jitable
from omnifuse.estimator.models import twist_jacobian
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS, Shared, gate_nis
from omnifuse.estimator.sensors.yaw_evidence import (
    AR_BIAS,
    AR_FLOOR2,
    AR_GATE,
    AR_GYRO_SIGMA2,
    AR_GYRO_VAR,
    AR_H,
    AR_HAS_BIAS,
    AR_HAS_NS,
    AR_LAST,
    AR_NS,
    AR_R,
    AR_TWO,
    AR_UNKNOWN_SIGMA,
    AR_UPDATES,
    AR_VAR,
    AR_Y,
    AR_Z,
    AR_ZV_GATE,
    AR_ZV_H,
    AR_ZV_R,
    AR_ZV_SIGMA2,
    AR_ZV_UPDATES,
    AR_ZV_Y,
    AR_ZV_Z,
    EV_HAS_T,
    GN_HAS_T,
    NREST,
    GyroNoise,
    SlotGyroNoise,
    SlotYawRateEvidence,
    YawRateEvidence,
    _float_field,
    _stamp_field,
    evidence_add_slots,
    evidence_mean_slots,
    evidence_ready_slots,
    evidence_variance_slots,
    gyro_noise_add_slots,
    gyro_noise_variance_slots,
)
from omnifuse.estimator.state import DIM_X, GYRO_BIAS, SLIP

# zero_rotation_slots' code
ZR_SEEN = 1  # the fresh gyro sees a rotation: gated before the update
ZR_APPLIED = 2  # the update passed its gate
ZR_READY = 4  # the evidence's window is filled: its mean (the creep) is booked


class AtRestUnit:
    """Zero-velocity and zero-rotation updates (driven by :class:`~.tracks.TracksUnit`). Made for the compiled
    EKF core, it is a :class:`SlotAtRestUnit` (its state in the shared slots, where the tracks' compiled step
    reads and writes it)."""

    def __new__(cls, shared: Shared) -> Any:
        if cls is AtRestUnit and shared.compiled:
            cls = SlotAtRestUnit
        return super().__new__(cls)

    def __init__(self, shared: Shared) -> None:
        fs = shared.settings
        self.shared = shared
        self.core = shared.core
        self.counters = shared.counters
        self.zero_velocity_updates = 0
        self.zero_rotation_updates = 0
        self._gate_velocity = gate_nis(fs.zero_velocity_gate_mahalanobis)
        self._gate_rotation = gate_nis(fs.zero_rotation_gate_mahalanobis)
        self._H_twist = twist_jacobian()
        self._H_omega = self._H_twist[2:3].copy()
        self._zero3 = np.zeros(3)
        self._zero1 = np.zeros(1)
        velocity = fs.zero_velocity_sigma_mps**2
        self._R_velocity = np.diag([velocity, velocity, fs.zero_velocity_sigma_radps**2])
        self._R_rotation = np.zeros((1, 1))
        self.bias_at_rest: float | None = None  # b_rest: b_g after the last accepted zero-velocity update
        # the evidence: the gyro's yaw rate (against b_rest) while the tracks command none, and the gyro's noise
        self.evidence = YawRateEvidence(fs.yaw_evidence_tau_s, fs.yaw_evidence_correlation_s)
        self.gyro_noise = GyroNoise(fs.yaw_evidence_tau_s)
        self._floor2 = fs.zero_rotation_sigma_radps**2
        self._gyro_var = fs.gyro_sigma_radps**2
        self._rest_var = 0.0  # P_bg at b_rest (plus its walk before a restarted clock), and when it was taken
        self._rest_ns: int | None = 0  # None: re-anchored on the first stamp after a restarted clock
        self._last_ns = 0
        # the bias's random walk [(rad/s)^2 per ns] where the core has no density of its own
        self._bias_walk = fs.gyro_bias_noise_radps_rthz**2 * 1e-9
        for name in ("nis/zero_velocity", "nis/zero_rotation", "zero_velocity", "slip/yaw_creep_radps",
                     "slip/zero_rotation_sigma_radps"):
            shared.diagnostics[name] = 0.0
        self._diag: Any = shared.diagnostics  # where its diagnostics are written (SlotAtRestUnit: the slots)

    def tracks_still(self, stamp: int) -> bool:
        """Every track at rest: the zero-velocity update (True when applied).

        A body moved with its tracks still (pushed, carried) is not forced to rest: the gyro and the gate win.
        """
        self._tick(stamp)
        ok = self._update("zero_velocity", stamp, self._zero3, self._H_twist, self._R_velocity,
                          self._gate_velocity, self.shared.settings.zero_velocity_sigma_radps)
        g = self.shared.gyro
        if g.fresh(stamp):  # at rest the gyro reads its own noise only
            self.gyro_noise.add(g.stamp_ns, g.rate, GYRO_FRESH_NS)  # type: ignore[arg-type]
        self.evidence.pause()  # rest samples stay out of the creep's window (module docstring)
        if ok:
            self.zero_velocity_updates += 1
            self._diag["zero_velocity"] = 1.0
            self.bias_at_rest = float(self.core.x[GYRO_BIAS])
            self._rest_var = float(self.core.P[GYRO_BIAS, GYRO_BIAS])
            self._rest_ns = stamp
        return ok

    def tracks_moving(self, stamp: int, omega_tracks: float | None) -> bool:
        """The tracks moved (their update done): the zero-rotation update when they command no rotation
        (``omega_tracks`` None: a layout that cannot see rotation); True when it was made and applied."""
        self._diag["zero_velocity"] = 0.0
        self.gyro_noise.pause()  # the gyro's noise is measured at rest only
        if omega_tracks is not None and abs(omega_tracks) < self.shared.settings.zero_rotation_threshold_radps:
            sigma = self._rotation_sigma(stamp)
            self._diag["slip/zero_rotation_sigma_radps"] = sigma
            self._R_rotation[0, 0] = sigma * sigma
            ok = self._update("zero_rotation", stamp, self._zero1, self._H_omega, self._R_rotation,
                              self._gate_rotation, sigma)
            self.zero_rotation_updates += ok
            return ok
        # the evidence is averaged only over stretches without commanded rotation
        self.evidence.pause()
        return False

    def book_zero_velocity(self, code: int) -> bool:
        """:meth:`tracks_still`'s bookings of a zero-velocity update the tracks' compiled step made
        (:func:`zero_velocity_slots`, whose ``code`` this is; it wrote the rest into the slots): the gate's count
        unless applied. True when applied."""
        if code & ZR_APPLIED:
            return True
        self.counters.gate("zero_velocity")
        return False

    def book_zero_rotation(self, code: int) -> None:
        """:meth:`tracks_moving`'s bookings of a zero-rotation update the tracks' compiled step made
        (:func:`zero_rotation_slots`, whose ``code`` this is; it wrote the diagnostics into the slots): the gate's
        count when the gyro saw a rotation or the update's own gate held it back."""
        if not code & ZR_APPLIED:
            self.counters.gate("zero_rotation")

    @property
    def gyro_var(self) -> float:
        """The gyro's white-noise variance as measured (the configured one until measured)."""
        return self.gyro_noise.variance(self._gyro_var)

    def restart(self) -> None:
        """A restarted clock: the evidence's averages restart their clocks (their values stay); b_rest keeps
        its age: the walk until now is folded into its variance, and its time re-anchored on the next stamp."""
        self.evidence.pause()
        self.gyro_noise.pause()
        if self._rest_ns is not None:
            self._rest_var += self._walk_per_ns() * max(0, self._last_ns - self._rest_ns)
        self._rest_ns = None

    def _tick(self, stamp: int) -> None:
        """The latest stamp seen (the first after a restart re-anchors b_rest's age)."""
        if self._rest_ns is None:
            self._rest_ns = stamp
        self._last_ns = stamp

    def _walk_per_ns(self) -> float:
        """The bias's random walk [(rad/s)^2 per ns]: the core's density (measured between rests), else the
        configured ``gyro_bias_noise_radps_rthz``."""
        q = getattr(self.core, "q", None)
        return float(q[GYRO_BIAS]) * 1e-9 if q is not None else self._bias_walk

    def reference(self, stamp: int) -> tuple[float, float]:
        """(b_ref, its variance) at ``stamp``: b_rest with its walk since, or the live bias before any rest."""
        self._tick(stamp)
        if self.bias_at_rest is not None:
            age = max(0, stamp - (self._rest_ns or 0))
            return self.bias_at_rest, self._rest_var + self._walk_per_ns() * age
        return float(self.core.x[GYRO_BIAS]), float(self.core.P[GYRO_BIAS, GYRO_BIAS])

    def _rotation_sigma(self, stamp: int) -> float:
        """sigma of the zero-rotation update: the evidence's V, at least the floor (module docstring)."""
        fs = self.shared.settings
        g = self.shared.gyro
        ev = self.evidence
        b_ref, ref_var = self.reference(stamp)
        if g.fresh(stamp):  # keyed by the reading's stamp: a gyro slower than the tracks counts once
            ev.add(g.stamp_ns, g.rate - b_ref, GYRO_FRESH_NS)  # type: ignore[arg-type]
        if not ev.ready:
            return max(fs.zero_rotation_sigma_radps, fs.yaw_evidence_unknown_sigma_radps)
        mean, _ = ev.moments()
        self._diag["slip/yaw_creep_radps"] = mean
        return math.sqrt(max(self._floor2, ev.variance(self.gyro_var, ref_var)))

    def _update(self, name: str, stamp: int, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float,
                sigma_radps: float) -> bool:
        """One pseudo-measurement, gated twice: a rotation the fresh gyro sees wins, then its own gate."""
        if self.shared.fresh_gyro_sees_rotation(stamp, gate, sigma_radps):
            self.counters.gate(name)
            return False
        nis, ok, _ = self.core.update_linear(z, H, R, gate)
        return self.counters.result(name, nis, ok)


def _optional_float(has: int) -> property:
    """A ``float | None`` attribute at offsets ``has`` (set: 1/0, int64) and ``has + 1`` (the float)."""

    def get(self: Any) -> float | None:
        o = self._o
        return self._f.item(o + has + 1) if self._i.item(o + has) else None  # type: ignore[no-any-return]

    def put(self: Any, value: float | None) -> None:
        o = self._o
        if value is None:
            self._i[o + has] = 0
        else:
            self._i[o + has] = 1
            self._f[o + has + 1] = value

    return property(get, put)


def _int_field(k: int) -> property:
    """An int attribute at offset ``k`` (int64)."""

    def get(self: Any) -> int:
        return self._i.item(self._o + k)  # type: ignore[no-any-return]

    def put(self: Any, value: int) -> None:
        self._i[self._o + k] = value

    return property(get, put)


def _count_field(k: int) -> property:
    """A count at offset ``k`` of the float block (the compiled step counts it there), read as an int."""

    def get(self: Any) -> int:
        return int(self._f.item(self._o + k))

    def put(self: Any, value: int) -> None:
        self._f[self._o + k] = value

    return property(get, put)


class SlotDiagnostics:
    """Writes diagnostics by name into their slots (``names`` from slot ``start`` on of ``f``)."""

    __slots__ = ("_f", "_index")

    def __init__(self, f: np.ndarray, start: int, names: tuple[str, ...]) -> None:
        self._f = f
        self._index = {name: start + k for k, name in enumerate(names)}

    def __setitem__(self, name: str, value: float) -> None:
        self._f[self._index[name]] = value


class SlotAtRestUnit(AtRestUnit):
    """:class:`AtRestUnit` whose state lives in the shared slots' at-rest block (``counters.S_REST``: b_rest, its
    variance and stamps, the zero-rotation count, the evidence, the gyro's noise), with the constants the tracks'
    compiled step needs for :func:`zero_rotation_slots`. The same methods, on the block."""

    def __init__(self, shared: Shared) -> None:
        f = shared.slots
        self._f = f
        self._i = f.view(np.int64)
        self._o = o = S_REST
        f[o:o + NREST] = 0.0
        super().__init__(shared)
        fs = shared.settings
        self.evidence = SlotYawRateEvidence(f, o, fs.yaw_evidence_tau_s, fs.yaw_evidence_correlation_s)
        self.gyro_noise = SlotGyroNoise(f, o, fs.yaw_evidence_tau_s)
        f[o + AR_FLOOR2] = self._floor2
        f[o + AR_GYRO_VAR] = self._gyro_var
        f[o + AR_UNKNOWN_SIGMA] = max(fs.zero_rotation_sigma_radps, fs.yaw_evidence_unknown_sigma_radps)
        f[o + AR_GATE] = self._gate_rotation
        f[o + AR_GYRO_SIGMA2] = fs.gyro_sigma_radps**2  # as Shared.sees_rotation computes it
        f[o + AR_TWO] = 2.0
        f[o + AR_H:o + AR_H + DIM_X] = self._H_omega[0]
        f[o + AR_ZV_GATE] = self._gate_velocity
        f[o + AR_ZV_SIGMA2] = fs.zero_velocity_sigma_radps**2  # as Shared.sees_rotation computes it
        f[o + AR_ZV_H:o + AR_ZV_H + 3 * DIM_X] = self._H_twist.ravel()
        f[o + AR_ZV_R:o + AR_ZV_R + 9] = self._R_velocity.ravel()
        # the diagnostics in the slots (their keys placed above, in the dict's order)
        shared.counters.slot_diagnostics(S_ZERO_VELOCITY, AT_REST_DIAGNOSTICS)
        self._diag = SlotDiagnostics(f, S_ZERO_VELOCITY, AT_REST_DIAGNOSTICS)

    bias_at_rest = _optional_float(AR_HAS_BIAS)  # type: ignore[assignment]
    _rest_var = _float_field(AR_VAR)
    _rest_ns = _stamp_field(AR_HAS_NS)
    _last_ns = _int_field(AR_LAST)

    zero_velocity_updates = _count_field(AR_ZV_UPDATES)  # type: ignore[assignment]
    zero_rotation_updates = _count_field(AR_UPDATES)  # type: ignore[assignment]


@jitable
def zero_rotation_slots(x: np.ndarray, P: np.ndarray, q: np.ndarray, slots: np.ndarray, stamp: int,
                        gyro_stamp: int, gyro_fresh: bool, gyro_rate: float, slip_min: float, slip_max: float) -> int:
    """:meth:`AtRestUnit.tracks_moving` of tracks that command no rotation, on the at-rest block of ``slots``
    (``counters.S_REST``) with the compiled core's x, P, q: the gyro noise paused, b_ref (:meth:`AtRestUnit.reference`),
    the fresh gyro reading (taken at ``gyro_stamp``, ``gyro_rate``) into the evidence, the sigma
    (:meth:`AtRestUnit._rotation_sigma`), the gyro's check and the gated update z = omega = 0 (``ekf.update_linear``
    as ``EkfCore.update_linear`` calls it, then its k clamp), the count of applied updates, and the diagnostics into
    their slots (the evidence's mean when its window is filled, sigma, the NIS when updated; ``zero_velocity``
    is the caller's); returns :data:`ZR_SEEN` | :data:`ZR_APPLIED` | :data:`ZR_READY` for
    :meth:`AtRestUnit.book_zero_rotation`."""
    f = slots
    i = slots.view(np.int64)
    o = S_REST
    i[o + GN_HAS_T] = 0
    if i[o + AR_HAS_NS] == 0:  # _tick
        i[o + AR_HAS_NS] = 1
        i[o + AR_NS] = stamp
    i[o + AR_LAST] = stamp
    if i[o + AR_HAS_BIAS] != 0:
        age = stamp - i[o + AR_NS]
        age = age if age > 0 else 0
        b_ref = f[o + AR_BIAS]
        ref_var = f[o + AR_VAR] + q[GYRO_BIAS] * 1e-9 * age
    else:
        b_ref = x[GYRO_BIAS]
        ref_var = P[GYRO_BIAS, GYRO_BIAS]
    if gyro_fresh:
        evidence_add_slots(f, i, o, gyro_stamp, gyro_rate - b_ref, GYRO_FRESH_NS)
    code = 0
    if not evidence_ready_slots(f, o):
        sigma = f[o + AR_UNKNOWN_SIGMA]
    else:
        f[S_YAW_CREEP] = evidence_mean_slots(f, o)
        code |= ZR_READY
        v = evidence_variance_slots(f, o, gyro_noise_variance_slots(f, o, f[o + AR_GYRO_VAR]), ref_var)
        floor2 = f[o + AR_FLOOR2]
        sigma = math.sqrt(v if v > floor2 else floor2)
    f[S_ZERO_ROTATION_SIGMA] = sigma
    gate = f[o + AR_GATE]
    if gyro_fresh and gate > 0.0:  # Shared.fresh_gyro_sees_rotation
        omega = gyro_rate - x[GYRO_BIAS]
        var = f[o + AR_GYRO_SIGMA2] + P[GYRO_BIAS, GYRO_BIAS] + sigma ** f[o + AR_TWO]
        if omega * omega > gate * var:
            return code | ZR_SEEN
    f[o + AR_R] = sigma * sigma
    H = f[o + AR_H:o + AR_H + DIM_X].reshape(1, DIM_X)
    nis, ok = update_linear(x, P, f[o + AR_Z:o + AR_Z + 1], H, f[o + AR_R:o + AR_R + 1].reshape(1, 1), gate,
                            False, f[o + AR_Y:o + AR_Y + 1])
    f[S_NIS_ZERO_ROTATION] = nis
    if ok:
        k = x[SLIP]
        if k < slip_min:
            x[SLIP] = slip_min
        elif k > slip_max:
            x[SLIP] = slip_max
        f[o + AR_UPDATES] += 1.0
        code |= ZR_APPLIED
    return code


@jitable
def zero_velocity_slots(x: np.ndarray, P: np.ndarray, slots: np.ndarray, stamp: int, gyro_stamp: int,
                        gyro_fresh: bool, gyro_rate: float, slip_min: float, slip_max: float) -> int:
    """:meth:`AtRestUnit.tracks_still` on the at-rest block of ``slots`` (``counters.S_REST``) with the compiled
    core's x, P: the stamp (``_tick``), the gyro's check and the gated update z = (v_x, v_y, omega) = 0
    (``ekf.update_linear`` as ``EkfCore.update_linear`` calls it, then its k clamp; its NIS into its slot), the
    fresh gyro reading into the gyro's noise, the evidence paused and, when applied, the count, the diagnostic
    ``zero_velocity`` and b_rest (the bias, its variance, the stamp). Returns :data:`ZR_SEEN` | :data:`ZR_APPLIED`
    for :meth:`AtRestUnit.book_zero_velocity`."""
    f = slots
    i = slots.view(np.int64)
    o = S_REST
    if i[o + AR_HAS_NS] == 0:  # _tick
        i[o + AR_HAS_NS] = 1
        i[o + AR_NS] = stamp
    i[o + AR_LAST] = stamp
    code = 0
    gate = f[o + AR_ZV_GATE]
    seen = False
    if gyro_fresh and gate > 0.0:  # Shared.fresh_gyro_sees_rotation
        omega = gyro_rate - x[GYRO_BIAS]
        var = f[o + AR_GYRO_SIGMA2] + P[GYRO_BIAS, GYRO_BIAS] + f[o + AR_ZV_SIGMA2]
        seen = omega * omega > gate * var
    ok = False
    if seen:
        code = ZR_SEEN
    else:
        H = f[o + AR_ZV_H:o + AR_ZV_H + 3 * DIM_X].reshape(3, DIM_X)
        R = f[o + AR_ZV_R:o + AR_ZV_R + 9].reshape(3, 3)
        nis, ok = update_linear(x, P, f[o + AR_ZV_Z:o + AR_ZV_Z + 3], H, R, gate, False,
                                f[o + AR_ZV_Y:o + AR_ZV_Y + 3])
        f[S_NIS_ZERO_VELOCITY] = nis
        if ok:
            k = x[SLIP]
            if k < slip_min:
                x[SLIP] = slip_min
            elif k > slip_max:
                x[SLIP] = slip_max
    if gyro_fresh:  # at rest the gyro reads its own noise only
        gyro_noise_add_slots(f, i, o, gyro_stamp, gyro_rate, GYRO_FRESH_NS)
    i[o + EV_HAS_T] = 0  # the evidence pauses
    if ok:
        f[o + AR_ZV_UPDATES] += 1.0
        f[S_ZERO_VELOCITY] = 1.0
        i[o + AR_HAS_BIAS] = 1
        f[o + AR_BIAS] = x[GYRO_BIAS]
        f[o + AR_VAR] = P[GYRO_BIAS, GYRO_BIAS]
        i[o + AR_HAS_NS] = 1
        i[o + AR_NS] = stamp
        code |= ZR_APPLIED
    return code
