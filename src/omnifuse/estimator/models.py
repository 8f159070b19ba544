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

from omnifuse.estimator.jit import jitable, jitable_as
from omnifuse.estimator.state import DIM_X, GYRO_BIAS, IMU_YAW_OFFSET, OMEGA, SLIP, VX, VY, YAW


def _tracks_model_loops(x: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = A.shape[0]
    k = x[SLIP]
    w_cmd = x[OMEGA] / k
    h = np.empty(n)
    H = np.zeros((n, DIM_X))
    for i in range(n):
        h[i] = A[i, 0] * x[VX] + A[i, 1] * x[VY] + A[i, 2] * w_cmd
        H[i, VX] = A[i, 0]
        H[i, VY] = A[i, 1]
        H[i, OMEGA] = A[i, 2] / k
        H[i, SLIP] = -A[i, 2] * w_cmd / k
    return h, H


SLIP_RESOLUTION_SIGMAS = 3.0  # k is learned from the tracks where |omega| exceeds this many sigma (slip_resolution)


@jitable_as(_tracks_model_loops)  # compiled: the same arithmetic without the vector temporaries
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


@jitable
def slip_resolution(x: np.ndarray, P: np.ndarray) -> float:
    """The weight (0..1) of the tracks' k column dh/dk = -A_n2 omega / k^2 in an update: 1 - n^2 P_ww / omega^2
    while |omega| exceeds n = :data:`SLIP_RESOLUTION_SIGMAS` of its own uncertainty, else 0.

    The column is evaluated at the estimate omega = omega_true + e. Where the body hardly turns, the innovation
    y = z - omega / k carries the same error (-e / k), so the k update K_k y = P_kk (dh/dk) y / S has the
    mean P_kk E[e^2] / (k^3 S) > 0 whatever the data: straight driving and rests push k up (measured on the
    turning fixture of tests/estimator/test_pipeline.py with the omega walk measured from the gyro: +0.03 per
    straight segment, k 0.431 for a truth of 0.4). With the weight, k is learned where the rotation is resolved
    (its error then a small part of omega), and the tracks' other columns (and k through its correlation with
    omega) are untouched. It assumes P_ww is realistic: a density far above the motion's (2 rad/s^2/sqrt(Hz)
    on a vehicle that turns smoothly) makes P_ww large and k slow to learn."""
    w2 = x[OMEGA] * x[OMEGA]
    lim = SLIP_RESOLUTION_SIGMAS * SLIP_RESOLUTION_SIGMAS * P[OMEGA, OMEGA]
    if not w2 > lim:
        return 0.0
    return 1.0 - lim / w2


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


# The tracks' step parameters, one float array in this order (:func:`tracks_prepare`, :func:`tracks_noise`,
# ``ekf.tracks_step``): sigma_s^2, the residual gain, the residual's degrees of freedom N - rank A, whether the
# layout sees rotation (1/0), the zero-velocity threshold [m/s], c_slip, the rotation sigma fraction f, the gate
# (NIS), the k bounds
(TRACKS_VAR, TRACKS_GAIN, TRACKS_DOF, TRACKS_SEES_ROTATION, TRACKS_REST_MPS, TRACKS_SLIP_NOISE,
 TRACKS_ROTATION_FRACTION, TRACKS_GATE, TRACKS_SLIP_MIN, TRACKS_SLIP_MAX) = range(10)
TRACKS_PARAMS = 10


def _tracks_prepare_loops(rates: np.ndarray, scale: np.ndarray, RO: np.ndarray, prm: np.ndarray, s: np.ndarray,
                          out: np.ndarray) -> bool:
    # compiled: the products with RO as loops (each sum over the tracks in ascending order) instead of numba's
    # BLAS calls and their temporaries; equal to the vector form to rounding (not to the bit: BLAS orders its sums
    # its own way)
    n_tracks = s.shape[0]
    for j in range(n_tracks):
        s[j] = rates[j] * scale[j]
    n = RO.shape[0] - 1
    rr = 0.0
    omega = 0.0
    for i in range(n + 1):
        a = 0.0
        for j in range(n_tracks):
            a += RO[i, j] * s[j]
        if i < n:
            rr += a * a
        else:
            omega = a
    dof = prm[TRACKS_DOF]
    out[0] = rr / dof if dof > 0.0 else 0.0
    out[1] = omega
    s_max = abs(s[0])
    for j in range(1, n_tracks):
        v = abs(s[j])
        if v > s_max or v != v:  # as np.max: a NaN stays
            s_max = v
    out[2] = s_max
    rest = prm[TRACKS_REST_MPS]
    return rest > 0.0 and s_max < rest


@jitable_as(_tracks_prepare_loops)
def tracks_prepare(rates: np.ndarray, scale: np.ndarray, RO: np.ndarray, prm: np.ndarray, s: np.ndarray,
                   out: np.ndarray) -> bool:
    """Track speeds s = motor rates times ``scale`` (paper Eqs. 1-2) into ``s``, and what the noise policy
    needs before any update into ``out``: (squared least-squares residual per degree of freedom, the tracks' yaw
    rate, max |s|); ``RO`` stacks the residual projector over the yaw-rate row of pinv(A). True when every
    track is at rest (below the zero-velocity threshold): the at-rest update, not the track-speed one."""
    s[:] = rates * scale
    ro = RO @ s
    n = ro.shape[0] - 1
    r = ro[:n]
    rr = r @ r
    dof = prm[TRACKS_DOF]
    out[0] = rr / dof if dof > 0.0 else 0.0
    out[1] = ro[n]
    s_max = np.max(np.abs(s))
    out[2] = s_max
    rest = prm[TRACKS_REST_MPS]
    return rest > 0.0 and s_max < rest


@jitable
def tracks_noise(rr: float, omega_tracks: float, prm: np.ndarray, gyro_fresh: bool, gyro_rate: float,
                 bias: float, slip: float) -> tuple[float, float, float]:
    """(var, c, |omega disagreement|) of the tracks' noise R = var I + c a a^T (the policy of
    :mod:`omnifuse.estimator.sensors.tracks`): ``rr`` the squared residual per degree of freedom, ``bias`` and
    ``slip`` the state's b_g and k."""
    var0 = prm[TRACKS_VAR]
    var = var0
    if prm[TRACKS_DOF] > 0.0:
        var += prm[TRACKS_GAIN] * max(0.0, rr - var0)
    if prm[TRACKS_SEES_ROTATION] == 0.0:
        disagreement = 0.0
    elif gyro_fresh:
        disagreement = abs(omega_tracks - (gyro_rate - bias))
    else:
        disagreement = abs(omega_tracks) * abs(1.0 - slip)
    var += (prm[TRACKS_SLIP_NOISE] * disagreement) ** 2
    # the commanded rotation's share of the track speeds is only as good as the slip model: add its
    # uncertainty (fraction * omega_cmd)^2 along a (only with a fresh gyro: without one the tracks are the best
    # we have)
    fraction = prm[TRACKS_ROTATION_FRACTION]
    c = (fraction * omega_tracks) ** 2 if (fraction > 0.0 and gyro_fresh) else 0.0
    return var, c, disagreement
