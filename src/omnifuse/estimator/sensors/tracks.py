"""The track encoders: N track speeds s_n [m/s] against the body twist (Fieden 2025 Eqs. 1-2, and the
omni-track no-slip constraint of docs/contract.md generalised to N tracks and rotation; the model is
``models.tracks_model``: s = A (v_x, v_y, omega / k)).

Noise policy (adaptive: the tracks are only as good as their agreement with each other and with the gyro)::

    var = sigma_s^2 + gain max(0, r^2 / (N - rank A) - sigma_s^2) + (c_slip |omega_tracks - (omega_gyro - b_g)|)^2
    R   = var I + (f omega_tracks)^2 a a^T

with r the least-squares residual of s (tracks disagreeing: slip), omega_tracks the tracks' own yaw rate
(row 2 of pinv(A)), ``c_slip`` = ``slip_noise_mps_per_radps`` (without a fresh gyro reading |omega_tracks| |1 -
k| stands in for the disagreement), and a = A[:, 2] the rotation column: the commanded yaw rate is uncertain by
``track_rotation_sigma_fraction`` f of itself only while a fresh gyro knows better. Gate:
``tracks_gate_mahalanobis``. At rest, or without commanded rotation, the tracks also make the
:mod:`.at_rest` pseudo-measurements. Health (:mod:`omnifuse.estimator.health`): "disturbed" while their residual
inflates the noise beyond ``health_noise_factor`` times ``track_speed_sigma_mps`` (the tracks disagree with each
other: slip) or they are gated; their expected rotation slip, learned in k, does not count.

The yaw's own random walk (``yaw_noise_rad_rthz``, ``core.q[YAW]``) is set by each message: none after a message
whose zero-velocity update (at rest) or zero-rotation update (track update applied, below
``zero_rotation_threshold_radps``) was applied with a fresh gyro, else the configured density (a gated update: the
gyro sees a rotation the tracks do not command, which the yaw must be free to follow). Without commanded rotation
the yaw changes only by omega, whose uncertainty the zero-rotation update's evidence and the gyro already carry; a
yaw walk on top made the yaw look less certain than that, so an absolute yaw's correlated drift, which its offset
psi should take, went partly into the yaw. Tracks that stop arriving give the walk back: the pipeline restores it
before a prediction more than ``WALK_OFF_FRESH_NS`` after the message that switched it off (``Shared.walk_stale``)
(docs/estimator.md, Arbitration rule 9). Each message also says whether it holds the gyro's omega walk
(``omega_walk.tracks_hold``, Arbitration rule 10): two consecutive messages whose zero-rotation update was applied
with a fresh gyro bound omega's change between them, so the walk's density is held at ``2 sigma^2 / dt`` until the
next message; a message without one (at rest, a gated update, commanded rotation) drops it, and the pipeline lapses
it before a prediction more than 100 ms after the message (``omega_walk.hold_stale``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifuse.estimator.core import TracksStep
from omnifuse.estimator.counters import (
    MAX_SLOTTED_TRACKS,
    S_HEALTH_TRACKS,
    S_INNOVATIONS,
    S_NIS_TRACKS,
    S_TRACK_NOISE_SCALE,
    S_TRACK_RESIDUAL,
    TRACKS_DIAGNOSTICS,
)
from omnifuse.estimator.inputs import JointDecoder
from omnifuse.estimator.models import (
    TRACKS_DOF,
    TRACKS_GAIN,
    TRACKS_GATE,
    TRACKS_PARAMS,
    TRACKS_REST_MPS,
    TRACKS_ROTATION_FRACTION,
    TRACKS_SEES_ROTATION,
    TRACKS_SLIP_MAX,
    TRACKS_SLIP_MIN,
    TRACKS_SLIP_NOISE,
    TRACKS_VAR,
)
from omnifuse.estimator.sensors.at_rest import AtRestUnit
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS, Shared, gate_nis
from omnifuse.estimator.sensors.omega_walk import tracks_hold
from omnifuse.estimator.state import YAW
from omnifuse.estimator.tracks_kernel import (
    APPLIED,
    AT_REST,
    HEALTH_CHANGED,
    HEALTH_FIRST,
    PROBLEM_SHIFT,
    ROTATION_SHIFT,
    VALUES,
    ZERO_ROTATION,
)
from omnifuse.estimator.validity import ESTIMATE_VALUES
from omnifuse.kinematics import constraint_matrix
from omnifuse.messages import ROLE_JOINT_STATES, JointState
from omnifuse.vehicle import Vehicle

if TYPE_CHECKING:
    from omnifuse.estimator.emission import Emitter

_isfinite = math.isfinite


class TrackGeometry:
    """What the vehicle's track layout gives the noise policy, computed once (A, its least squares, a a^T)."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.A = np.ascontiguousarray(constraint_matrix(vehicle))
        pinv = np.linalg.pinv(self.A)
        n_tracks = len(vehicle.tracks)
        # one product gives the least-squares residual (rows 0..N-1) and the tracks' yaw rate (row N)
        self.residual_and_omega = np.vstack([np.eye(n_tracks) - self.A @ pinv, pinv[2]])
        rank = int(np.linalg.matrix_rank(self.A))
        self.residual_dof = n_tracks - rank
        # a layout whose tracks cannot see rotation (e.g. one two-track module, paper Fig. 6): no yaw rate
        # from the tracks, so no zero-rotation update and no rotation term in their noise
        self.sees_rotation = rank == 3
        # the direction of the commanded rotation's uncertainty: the whole rotation column A[:, 2], since an error
        # of the commanded yaw rate moves every track speed along it. Noise along it takes the rotation
        # information out of the tracks and leaves (v_x, v_y) as the least squares with that rate free (the
        # forward kinematics). Only its part orthogonal to the translation columns would claim the rest exact:
        # then each error of omega / k leaks into (v_x, v_y) by lstsq(A[:, :2], A[:, 2]) times it (-0.13 m in
        # v_y at 30/150) and through P's cross terms into the position (docs/estimator.md, "Tracks")
        a = self.A[:, 2]
        self.rotation_outer = np.outer(a, a)


