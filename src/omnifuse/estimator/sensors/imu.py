"""The IMU: its gyro z rate and its absolute (tilt-aware) yaw, through the mounting.

Models (``omnifuse.estimator.models``)::

    gyro:  h = omega + b_g                 [rad/s]   R = the message's variance, or gyro_sigma_radps^2
    yaw:   h = yaw + psi  (innovation wrapped)  [rad]  R = the message's variance, or imu_yaw_sigma_deg^2

The mounting (the IMU frame's orientation in base_link, docs/contract.md frames) comes from the vehicle's
``[imu]`` table, else from /tf_static (base_link -> the messages' frame_id), else identity. psi is set from the
first valid orientation (relative mode, :meth:`ImuUnit._align_yaw`) and re-anchored when the yaw has been gated
for ``imu_yaw_realign_s`` without a break (the IMU's world frame moved, or the first alignment was
disturbed). Gates: ``gyro_gate_mahalanobis``, ``imu_yaw_gate_mahalanobis``. The gyro and the orientation are
checked separately, so a bad quaternion does not cost the gyro reading. At rest the accelerometer must read
gravity along base_link +z (a wrong mounting otherwise gives a warning).

The IMU's policy (noise, gates, alignment) lives here alone: changing how the absolute yaw is arbitrated
against the gyro is a change to this module.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.inputs import GravityCheck, ImuDecoder
from omnifuse.estimator.models import gyro_jacobian, yaw_jacobian
from omnifuse.estimator.sensors.at_rest import AtRestUnit
from omnifuse.estimator.sensors.base import Shared, gate_nis
from omnifuse.estimator.state import GYRO_BIAS, IMU_YAW_OFFSET, YAW
from omnifuse.geometry import quat_from_rpy, wrap_angle
from omnifuse.messages import ROLE_IMU, ROLE_TF_STATIC, Imu, Message, TFMessage
from omnifuse.vehicle import Vehicle


class ImuUnit:
    """sensor_msgs/Imu -> the gyro update and the IMU yaw update (one fused core call when both are usable)."""

    role = ROLE_IMU

    def __init__(self, vehicle: Vehicle, shared: Shared, at_rest: AtRestUnit) -> None:
        fs = shared.settings
        self.shared = shared
        self.core = shared.core
        self.counters = shared.counters
        self.at_rest = at_rest
        if vehicle.imu is not None:
            q_bi = quat_from_rpy(*(math.radians(a) for a in vehicle.imu.rotation_rpy_deg))
            self.mount_source = "vehicle"
            self._frame = vehicle.imu.frame_id
        else:
            q_bi = (0.0, 0.0, 0.0, 1.0)
            self.mount_source = "identity"
            self._frame = "base_link"
        self.decoder = ImuDecoder(q_bi, fs.quaternion_norm_tolerance)
        self._tf_mounts: dict[str, tuple[float, float, float, float]] = {}
        self._frame_seen: str | None = None  # the last frame_id that matched the mounting in use
        self.gravity = GravityCheck(fs.gravity_warning_deg)
        self.aligned = False
        self.realigned = 0
        self._gated_since: int | None = None
        self._realign_ns = round(fs.imu_yaw_realign_s * 1e9)
        self._gate_gyro = gate_nis(fs.gyro_gate_mahalanobis)
        self._gate_yaw = gate_nis(fs.imu_yaw_gate_mahalanobis)
        self._gates = np.array([self._gate_gyro, self._gate_yaw])
        self._gyro_var = fs.gyro_sigma_radps**2  # the configured noise, where a message has none usable
        self._yaw_var = fs.imu_yaw_sigma_rad**2
        self._use_message_covariance = fs.use_message_covariance
        self._hold = shared.hold
        self._advance = shared.advance  # set by the pipeline before the units are built
        self._H_gyro = gyro_jacobian()
        self._H_yaw = yaw_jacobian()
        self._z1 = np.zeros(1)
        self._R1 = np.zeros((1, 1))
        # z (2,) and R (2, 1, 1) of the fused call are views of one buffer: four 1-D writes per message
        self._zR = np.zeros(4)
        self._z2 = self._zR[0:2]
        self._R2 = self._zR[2:4].reshape(2, 1, 1)
        for name in ("nis/gyro", "nis/imu_yaw", "innovation/imu_yaw"):
            shared.diagnostics[name] = 0.0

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
        if self._hold.held:
            self.at_rest.gyro_reading(stamp, None if reason else rate)
        self._advance(stamp)
        if reason:
            return self._yaw(stamp, yaw, yaw_var, yaw_reason, False)
        if rate_var is None or not self._use_message_covariance:
            rate_var = self._variance(rate_var, "imu_gyro", self._gyro_var)
        if not yaw_reason and self.aligned and self.gravity.done:
            # the common case: gyro then yaw in one core call (the same two updates, in the same order)
            if yaw_var is None or not self._use_message_covariance:
                yaw_var = self._variance(yaw_var, "imu_orientation", self._yaw_var)
            zR = self._zR
            zR[0] = rate
            zR[1] = yaw
            zR[2] = rate_var
            zR[3] = yaw_var
            nis, ok, nis_yaw, ok_yaw, y_yaw = self.core.update_gyro_and_yaw(self._z2, self._H_gyro, self._H_yaw,
                                                                            self._R2, self._gates)
            self._gyro_result(stamp, rate, nis, ok)
            return self._yaw_result(stamp, yaw, yaw_var, nis_yaw, ok_yaw, y_yaw, ok)
        self._z1[0] = rate
        self._R1[0, 0] = rate_var
        nis, ok, _ = self.core.update_linear(self._z1, self._H_gyro, self._R1, self._gate_gyro)
        used = self._gyro_result(stamp, rate, nis, ok)
        if not self.gravity.done:
            accel = self.decoder.accel_base(msg)
            if accel is not None:
                text = self.gravity.add(accel, rate - float(self.core.x[GYRO_BIAS]))
                if text:
                    self.shared.warn("gravity", text)
        return self._yaw(stamp, yaw, yaw_var, yaw_reason, used)

    def restart(self) -> None:
        """A restarted clock: the latest gyro reading is of the old time base."""
        self.shared.gyro.stamp_ns = None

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

    def _frame_check(self, frame_id: str) -> None:
        """Messages in another frame: take its /tf_static mounting (unless the vehicle declares one), or warn."""
        frame = frame_id.lstrip("/")
        if frame == self._frame or not frame:
            self._frame_seen = frame_id
            return
        if self.mount_source != "vehicle" and frame in self._tf_mounts:
            self.decoder.set_mount(self._tf_mounts[frame])
            self.mount_source = "tf_static"
            self._frame = frame
            return
        if frame != "base_link":
            self.shared.warn(f"frame:{frame}", f"imu: messages in frame '{frame}' but no mounting for it (vehicle "
                             f"[imu] or /tf_static base_link -> {frame}): using the '{self._frame}' mounting")

    def _variance(self, var: float | None, sensor: str, configured: float) -> float:
        """The message's variance, or ``configured`` when absent (counted) or not to be used (the caller
        skips this call in the common case of a usable message variance)."""
        if var is None or not self._use_message_covariance:
            if var is None:
                self.counters.replaced(sensor)
            var = configured
        return var

    def _gyro_result(self, stamp: int, rate: float, nis: float, ok: bool) -> bool:
        """After the gyro update: the gate's count, and the latest accepted rate (for the tracks, the hold)."""
        if self.counters.result("gyro", nis, ok):
            gyro = self.shared.gyro
            gyro.stamp_ns = stamp
            gyro.rate = rate
        return ok

    def _yaw(self, stamp: int, yaw: float, yaw_var: float | None, reason: str, used: bool) -> bool:
        """The yaw alone (after the gyro alone, or without one): aligned first, then updated."""
        if reason:
            return used
        var = self._variance(yaw_var, "imu_orientation", self._yaw_var)
        if not self.aligned:
            self._align_yaw(yaw, var)
            return True
        self._z1[0] = yaw
        self._R1[0, 0] = var
        nis, ok, y = self.core.update_linear(self._z1, self._H_yaw, self._R1, self._gate_yaw, True)
        return self._yaw_result(stamp, yaw, var, nis, ok, float(y[0]), used)

    def _yaw_result(self, stamp: int, yaw: float, yaw_var: float, nis: float, ok: bool, innovation: float,
                    used: bool) -> bool:
        """After the yaw update: the gate's count, and re-anchoring psi after a long rejection."""
        self.shared.diagnostics["innovation/imu_yaw"] = innovation
        if self.counters.result("imu_yaw", nis, ok):
            self._gated_since = None
            return True
        if self._gated_since is None:
            self._gated_since = stamp
        elif self._realign_ns and stamp - self._gated_since > self._realign_ns:
            # rejected for so long that the IMU's world frame, not a disturbance, has moved (or the first
            # alignment was disturbed): re-anchor psi; the pose keeps the gyro's yaw
            self._align_yaw(yaw, yaw_var)
            self.realigned += 1
            self._gated_since = None
        return used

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
