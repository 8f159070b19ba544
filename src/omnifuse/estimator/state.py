"""The filter state: one table (:data:`STATE`) and the process model (pure functions; numba-compilable, see
:mod:`omnifuse.estimator.ekf`).

State vector x (``DIM_X`` = 10 entries, one per row of :data:`STATE`), in SI units::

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

Everything about the layout derives from :data:`STATE`: the dimension, the names (``summary()["state"]``), the
index constants, the process noise densities Q (:func:`noise_densities`), x0 and P0 (:func:`initial_state`) and
the angles that are wrapped after every step (:data:`ANGLES`, used by the EKF, the UKF and the smoother). A new
state is one row here (plus its terms in :func:`process_model` and the measurement models that see it; see
docs/estimator.md, "How to add a state").

Process model f (constant body twist over dt, Euler step; bias and k constant)::

    x'   = x + dt (cos(yaw) v_x - sin(yaw) v_y)
    y'   = y + dt (sin(yaw) v_x + cos(yaw) v_y)
    yaw' = wrap(yaw + dt omega)
    psi' = wrap(psi + dt d_psi)
    v_x', v_y', omega', b_g', k', d_psi' = v_x, v_y, omega, b_g, k, d_psi

driven by white noise of densities q (the ``*_rthz`` settings squared: random walks on the twist, i.e. white
acceleration, on the bias, k, psi and its drift), integrated through the step's own dynamics
(:func:`process_noise`): Q = int_0^dt e^(A s) diag(q) e^(A^T s) ds with A = (F - I) / dt, to third order in dt::

    Q = diag(q) dt + (M diag(q) + diag(q) M^T) dt / 2 + M diag(q) M^T dt / 3,   M = F - I

so the omega random walk reaches the yaw within the step (q_omega dt^3 / 3, and q_omega dt^2 / 2 between yaw
and omega), as the twist's reaches the position. Without those terms (Q = diag(q) dt) the yaw would see the
omega noise only through the next step's F P F^T: its uncertainty, and the estimate, would depend on how often
the filter predicts (the sensors' rates, ``estimate_rate_hz``). F = df/dx is the Jacobian below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.estimator.jit import jitable, jitable_as
from omnifuse.estimator.settings import FilterSettings


@dataclass(frozen=True, slots=True)
class StateEntry:
    """One entry of the state vector.

    ``noise_key``: the ``[filter]`` key of its white-noise density (Q = diag(density**2) dt); ``initial_sigma``:
    its initial standard deviation, a ``[filter]`` key or a number; ``initial_value``: a ``[filter]`` key or a
    number; ``is_angle``: wrapped into [-pi, pi) after every step and averaged on the circle.
    """

    name: str
    unit: str
    noise_key: str
    initial_sigma: str | float
    is_angle: bool = False
    initial_value: str | float = 0.0


STATE: tuple[StateEntry, ...] = (
    StateEntry("x", "m", "position_noise_m_rthz", 1e-6),
    StateEntry("y", "m", "position_noise_m_rthz", 1e-6),
    StateEntry("yaw", "rad", "yaw_noise_rad_rthz", 1e-6, is_angle=True),
    StateEntry("v_x", "m/s", "accel_noise_mps2_rthz", "initial_twist_sigma_mps"),
    StateEntry("v_y", "m/s", "accel_noise_mps2_rthz", "initial_twist_sigma_mps"),
    StateEntry("omega", "rad/s", "yaw_accel_noise_radps2_rthz", "initial_omega_sigma_radps"),
    StateEntry("gyro_bias", "rad/s", "gyro_bias_noise_radps_rthz", "initial_gyro_bias_sigma_radps"),
    StateEntry("rotation_slip", "-", "rotation_slip_noise_rthz", "initial_rotation_slip_sigma",
               initial_value="initial_rotation_slip"),
    StateEntry("imu_yaw_offset", "rad", "imu_yaw_offset_noise_rad_rthz", 1.0, is_angle=True),  # set at alignment
    StateEntry("imu_yaw_drift", "rad/s", "imu_yaw_drift_noise_radps_rthz", "initial_imu_yaw_drift_sigma_radps"),
)
DIM_X = len(STATE)
EYE = np.eye(DIM_X)
EYE.flags.writeable = False
"""The identity of the state's size (a constant: the kernels copy or read it, never write it)."""
STATE_NAMES = tuple(e.name for e in STATE)
ANGLES = tuple(i for i, e in enumerate(STATE) if e.is_angle)  # (YAW, IMU_YAW_OFFSET)
_INDEX = {name: i for i, name in enumerate(STATE_NAMES)}
X, Y, YAW = _INDEX["x"], _INDEX["y"], _INDEX["yaw"]
VX, VY, OMEGA = _INDEX["v_x"], _INDEX["v_y"], _INDEX["omega"]
GYRO_BIAS, SLIP = _INDEX["gyro_bias"], _INDEX["rotation_slip"]
IMU_YAW_OFFSET, IMU_YAW_DRIFT = _INDEX["imu_yaw_offset"], _INDEX["imu_yaw_drift"]