class TracksUnit:
    """sensor_msgs/JointState (the track motors) -> the track-speed update, the at-rest updates, slip
    diagnostics."""

    role = ROLE_JOINT_STATES

    def __init__(self, vehicle: Vehicle, shared: Shared, at_rest: AtRestUnit) -> None:
        fs = shared.settings
        self.shared = shared
        self.core = shared.core
        self.at_rest = at_rest
        self.geometry = TrackGeometry(vehicle) if vehicle.tracks else None
        self.joints = JointDecoder(vehicle) if vehicle.tracks else None
        self._innovation_names = [f"innovation/{name}" for name in vehicle.track_names]
        self._gate = gate_nis(shared.settings.tracks_gate_mahalanobis)
        self._var = shared.settings.track_speed_sigma_mps**2  # the speed noise of tracks that agree
        self._advance = shared.advance  # both set by the pipeline before the units are built
        self._advance_dt = shared.advance_dt
        # the tracks' squared residual per degree of freedom above which they are "disturbed" (see health)
        self._disturbed_rr = (shared.settings.health_noise_factor**2 - 1.0) * self._var / max(
            shared.settings.track_residual_gain, 1e-12) + self._var
        diag = shared.diagnostics
        for name in [*self._innovation_names, "nis/tracks", "slip/track_residual_mps",
                     "slip/gyro_disagreement_radps"]:
            diag[name] = 0.0
        diag["slip/track_noise_scale"] = 1.0
        self._sigma = fs.track_speed_sigma_mps
        self._zero_rotation = fs.zero_rotation_threshold_radps
        self._yaw_walk2 = fs.yaw_noise_rad_rthz**2  # the yaw's random walk while the tracks command rotation
        self.step: TracksStep | None = None
        if self.geometry is not None and self.joints is not None:
            g = self.geometry
            prm = np.zeros(TRACKS_PARAMS)
            prm[TRACKS_VAR] = self._var
            prm[TRACKS_GAIN] = fs.track_residual_gain
            prm[TRACKS_DOF] = g.residual_dof
            prm[TRACKS_SEES_ROTATION] = 1.0 if g.sees_rotation else 0.0
            prm[TRACKS_REST_MPS] = fs.zero_velocity_threshold_mps
            prm[TRACKS_SLIP_NOISE] = fs.slip_noise_mps_per_radps
            prm[TRACKS_ROTATION_FRACTION] = fs.track_rotation_sigma_fraction
            prm[TRACKS_GATE] = self._gate
            prm[TRACKS_SLIP_MIN] = fs.rotation_slip_min
            prm[TRACKS_SLIP_MAX] = fs.rotation_slip_max
            self.step = TracksStep(self.joints.scale, g.residual_and_omega, g.A, g.rotation_outer, prm)
        # the compiled core runs the whole message in one call with packed arguments (:mod:`..tracks_kernel`)
        self._compiled: Any = None
        self._emitter: Emitter | None = None  # set by hand_estimates_to
        self._no_values = np.zeros(0)
        self._slotted = False  # the tracks' diagnostics in the slots (counters.TRACKS_DIAGNOSTICS, innovations)
        if self.step is not None and getattr(self.core, "kind", "") == "ekf" and self.core.backend == "numba":
            from omnifuse.estimator import tracks_kernel

            step = self.step
            n = len(vehicle.tracks)
            self._n = n
            self._compiled = tracks_kernel.compiled_tracks_apply(n)
            shared.health.slot("tracks", S_HEALTH_TRACKS)  # the kernel books the tracks' health reports
            if n <= MAX_SLOTTED_TRACKS:  # their diagnostics into the slots too (keys placed above)
                self._slotted = True
                counters = shared.counters
                counters.slot_diagnostics(S_TRACK_RESIDUAL, TRACKS_DIAGNOSTICS)
                counters.slot_diagnostics(S_INNOVATIONS, tuple(self._innovation_names))
                slots = shared.slots
                slots[S_INNOVATIONS:S_INNOVATIONS + n] = 0.0
                slots[S_TRACK_RESIDUAL:S_NIS_TRACKS + 1] = 0.0
                slots[S_TRACK_NOISE_SCALE] = 1.0
            constants = tracks_kernel.pack_constants(step.scale, step.RO, step.A, step.outer, step.prm, self._sigma,
                                                     self._disturbed_rr, fs.max_predict_step_s,
                                                     fs.zero_rotation_threshold_radps, n <= MAX_SLOTTED_TRACKS,
                                                     self._yaw_walk2)
            self._work = tracks_kernel.make_work(n, constants)
            self._results = self._work[:n + tracks_kernel.RESULTS]  # a view: one tolist() per message
            self._nis = n + tracks_kernel.R_NIS
            self._omega = n + tracks_kernel.R_OMEGA
            self._healthy = n + tracks_kernel.R_HEALTHY
            self._booked_names = (*self._innovation_names, "slip/track_residual_mps", "slip/gyro_disagreement_radps",
                                  "slip/track_noise_scale")

    def _walk(self, q: np.ndarray, stamp: int, off: bool, held: bool, sigma2: float) -> None:
        """The yaw's own walk after this message: none when ``off`` (its zero-velocity or zero-rotation update
        applied with a fresh gyro), else the configured one; the stamp it went off at (``Shared.walk_off_ns``); the
        omega walk's hold it asks for (``omega_walk.tracks_hold``, rule 10: ``held``, an applied zero-rotation
        update of variance ``sigma2``; none at rest)."""
        q[YAW] = 0.0 if off else self._yaw_walk2
        self.shared.walk_off_ns = stamp if off else None
        tracks_hold(self.shared.slots, stamp, held, sigma2)

    def _after_step(self, stamp: int, code: int, values: np.ndarray) -> bool:
        """The compiled step's bookings left to the unit (its ``code``): the rest, the zero-rotation gate's count,
        the health report it did not book, the gate's count, the estimate's values handed to the emitter; True
        when the message was used. Also what :mod:`omnifuse.estimator.runloop` calls after a step whose code it
        leaves to the unit."""
        shared = self.shared
        emitter = self._emitter
        # the kernel set the yaw's walk (off after an applied update, as _walk): when it went off
        shared.walk_off_ns = stamp if self.core.q.item(YAW) == 0.0 else None  # type: ignore[attr-defined]
        if code & AT_REST:  # every track at rest: the kernel made the zero-velocity update
            still = self.at_rest.book_zero_velocity(code >> ROTATION_SHIFT)
            shared.rest_ns = stamp if still else None  # a gated update (pushed): not at rest
            return still
        shared.rest_ns = None
        if code & ZERO_ROTATION:  # the kernel made the update (at_rest.zero_rotation_slots): its gate's count
            self.at_rest.book_zero_rotation(code >> ROTATION_SHIFT)
        if self._slotted:  # the kernel wrote the diagnostics into the slots and booked the health report
            if code & HEALTH_FIRST:  # ... but the first (Health.report)
                shared.health.report("tracks", stamp, self._work.item(self._healthy) != 0.0)
            elif code & HEALTH_CHANGED:
                shared.health.state_changed("tracks")
        else:
            v = self._results.tolist()
            # zip stops at the names: the innovations, the residual, the disagreement, the noise scale
            shared.diagnostics.update(zip(self._booked_names, v, strict=False))
            if code & HEALTH_FIRST:
                shared.health.report("tracks", stamp, v[self._healthy] != 0.0)
            elif code & HEALTH_CHANGED:
                shared.health.state_changed("tracks")
            shared.diagnostics["nis/tracks"] = v[self._nis]  # Counters.result("tracks", ...), inline
        if not code & APPLIED:
            shared.counters.gate("tracks")
            return False
        if code & VALUES:
            emitter.prepared(values, code >> PROBLEM_SHIFT, stamp)  # type: ignore[union-attr]
        return True

    def hand_estimates_to(self, emitter: Emitter) -> None:
        """The pipeline emits an estimate after every applied joint-state message (no estimate grid, the tracks
        are the velocity source): the compiled step then computes the estimate's values too and hands them to
        ``emitter`` (:meth:`Emitter.prepared <omnifuse.estimator.emission.Emitter.prepared>`), whose emission
        right after this message then needs no compiled call of its own."""
        self._emitter = emitter

    def apply(self, stamp: int, msg: JointState) -> bool:
        """Track speeds from the motors (paper Eqs. 1-2), then the at-rest update or the track-speed update."""
        compiled = self._compiled
        if compiled is not None:
            # the compiled core: the same checks, step and bookings as the generic path below, the prediction
            # and (when an estimate follows) the estimate's values in one compiled call; inline, since at 100 Hz
            # every Python call and attribute look-up here counts (test_fast_path.py: the two agree to the bit)
            joints = self.joints
            vel = msg.velocity
            if msg.name is joints.plain_names and type(vel) is tuple and len(vel) == self._n and _isfinite(sum(vel)):
                rates = vel  # JointDecoder.motor_rates' common case, inline: the tuple goes to the kernel as it is
            else:
                decoded, reason = joints.motor_rates(msg)  # type: ignore[union-attr]
                if decoded is None:
                    if reason != "no_rate_yet":
                        self.shared.counters.reject(ROLE_JOINT_STATES, reason)
                    return False
                rates = tuple(decoded.tolist())
            shared = self.shared
            gyro = shared.gyro
            gyro_stamp = gyro.stamp_ns  # GyroReading.fresh, inline
            gyro_fresh = gyro_stamp is not None and stamp - gyro_stamp <= GYRO_FRESH_NS
            if not gyro_fresh and shared.omega_prior2 is not None:
                shared.omega_prior(stamp)  # no fresh gyro reading: predict with the omega walk's prior
            dt = self._advance_dt(stamp)  # > 0: the kernel predicts (the pipeline's common step)
            core = self.core
            emitter = self._emitter
            values = self._no_values if emitter is None else np.empty(ESTIMATE_VALUES)
            gyro_at = gyro_stamp if gyro_fresh else 0
            try:
                code = compiled(core.x, core.P, core.q, rates, self._work, values, shared.slots, dt, gyro_fresh,
                                gyro.rate, stamp, gyro_at)
            except TypeError:  # numba did not take the tuple as floats (an int beyond 64 bits among floats): the
                # decoder's conversion, and the same call (it did not start, the clock has moved: dt stands)
                rates = tuple(np.array(rates, dtype=float).tolist())
                code = compiled(core.x, core.P, core.q, rates, self._work, values, shared.slots, dt, gyro_fresh,
                                gyro.rate, stamp, gyro_at)
            return self._after_step(stamp, code, values)
        geometry, joints, step = self.geometry, self.joints, self.step
        if geometry is None or joints is None or step is None:
            self.shared.counters.reject(ROLE_JOINT_STATES, "no_tracks_in_vehicle")
            return False
        rates, reason = joints.motor_rates(msg)
        if rates is None:
            if reason != "no_rate_yet":
                self.shared.counters.reject(ROLE_JOINT_STATES, reason)
            return False
        shared = self.shared
        gyro = shared.gyro
        gyro_stamp = gyro.stamp_ns  # GyroReading.fresh, inline
        gyro_fresh = gyro_stamp is not None and stamp - gyro_stamp <= GYRO_FRESH_NS
        if not gyro_fresh and shared.omega_prior2 is not None:
            shared.omega_prior(stamp)  # no fresh gyro reading: predict with the omega walk's prior
        self._advance(stamp)
        # speeds, statistics, noise (see the module docstring) and the update: one call
        (rr, omega, _, moved, var, disagreement, nis, ok), y = self.core.tracks_step(rates, step, gyro_fresh,
                                                                                      gyro.rate)
        q = getattr(self.core, "q", None)
        if not moved:
            still = self.at_rest.tracks_still(stamp)
            shared.rest_ns = stamp if still else None  # a gated update (pushed): not at rest
            if q is not None:  # no yaw walk after an applied update (module docstring; the kernel the same)
                self._walk(q, stamp, still and gyro_fresh, False, 0.0)
            return still
        ok = ok != 0.0
        innovations = y.tolist()  # type: ignore[union-attr]  # y is the core's buffer: read it now
        shared.rest_ns = None
        sees_rotation = geometry.sees_rotation
        rotation = self.at_rest.tracks_moving(stamp, omega if sees_rotation else None)
        if q is not None:
            off = ok and gyro_fresh and rotation
            self._walk(q, stamp, off, off, float(self.at_rest._R_rotation[0, 0]))
        residual = math.sqrt(rr) if geometry.residual_dof > 0 else 0.0
        scale = math.sqrt(var) / self._sigma
        if self._slotted:  # the compiled core's layout (the kernel writes the same values there)
            slots = shared.slots
            slots[S_INNOVATIONS:S_INNOVATIONS + len(innovations)] = innovations
            slots[S_TRACK_RESIDUAL:S_TRACK_NOISE_SCALE + 1] = (residual, disagreement, scale)
        else:
            diag = shared.diagnostics
            diag.update(zip(self._innovation_names, innovations, strict=True))
            diag["slip/track_residual_mps"] = residual
            diag["slip/gyro_disagreement_radps"] = disagreement
            diag["slip/track_noise_scale"] = scale
        # health: disturbed while the tracks disagree with each other (slip beyond encoder noise: their
        # residual inflates the noise beyond health_noise_factor) or are gated; the expected rotation slip
        # (learned in k) does not count
        shared.health.report("tracks", stamp, ok and rr <= self._disturbed_rr)
        return shared.counters.result("tracks", nis, ok)

    def restart(self) -> None:
        """Nothing here depends on time."""
