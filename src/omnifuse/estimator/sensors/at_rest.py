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
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.models import twist_jacobian
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS, Shared, gate_nis
from omnifuse.estimator.sensors.yaw_evidence import GyroNoise, YawRateEvidence
from omnifuse.estimator.state import GYRO_BIAS


class AtRestUnit:
    """Zero-velocity and zero-rotation updates (driven by :class:`~.tracks.TracksUnit`)."""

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
            self.shared.diagnostics["zero_velocity"] = 1.0
            self.bias_at_rest = float(self.core.x[GYRO_BIAS])
            self._rest_var = float(self.core.P[GYRO_BIAS, GYRO_BIAS])
            self._rest_ns = stamp
        return ok

    def tracks_moving(self, stamp: int, omega_tracks: float | None) -> None:
        """The tracks moved (their update done): the zero-rotation update when they command no rotation
        (``omega_tracks`` None: a layout that cannot see rotation)."""
        self.shared.diagnostics["zero_velocity"] = 0.0
        self.gyro_noise.pause()  # the gyro's noise is measured at rest only
        if omega_tracks is not None and abs(omega_tracks) < self.shared.settings.zero_rotation_threshold_radps:
            sigma = self._rotation_sigma(stamp)
            self.shared.diagnostics["slip/zero_rotation_sigma_radps"] = sigma
            self._R_rotation[0, 0] = sigma * sigma
            ok = self._update("zero_rotation", stamp, self._zero1, self._H_omega, self._R_rotation,
                              self._gate_rotation, sigma)
            self.zero_rotation_updates += ok
        else:
            # the evidence is averaged only over stretches without commanded rotation
            self.evidence.pause()

    def tracks_turning(self) -> None:
        """:meth:`tracks_moving` when no zero-rotation update is due (the tracks command rotation, or cannot see
        it), as the tracks' compiled path decides it: the same bookings."""
        self.shared.diagnostics["zero_velocity"] = 0.0
        self.gyro_noise.pause()
        self.evidence.pause()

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
        self.shared.diagnostics["slip/yaw_creep_radps"] = mean
        return math.sqrt(max(self._floor2, ev.variance(self.gyro_var, ref_var)))

    def _update(self, name: str, stamp: int, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float,
                sigma_radps: float) -> bool:
        """One pseudo-measurement, gated twice: a rotation the fresh gyro sees wins, then its own gate."""
        if self.shared.fresh_gyro_sees_rotation(stamp, gate, sigma_radps):
            self.counters.gate(name)
            return False
        nis, ok, _ = self.core.update_linear(z, H, R, gate)
        return self.counters.result(name, nis, ok)
