"""Measurement models h(x) and their Jacobians H = dh/dx (pure functions; numba-compilable).

State layout: :mod:`omnifuse.estimator.state`. Every model returns ``(h, H)``.

Tracks (the N track speeds s_n [m/s] are the measurement; Fieden 2025 Eqs. 1-2 give s_n from the encoders and
the omni-track no-slip constraint of docs/contract.md, generalised to N tracks and rotation, relates them to the
body twist)::

    s_n = v_x - (omega / k) y_n + tan(delta_n) v_y     i.e.  h(x) = A @ (v_x, v_y, omega / k)

with A = ``omnifuse.kinematics.constraint_matrix(vehicle)`` (rows [1, tan(delta_n), -y_n]). The tracks command
the yaw rate omega / k; the body achieves omega (rotation slip k, observable by comparing with the gyro)::

    dh_n/dv_x = A_n0,  dh_n/dv_y = A_n1,  dh_n/domega = A_n2 / k,  dh_n/dk = -A_n2 omega / k^2

Gyro z (in base_link, after the IMU mounting rotation) [rad/s]:  h = omega + b_g.
IMU yaw of base_link in the IMU's world frame [rad]:              h = yaw + psi (innovation wrapped).
Body twist (nav_msgs/Odometry from any robot) [m/s, m/s, rad/s]:  h = (v_x, v_y, omega).
"""

from __future__ import annotations

import numpy as np

from omnifuse.estimator.jit import jitable
from omnifuse.estimator.state import DIM_X, GYRO_BIAS, IMU_YAW_OFFSET, OMEGA, SLIP, VX, VY, YAW


@jitable
def tracks_model(x: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """h(x) = A @ (v_x, v_y, omega / k) and H (N x 10)."""
    n = A.shape[0]
    k = x[SLIP]
    w_cmd = x[OMEGA] / k
    h = A[:, 0] * x[VX] + A[:, 1] * x[VY] + A[:, 2] * w_cmd
    H = np.zeros((n, DIM_X))
    H[:, VX] = A[:, 0]
    H[:, VY] = A[:, 1]
    H[:, OMEGA] = A[:, 2] / k
    H[:, SLIP] = -A[:, 2] * w_cmd / k
    return h, H


def gyro_jacobian() -> np.ndarray:
    """H (1 x 10) of h = omega + b_g."""
    H = np.zeros((1, DIM_X))
    H[0, OMEGA] = 1.0
    H[0, GYRO_BIAS] = 1.0
    return H


def yaw_jacobian() -> np.ndarray:
    """H (1 x 10) of h = yaw + psi."""
    H = np.zeros((1, DIM_X))
    H[0, YAW] = 1.0
    H[0, IMU_YAW_OFFSET] = 1.0
    return H


def twist_jacobian() -> np.ndarray:
    """H (3 x 10) of h = (v_x, v_y, omega)."""
    H = np.zeros((3, DIM_X))
    H[0, VX] = 1.0
    H[1, VY] = 1.0
    H[2, OMEGA] = 1.0
    return H
