"""A body-twist source: nav_msgs/Odometry's twist (v_x, v_y, omega) in base_link, e.g. a skid-steer or
differential robot's wheel odometry (the vehicle description without tracks, docs/contract.md).

Model ``models.twist_jacobian``: h = (v_x, v_y, omega). R is diagonal: each component's variance from the
message's twist covariance where usable, else ``wheel_odom_linear_sigma_mps`` / ``wheel_odom_angular_sigma_radps``
(always those with ``use_message_covariance = false``). Gate: ``wheel_odom_gate_mahalanobis``.
"""

from __future__ import annotations

import numpy as np

from omnifuse.estimator.inputs import decode_twist
from omnifuse.estimator.models import twist_jacobian
from omnifuse.estimator.sensors.base import Shared, gate_nis
from omnifuse.messages import ROLE_WHEEL_ODOM, Odometry


class TwistUnit:
    """nav_msgs/Odometry (a twist source) -> the body-twist update."""

    role = ROLE_WHEEL_ODOM

    def __init__(self, shared: Shared) -> None:
        fs = shared.settings
        self.shared = shared
        self._H = twist_jacobian()
        self._advance = shared.advance  # set by the pipeline before the units are built
        self._gate = gate_nis(fs.wheel_odom_gate_mahalanobis)
        self._configured = (fs.wheel_odom_linear_sigma_mps**2, fs.wheel_odom_linear_sigma_mps**2,
                            fs.wheel_odom_angular_sigma_radps**2)
        shared.diagnostics["nis/wheel_odom"] = 0.0

    def apply(self, stamp: int, msg: Odometry) -> bool:
        """The twist update, with the message's variances where usable."""
        counters = self.shared.counters
        z, variances, reason = decode_twist(msg)
        if z is None:
            counters.reject(ROLE_WHEEL_ODOM, reason)
            return False
        self._advance(stamp)
        if any(v is None for v in variances):
            counters.replaced(ROLE_WHEEL_ODOM)
        use_message = self.shared.settings.use_message_covariance
        R = np.diag([c if v is None or not use_message else v
                     for v, c in zip(variances, self._configured, strict=True)])
        nis, ok, _ = self.shared.core.update_linear(z, self._H, R, self._gate)
        return counters.result("wheel_odom", nis, ok)

    def restart(self) -> None:
        """Nothing here depends on time."""