@jitable
def _jacobian(dt: float, c: float, s: float, vx: float, vy: float) -> np.ndarray:
    """F of :func:`process_model` at cos(yaw) ``c``, sin(yaw) ``s`` and body velocity (``vx``, ``vy``)."""
    F = EYE.copy()
    F[X, YAW] = dt * (-s * vx - c * vy)
    F[X, VX] = dt * c
    F[X, VY] = -dt * s
    F[Y, YAW] = dt * (c * vx - s * vy)
    F[Y, VX] = dt * s
    F[Y, VY] = dt * c
    F[YAW, OMEGA] = dt
    F[IMU_YAW_OFFSET, IMU_YAW_DRIFT] = dt
    return F


def _process_model_loops(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    # :func:`process_model` as numba compiles it (the same arithmetic on the array's elements)
    c = math.cos(x[YAW])
    s = math.sin(x[YAW])
    vx = x[VX]
    vy = x[VY]
    xn = x.copy()
    xn[X] = x[X] + dt * (c * vx - s * vy)
    xn[Y] = x[Y] + dt * (s * vx + c * vy)
    xn[YAW] = (x[YAW] + dt * x[OMEGA] + math.pi) % (2.0 * math.pi) - math.pi
    xn[IMU_YAW_OFFSET] = (x[IMU_YAW_OFFSET] + dt * x[IMU_YAW_DRIFT] + math.pi) % (2.0 * math.pi) - math.pi
    return xn, _jacobian(dt, c, s, vx, vy)


@jitable_as(_process_model_loops)
def process_model(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """f(x, dt) and its Jacobian F (DIM_X x DIM_X) for a step of ``dt`` [s]; yaw wrapped into [-pi, pi).

    Uncompiled, the state's entries are read once as Python floats (numpy's scalars cost more per operation);
    every entry is the same arithmetic as the compiled form's."""
    v = x.tolist()
    yaw = v[YAW]
    c = math.cos(yaw)
    s = math.sin(yaw)
    vx = v[VX]
    vy = v[VY]
    xn = x.copy()
    xn[X] = v[X] + dt * (c * vx - s * vy)
    xn[Y] = v[Y] + dt * (s * vx + c * vy)
    xn[YAW] = (yaw + dt * v[OMEGA] + math.pi) % (2.0 * math.pi) - math.pi
    xn[IMU_YAW_OFFSET] = (v[IMU_YAW_OFFSET] + dt * v[IMU_YAW_DRIFT] + math.pi) % (2.0 * math.pi) - math.pi
    return xn, _jacobian(dt, c, s, vx, vy)


@jitable
def _off_identity(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The entries of M = F - I that are not zero (8 of 100 for :func:`process_model`'s F): (rows and
    columns (nnz, 2), values, nnz)."""
    n = F.shape[0]
    idx = np.empty((n * n, 2), dtype=np.int64)
    val = np.empty(n * n)
    nz = 0
    for i in range(n):
        for k in range(n):
            m = F[i, k] - 1.0 if i == k else F[i, k]
            if m != 0.0:
                idx[nz, 0] = i
                idx[nz, 1] = k
                val[nz] = m
                nz += 1
    return idx, val, nz


@jitable
def _add_process_noise(Q: np.ndarray, idx: np.ndarray, val: np.ndarray, nz: int, dt: float,
                       q: np.ndarray) -> None:
    # Q += diag(q) dt + (M diag(q) + diag(q) M^T) dt / 2 + M diag(q) M^T dt / 3, over M's non-zero entries
    for i in range(Q.shape[0]):
        Q[i, i] += q[i] * dt
    h2 = dt / 2.0
    h3 = dt / 3.0
    for e in range(nz):
        i = idx[e, 0]
        k = idx[e, 1]
        v = val[e] * q[k] * h2
        Q[i, k] += v
        Q[k, i] += v
        mq = val[e] * q[k] * h3
        for e2 in range(nz):
            if idx[e2, 1] == k:
                Q[i, idx[e2, 0]] += mq * val[e2]


def _process_noise_loops(F: np.ndarray, dt: float, q: np.ndarray) -> np.ndarray:
    idx, val, nz = _off_identity(F)
    Q = np.zeros(F.shape)
    _add_process_noise(Q, idx, val, nz, dt, q)
    return Q


@jitable_as(_process_noise_loops)  # compiled: over M's non-zero entries only
def process_noise(F: np.ndarray, dt: float, q: np.ndarray) -> np.ndarray:
    """Q (DIM_X x DIM_X) of one step of ``dt`` [s] whose Jacobian is ``F`` (:func:`process_model`): the white
    noise of densities ``q`` integrated through the step's dynamics (module docstring), so that a prediction
    over dt gives the same covariance whether it is taken in one step or in many. Compiled, the same sums over
    the non-zero entries of M = F - I (equal to this form to rounding)."""
    M = F - EYE
    Mq = M * q  # M diag(q): the columns scaled
    Q = Mq @ M.T
    Q *= dt / 3.0
    half = Mq * (dt / 2.0)
    Q += half
    Q += half.T
    Q.reshape(DIM_X * DIM_X)[::DIM_X + 1] += q * dt  # the diagonal, in one operation (a view of Q)
    return Q


def _covariance_step_loops(P: np.ndarray, F: np.ndarray, dt: float, q: np.ndarray) -> None:
    # F P F^T = (I + M) P (I + M)^T: P + M P, then + (P + M P) M^T, over M's non-zero entries; then Q
    idx, val, nz = _off_identity(F)
    n = P.shape[0]
    A = P.copy()
    for e in range(nz):
        i = idx[e, 0]
        k = idx[e, 1]
        m = val[e]
        for j in range(n):
            A[i, j] += m * P[k, j]
    P[:, :] = A
    for e in range(nz):
        j = idx[e, 0]
        k = idx[e, 1]
        m = val[e]
        for i in range(n):
            P[i, j] += A[i, k] * m
    _add_process_noise(P, idx, val, nz, dt, q)


@jitable_as(_covariance_step_loops)  # compiled: over F's entries off the identity only (8 of 100)
def covariance_step(P: np.ndarray, F: np.ndarray, dt: float, q: np.ndarray) -> None:
    """P <- F P F^T + Q (:func:`process_noise`) in place, for a step of ``dt`` with Jacobian ``F``."""
    np.add(F @ P @ F.T, process_noise(F, dt, q), out=P)  # the sum written into P (no temporary to copy)


def noise_densities(settings: FilterSettings) -> np.ndarray:
    """q (DIM_X,): the squared white-noise densities of :data:`STATE` (:func:`process_noise`)."""
    return np.array([getattr(settings, e.noise_key) ** 2 for e in STATE])


def _setting(settings: FilterSettings, value: str | float) -> float:
    return float(getattr(settings, value)) if isinstance(value, str) else float(value)


def initial_state(settings: FilterSettings) -> tuple[np.ndarray, np.ndarray]:
    """x0 (odom origin, at rest, k = initial_rotation_slip) and P0 (diagonal; psi is set at alignment), from
    :data:`STATE`."""
    x0 = np.array([_setting(settings, e.initial_value) for e in STATE])
    sigma = np.array([_setting(settings, e.initial_sigma) for e in STATE])
    return x0, np.diag(sigma**2)
