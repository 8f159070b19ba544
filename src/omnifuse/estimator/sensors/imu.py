"""The IMU: its gyro z rate and its absolute (tilt-aware) yaw, through the mounting.

Models (``omnifuse.estimator.models``)::

    gyro:  h = omega + b_g                 [rad/s]   R = the message's variance, or gyro_sigma_radps^2
    yaw:   h = yaw + psi  (innovation wrapped)  [rad]  R = see "arbitration" below

The mounting (the IMU frame's orientation in base_link, docs/contract.md frames) comes from the vehicle's
``[imu]`` table, else from /tf_static (base_link -> the messages' frame_id), else identity. psi is set from the
first valid orientation (relative mode, :meth:`ImuUnit._align_yaw`). The gyro and the orientation are checked
separately, so a bad quaternion does not cost the gyro reading. At rest the accelerometer must read gravity
along base_link +z (a wrong mounting otherwise gives a warning). Gyro gate: ``gyro_gate_mahalanobis``.

Arbitration of the absolute yaw against the gyro (evidence, not fixed trust). Over seconds the gyro with its
learned bias is the best yaw-rate source; the absolute yaw is a long-term reference whose errors (magnetic
disturbances, the IMU's own fusion drifting or re-converging) are slow and correlated. Each orientation is
judged on the state predicted to its stamp (before this message's gyro update; until the gravity check below is
done, after it), with y = wrap(z - yaw - psi):

a. level test, with the raw per-sample variance R_raw: y^2 / (P_yy + 2 P_ypsi + P_psipsi + R_raw) <= gate^2
   (``imu_yaw_gate_mahalanobis``);
b. consistency test: the least-squares slope of y over the last ``imu_yaw_window_s`` must be at most
   3 sqrt(P_bg) + ``imu_yaw_max_rate_deg_per_s``. A disturbance that ramps in over 10 s shows as about 1 deg/s,
   an IMU's drift as about 0.01 deg/s, and the gyro's bias uncertainty bounds what the gyro itself can explain:
   a slow ramp is caught like a step, which a level gate alone misses (it follows the ramp);
c. both pass: fused, with a variance for a correlated error, R = R_raw max(1, tau / dt) where dt is the time
   since the last fused yaw and tau = ``imu_yaw_correlation_s``: one sample's information per tau whatever the
   IMU's rate (100 Hz of "independent" 1 deg samples would otherwise outvote the gyro within a second);
d. consistent but the level is off: held back (counted as gated); after ``imu_yaw_realign_s`` of that without
   a break, psi is re-anchored (the IMU's world frame moved, or the first alignment was disturbed; the pose
   keeps the gyro's yaw). Inconsistent: a disturbance in progress, held back, and the re-anchoring clock
   restarts (never re-anchor onto a ramp). So no gate locks the reference out for good, and a reference that
   is wrong for minutes costs at most the re-anchoring, not the gyro's yaw.

The gyro bias's random walk (:class:`BiasWalk`, ``gyro_bias_walk_from_rests``): how far the gyro drifts
between rests decides how much the absolute yaw may pull the yaw, so the walk's density is measured at the rests
(the likelihood of the bias changes from rest to rest, each interval by its own information) and set as b_g's
process noise in the core (``core.q``): the posterior around ``gyro_bias_noise_radps_rthz`` (the prior), at
least ``gyro_bias_noise_min_radps_rthz``. A rest is :meth:`Shared.at_rest` (a recent accepted zero-velocity
update), not the last track message's diagnostic.

The omega random walk (:mod:`omnifuse.estimator.sensors.omega_walk`, ``yaw_accel_noise_from_gyro``): its
density measured from the gyro's consecutive rate changes over ``yaw_accel_noise_window_s``, and raised at once
by a reading beyond the gyro's gate (that reading gated and held until the next confirms the onset or shows it a
lone spike), before the update on the predicted state
(``imu_kernel.omega_evidence``: inside the compiled step, or called plain on the generic path), set as
``core.q[OMEGA]``; the other units predict with the configured density while no gyro reading is fresh
(``Shared.omega_prior``).

Health (:mod:`omnifuse.estimator.health`): the yaw is "disturbed" while held back (b or d), "faulted" after
``health_faulted_s`` of that; the gyro is "disturbed" while gated. Diagnostics: ``imu_yaw/slope_deg_per_s``,
``imu_yaw/slope_limit_deg_per_s``, ``imu_yaw/consistent``.

How it runs: the arithmetic of a message with a usable gyro rate and orientation once psi is aligned (the
decoding through the mounting, rules a-d, the gyro and yaw updates, the rest's sums) is one call of
:func:`omnifuse.estimator.imu_kernel.imu_apply` (compiled with numba; it predicts to the stamp too in the
pipeline's common case, ``Shared.advance_dt``) on state the unit keeps in one work array: the slope window as a
ring buffer with running sums, the correlation and re-anchoring clocks, the rest in progress. The same call
applies the covariance policy and books the message in the shared slots (``counters.slots``): its diagnostics,
the covariance replacements, a held-back yaw's gate count, the gyro's and the yaw's health
(``health.report_slots``). The unit books what the kernel's code leaves to it (a first replacement's or first
gate's place, a sensor's first health report, a changed state's diagnostic, warnings) and does what is rare:
the gravity check, a gated gyro rate, the bias walk's likelihood when a rest ends, re-anchoring psi. Any other
message (the first alignment, a gyro rate or orientation missing or rejected) and the other filter cores take
the same steps through the core's generic updates, booked by the same ``Counters`` and ``Health`` methods (they
write the same slots).

The IMU's policy (noise, gates, alignment) lives here and in the arithmetic of its kernel alone: changing how
the absolute yaw is arbitrated against the gyro is a change to this module and ``estimator/imu_kernel.py``.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator import imu_kernel as kern
from omnifuse.estimator.counters import NS_DIAGNOSTICS, S_INNOVATION_IMU_YAW, S_NIS_IMU_YAW, S_OMEGA_WALK
from omnifuse.estimator.imu_kernel import (
    BOOK,
    FIRST_GATED_YAW,
    FIRST_REPLACED_GYRO,
    FIRST_REPLACED_ORIENTATION,
    FUSED,
    GRAVITY,
    GYRO_STATE_CHANGED,
    HEALTH_GYRO,
    HEALTH_YAW,
    O_RATE,
    OUTCOME,
    REALIGN,
    REST_ENDED,
    RING_FULL,
    YAW_STATE_CHANGED,
    rest_add,
)
from omnifuse.estimator.inputs import GravityCheck, ImuDecoder
from omnifuse.estimator.models import gyro_jacobian, yaw_jacobian
from omnifuse.estimator.sensors.base import REST_FRESH_NS, Shared, gate_nis
from omnifuse.estimator.sensors.omega_walk import DENSITY_CHANGED, W_DENSITY2, take_hold, walk_array
from omnifuse.estimator.sensors.omega_walk import restart as omega_walk_restart
from omnifuse.estimator.state import GYRO_BIAS, IMU_YAW_OFFSET, OMEGA, YAW
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.messages import ROLE_IMU, ROLE_TF_STATIC, Imu, Message, TFMessage
from omnifuse.vehicle import Vehicle

_isfinite = math.isfinite
_sqrt = math.sqrt
_BOOKINGS = (BOOK | HEALTH_YAW | HEALTH_GYRO | FIRST_REPLACED_GYRO | FIRST_REPLACED_ORIENTATION | GRAVITY
             | FIRST_GATED_YAW | YAW_STATE_CHANGED | GYRO_STATE_CHANGED)  # what ImuUnit._book books
_RING = 256  # the slope window's first capacity (doubled whenever it fills)


class BiasWalk:
    """The gyro bias's random walk measured at the rests: q^2 [(rad/s)^2/s], the density in use for b_g.

    A rest (a gyro reading while a zero-velocity update is recent, :meth:`Shared.at_rest`) shows the bias
    directly: the mean gyro rate over it, b_j, with variance v_j = max(var / n, s^2 / n) (the readings'
    variance, or their own scatter s^2 if larger). The rests are noisy measurements of a random walk,
    b_j = beta(t_j) + e_j, e_j ~ N(0, v_j), beta with density q^2; for a given q^2 a scalar Kalman filter over
    the rests gives the exact likelihood (innovation y_j, variance S_j = P_j^- + v_j, P_j^- = P_{j-1} + q^2 dt_j)::

        log L(q^2) = -1/2 sum_j (log S_j + y_j^2 / S_j)

    so each interval counts by its own information (a short rest or a short gap says little, and the
    measurement noise of both ends is accounted for, not subtracted). This is evaluated on a log-spaced grid
    of q^2 from ``floor2`` to ``GRID_SPAN`` times the prior, with a log-normal prior on q around the configured
    density (``PRIOR_SPREAD`` in ln q); the density in use is the posterior's geometric mean,
    exp(E[ln q^2]): exactly the prior without rests, at least the floor, and moved from the prior only as far
    as the rests' evidence carries it (a few noisy intervals cannot pull it to the floor).
    """

    MIN_SAMPLES = 20     # a rest with fewer gyro readings says too little about the bias
    GRID = 121           # points of the q^2 grid
    GRID_SPAN = 1e4      # the grid's top, times the prior q^2 (100 x the prior q)
    PRIOR_SPREAD = 1.0   # the prior's standard deviation in ln q (a factor e)

    def __init__(self, prior2: float, floor2: float, state: np.ndarray | None = None) -> None:
        self.prior2 = prior2
        self.floor2 = min(floor2, prior2)  # settings reject a floor above the prior; kept safe here too
        lo = self.floor2 if self.floor2 > 0.0 else prior2 * 1e-6
        self._grid = np.geomspace(lo, prior2 * self.GRID_SPAN, self.GRID) if lo < prior2 else np.array([prior2])
        self._ln_grid = np.log(self._grid)
        u = 0.5 * (self._ln_grid - math.log(prior2)) / self.PRIOR_SPREAD  # ln q = ln q^2 / 2
        self._log_prior = -0.5 * u * u
        self._log_lik = np.zeros_like(self._grid)
        self._m = np.zeros_like(self._grid)  # the Kalman filter of the rests, one per grid point
        self._P = np.zeros_like(self._grid)
        self.intervals = 0
        self._density2 = prior2
        # the rest in progress: n, sums of rates, squared rates, variances, stamps (imu_kernel.F_REST_*, in the
        # IMU unit's state array when given, so its compiled step accumulates them)
        self._acc = state if state is not None else np.zeros(kern.NF)
        self._last_t: float | None = None  # the stamp of the last rest (None: the next rest starts afresh)

    def density2(self) -> float:
        """q^2 in use: the posterior's geometric mean (the prior before two rests), at least the floor."""
        return self._density2

    def add(self, t: float, rate: float, var: float, at_rest: bool) -> bool:
        """A gyro reading at ``t`` [s]; True when a rest just ended and changed the density."""
        return rest_add(self._acc, t, rate, var, at_rest) and self.end_rest()

    def end_rest(self) -> bool:
        """The rest held by the accumulators ended (:func:`imu_kernel.rest_add` said so): its mean rate is one
        measurement of the walk; True when it changed the density."""
        acc = self._acc
        rest_n, rest_sum, rest_sq, rest_var, rest_t = acc[kern.F_REST_N:kern.F_REST_T + 1].tolist()
        n = int(rest_n)
        t_rest, b = rest_t / n, rest_sum / n
        scatter = max(rest_sq / n - b * b, 0.0) * n / max(n - 1, 1)
        v = max(rest_var / n, scatter) / n
        acc[kern.F_REST_N:kern.F_REST_T + 1] = 0.0
        if n < self.MIN_SAMPLES:
            return False
        last, self._last_t = self._last_t, t_rest
        if last is None or t_rest <= last:
            self._m[:] = b
            self._P[:] = v
            return False
        P_prior = self._P + self._grid * (t_rest - last)
        S = P_prior + v
        y = b - self._m
        self._log_lik -= 0.5 * (np.log(S) + y * y / S)
        K = P_prior / S
        self._m += K * y
        self._P = (1.0 - K) * P_prior
        self.intervals += 1
        log_post = self._log_lik + self._log_prior
        w = np.exp(log_post - log_post.max())
        self._density2 = max(self.floor2, float(np.exp(np.dot(w, self._ln_grid) / w.sum())))
        return True

    def restart(self) -> None:
        """A restarted clock: the rest in progress and the last one are of the old time base (no interval
        across the jump); what the intervals so far showed about the walk stays."""
        self._acc[kern.F_REST_N:kern.F_REST_T + 1] = 0.0
        self._last_t = None


