"""The at-rest pseudo-measurements the tracks make, and the yaw-creep evidence that widens one of them.

- Zero velocity: every track at rest (all |s_n| < ``zero_velocity_threshold_mps``) -> the body is at rest,
  z = (v_x, v_y, omega) = 0 with H = ``models.twist_jacobian()``; pins the gyro bias b_g. The bias after the
  last accepted zero-velocity update is kept as b_rest (where the bias is observable).
- Zero rotation: the tracks command no yaw rate (|omega_tracks| < ``zero_rotation_threshold_radps``) -> the
  body does not yaw, z = omega = 0, with a sigma that the evidence widens::

      sigma = zero_rotation_sigma_radps + creep_gain |creep|
      creep = EWMA over creep_tau_s of (gyro - b_rest) while the tracks command no rotation

  and, before any zero-velocity update has given b_rest, sigma >= ``creep_unknown_sigma_radps``. Why: a real
  vehicle yaws a little while its tracks command none (bearing drag, an asymmetric layout or load: about
  1 deg per 4 m in the hinged-roller model); the gyro sees that creep, and a tight "no rotation" would reject
  it. The creep is measured against b_rest, not the live bias: the zero-rotation update itself drags the live
  bias towards the gyro's mean and would hide the creep it should reveal.

Both are gated twice: first against the latest fresh gyro reading (a rotation the gyro sees, i.e. the body
pushed or carried while its tracks stand still or run straight, wins), then by their own Mahalanobis gate.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.models import twist_jacobian
from omnifuse.estimator.sensors.base import Shared, gate_nis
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
        self.creep = 0.0                        # [rad/s] EWMA of (gyro - b_rest) without commanded rotation
        self._creep_t: int | None = None
        self._creep_rate = 1.0 / fs.creep_tau_s
        for name in ("nis/zero_velocity", "nis/zero_rotation", "zero_velocity", "slip/yaw_creep_radps"):
            shared.diagnostics[name] = 0.0

    def tracks_still(self, stamp: int) -> bool:
        """Every track at rest: the zero-velocity update (True when applied).

        A body moved with its tracks still (pushed, carried) is not forced to rest: the gyro and the gate win.
        """
        ok = self._update("zero_velocity", stamp, self._zero3, self._H_twist, self._R_velocity,
                          self._gate_velocity, self.shared.settings.zero_velocity_sigma_radps)
        if ok:
            self.zero_velocity_updates += 1
            self.shared.diagnostics["zero_velocity"] = 1.0
            self.bias_at_rest = float(self.core.x[GYRO_BIAS])
        return ok

    def tracks_moving(self, stamp: int, omega_tracks: float | None) -> None:
        """The tracks moved (their update done): the zero-rotation update when they command no rotation
        (``omega_tracks`` None: a layout that cannot see rotation)."""
        self.shared.diagnostics["zero_velocity"] = 0.0
        if omega_tracks is not None and abs(omega_tracks) < self.shared.settings.zero_rotation_threshold_radps:
            sigma = self._rotation_sigma(stamp)
            self._R_rotation[0, 0] = sigma * sigma
            ok = self._update("zero_rotation", stamp, self._zero1, self._H_omega, self._R_rotation,
                              self._gate_rotation, sigma)
            self.zero_rotation_updates += ok
        else:
            self._creep_t = None  # the creep is averaged only over stretches without commanded rotation

    def restart(self) -> None:
        """A restarted clock: the creep's average restarts its clock (its value stays)."""
        self._creep_t = None

    def _rotation_sigma(self, stamp: int) -> float:
        """sigma of the zero-rotation update, widened by the yaw creep the gyro sees (module docstring)."""
        fs = self.shared.settings
        sigma = fs.zero_rotation_sigma_radps
        b_rest = self.bias_at_rest
        if b_rest is None:
            return max(sigma, fs.creep_unknown_sigma_radps)
        g = self.shared.gyro
        if g.fresh(stamp):
            d = g.rate - b_rest
            if self._creep_t is not None and stamp > self._creep_t:
                a = 1.0 - math.exp(-(stamp - self._creep_t) * 1e-9 * self._creep_rate)
                self.creep += a * (d - self.creep)
            self._creep_t = stamp
        self.shared.diagnostics["slip/yaw_creep_radps"] = self.creep
        return sigma + fs.creep_gain * abs(self.creep)

    def _update(self, name: str, stamp: int, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float,
                sigma_radps: float) -> bool:
        """One pseudo-measurement, gated twice: a rotation the fresh gyro sees wins, then its own gate."""
        if self.shared.fresh_gyro_sees_rotation(stamp, gate, sigma_radps):
            self.counters.gate(name)
            return False
        nis, ok, _ = self.core.update_linear(z, H, R, gate)
        return self.counters.result(name, nis, ok)
