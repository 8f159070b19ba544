"""The filter state and its process model (pure functions; numba-compilable, see :mod:`omnifuse.estimator.ekf`).

State vector x (8,), in SI units::

    x = [ x, y, yaw,  v_x, v_y, omega,  b_g,  k,  psi,  d_psi ]
          |  odom  |  |  base_link  |   |      |   |      |
          m  m  rad   m/s  m/s rad/s  rad/s   -  rad   rad/s

- (x, y, yaw): pose of base_link in odom (REP-103);
- (v_x, v_y, omega): body twist in base_link, the *achieved* motion;
- b_g: gyro z bias [rad/s] (gyro reads omega + b_g);
- k: rotation-slip factor, the fraction of the tracks' commanded yaw rate that the body achieves (the tracks'
  implied yaw rate is omega / k; about 0.40 at 45/135 rollers and 0.77 at 30/150 in MuJoCo);
- psi: yaw of odom in the IMU's own world frame [rad] (relative mode: set from the first valid orientation,
  then refined by every accepted IMU yaw, since odom's yaw is known exactly only at the start);
- d_psi: drift rate of psi [rad/s] (an IMU's own fusion drifts slowly, e.g. 0.5 deg/min; observable at rest,
  where the tracks say omega = 0 and so the IMU yaw's rate is its drift).

Process model f (constant body twist over dt, Euler step; bias and k constant)::

    x'   = x + dt (cos(yaw) v_x - sin(yaw) v_y)
    y'   = y + dt (sin(yaw) v_x + cos(yaw) v_y)
    yaw' = wrap(yaw + dt omega)
    psi' = wrap(psi + dt d_psi)
    v_x', v_y', omega', b_g', k', d_psi' = v_x, v_y, omega, b_g, k, d_psi

driven by white noise: Q = diag(q) * dt with q the densities squared (FilterSettings ``*_rthz``), i.e. random
walks on the twist (white acceleration), the bias and k. F = df/dx is the Jacobian below.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.jit import jitable
from omnifuse.estimator.settings import FilterSettings

X, Y, YAW, VX, VY, OMEGA, GYRO_BIAS, SLIP, IMU_YAW_OFFSET, IMU_YAW_DRIFT = range(10)
DIM_X = 10
STATE_NAMES = ("x", "y", "yaw", "v_x", "v_y", "omega", "gyro_bias", "rotation_slip", "imu_yaw_offset",
               "imu_yaw_drift")


@jitable
def process_model(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """f(x, dt) and its Jacobian F (10x10) for a step of ``dt`` [s]; yaw wrapped into [-pi, pi)."""
    c = math.cos(x[YAW])
    s = math.sin(x[YAW])
    vx = x[VX]
    vy = x[VY]
    xn = x.copy()
    xn[X] = x[X] + dt * (c * vx - s * vy)
    xn[Y] = x[Y] + dt * (s * vx + c * vy)
    xn[YAW] = (x[YAW] + dt * x[OMEGA] + math.pi) % (2.0 * math.pi) - math.pi
    xn[IMU_YAW_OFFSET] = (x[IMU_YAW_OFFSET] + dt * x[IMU_YAW_DRIFT] + math.pi) % (2.0 * math.pi) - math.pi
    F = np.eye(DIM_X)
    F[X, YAW] = dt * (-s * vx - c * vy)
    F[X, VX] = dt * c
    F[X, VY] = -dt * s
    F[Y, YAW] = dt * (c * vx - s * vy)
    F[Y, VX] = dt * s
    F[Y, VY] = dt * c
    F[YAW, OMEGA] = dt
    F[IMU_YAW_OFFSET, IMU_YAW_DRIFT] = dt
    return xn, F


def noise_densities(settings: FilterSettings) -> np.ndarray:
    """q (10,): the squared white-noise densities, so that Q = diag(q) * dt."""
    return np.array([
        settings.position_noise_m_rthz**2, settings.position_noise_m_rthz**2, settings.yaw_noise_rad_rthz**2,
        settings.accel_noise_mps2_rthz**2, settings.accel_noise_mps2_rthz**2,
        settings.yaw_accel_noise_radps2_rthz**2, settings.gyro_bias_noise_radps_rthz**2,
        settings.rotation_slip_noise_rthz**2, settings.imu_yaw_offset_noise_rad_rthz**2,
        settings.imu_yaw_drift_noise_radps_rthz**2,
    ])


def initial_state(settings: FilterSettings) -> tuple[np.ndarray, np.ndarray]:
    """x0 (odom origin, at rest, k = initial_rotation_slip) and P0 (diagonal; psi is set at alignment)."""
    x0 = np.zeros(DIM_X)
    x0[SLIP] = settings.initial_rotation_slip
    sigma = np.array([1e-6, 1e-6, 1e-6, settings.initial_twist_sigma_mps, settings.initial_twist_sigma_mps,
                      settings.initial_omega_sigma_radps, settings.initial_gyro_bias_sigma_radps,
                      settings.initial_rotation_slip_sigma, 1.0, settings.initial_imu_yaw_drift_sigma_radps])
    return x0, np.diag(sigma**2)