class ImuUnit:
    """sensor_msgs/Imu -> the gyro update and the arbitrated IMU yaw update.

    The common message (a usable gyro rate and orientation, psi aligned, the EKF core) is one call of
    :func:`omnifuse.estimator.imu_kernel.imu_apply` on the unit's work array; every other message, and every
    message with another core, takes the same steps through the core's generic updates. The bookkeeping
    (counters, health, diagnostics, warnings) is here in both cases.
    """

    role = ROLE_IMU

    def __init__(self, vehicle: Vehicle, shared: Shared) -> None:
        fs = shared.settings
        self.shared = shared
        self.core = shared.core
        self.counters = shared.counters
        if vehicle.imu is not None:
            q_bi = quat_from_rpy(*(math.radians(a) for a in vehicle.imu.rotation_rpy_deg))
            self.mount_source = "vehicle"
            self._frame = vehicle.imu.frame_id
        else:
            q_bi = (0.0, 0.0, 0.0, 1.0)
            self.mount_source = "identity"
            self._frame = "base_link"
        self.decoder = ImuDecoder(q_bi, fs.quaternion_norm_tolerance)
        self._norm_tolerance = fs.quaternion_norm_tolerance
        self._tf_mounts: dict[str, tuple[float, float, float, float]] = {}
        self._frame_seen: str | None = None  # the last frame_id that matched the mounting in use
        self.gravity = GravityCheck(fs.gravity_warning_deg)
        self.aligned = False
        self.realigned = 0
        self._gate_gyro = gate_nis(fs.gyro_gate_mahalanobis)
        self._gyro_var = fs.gyro_sigma_radps**2  # the configured noise, where a message has none usable
        self._yaw_var = fs.imu_yaw_sigma_rad**2
        self._use_message_covariance = fs.use_message_covariance
        self._health = shared.health
        # the state the arbitration and the bias walk carry from message to message (imu_kernel's layouts): the
        # slope window's ring and running sums, the rest in progress, the correlation and re-anchoring clocks
        # the float state, the parameters, the omega walk, the results, the int state and the ring: views of one
        # array (the kernel's one argument for them, imu_kernel.imu_apply; a numba array argument costs ~90 ns)
        self._walk: BiasWalk | None = None
        self._views(np.zeros(kern.W_RING + 2 * _RING))
        self._c[kern.C_REALIGN_NS] = round(fs.imu_yaw_realign_s * 1e9)
        p = self._p
        p[kern.P_WINDOW] = fs.imu_yaw_window_s
        p[kern.P_VAR_MIN] = 0.25 * fs.imu_yaw_window_s**2 / 12.0  # the samples span less than about half of it
        p[kern.P_GATE_GYRO] = self._gate_gyro
        p[kern.P_GATE_YAW] = gate_nis(fs.imu_yaw_gate_mahalanobis)
        p[kern.P_GYRO_VAR] = self._gyro_var
        p[kern.P_YAW_VAR] = self._yaw_var
        p[kern.P_USE_MESSAGE] = 1.0 if self._use_message_covariance else 0.0
        p[kern.P_QUIET] = GravityCheck.QUIET_RADPS
        p[kern.P_MAX_RATE] = (math.radians(fs.imu_yaw_max_rate_deg_per_s) if fs.imu_yaw_max_rate_deg_per_s > 0
                              else math.inf)
        p[kern.P_CORRELATION] = fs.imu_yaw_correlation_s
        p[kern.P_SLIP_MIN] = fs.rotation_slip_min
        p[kern.P_SLIP_MAX] = fs.rotation_slip_max
        self._mount_params()
        self._walk = (BiasWalk(fs.gyro_bias_noise_radps_rthz**2, fs.gyro_bias_noise_min_radps_rthz**2, self._f)
                      if fs.gyro_bias_walk_from_rests and fs.gyro_bias_noise_radps_rthz > 0.0 else None)
        p[kern.P_WALK] = 1.0 if self._walk is not None else 0.0
        # the omega random walk's density from the gyro's readings (omega_walk.py), set as core.q[OMEGA]
        self._omega = fs.yaw_accel_noise_from_gyro  # its state: the array self._w, its clock in self._c
        self._w[:] = walk_array(fs.yaw_accel_noise_min_radps2_rthz**2, fs.yaw_accel_noise_max_radps2_rthz**2,
                                fs.yaw_accel_noise_window_s, self._gate_gyro)
        p[kern.P_OMEGA_WALK] = 1.0 if self._omega else 0.0
        if self._omega:
            self.core.q[OMEGA] = self._w[W_DENSITY2]
            shared.omega_prior2 = fs.yaw_accel_noise_radps2_rthz**2
        # the EKF core's x and P are arrays the kernels edit in place; the other cores take the generic steps (the
        # compiled kernel is its entry point for the types passed below: the core's and this unit's float64 arrays)
        self._step = (kern.imu_apply_for(self.core.backend, self.core.x, self.core.P, self.core.q, self._work,
                                         shared.slots) if self.core.kind == "ekf" else None)
        if self._step is not None:
            p[kern.P_MAX_STEP] = self.core.max_step_s  # type: ignore[attr-defined]
        self._advance = shared.advance  # set by the pipeline before the units are built
        self._advance_dt = shared.advance_dt
        self._H_gyro = gyro_jacobian()
        self._H_yaw = yaw_jacobian()
        self._z1 = np.zeros(1)
        self._R1 = np.zeros((1, 1))
        # z (2,) and R (2, 1, 1) of the fused call are views of one buffer: four 1-D writes per message
        self._zR = np.zeros(4)
        self._z2 = self._zR[0:2]
        self._R2 = self._zR[2:4].reshape(2, 1, 1)
        self._gates = np.array([self._gate_gyro, 0.0])  # the yaw is decided before the fused call
        for name in ("nis/gyro", "nis/imu_yaw", "innovation/imu_yaw", "imu_yaw/slope_deg_per_s",
                     "imu_yaw/slope_limit_deg_per_s", "imu_yaw/consistent",
                     "gyro/bias_walk_radps_rthz", "gyro/omega_walk_radps2_rthz"):
            shared.diagnostics[name] = 0.0
        shared.diagnostics["gyro/bias_walk_radps_rthz"] = fs.gyro_bias_noise_radps_rthz
        # the diagnostics the kernel writes are slotted (counters.SLOT_DIAGNOSTICS): their keys above keep their
        # place in the dict, their values are in the slots
        self._slots = shared.slots
        self._slots[:NS_DIAGNOSTICS] = 0.0
        self._slots[S_OMEGA_WALK] = math.sqrt(self.core.q[OMEGA])
        # the message's rate covariance last converted, and its variance (< 0: none usable)
        self._rate_cov: object = None
        self._rate_var = -1.0

    def _views(self, work: np.ndarray) -> None:
        """Point the unit's state arrays (and the bias walk's accumulators) into ``work`` (imu_kernel.W_*)."""
        self._work = work
        self._f = work[kern.W_F:kern.W_F + kern.NF]
        self._p = work[kern.W_P:kern.W_P + kern.NP_]
        self._w = work[kern.W_W:kern.W_W + kern.omega_walk.NW]
        self.shared.omega_walk = self._w  # its hold lapses before a prediction (Pipeline._advance)
        self._out = work[kern.W_O:kern.W_O + kern.NO]
        self._c = work[kern.W_C:kern.W_C + kern.NC].view(np.int64)
        self._ring = work[kern.W_RING:].reshape(-1, 2)
        if self._walk is not None:
            self._walk._acc = self._f

    def _mount_params(self) -> None:
        """The mounting's numbers for the kernel (after the decoder's mounting changed)."""
        p = self._p
        p[kern.P_ROW_Z:kern.P_ROW_Z + 3] = self.decoder.row_z
        p[kern.P_Q_IB:kern.P_Q_IB + 4] = self.decoder.q_ib

    def summary(self) -> dict[str, object]:
        """``summary()["imu"]``: where the mounting came from, psi, the gravity check, re-alignments."""
        x = self.core.x
        return {"mount_source": self.mount_source,
                "yaw_offset_deg": math.degrees(float(x[IMU_YAW_OFFSET])) if self.aligned else None,
                "gravity_angle_deg": self.gravity.angle_deg, "yaw_realigned": self.realigned}

    def apply(self, stamp: int, msg: Imu) -> bool:
        """The gyro rate, then the yaw (or the first alignment); True when either was used."""
        if msg.frame_id != self._frame_seen:  # the same frame as before needs no check again
            self._frame_check(msg.frame_id)
        step = self._step
        if step is None or not self.aligned:
            return self._apply_generic(stamp, msg)
        # the common case (a usable gyro rate and orientation, psi aligned, the EKF core), checked as
        # ImuDecoder.gyro_z / base_yaw check it: one kernel call that also books the message in the shared slots
        # (counters.py: its diagnostics, covariance replacements, health); inline here, so what is common costs
        # no further Python calls
        w = msg.angular_velocity
        q = msg.orientation
        cov = msg.orientation_covariance
        if len(w) != 3 or len(q) != 4 or len(cov) != 9 or cov[0] == -1.0:
            return self._apply_generic(stamp, msg)
        # as floats: a hand-built message's ints would make numba compile another specialisation in the middle of
        # a run, or refuse one too large for int64 (TypeError/OverflowError: "malformed")
        wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
        qx, qy, qz, qw = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        if not _isfinite(wx + wy + wz + qx + qy + qz + qw):  # NaN and inf propagate (an overflow: generic too)
            return self._apply_generic(stamp, msg)
        norm = _sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if norm < 1e-6 or abs(norm - 1.0) > self._norm_tolerance:
            return self._apply_generic(stamp, msg)
        rate_cov = msg.angular_velocity_covariance
        if rate_cov != self._rate_cov:  # drivers repeat the same covariance: converted once (< 0: none usable)
            var = self.decoder.rate_variance(rate_cov)
            self._rate_cov, self._rate_var = rate_cov, -1.0 if var is None else var
        cov8 = cov[8]  # the kernel's covariance policy takes it as it is (a float)
        if cov8.__class__ is not float:
            cov8 = self._float_covariance(stamp, cov8)
        shared = self.shared
        rest = shared.rest_ns  # Shared.at_rest, inline (the kernel uses it only with the bias walk)
        at_rest = rest is not None and 0 <= stamp - rest <= REST_FRESH_NS
        core = self.core
        dt = self._advance_dt(stamp)  # > 0: the kernel predicts by it
        try:
            code = step(core.x, core.P, core.q, self._work, dt, wx, wy, wz, self._rate_var, qx, qy, qz, qw, cov8,
                        stamp, at_rest, self._slots)
        except (TypeError, OverflowError):  # numba refused an argument (a stamp beyond int64) before running
            if dt > 0.0 and step is not kern.imu_apply:
                core.predict(dt)  # the prediction the pipeline handed over, as _advance would have made it
            raise
        if code & _BOOKINGS:
            return self._book(stamp, msg, code)
        gyro = shared.gyro
        gyro.stamp_ns = stamp
        gyro.rate = self._out.item(O_RATE)
        return True

    def _float_covariance(self, stamp: int, cov8: object) -> float:
        """A hand-built orientation covariance's yaw entry as a float; one that is not a number ("malformed"):
        predicted first, as before."""
        try:
            _isfinite(cov8)  # type: ignore[arg-type]
        except (TypeError, OverflowError):
            self._advance(stamp)
            raise
        return float(cov8)  # type: ignore[arg-type]

    def _book(self, stamp: int, msg: Imu, code: int) -> bool:
        """What :func:`imu_kernel.imu_apply` left to the unit (its code's bits): the place of a first covariance
        replacement in the summary, of a first gated yaw's diagnostic, a sensor's first health report and a
        changed state's diagnostic (in the order :meth:`_apply_generic` books them), the gravity check; or
        (BOOK) the whole booking, step by step as :meth:`_apply_generic` books it (the kernel already wrote the
        diagnostics and the covariance counts)."""
        if code & FIRST_REPLACED_GYRO:
            self.counters.replaced_first("imu_gyro")
        if code & FIRST_REPLACED_ORIENTATION:
            self.counters.replaced_first("imu_orientation")
        rate, nis, ok, bias, yaw = self._out[:kern.O_Y].tolist()
        if not code & BOOK:  # booked by the kernel but for the steps its bits name
            health = self._health
            fused = code & OUTCOME == FUSED
            if fused and code & HEALTH_YAW:
                health.report("imu_yaw", stamp, True)
            if code & HEALTH_GYRO:
                health.report("gyro", stamp, True)
            if code & GYRO_STATE_CHANGED:
                health.state_changed("gyro")
            if code & FIRST_GATED_YAW:
                self.counters.gated_first("imu_yaw")
            if not fused and code & HEALTH_YAW:
                health.report("imu_yaw", stamp, False)
            if code & YAW_STATE_CHANGED:
                health.state_changed("imu_yaw")
            gyro = self.shared.gyro
            gyro.stamp_ns = stamp
            gyro.rate = rate
            if code & GRAVITY:
                self._gravity(msg, rate - bias)
            return True
        rate_var, yaw_var = self._out[kern.O_RATE_VAR:kern.O_YAW_VAR + 1].tolist()
        nis_yaw = self._out.item(kern.O_NIS_YAW)
        fused = code & OUTCOME == FUSED
        judge_first = self._p[kern.P_JUDGE_FIRST] != 0.0  # as the kernel judged (the gravity check was done)
        if judge_first:
            self._decided(stamp, code, nis_yaw)
        self._gyro_result(stamp, rate, nis, ok != 0.0, rate_var, code & REST_ENDED)
        if not judge_first:
            self._gravity(msg, rate - bias)
            self._decided(stamp, code, nis_yaw)
        if not fused:
            self._held_back(stamp, yaw, yaw_var, code)
        return fused or ok != 0.0

    def _apply_generic(self, stamp: int, msg: Imu) -> bool:
        """:meth:`apply` through the core's generic updates: the first alignment, a gyro rate or an orientation
        that is missing or rejected, another core than the EKF."""
        rate, rate_var, reason = self.decoder.gyro_z(msg)
        if reason:
            self.counters.reject("imu_gyro", reason)
        cov = msg.orientation_covariance
        yaw, yaw_var, yaw_reason = 0.0, None, "absent"
        if len(cov) > 0 and cov[0] != -1.0:
            yaw, yaw_var, yaw_reason = self.decoder.base_yaw(msg)
            if yaw_reason:
                self.counters.reject("imu_orientation", yaw_reason)
        if reason and yaw_reason:
            return False
        self._advance(stamp)
        if reason:
            return self._yaw(stamp, yaw, yaw_var, yaw_reason, False)
        if rate_var is None or not self._use_message_covariance:
            rate_var = self._variance(rate_var, "imu_gyro", self._gyro_var)
        if self._omega:
            self._omega_evidence(stamp, rate, rate_var)
        if not yaw_reason and self.aligned and self.gravity.done:
            # the yaw judged on the predicted state; if fused, gyro then yaw in one core call
            if yaw_var is None or not self._use_message_covariance:
                yaw_var = self._variance(yaw_var, "imu_orientation", self._yaw_var)
            code, fused_var = self._arbitrate(stamp, yaw, yaw_var)
            if code & OUTCOME == FUSED:
                zR = self._zR
                zR[0] = rate
                zR[1] = yaw
                zR[2] = rate_var
                zR[3] = fused_var
                nis, ok, _, _, _ = self.core.update_gyro_and_yaw(self._z2, self._H_gyro, self._H_yaw, self._R2,
                                                                 self._gates)
                self._gyro_result(stamp, rate, nis, ok, rate_var)
                return True
            self._z1[0] = rate
            self._R1[0, 0] = rate_var
            nis, ok, _ = self.core.update_linear(self._z1, self._H_gyro, self._R1, self._gate_gyro)
            used = self._gyro_result(stamp, rate, nis, ok, rate_var)
            self._held_back(stamp, yaw, yaw_var, code)
            return used
        self._z1[0] = rate
        self._R1[0, 0] = rate_var
        nis, ok, _ = self.core.update_linear(self._z1, self._H_gyro, self._R1, self._gate_gyro)
        used = self._gyro_result(stamp, rate, nis, ok, rate_var)
        self._gravity(msg, rate - float(self.core.x[GYRO_BIAS]))
        return self._yaw(stamp, yaw, yaw_var, yaw_reason, used)

    def _omega_evidence(self, stamp: int, rate: float, var: float) -> None:
        """``imu_kernel.omega_evidence`` (plain) on the core's x, P and q, the diagnostic with it."""
        core = self.core
        take_hold(self._w, self._slots, stamp)  # the hold the tracks asked for (Arbitration rule 10)
        flags = kern.omega_evidence(core.x, core.P, core.q, self._w, self._c, stamp, rate, var)
        if flags & DENSITY_CHANGED:
            self._slots[S_OMEGA_WALK] = math.sqrt(core.q[OMEGA])

    def restart(self) -> None:
        """A restarted clock: the latest gyro reading, the slope window and the correlation clock are of the
        old time base."""
        self.shared.gyro.stamp_ns = None
        self._c[kern.C_HAS_OMEGA_LAST] = 0
        omega_walk_restart(self._w)
        kern.slope_clear(self._f, self._c)
        self._c[kern.C_HAS_LAST_FUSED] = 0
        self._c[kern.C_HAS_GATED] = 0
        if self._walk is not None:
            self._walk.restart()

    def tf_static(self, msg: Message) -> None:
        """/tf_static: remember base_link -> child rotations, the mounting of an IMU in that child frame."""
        if not isinstance(msg, TFMessage):
            self.counters.reject(ROLE_TF_STATIC, "wrong_type")
            return
        for tf in msg.transforms:
            q = tf.rotation
            n = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else 0.0
            if abs(n - 1.0) > self.shared.settings.quaternion_norm_tolerance:
                self.counters.reject(ROLE_TF_STATIC, "non_unit_quaternion")
                continue
            if tf.frame_id.lstrip("/") == "base_link":
                self._tf_mounts[tf.child_frame_id.lstrip("/")] = tuple(c / n for c in q)  # type: ignore[assignment]
                self._frame_seen = None  # a new mounting: check the messages' frame again

    def _frame_check(self, frame_id: str) -> None:
        """Messages in another frame: take its /tf_static mounting (unless the vehicle declares one), or warn."""
        frame = frame_id.lstrip("/")
        if frame == self._frame or not frame:
            self._frame_seen = frame_id
            return
        if self.mount_source != "vehicle" and frame in self._tf_mounts:
            self.decoder.set_mount(self._tf_mounts[frame])
            self._rate_cov = None  # the rate's variance depends on the mounting
            self._mount_params()
            self.mount_source = "tf_static"
            self._frame = frame
            return
        if frame != "base_link":
            self.shared.warn(f"frame:{frame}", f"imu: messages in frame '{frame}' but no mounting for it (vehicle "
                             f"[imu] or /tf_static base_link -> {frame}): using the '{self._frame}' mounting")
        self._frame_seen = frame_id  # warned once: the next messages in this frame skip the check

    def _variance(self, var: float | None, sensor: str, configured: float) -> float:
        """The message's variance, or ``configured`` when absent (counted) or not to be used (the caller
        skips this call in the common case of a usable message variance)."""
        if var is None or not self._use_message_covariance:
            if var is None:
                self.counters.replaced(sensor)
            var = configured
        return var

    def _gravity(self, msg: Imu, omega: float) -> None:
        """Until done, the gravity check with a quiet reading (``omega``: the rate less the gyro's bias)."""
        gravity = self.gravity
        if gravity.done or abs(omega) > GravityCheck.QUIET_RADPS:  # not quiet: the check would skip it
            return
        accel = self.decoder.accel_base(msg)
        if accel is not None:
            text = gravity.add(accel, omega)
            if text:
                self.shared.warn("gravity", text)
            if gravity.done:  # from now on the kernel judges the yaw on the predicted state, before the gyro's update
                self._p[kern.P_JUDGE_FIRST] = 1.0

    def _gyro_result(self, stamp: int, rate: float, nis: float, ok: bool, var: float,
                     rest_ended: int = -1) -> bool:
        """After the gyro update: the gate's count, health, the latest accepted rate (for the other units), and
        the bias walk measured at the rests (the density of b_g in use). ``rest_ended``: whether the kernel's
        step ended a rest (it accumulated the reading), or -1 when the walk still has to take the reading."""
        self._health.report("gyro", stamp, ok)
        walk = self._walk
        if walk is not None and ok:
            if rest_ended < 0:
                changed = walk.add(stamp * 1e-9, rate, var, self.shared.at_rest(stamp))
            else:
                changed = rest_ended > 0 and walk.end_rest()
            if changed:
                self.core.q[GYRO_BIAS] = walk.density2()
                self.shared.diagnostics["gyro/bias_walk_radps_rthz"] = math.sqrt(walk.density2())
        if self.counters.result("gyro", nis, ok):
            gyro = self.shared.gyro
            gyro.stamp_ns = stamp
            gyro.rate = rate
        return ok

    def _yaw(self, stamp: int, yaw: float, yaw_var: float | None, reason: str, used: bool) -> bool:
        """The yaw alone (after the gyro alone, or without one): aligned first, then arbitrated."""
        if reason:
            return used
        var = self._variance(yaw_var, "imu_orientation", self._yaw_var)
        if not self.aligned:
            self._align_yaw(yaw, var)
            return True
        code, fused_var = self._arbitrate(stamp, yaw, var)
        if code & OUTCOME != FUSED:
            self._held_back(stamp, yaw, var, code)
            return used
        self._z1[0] = yaw
        self._R1[0, 0] = fused_var
        self.core.update_linear(self._z1, self._H_yaw, self._R1, 0.0, True)
        return True

    def _arbitrate(self, stamp: int, yaw: float, raw_var: float) -> tuple[int, float]:
        """(code, the variance to fuse with): rules a-d of the module docstring on the current state
        (:func:`imu_kernel.arbitrate`), booked by :meth:`_judged`."""
        core = self.core
        out = self._out
        code, var = kern.arbitrate(core.x, core.P, yaw, raw_var, stamp, stamp * 1e-9, self._ring, self._f,
                                            self._c, self._p, out)
        y, nis, slope_deg, limit_deg, consistent = out[kern.O_Y:kern.O_CONSISTENT + 1].tolist()
        self._judged(stamp, code, y, nis, slope_deg, limit_deg, consistent)
        return code, var

    def _judged(self, stamp: int, code: int, y: float, nis: float, slope_deg: float, limit_deg: float,
                consistent: float) -> None:
        """An arbitration's diagnostics (slotted: counters.SLOT_DIAGNOSTICS), then :meth:`_decided`."""
        self._slots[S_INNOVATION_IMU_YAW:S_NIS_IMU_YAW + 1] = (y, slope_deg, limit_deg, consistent, nis)
        self._decided(stamp, code, nis)

    def _decided(self, stamp: int, code: int, nis: float) -> None:
        """An arbitration's outcome: a fused one booked (counts, health), :meth:`_held_back` books the others; a
        full slope window's ring grown."""
        if code & RING_FULL:
            self._grow_ring()
        if code & OUTCOME == FUSED:
            self.counters.result("imu_yaw", nis, True)
            self._health.report("imu_yaw", stamp, True)

    def _grow_ring(self) -> None:
        """Twice the slope window's capacity (a faster IMU than it held so far), its samples oldest first."""
        ring, c, work = self._ring, self._c, self._work
        cap = ring.shape[0]
        order = (int(c[kern.C_HEAD]) + np.arange(int(c[kern.C_COUNT]))) % cap
        grown = np.zeros(kern.W_RING + 4 * cap)
        grown[:kern.W_C] = work[:kern.W_C]
        grown[kern.W_C:kern.W_RING].view(np.int64)[:] = c  # the int state copied as ints (bits, not floats)
        self._views(grown)
        self._ring[:order.size] = ring[order]
        self._c[kern.C_HEAD] = 0

    def _held_back(self, stamp: int, yaw: float, raw_var: float, code: int) -> None:
        """A yaw not fused (rule d): counted as gated; psi re-anchored after a long consistent level offset
        (:func:`imu_kernel.arbitrate` said so: consistent with the gyro but off in level for so long that the
        IMU's world frame, not a disturbance, has moved, or the first alignment was disturbed; the pose keeps
        the gyro's yaw)."""
        self.counters.gate("imu_yaw")
        self._health.report("imu_yaw", stamp, False)
        if code & REALIGN:
            self._align_yaw(yaw, raw_var)
            self.realigned += 1

    def _align_yaw(self, yaw: float, var: float) -> None:
        """Relative mode: psi = z - yaw at the first valid orientation, with its exact covariance.

        psi's variance is R + P_yaw and its cross-covariance -P[yaw, :], so later IMU yaws refine both.
        """
        x, P = self.core.x, self.core.P
        psi = IMU_YAW_OFFSET
        x[psi] = wrap_angle(yaw - float(x[YAW]))
        row = -P[YAW, :].copy()
        row[psi] = var + P[YAW, YAW]
        P[psi, :] = row
        P[:, psi] = row
        self.core.changed()
        self.aligned = True
