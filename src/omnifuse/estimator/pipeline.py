"""The one pipeline shared by replay and live: measurements in (any order), estimates out.

    pipeline = Pipeline(vehicle, config)          # config: omnifuse.config.Config (None = defaults)
    for role, msg in source:                      # role: omnifuse.messages.ROLE_*
        for estimate in pipeline.push(role, msg):
            sink(estimate)
    for estimate in pipeline.finish():            # drains the reordering window
        sink(estimate)
    pipeline.summary()                            # JSON-able counts: received, applied, rejected, gated, ...

    Pipeline(vehicle, config, record=True) ... pipeline.smoothed()   # RTS-smoothed estimates (offline replay)

Inside: a :class:`~omnifuse.estimator.ordering.ReorderQueue` puts measurements in stamp order; each one is
checked and converted (:mod:`omnifuse.estimator.inputs`), the filter (:mod:`omnifuse.estimator.ekf`, or the UKF)
is predicted to its stamp and updated through its measurement model (:mod:`omnifuse.estimator.models`), with
Mahalanobis gating per sensor. Estimates come after every velocity measurement (joint_states, or wheel_odom for
a robot without tracks) and, while that source is silent, at least every ``max_estimate_gap_s`` of the other
sensors' time; or, with ``estimate_rate_hz`` > 0, on a fixed grid of measurement time. Diagnostics names:
docs/estimator.md.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.ekf import NUMPY_KERNELS, EkfCore
from omnifuse.estimator.inputs import GravityCheck, ImuDecoder, JointDecoder, decode_twist
from omnifuse.estimator.models import gyro_jacobian, twist_jacobian, yaw_jacobian
from omnifuse.estimator.ordering import TIME_RESET, ReorderQueue
from omnifuse.estimator.smoother import Recording, rts_smooth
from omnifuse.estimator.state import (
    GYRO_BIAS,
    IMU_YAW_DRIFT,
    IMU_YAW_OFFSET,
    SLIP,
    STATE_NAMES,
    YAW,
    initial_state,
    noise_densities,
)
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.kinematics import constraint_matrix
from omnifuse.messages import (
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_TF_STATIC,
    ROLE_WHEEL_ODOM,
    Imu,
    JointState,
    Message,
    Odometry,
    TFMessage,
)
from omnifuse.vehicle import Vehicle

if TYPE_CHECKING:  # omnifuse.config imports estimator.settings, so import it lazily here
    from omnifuse.config import Config

MEASUREMENT_ROLES = (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM)
_EXPECTED = {ROLE_JOINT_STATES: JointState, ROLE_IMU: Imu, ROLE_WHEEL_ODOM: Odometry}
_GYRO_FRESH_NS = 100_000_000  # a gyro reading older than this is not used to judge the tracks' slip


@dataclass(slots=True)
class Estimate:
    """The estimated state at ``stamp_ns``: pose of base_link in odom, body twist, both covariances.

    ``pose_covariance`` is 3x3 over (x, y, yaw); ``twist_covariance`` 3x3 over (v_x, v_y, omega).
    ``diagnostics`` holds named scalars (innovations, slip indicators, gating events) for plots.
    """

    stamp_ns: int
    x: float
    y: float
    yaw: float
    twist: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    diagnostics: dict[str, float] = field(default_factory=dict)

    def to_odometry(self, frame_id: str = "odom", child_frame_id: str = "base_link") -> Odometry:
        """The estimate as nav_msgs/Odometry (/omnifuse/odom), 6x6 covariances over (x, y, z, roll, pitch, yaw)."""
        pose6 = np.zeros((6, 6))
        idx = [0, 1, 5]
        pose6[np.ix_(idx, idx)] = self.pose_covariance
        twist6 = np.zeros((6, 6))
        twist6[np.ix_(idx, idx)] = self.twist_covariance
        return Odometry(
            stamp_ns=self.stamp_ns, frame_id=frame_id, child_frame_id=child_frame_id,
            position=(self.x, self.y, 0.0), orientation=quat_from_rpy(0.0, 0.0, self.yaw),
            pose_covariance=tuple(pose6.ravel().tolist()),
            linear=(float(self.twist[0]), float(self.twist[1]), 0.0), angular=(0.0, 0.0, float(self.twist[2])),
            twist_covariance=tuple(twist6.ravel().tolist()),
        )


def _gate(mahalanobis: float) -> float:
    """NIS threshold of a Mahalanobis gate (0 = off)."""
    return mahalanobis * mahalanobis


class Pipeline:
    """Orders measurements by stamp, checks them and feeds the filter; see the module docstring."""

    def __init__(self, vehicle: Vehicle, config: Config | None = None, *, record: bool = False) -> None:
        from omnifuse.config import Config

        self.vehicle = vehicle
        self.config = config or Config()
        fs = self.config.filter
        self.settings = fs
        self.record = record
        x0, P0 = initial_state(fs)
        q = noise_densities(fs)
        if fs.kind == "ukf":
            from omnifuse.estimator.ukf import UkfCore

            self.core: Any = UkfCore(x0, P0, q, fs.max_predict_step_s, (fs.rotation_slip_min, fs.rotation_slip_max))
        elif fs.kind == "filterpy-ekf":
            from omnifuse.estimator.reference import FilterpyEkfCore

            self.core = FilterpyEkfCore(x0, P0, q, fs.max_predict_step_s,
                                        (fs.rotation_slip_min, fs.rotation_slip_max))
        else:
            self.core = EkfCore(x0, P0, q, fs.max_predict_step_s, (fs.rotation_slip_min, fs.rotation_slip_max),
                                backend=fs.backend)
        # tracks: the kinematic model (paper Eqs. 1-2 + CONTRACT constraint), its least squares and residual
        self.A: np.ndarray | None = None
        if vehicle.tracks:
            self.A = np.ascontiguousarray(constraint_matrix(vehicle))
            pinv = np.linalg.pinv(self.A)
            n_tracks = len(vehicle.tracks)
            # one product gives the least-squares residual (rows 0..N-1) and the tracks' yaw rate (row N)
            self._residual_and_omega = np.vstack([np.eye(n_tracks) - self.A @ pinv, pinv[2]])
            rank = int(np.linalg.matrix_rank(self.A))
            self._residual_dof = n_tracks - rank
            # a layout whose tracks cannot see rotation (e.g. one two-track module, paper Fig. 6): no yaw rate
            # from the tracks, so no zero-rotation update and no rotation term in their noise
            self._tracks_see_rotation = rank == 3
            self._eye_tracks = np.eye(n_tracks)
            # the part of the rotation column A[:, 2] that translation cannot explain: inflating the noise along it
            # takes rotation information out of the tracks without weakening what they say about (v_x, v_y)
            translation = self.A[:, :2]
            a = self.A[:, 2]
            a_perp = a - translation @ np.linalg.lstsq(translation, a, rcond=None)[0]
            self._rotation_outer = np.outer(a_perp, a_perp)
            self.joints = JointDecoder(vehicle)
            self._innovation_names = [f"innovation/{name}" for name in vehicle.track_names]
        self.primary_role = ROLE_WHEEL_ODOM if vehicle.is_twist_source else ROLE_JOINT_STATES
        # IMU mounting: the description's [imu], else /tf_static, else identity
        if vehicle.imu is not None:
            q_bi = quat_from_rpy(*(math.radians(a) for a in vehicle.imu.rotation_rpy_deg))
            self._mount_source = "vehicle"
            self._imu_frame = vehicle.imu.frame_id
        else:
            q_bi = (0.0, 0.0, 0.0, 1.0)
            self._mount_source = "identity"
            self._imu_frame = "base_link"
        self.imu = ImuDecoder(q_bi, fs.quaternion_norm_tolerance)
        self._tf_mounts: dict[str, tuple[float, float, float, float]] = {}
        self._gravity = GravityCheck(fs.gravity_warning_deg)
        self._yaw_aligned = False
        self._yaw_gated_since: int | None = None
        self._yaw_realigned = 0
        self._realign_ns = round(fs.imu_yaw_realign_s * 1e9)
        self._H_gyro = gyro_jacobian()
        self._H_yaw = yaw_jacobian()
        self._H_twist = twist_jacobian()
        self._R1 = np.zeros((1, 1))
        self._R3 = np.zeros((3, 3))
        self._zero3 = np.zeros(3)
        self._zero_velocity_updates = 0
        self._zero_rotation_updates = 0
        self._H_omega = self._H_twist[2:3].copy()
        self._z1 = np.zeros(1)
        self._gates = {ROLE_JOINT_STATES: _gate(fs.tracks_gate_mahalanobis), "gyro": _gate(fs.gyro_gate_mahalanobis),
                       "imu_yaw": _gate(fs.imu_yaw_gate_mahalanobis),
                       ROLE_WHEEL_ODOM: _gate(fs.wheel_odom_gate_mahalanobis),
                       "zero_velocity": _gate(fs.zero_velocity_gate_mahalanobis),
                       "zero_rotation": _gate(fs.zero_rotation_gate_mahalanobis)}
        self.queue = ReorderQueue(round(fs.reorder_window_s * 1e9), round(fs.time_jump_s * 1e9), MEASUREMENT_ROLES)
        self._period_ns = round(1e9 / fs.estimate_rate_hz) if fs.estimate_rate_hz > 0 else 0
        self._max_gap_ns = round(fs.max_estimate_gap_s * 1e9)
        self._last_emit_ns = -(2**62)
        self._t: int | None = None
        self._next_emit: int | None = None
        self._last_gyro: tuple[int, float] | None = None
        self._diag: dict[str, float] = dict.fromkeys(
            [*(getattr(self, "_innovation_names", [])), "nis/tracks", "nis/gyro", "nis/imu_yaw", "nis/wheel_odom",
             "nis/zero_velocity", "nis/zero_rotation", "innovation/imu_yaw", "slip/track_residual_mps",
             "slip/gyro_disagreement_radps", "zero_velocity"], 0.0)
        self._diag["slip/track_noise_scale"] = 1.0
        self._received: dict[str, int] = {}
        self._applied: dict[str, int] = {}
        self._rejected: dict[str, dict[str, int]] = {}
        self._gated = {"tracks": 0, "gyro": 0, "imu_yaw": 0, "wheel_odom": 0, "zero_velocity": 0,
                       "zero_rotation": 0}
        self._covariance_replaced: dict[str, int] = {}
        self._ignored = 0
        self._forward_jumps = 0
        self._estimates = 0
        self._warned: set[str] = set()
        self.warnings: list[str] = []
        self._recording = Recording(len(self.core.x)) if record else None
        self._emitted: list[tuple[int, Estimate]] = []

    # --- public API ------------------------------------------------------------------------------------

    def push(self, role: str, msg: Message) -> list[Estimate]:
        """Add one measurement (any order within the reordering window); returns the estimates it completes."""
        self._received[role] = self._received.get(role, 0) + 1
        if role == ROLE_TF_STATIC:
            self._tf_static(msg)
            return []
        expected = _EXPECTED.get(role)
        if expected is None:
            self._ignored += 1
            return []
        if not isinstance(msg, expected):
            self._reject(role, "wrong_type")
            return []
        stamp = msg.stamp_ns
        if not isinstance(stamp, int) or stamp < 0:
            self._reject(role, "bad_stamp")
            return []
        released = self.queue.push(stamp, role, msg)
        if not released:
            return []
        out: list[Estimate] = []
        for stamp_ns, r, m in released:
            self._apply(stamp_ns, r, m, out)
        return out

    def finish(self) -> list[Estimate]:
        """Apply everything still held in the reordering window; the last estimate is at the last stamp."""
        out: list[Estimate] = []
        for stamp_ns, r, m in self.queue.drain():
            self._apply(stamp_ns, r, m, out)
        if self._t is not None and self._period_ns and self._next_emit is not None and self._next_emit <= self._t:
            self._emit(self._t, out)
            self._next_emit = self._t + self._period_ns
        return out

    def smoothed(self) -> list[Estimate]:
        """RTS-smoothed estimates at the stamps of every estimate emitted so far (needs ``record=True``)."""
        if not self.record:
            raise OmnifuseError("smoothing needs the pipeline built with record=True")
        rec = self._recording
        if rec is None or self._t is None:
            return []
        n = len(rec) + 1  # the recorded steps, and the current one
        current_x, current_P = self.core.x.copy(), self.core.P.copy()
        stamps = [*rec.stamps, self._t]
        kernel = getattr(self.core, "k", NUMPY_KERNELS).predict
        fs = self.settings
        q = noise_densities(fs)

        def x_post(k: int) -> np.ndarray:
            return rec.x(k) if k < n - 1 else current_x

        def P_post(k: int) -> np.ndarray:
            return rec.P(k) if k < n - 1 else current_P

        def predict(x: np.ndarray, P: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            x_prior, P_prior, F = x.copy(), P.copy(), np.empty_like(P)
            kernel(x_prior, P_prior, (stamps[k + 1] - stamps[k]) * 1e-9, q, fs.max_predict_step_s, F)
            return x_prior, P_prior, F

        xs: list[np.ndarray] = []
        Ps: list[np.ndarray] = []
        bounds = [*rec.segment_starts, n]
        for a, b in itertools.pairwise(bounds):
            if b > a:
                seg_x, seg_P = rts_smooth(lambda k, a=a: x_post(a + k), lambda k, a=a: P_post(a + k), b - a,
                                          lambda x, P, k, a=a: predict(x, P, a + k))
                xs += seg_x
                Ps += seg_P
        out = []
        for index, est in self._emitted:
            x, P = xs[index], Ps[index]
            out.append(Estimate(est.stamp_ns, float(x[0]), float(x[1]), float(x[2]), x[3:6].copy(),
                                P[:3, :3].copy(), P[3:6, 3:6].copy(), {"smoothed": 1.0}))
        return out

    @property
    def state(self) -> np.ndarray:
        """The current state vector (see :mod:`omnifuse.estimator.state`), a copy."""
        return self.core.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.core.P.copy()

    def summary(self) -> dict[str, Any]:
        """JSON-able counts and the final state."""
        x = self.core.x
        return {
            "filter": {"kind": self.core.kind, "backend": self.core.backend},
            "received": dict(self._received),
            "applied": dict(self._applied),
            "rejected": {k: dict(v) for k, v in self._rejected.items()},
            "rejected_total": sum(sum(v.values()) for v in self._rejected.values()),
            "gated": dict(self._gated),
            "zero_velocity_updates": self._zero_velocity_updates,
            "zero_rotation_updates": self._zero_rotation_updates,
            "covariance_replaced": dict(self._covariance_replaced),
            "time": dict(self.queue.counts, forward_jumps=self._forward_jumps),
            "ignored": self._ignored,
            "estimates": self._estimates,
            "imu": {"mount_source": self._mount_source,
                    "yaw_offset_deg": math.degrees(float(x[IMU_YAW_OFFSET])) if self._yaw_aligned else None,
                    "gravity_angle_deg": self._gravity.angle_deg, "yaw_realigned": self._yaw_realigned},
            "state": {n: float(v) for n, v in zip(STATE_NAMES, x, strict=True)},
            "warnings": list(self.warnings),
            "warnings_count": len(self.warnings),
        }

    # --- internals -------------------------------------------------------------------------------------

    def _reject(self, sensor: str, reason: str) -> None:
        by = self._rejected.setdefault(sensor, {})
        by[reason] = by.get(reason, 0) + 1

    def _warn(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.warnings.append(text)

    def _tf_static(self, msg: Message) -> None:
        if not isinstance(msg, TFMessage):
            self._reject(ROLE_TF_STATIC, "wrong_type")
            return
        for tf in msg.transforms:
            q = tf.rotation
            n = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else 0.0
            if abs(n - 1.0) > self.settings.quaternion_norm_tolerance:
                self._reject(ROLE_TF_STATIC, "non_unit_quaternion")
                continue
            if tf.frame_id.lstrip("/") == "base_link":
                self._tf_mounts[tf.child_frame_id.lstrip("/")] = tuple(c / n for c in q)  # type: ignore[assignment]

    def _imu_frame_check(self, frame_id: str) -> None:
        frame = frame_id.lstrip("/")
        if frame == self._imu_frame or not frame:
            return
        if self._mount_source != "vehicle" and frame in self._tf_mounts:
            self.imu.set_mount(self._tf_mounts[frame])
            self._mount_source = "tf_static"
            self._imu_frame = frame
            return
        if frame != "base_link":
            self._warn(f"frame:{frame}", f"imu: messages in frame '{frame}' but no mounting for it (vehicle [imu] or "
                       f"/tf_static base_link -> {frame}): using the '{self._imu_frame}' mounting")

    def _apply(self, stamp: int, role: str, msg: Any, out: list[Estimate]) -> None:
        """Check and convert one measurement; only a usable one moves the filter's time (predict) and updates."""
        if role == TIME_RESET:
            self._last_emit_ns = -(2**62)
            if self._recording is not None and self._t is not None:
                self._recording.append(self._t, self.core.x, self.core.P)
                self._recording.new_segment()
            self._t = None
            self._last_gyro = None
            return
        try:
            if role == ROLE_JOINT_STATES:
                ok = self._tracks(stamp, msg, out)
            elif role == ROLE_IMU:
                ok = self._imu(stamp, msg, out)
            else:
                ok = self._twist(stamp, msg, out)
        except (TypeError, ValueError, IndexError, AttributeError, OverflowError):
            # fields of the wrong kind or size (hand-built messages): checked before any state changes
            self._reject(role, "malformed")
            return
        if ok:
            self._applied[role] = self._applied.get(role, 0) + 1
            if not self._period_ns and (role == self.primary_role or stamp - self._last_emit_ns > self._max_gap_ns):
                self._emit(stamp, out)

    def _advance(self, stamp: int, out: list[Estimate]) -> None:
        """Emit the grid estimates before ``stamp`` and predict the filter to it."""
        if self._t is None:
            self._t = stamp
            if self._next_emit is None or self._period_ns == 0 or self._next_emit < stamp:
                self._next_emit = stamp
            return
        if stamp - self._t > 10 * self.queue.jump_ns:
            self._forward_jumps += 1
            if self._period_ns:
                self._next_emit = stamp
        if self._period_ns:
            while self._next_emit < stamp:  # type: ignore[operator]
                self._predict_to(self._next_emit)  # type: ignore[arg-type]
                self._emit(self._next_emit, out)  # type: ignore[arg-type]
                self._next_emit += self._period_ns  # type: ignore[operator]
        self._predict_to(stamp)

    def _predict_to(self, stamp: int) -> None:
        dt = (stamp - self._t) * 1e-9  # type: ignore[operator]
        if dt <= 0.0:
            return
        if self._recording is not None:
            self._recording.append(self._t, self.core.x, self.core.P)  # type: ignore[arg-type]
        self.core.predict(dt)
        self._t = stamp

    def _emit(self, stamp: int, out: list[Estimate]) -> None:
        x = self.core.x
        P = self.core.P
        diag = self._diag
        diag["slip/rotation_factor"] = float(x[SLIP])
        diag["slip/rotation_factor_sigma"] = math.sqrt(max(P[SLIP, SLIP], 0.0))
        diag["gyro_bias"] = float(x[GYRO_BIAS])
        diag["gyro_bias_sigma"] = math.sqrt(max(P[GYRO_BIAS, GYRO_BIAS], 0.0))
        diag["sigma/yaw_deg"] = math.degrees(math.sqrt(max(P[YAW, YAW], 0.0)))
        diag["imu_yaw_offset_deg"] = math.degrees(float(x[IMU_YAW_OFFSET]))
        diag["imu_yaw_drift_deg_per_min"] = math.degrees(float(x[IMU_YAW_DRIFT])) * 60.0
        est = Estimate(stamp, float(x[0]), float(x[1]), float(x[2]), x[3:6].copy(), P[:3, :3].copy(),
                       P[3:6, 3:6].copy(), dict(diag))
        self._last_emit_ns = stamp
        self._estimates += 1
        if self._recording is not None:
            self._emitted.append((len(self._recording), est))
        out.append(est)

    # --- sensors -----------------------------------------------------------------------------------------

    def _tracks(self, stamp: int, msg: JointState, out: list[Estimate]) -> bool:
        if self.A is None:
            self._reject(ROLE_JOINT_STATES, "no_tracks_in_vehicle")
            return False
        s, reason = self.joints.track_speeds(msg)
        if s is None:
            if reason != "no_rate_yet":
                self._reject(ROLE_JOINT_STATES, reason)
            return False
        self._advance(stamp, out)
        fs = self.settings
        if fs.zero_velocity_threshold_mps > 0.0 and float(np.max(np.abs(s))) < fs.zero_velocity_threshold_mps:
            return self._zero_velocity(stamp)
        x = self.core.x
        var = fs.track_speed_sigma_mps**2
        residual_rms = 0.0
        ro = self._residual_and_omega @ s
        omega_tracks = float(ro[-1]) if self._tracks_see_rotation else 0.0
        if self._residual_dof > 0:
            r = ro[:-1]
            rr = float(r @ r) / self._residual_dof
            residual_rms = math.sqrt(rr)
            var += fs.track_residual_gain * max(0.0, rr - fs.track_speed_sigma_mps**2)
        g = self._last_gyro
        gyro_fresh = g is not None and stamp - g[0] <= _GYRO_FRESH_NS
        if not self._tracks_see_rotation:
            disagreement = 0.0
        elif gyro_fresh:
            disagreement = abs(omega_tracks - (g[1] - x[GYRO_BIAS]))  # type: ignore[index]
        else:
            disagreement = abs(omega_tracks) * abs(1.0 - x[SLIP])
        var += (fs.slip_noise_mps_per_radps * disagreement) ** 2
        R = self._eye_tracks * var
        if fs.track_rotation_sigma_fraction > 0.0 and gyro_fresh:  # without a gyro they are the best we have
            # the commanded rotation's share of the track speeds is only as good as the slip model: add its
            # uncertainty (fraction * omega_cmd)^2 along that one direction
            R = R + (fs.track_rotation_sigma_fraction * omega_tracks) ** 2 * self._rotation_outer
        nis, ok, y = self.core.update_tracks(s, self.A, R, self._gates[ROLE_JOINT_STATES])
        y = y.copy()
        if self._tracks_see_rotation and abs(omega_tracks) < fs.zero_rotation_threshold_radps:
            self._zero_rotation(stamp)
        diag = self._diag
        for name, value in zip(self._innovation_names, y.tolist(), strict=True):
            diag[name] = value
        diag["nis/tracks"] = nis
        diag["zero_velocity"] = 0.0
        diag["slip/track_residual_mps"] = residual_rms
        diag["slip/gyro_disagreement_radps"] = float(disagreement)
        diag["slip/track_noise_scale"] = math.sqrt(var) / fs.track_speed_sigma_mps
        if not ok:
            self._gated["tracks"] += 1
            diag["gated/tracks"] = float(self._gated["tracks"])
        return ok

    def _imu(self, stamp: int, msg: Imu, out: list[Estimate]) -> bool:
        fs = self.settings
        self._imu_frame_check(msg.frame_id)
        rate, rate_var, reason = self.imu.gyro_z(msg)
        if reason:
            self._reject("imu_gyro", reason)
        cov = msg.orientation_covariance
        has_orientation = len(cov) > 0 and cov[0] != -1.0
        yaw, yaw_var, yaw_reason = 0.0, None, "absent"
        if has_orientation:
            yaw, yaw_var, yaw_reason = self.imu.base_yaw(msg)
            if yaw_reason:
                self._reject("imu_orientation", yaw_reason)
        if reason and yaw_reason:
            return False
        self._advance(stamp, out)
        used = False
        if not reason:
            if rate_var is None or not fs.use_message_covariance:
                if rate_var is None:
                    self._covariance_replaced["imu_gyro"] = self._covariance_replaced.get("imu_gyro", 0) + 1
                rate_var = fs.gyro_sigma_radps**2
            self._z1[0] = rate
            self._R1[0, 0] = rate_var
            nis, ok, _ = self.core.update_linear(self._z1, self._H_gyro, self._R1, self._gates["gyro"])
            self._diag["nis/gyro"] = nis
            if ok:
                used = True
                self._last_gyro = (stamp, rate)
            else:
                self._gated["gyro"] += 1
                self._diag["gated/gyro"] = float(self._gated["gyro"])
            if not self._gravity.done:
                accel = self.imu.accel_base(msg)
                if accel is not None:
                    text = self._gravity.add(accel, rate - float(self.core.x[GYRO_BIAS]))
                    if text:
                        self._warn("gravity", text)
        if yaw_reason:
            return used
        if yaw_var is None or not fs.use_message_covariance:
            if yaw_var is None:
                self._covariance_replaced["imu_orientation"] = self._covariance_replaced.get("imu_orientation", 0) + 1
            yaw_var = fs.imu_yaw_sigma_rad**2
        if not self._yaw_aligned:
            self._align_yaw(yaw, yaw_var)
            return True
        self._z1[0] = yaw
        self._R1[0, 0] = yaw_var
        nis, ok, y = self.core.update_linear(self._z1, self._H_yaw, self._R1, self._gates["imu_yaw"], True)
        self._diag["nis/imu_yaw"] = nis
        self._diag["innovation/imu_yaw"] = float(y[0])
        if ok:
            self._yaw_gated_since = None
            return True
        self._gated["imu_yaw"] += 1
        self._diag["gated/imu_yaw"] = float(self._gated["imu_yaw"])
        if self._yaw_gated_since is None:
            self._yaw_gated_since = stamp
        elif self._realign_ns and stamp - self._yaw_gated_since > self._realign_ns:
            # rejected for so long that the IMU's world frame, not a disturbance, has moved (or the first
            # alignment was disturbed): re-anchor psi; the pose keeps the gyro's yaw
            self._align_yaw(yaw, yaw_var)
            self._yaw_realigned += 1
            self._yaw_gated_since = None
        return used

    def _gyro_sees_rotation(self, stamp: int, gate: float, sigma_radps: float) -> bool:
        """True when the latest bias-corrected gyro reading says the body turns (beyond ``gate`` sigmas)."""
        g = self._last_gyro
        if g is None or stamp - g[0] > _GYRO_FRESH_NS or gate <= 0.0:
            return False
        P = self.core.P
        rate = g[1] - float(self.core.x[GYRO_BIAS])
        var = self.settings.gyro_sigma_radps**2 + P[GYRO_BIAS, GYRO_BIAS] + sigma_radps**2
        return rate * rate > gate * var

    def _zero_velocity(self, stamp: int) -> bool:
        """Every track at rest: the body is at rest (v_x = v_y = omega = 0), which pins the gyro bias.

        Gated against the gyro and the state (``zero_velocity_gate_mahalanobis``): a body moved with its tracks
        still (pushed, carried) is not forced to rest.
        """
        fs = self.settings
        if self._gyro_sees_rotation(stamp, self._gates["zero_velocity"], fs.zero_velocity_sigma_radps):
            self._gated["zero_velocity"] += 1
            self._diag["gated/zero_velocity"] = float(self._gated["zero_velocity"])
            return False
        self._R3[0, 0] = self._R3[1, 1] = fs.zero_velocity_sigma_mps**2
        self._R3[2, 2] = fs.zero_velocity_sigma_radps**2
        nis, ok, _ = self.core.update_linear(self._zero3, self._H_twist, self._R3, self._gates["zero_velocity"])
        self._diag["nis/zero_velocity"] = nis
        if ok:
            self._zero_velocity_updates += 1
            self._diag["zero_velocity"] = 1.0
        else:  # the tracks stand still but the body moves (pushed, carried): the gyro and the model win
            self._gated["zero_velocity"] += 1
            self._diag["gated/zero_velocity"] = float(self._gated["zero_velocity"])
        return ok

    def _zero_rotation(self, stamp: int) -> None:
        """The tracks command no rotation: without a rotation command the body does not yaw (omega = 0).

        Gated against the gyro (``zero_rotation_gate_mahalanobis``), so a real rotation it sees (a push) wins.
        """
        fs = self.settings
        if self._gyro_sees_rotation(stamp, self._gates["zero_rotation"], fs.zero_rotation_sigma_radps):
            self._gated["zero_rotation"] += 1
            self._diag["gated/zero_rotation"] = float(self._gated["zero_rotation"])
            return
        self._z1[0] = 0.0
        self._R1[0, 0] = fs.zero_rotation_sigma_radps**2
        nis, ok, _ = self.core.update_linear(self._z1, self._H_omega, self._R1, self._gates["zero_rotation"])
        self._diag["nis/zero_rotation"] = nis
        if ok:
            self._zero_rotation_updates += 1
        else:
            self._gated["zero_rotation"] += 1
            self._diag["gated/zero_rotation"] = float(self._gated["zero_rotation"])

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
        self._yaw_aligned = True

    def _twist(self, stamp: int, msg: Odometry, out: list[Estimate]) -> bool:
        fs = self.settings
        z, variances, reason = decode_twist(msg)
        if z is None:
            self._reject(ROLE_WHEEL_ODOM, reason)
            return False
        self._advance(stamp, out)
        configured = (fs.wheel_odom_linear_sigma_mps**2, fs.wheel_odom_linear_sigma_mps**2,
                      fs.wheel_odom_angular_sigma_radps**2)
        if any(v is None for v in variances):
            self._covariance_replaced[ROLE_WHEEL_ODOM] = self._covariance_replaced.get(ROLE_WHEEL_ODOM, 0) + 1
        R = np.diag([c if v is None or not fs.use_message_covariance else v
                     for v, c in zip(variances, configured, strict=True)])
        nis, ok, _ = self.core.update_linear(z, self._H_twist, R, self._gates[ROLE_WHEEL_ODOM])
        self._diag["nis/wheel_odom"] = nis
        if not ok:
            self._gated["wheel_odom"] += 1
            self._diag["gated/wheel_odom"] = float(self._gated["wheel_odom"])
        return ok
