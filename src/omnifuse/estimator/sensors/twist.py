"""A body-twist source: nav_msgs/Odometry's twist (v_x, v_y, omega) in base_link, e.g. a skid-steer or
differential robot's wheel odometry (the vehicle description without tracks, docs/contract.md).

Model: the tracks' model (``models.tracks_model``) with A = I3, i.e. h = (v_x, v_y, omega / k). A skid-steer
reports a yaw rate computed with its nominal track width; the body turns slower (the wheels skid), so its
reported rotation is the body's over k, the rotation slip factor (its effective track width over the nominal
one). With a gyro the filter learns k from the disagreement instead of pushing it into the gyro bias (on the
Jackal log the wheels report 7.4x the gyro's yaw rate: a plain h = omega drove b_g to -0.30 rad/s).

Noise: diagonal, each component's variance from the message's twist covariance where usable, else
``wheel_odom_linear_sigma_mps`` / ``wheel_odom_angular_sigma_radps`` (always those with
``use_message_covariance = false``). Evidence, not fixed trust: with a fresh gyro reading the yaw rate's
variance grows with the disagreement, R[2, 2] += (``twist_disagreement_gain`` |omega_twist - (gyro - b_g) / k|)^2,
so a twist source's rotation never overrides a healthy gyro. Gate: ``wheel_odom_gate_mahalanobis``. Health:
"disturbed" while that inflation exceeds ``health_noise_factor`` times the yaw rate's sigma, or gated.
"""

from __future__ import annotations

import numpy as np

from omnifuse.estimator.inputs import decode_twist
from omnifuse.estimator.sensors.base import Shared, gate_nis
from omnifuse.estimator.state import GYRO_BIAS, SLIP
from omnifuse.messages import ROLE_WHEEL_ODOM, Odometry


class TwistUnit:
    """nav_msgs/Odometry (a twist source) -> the body-twist update through the tracks' model with A = I3."""

    role = ROLE_WHEEL_ODOM

    def __init__(self, shared: Shared) -> None:
        fs = shared.settings
        self.shared = shared
        self._A = np.eye(3)
        self._advance = shared.advance  # set by the pipeline before the units are built
        self._gate = gate_nis(fs.wheel_odom_gate_mahalanobis)
        self._configured = (fs.wheel_odom_linear_sigma_mps**2, fs.wheel_odom_linear_sigma_mps**2,
                            fs.wheel_odom_angular_sigma_radps**2)
        self._gain = fs.twist_disagreement_gain
        self._factor2 = fs.health_noise_factor**2
        shared.diagnostics["nis/wheel_odom"] = 0.0
        shared.diagnostics["slip/twist_gyro_disagreement_radps"] = 0.0

    def apply(self, stamp: int, msg: Odometry) -> bool:
        """The twist update, with the message's variances where usable, widened by the gyro's disagreement."""
        shared = self.shared
        counters = shared.counters
        z, variances, reason = decode_twist(msg)
        if z is None:
            counters.reject(ROLE_WHEEL_ODOM, reason)
            return False
        if shared.omega_prior2 is not None:
            shared.omega_prior(stamp)
        self._advance(stamp)
        if any(v is None for v in variances):
            counters.replaced(ROLE_WHEEL_ODOM)
        use_message = shared.settings.use_message_covariance
        R = np.diag([c if v is None or not use_message else v
                     for v, c in zip(variances, self._configured, strict=True)])
        nominal = R[2, 2]
        gyro = shared.gyro
        if gyro.fresh(stamp) and self._gain > 0.0:
            x = shared.core.x
            disagreement = abs(float(z[2]) - (gyro.rate - float(x[GYRO_BIAS])) / float(x[SLIP]))
            R[2, 2] += (self._gain * disagreement) ** 2
            shared.diagnostics["slip/twist_gyro_disagreement_radps"] = disagreement
        nis, ok, _ = shared.core.update_tracks(z, self._A, R, self._gate)
        shared.health.report("wheel_odom", stamp, ok and R[2, 2] <= self._factor2 * nominal)
        return counters.result("wheel_odom", nis, ok)

    def restart(self) -> None:
        """Nothing here depends on time."""
