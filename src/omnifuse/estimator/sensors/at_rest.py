"""The at-rest pseudo-measurements the tracks make, and the held yaw.

- Zero velocity: every track at rest (all |s_n| < ``zero_velocity_threshold_mps``) -> the body is at rest,
  z = (v_x, v_y, omega) = 0 with H = ``models.twist_jacobian()``; pins the gyro bias b_g.
- Zero rotation: the tracks command no yaw rate (|omega_tracks| < ``zero_rotation_threshold_radps``) -> the
  body does not yaw, z = omega = 0.

Both are gated twice: first against the latest fresh gyro reading (a rotation the gyro sees, i.e. the body
pushed or carried while its tracks stand still or run straight, wins), then by their own Mahalanobis gate.
While the tracks are kinematically *exact* (their least-squares residual below ``still_residual_mps``, see
:mod:`.tracks`) and one of these updates holds, the yaw is *held* (:class:`~.base.HeldYaw`): omega's noise drops
to ``still_rotation_sigma_radps`` and the pipeline predicts with ``state.still_noise_densities``. The gyro ends
the hold (:meth:`AtRestUnit.gyro_reading`).
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.models import twist_jacobian
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS, Shared, gate_nis


class AtRestUnit:
    """Zero-velocity and zero-rotation updates and the held yaw (driven by :class:`~.tracks.TracksUnit`)."""

    def __init__(self, shared: Shared) -> None:
        fs = shared.settings
        self.shared = shared
        self.core = shared.core
        self.counters = shared.counters
        self.hold = shared.hold
        self.zero_velocity_updates = 0
        self.zero_rotation_updates = 0
        self._gate_velocity = gate_nis(fs.zero_velocity_gate_mahalanobis)
        self._gate_rotation = gate_nis(fs.zero_rotation_gate_mahalanobis)
        self._H_twist = twist_jacobian()
        self._H_omega = self._H_twist[2:3].copy()
        self._zero3 = np.zeros(3)
        self._zero1 = np.zeros(1)
        # R by exactness of the tracks (index False / True): with exact tracks omega's noise is at most
        # still_rotation_sigma_radps
        velocity = fs.zero_velocity_sigma_mps**2
        self._R_velocity = tuple(np.diag([velocity, velocity, min(fs.zero_velocity_sigma_radps, still) ** 2])
                                 for still in (math.inf, fs.still_rotation_sigma_radps))
        self._R_rotation = tuple(np.array([[min(fs.zero_rotation_sigma_radps, still) ** 2]])
                                 for still in (math.inf, fs.still_rotation_sigma_radps))
        for name in ("nis/zero_velocity", "nis/zero_rotation", "zero_velocity"):
            shared.diagnostics[name] = 0.0

    def tracks_still(self, stamp: int, exact: bool) -> bool:
        """Every track at rest: the zero-velocity update (True when applied); holds the yaw if ``exact``.

        A body moved with its tracks still (pushed, carried) is not forced to rest: the gyro and the gate win.
        """
        ok = self._zero_velocity(stamp, exact)
        self.hold.set(stamp, ok and exact)
        return ok

    def tracks_moving(self, stamp: int, exact: bool, omega_tracks: float | None) -> None:
        """The tracks moved (their update done): the zero-rotation update when they command no rotation
        (``omega_tracks`` None: a layout that cannot see rotation), and the held yaw."""
        self.shared.diagnostics["zero_velocity"] = 0.0
        held = False
        if omega_tracks is not None and abs(omega_tracks) < self.shared.settings.zero_rotation_threshold_radps:
            held = self._zero_rotation(stamp, exact) and exact
        self.hold.set(stamp, held)

    def gyro_reading(self, stamp: int, rate: float | None) -> None:
        """An IMU message at ``stamp`` (``rate``: its usable gyro rate, or None) ends the hold when the tracks
        went silent, or when the gyro sees a rotation (a push)."""
        hold = self.hold
        if hold.held and (stamp - hold.since_ns > GYRO_FRESH_NS or (
                rate is not None and self.shared.sees_rotation(rate, self._gate_rotation))):
            hold.held = False

    def restart(self) -> None:
        """A restarted clock ends the hold."""
        self.hold.held = False

    def _zero_velocity(self, stamp: int, exact: bool) -> bool:
        """z = (v_x, v_y, omega) = 0 (``zero_velocity_*``)."""
        ok = self._update("zero_velocity", stamp, self._zero3, self._H_twist, self._R_velocity[exact],
                          self._gate_velocity, self.shared.settings.zero_velocity_sigma_radps)
        if ok:
            self.zero_velocity_updates += 1
            self.shared.diagnostics["zero_velocity"] = 1.0
        return ok

    def _zero_rotation(self, stamp: int, exact: bool) -> bool:
        """z = omega = 0 (``zero_rotation_*``)."""
        ok = self._update("zero_rotation", stamp, self._zero1, self._H_omega, self._R_rotation[exact],
                          self._gate_rotation, self.shared.settings.zero_rotation_sigma_radps)
        self.zero_rotation_updates += ok
        return ok

    def _update(self, name: str, stamp: int, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float,
                sigma_radps: float) -> bool:
        """One pseudo-measurement, gated twice: a rotation the fresh gyro sees wins, then its own gate."""
        if self.shared.fresh_gyro_sees_rotation(stamp, gate, sigma_radps):
            self.counters.gate(name)
            return False
        nis, ok, _ = self.core.update_linear(z, H, R, gate)
        return self.counters.result(name, nis, ok)
