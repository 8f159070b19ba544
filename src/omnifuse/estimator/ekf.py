"""The EKF step functions (pure, in place on x and P) and the filter core the pipeline drives.

Predict (state model :func:`omnifuse.estimator.state.process_model`), split into ``n`` equal steps of at most
``max_step`` so long gaps stay accurate::

    x <- f(x, dt),   P <- F P F^T + Q,   Q = state.process_noise(F, dt, q) (the densities q integrated)

Update with innovation y = z - h(x) (yaw components wrapped into [-pi, pi)), Joseph form so that P stays
symmetric positive definite over millions of steps (as filterpy's ExtendedKalmanFilter.update); the angles of
the state table (``state.ANGLES``: yaw, psi) are wrapped into [-pi, pi) after each step::

    S = H P H^T + R,   K = P H^T S^-1,   NIS = y^T S^-1 y
    x <- x + K y,      P <- (I - K H) P (I - K H)^T + K R K^T  =  P - K (H P) - (P H^T) K^T + K S K^T

(:func:`joseph_update` computes the multiplied-out right-hand side: O(n^2 m) for an m-row H).

A measurement whose NIS exceeds the gate (Mahalanobis distance squared) leaves x and P untouched.

The same functions run as plain numpy (always available) or numba-compiled (``backend = "numba"``, the
``fast`` extra): :func:`kernels` returns either set, and tests check that both agree with each other and with
filterpy to 1e-9.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.core import ComposedUpdates
from omnifuse.estimator.jit import NUMBA_AVAILABLE, invalidate_stale_cache, jitable, jitable_as, njit, stack_zeros
from omnifuse.estimator.models import (
    TRACKS_GATE,
    TRACKS_SEES_ROTATION,
    TRACKS_SLIP_MAX,
    TRACKS_SLIP_MIN,
    slip_resolution,
    tracks_model,
    tracks_noise,
    tracks_prepare,
)
from omnifuse.estimator.state import (
    ANGLES,
    DIM_X,
    EYE,
    GYRO_BIAS,
    IMU_YAW_DRIFT,
    IMU_YAW_OFFSET,
    OMEGA,
    SLIP,
    VX,
    VY,
    YAW,
    X,
    Y,
    covariance_step,
    process_model,
)

if TYPE_CHECKING:
    from omnifuse.estimator.core import TracksStep

MAX_SUBSTEPS = 200


# the entries of process_model's F off the identity, in the row-major order in which state._off_identity finds them
_F_ROWS = (X, X, X, Y, Y, Y, YAW, IMU_YAW_OFFSET)
_F_COLS = (YAW, VX, VY, YAW, VX, VY, OMEGA, IMU_YAW_DRIFT)


def _predict_loops(x: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray, max_step: float,
                   F_total: np.ndarray) -> None:
    # :func:`predict` as compiled before, without its temporaries (f(x), F, F's entries, the copy of P): the
    # arithmetic of state.process_model and state._covariance_step_loops over F's 8 entries off the identity,
    # in the same order, in place on x and P. In place is the same arithmetic because no entry reads a row (a
    # column) of P that an earlier entry wrote: rows X, Y read rows YAW, VX, VY before the YAW row is written,
    # YAW reads OMEGA, IMU_YAW_OFFSET reads IMU_YAW_DRIFT (tests/estimator/test_joseph.py checks it to the bit
    # against the plain process_model and the loops of covariance_step). With a Jacobian wanted: predict's own
    # arithmetic.
    n = math.ceil(dt / max_step) if dt > max_step else 1
    n = min(n, MAX_SUBSTEPS)
    h = dt / n
    if F_total.shape[0] > 0:
        F_total[:, :] = EYE
        for _ in range(n):
            xn, F = process_model(x, h)
            covariance_step(P, F, h, q)
            x[:] = xn
            F_total[:, :] = F @ F_total
        return
    dim = P.shape[0]
    for _ in range(n):
        c = math.cos(x[YAW])
        s = math.sin(x[YAW])
        vx = x[VX]
        vy = x[VY]
        xn_x = x[X] + h * (c * vx - s * vy)
        xn_y = x[Y] + h * (s * vx + c * vy)
        xn_yaw = (x[YAW] + h * x[OMEGA] + math.pi) % (2.0 * math.pi) - math.pi
        xn_psi = (x[IMU_YAW_OFFSET] + h * x[IMU_YAW_DRIFT] + math.pi) % (2.0 * math.pi) - math.pi
        m = (h * (-s * vx - c * vy), h * c, -h * s, h * (c * vx - s * vy), h * s, h * c, h, h)
        for e in range(8):  # A = P + M P (rows)
            v = m[e]
            if v != 0.0:
                i = _F_ROWS[e]
                k = _F_COLS[e]
                for j in range(dim):
                    P[i, j] += v * P[k, j]
        for e in range(8):  # A + A M^T (columns)
            v = m[e]
            if v != 0.0:
                j = _F_ROWS[e]
                k = _F_COLS[e]
                for i in range(dim):
                    P[i, j] += P[i, k] * v
        # + Q (state._add_process_noise over the same entries)
        for i in range(dim):
            P[i, i] += q[i] * h
        h2 = h / 2.0
        h3 = h / 3.0
        for e in range(8):
            v = m[e]
            if v != 0.0:
                i = _F_ROWS[e]
                k = _F_COLS[e]
                w = v * q[k] * h2
                P[i, k] += w
                P[k, i] += w
                mq = v * q[k] * h3
                for e2 in range(8):
                    v2 = m[e2]
                    if v2 != 0.0 and _F_COLS[e2] == k:
                        P[i, _F_ROWS[e2]] += mq * v2
        x[X] = xn_x
        x[Y] = xn_y
        x[YAW] = xn_yaw
        x[IMU_YAW_OFFSET] = xn_psi


@jitable_as(_predict_loops)
def predict(x: np.ndarray, P: np.ndarray, dt: float, q: np.ndarray, max_step: float, F_total: np.ndarray) -> None:
    """Propagate x, P by ``dt`` [s] in place; ``F_total`` receives the product of the steps' Jacobians (the RTS
    smoother's; a 0 x 0 array: not wanted, as by the filter itself)."""
    n = math.ceil(dt / max_step) if dt > max_step else 1
    n = min(n, MAX_SUBSTEPS)
    h = dt / n
    jacobian = F_total.shape[0] > 0
    if jacobian:
        F_total[:, :] = EYE
    for _ in range(n):
        xn, F = process_model(x, h)
        covariance_step(P, F, h, q)
        x[:] = xn
        if jacobian:
            F_total[:, :] = F @ F_total


SCRATCH = 512
"""The floats of the compiled updates' scratch on the stack (``jit.stack_zeros``: 4 KB; four tracks' update over
DIM_X states needs 280); a larger one is allocated."""


def joseph_scratch(m: int, n: int) -> int:
    """The floats :func:`_joseph_core` needs for an m-row H over n states: (P H^T)^T, H P, K^T, (K S)^T (m x n
    each), S, S^-1 and the Cholesky factor with its inverse (m x m each)."""
    return 4 * m * n + 4 * m * m


jitable(joseph_scratch)


@jitable
def _joseph_core(x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                 buf: np.ndarray) -> tuple[float, bool]:
    # :func:`joseph_update` element by element in the zeroed scratch ``buf`` (:func:`joseph_scratch` floats: one
    # allocation, the caller's; indexed by hand, as numba's reshape of a slice costs a call), every sum over its
    # index in ascending order from 0.0; the products with H skip its all-zero columns (adding a product with 0
    # changes no finite sum; a non-finite P outside H's columns then stays out of S and K, where the vector form
    # would spread it)
    n = P.shape[0]
    m = H.shape[0]
    nc = 0
    cols = 0  # H's columns with a non-zero entry, 6 bits each in ascending order (n <= 10 states)
    for k in range(n):
        for r in range(m):
            if H[r, k] != 0.0:
                cols |= k << (6 * nc)
                nc += 1
                break
    mn = m * n
    PHT_T = 0  # (P H^T)^T: m rows of n
    HP = mn  # H P
    K_T = 2 * mn  # K^T, K = P H^T S^-1
    KS_T = 3 * mn  # (K S)^T
    mm = m * m
    o = 4 * mn
    S = buf[o:o + mm]  # m x m, row-major
    SI = buf[o + mm:o + 2 * mm]
    L = buf[o + 2 * mm:o + 3 * mm]
    W = buf[o + 3 * mm:o + 4 * mm]
    # P's rows and columns of H's columns the same to the bit (P is kept symmetric; a prediction's rounding breaks
    # that only off the tracks' columns): then P H^T reads P's rows (contiguous) and H P = (P H^T)^T to the bit
    # (the same products in the same order: not computed), and of a pair (i, j)'s six sums below two are the
    # other two's (a2 = b, b2 = a). A zero equal to a zero of the other sign changes no sum: every sum starts
    # from +0.0, which adding a zero of either sign keeps.
    sym = True
    for t in range(nc):
        k = cols >> (6 * t) & 63
        for i in range(n):
            if P[k, i] != P[i, k]:
                sym = False
    for r in range(m):
        o = PHT_T + r * n
        for t in range(nc):
            k = cols >> (6 * t) & 63
            h = H[r, k]
            if sym:
                for i in range(n):
                    buf[o + i] += P[k, i] * h
            else:
                for i in range(n):
                    buf[o + i] += P[i, k] * h
    if sym:
        HP = PHT_T
    else:
        for r in range(m):
            o = HP + r * n
            for t in range(nc):
                k = cols >> (6 * t) & 63
                h = H[r, k]
                for i in range(n):
                    buf[o + i] += h * P[k, i]
    for r in range(m):
        for c in range(m):
            a = 0.0
            for t in range(nc):
                k = cols >> (6 * t) & 63
                a += H[r, k] * buf[PHT_T + c * n + k]
            S[r * m + c] = a + R[r, c]
    if not _inverse_spd_into(S, SI, L, W, m):
        SI[:] = np.linalg.inv(S.reshape(m, m)).ravel()  # singular or not finite: inv (compiled, it raises on
        # NaN where numpy's propagates)
    nis = 0.0
    for c in range(m):
        a = 0.0
        for r in range(m):
            a += y[r] * SI[r * m + c]
        nis += a * y[c]
    if gate_nis > 0.0 and not nis <= gate_nis:
        return nis, False
    for c in range(m):
        o = K_T + c * n
        for r in range(m):
            si = SI[r * m + c]
            p = PHT_T + r * n
            for i in range(n):
                buf[o + i] += buf[p + i] * si
    for i in range(n):
        a = 0.0
        for r in range(m):
            a += buf[K_T + r * n + i] * y[r]
        x[i] += a
    for i in ANGLES:
        x[i] = (x[i] + math.pi) % (2.0 * math.pi) - math.pi
    for c in range(m):
        o = KS_T + c * n
        for r in range(m):
            sv = S[r * m + c]
            p = K_T + r * n
            for i in range(n):
                buf[o + i] += buf[p + i] * sv
    if m == 4 and sym and n == DIM_X:
        _joseph_pairs4(P, buf[K_T:K_T + mn], buf[PHT_T:PHT_T + mn], buf[KS_T:KS_T + mn])
    elif m == 4:
        _joseph_pairs4_general(P, buf[K_T:K_T + mn], buf[PHT_T:PHT_T + mn], buf[HP:HP + mn], buf[KS_T:KS_T + mn], n)
    elif m == 1:
        _joseph_pairs1(P, buf[K_T:K_T + n], buf[PHT_T:PHT_T + n], buf[HP:HP + n], buf[KS_T:KS_T + n], n, sym)
    else:
        _joseph_pairs(P, buf[K_T:K_T + mn], buf[PHT_T:PHT_T + mn], buf[HP:HP + mn], buf[KS_T:KS_T + mn], n, m,
                      sym)
    return nis, True


@jitable
def _joseph_pairs(P: np.ndarray, K_T: np.ndarray, PHT_T: np.ndarray, HP: np.ndarray, KS_T: np.ndarray, n: int,
                  m: int, sym: bool) -> None:
    # P <- (E + E^T) / 2, E = P - K (H P) - (P H^T) K^T + (K S) K^T, for an m-row H: P_ij and P_ji from the same
    # products, each pair once (P is read before written); the m x n factors row-major in vectors. Symmetric to
    # the bit, four sums per pair (a2 = b, b2 = a), in a loop of its own.
    if sym:
        for i in range(n):
            for j in range(i, n):
                a = 0.0
                b = 0.0
                d = 0.0
                d2 = 0.0
                for r in range(m):
                    a += K_T[r * n + i] * PHT_T[r * n + j]
                    b += PHT_T[r * n + i] * K_T[r * n + j]
                    d += KS_T[r * n + i] * K_T[r * n + j]
                    d2 += KS_T[r * n + j] * K_T[r * n + i]
                v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - b - a + d2))
                P[i, j] = v
                P[j, i] = v
        return
    for i in range(n):
        for j in range(i, n):
            a = 0.0
            b = 0.0
            d = 0.0
            a2 = 0.0
            b2 = 0.0
            d2 = 0.0
            for r in range(m):
                a += K_T[r * n + i] * HP[r * n + j]
                b += PHT_T[r * n + i] * K_T[r * n + j]
                d += KS_T[r * n + i] * K_T[r * n + j]
                a2 += K_T[r * n + j] * HP[r * n + i]
                b2 += PHT_T[r * n + j] * K_T[r * n + i]
                d2 += KS_T[r * n + j] * K_T[r * n + i]
            v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - a2 - b2 + d2))
            P[i, j] = v
            P[j, i] = v


@jitable
def _joseph_pairs4(P: np.ndarray, K_T: np.ndarray, PHT_T: np.ndarray, KS_T: np.ndarray) -> None:
    # :func:`_joseph_pairs` of a 4-row H (the four tracks) over the DIM_X states, P symmetric to the bit on H's
    # columns, written out: each sum's four products in the same order from 0.0, row i's factors held across the
    # pairs (i, j); the loops' bounds the constant DIM_X (the compiler then schedules them: a third less time than
    # with the size read from P, and a test of ``sym`` inside them cost twice the time)
    n = DIM_X
    for i in range(DIM_X):
        k0 = K_T[i]
        k1 = K_T[n + i]
        k2 = K_T[2 * n + i]
        k3 = K_T[3 * n + i]
        p0 = PHT_T[i]
        p1 = PHT_T[n + i]
        p2 = PHT_T[2 * n + i]
        p3 = PHT_T[3 * n + i]
        s0 = KS_T[i]
        s1 = KS_T[n + i]
        s2 = KS_T[2 * n + i]
        s3 = KS_T[3 * n + i]
        for j in range(i, DIM_X):
            q0 = K_T[j]
            q1 = K_T[n + j]
            q2 = K_T[2 * n + j]
            q3 = K_T[3 * n + j]
            a = (((0.0 + k0 * PHT_T[j]) + k1 * PHT_T[n + j]) + k2 * PHT_T[2 * n + j]) + k3 * PHT_T[3 * n + j]
            b = (((0.0 + p0 * q0) + p1 * q1) + p2 * q2) + p3 * q3
            d = (((0.0 + s0 * q0) + s1 * q1) + s2 * q2) + s3 * q3
            d2 = (((0.0 + KS_T[j] * k0) + KS_T[n + j] * k1) + KS_T[2 * n + j] * k2) + KS_T[3 * n + j] * k3
            v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - b - a + d2))
            P[i, j] = v
            P[j, i] = v


@jitable
def _joseph_pairs4_general(P: np.ndarray, K_T: np.ndarray, PHT_T: np.ndarray, HP: np.ndarray, KS_T: np.ndarray,
                           n: int) -> None:
    # :func:`_joseph_pairs4` where P is not symmetric to the bit on H's columns (or of another size): all six sums
    for i in range(n):
        k0 = K_T[i]
        k1 = K_T[n + i]
        k2 = K_T[2 * n + i]
        k3 = K_T[3 * n + i]
        p0 = PHT_T[i]
        p1 = PHT_T[n + i]
        p2 = PHT_T[2 * n + i]
        p3 = PHT_T[3 * n + i]
        s0 = KS_T[i]
        s1 = KS_T[n + i]
        s2 = KS_T[2 * n + i]
        s3 = KS_T[3 * n + i]
        h0 = HP[i]
        h1 = HP[n + i]
        h2 = HP[2 * n + i]
        h3 = HP[3 * n + i]
        for j in range(i, n):
            q0 = K_T[j]
            q1 = K_T[n + j]
            q2 = K_T[2 * n + j]
            q3 = K_T[3 * n + j]
            a = (((0.0 + k0 * HP[j]) + k1 * HP[n + j]) + k2 * HP[2 * n + j]) + k3 * HP[3 * n + j]
            b = (((0.0 + p0 * q0) + p1 * q1) + p2 * q2) + p3 * q3
            d = (((0.0 + s0 * q0) + s1 * q1) + s2 * q2) + s3 * q3
            a2 = (((0.0 + q0 * h0) + q1 * h1) + q2 * h2) + q3 * h3
            b2 = (((0.0 + PHT_T[j] * k0) + PHT_T[n + j] * k1) + PHT_T[2 * n + j] * k2) + PHT_T[3 * n + j] * k3
            d2 = (((0.0 + KS_T[j] * k0) + KS_T[n + j] * k1) + KS_T[2 * n + j] * k2) + KS_T[3 * n + j] * k3
            v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - a2 - b2 + d2))
            P[i, j] = v
            P[j, i] = v


@jitable
def _joseph_pairs1(P: np.ndarray, K_T: np.ndarray, PHT_T: np.ndarray, HP: np.ndarray, KS_T: np.ndarray, n: int,
                   sym: bool) -> None:
    # :func:`_joseph_pairs` of a 1-row H (a zero-rotation update, a gyro or yaw update): each sum one product
    # added to 0.0; symmetric to the bit (over the DIM_X states), a loop of its own with constant bounds
    if sym and n == DIM_X:
        for i in range(DIM_X):
            k = K_T[i]
            p = PHT_T[i]
            s = KS_T[i]
            for j in range(i, DIM_X):
                q = K_T[j]
                a = 0.0 + k * PHT_T[j]
                b = 0.0 + p * q
                d = 0.0 + s * q
                d2 = 0.0 + KS_T[j] * k
                v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - b - a + d2))
                P[i, j] = v
                P[j, i] = v
        return
    for i in range(n):
        k = K_T[i]
        p = PHT_T[i]
        s = KS_T[i]
        h = HP[i]
        for j in range(i, n):
            q = K_T[j]
            a = 0.0 + k * HP[j]
            b = 0.0 + p * q
            d = 0.0 + s * q
            a2 = 0.0 + q * h
            b2 = 0.0 + PHT_T[j] * k
            d2 = 0.0 + KS_T[j] * k
            v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - a2 - b2 + d2))
            P[i, j] = v
            P[j, i] = v


def _joseph_update_loops(x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray,
                         gate_nis: float) -> tuple[float, bool]:
    # compiled: :func:`_joseph_core` in one zeroed scratch buffer (on the stack: no allocation)
    return _joseph_core(x, P, y, H, R, gate_nis, stack_zeros(SCRATCH, joseph_scratch(H.shape[0], P.shape[0])))


@jitable
def _inverse_spd_into(S: np.ndarray, SI: np.ndarray, L: np.ndarray, W: np.ndarray, m: int) -> bool:
    """SI <- S^-1 of a symmetric positive definite S (m x m, row-major in a vector; its lower triangle) by
    Cholesky, S = L L^T, S^-1 = L^-T L^-1 (a 1 x 1 S: 1 / s, as LAPACK's inverse), with L and W = L^-1 (m x m
    scratch; each entry written before it is read); False (SI undefined) when S is not positive definite or not
    finite."""
    if m == 1:
        s = S[0]
        if s != 0.0 and math.isfinite(s):
            SI[0] = 1.0 / s
            return True
        return False
    for j in range(m):
        d = S[j * m + j]
        for k in range(j):
            d -= L[j * m + k] * L[j * m + k]
        if not (d > 0.0 and math.isfinite(d)):
            return False
        ljj = math.sqrt(d)
        L[j * m + j] = ljj
        for i in range(j + 1, m):
            a = S[i * m + j]
            for k in range(j):
                a -= L[i * m + k] * L[j * m + k]
            L[i * m + j] = a / ljj
    for j in range(m):
        W[j * m + j] = 1.0 / L[j * m + j]
        for i in range(j + 1, m):
            a = 0.0
            for k in range(j, i):
                a += L[i * m + k] * W[k * m + j]
            W[i * m + j] = -a / L[i * m + i]
    for r in range(m):
        for c in range(r, m):
            a = 0.0
            for k in range(c, m):
                a += W[k * m + r] * W[k * m + c]
            SI[r * m + c] = a
            SI[c * m + r] = a
    return True


@jitable
def _inverse_spd(S: np.ndarray, SI: np.ndarray) -> bool:
    """:func:`_inverse_spd_into` of a 2-D S into a 2-D SI, with its own scratch."""
    m = S.shape[0]
    LW = np.zeros((4, m * m))
    for r in range(m):
        for c in range(m):
            LW[0, r * m + c] = S[r, c]
    ok = _inverse_spd_into(LW[0], LW[1], LW[2], LW[3], m)
    for r in range(m):
        for c in range(m):
            SI[r, c] = LW[1, r * m + c]
    return ok


@jitable_as(_joseph_update_loops)
def joseph_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray,
                  gate_nis: float) -> tuple[float, bool]:
    """Apply innovation y with Jacobian H and noise R, unless its NIS exceeds ``gate_nis`` (0 = no gate).

    The Joseph form (I - K H) P (I - K H)^T + K R K^T multiplied out, with S = H P H^T + R::

        P <- P - K (H P) - (P H^T) K^T + K S K^T     (then symmetrised: (P + P^T) / 2)

    the same matrix in O(n^2 m) for an m-row H (no n x n products). Compiled, it runs as loops (numba's loops
    over 10 x 10 cost less than its small BLAS calls), and S^-1 by Cholesky (S is symmetric positive
    definite; LAPACK's inverse when it is not); for h = x_a + x_b (every product a single
    term) both forms are the same arithmetic to the bit."""
    # (uncompiled, numpy's per-call cost dominates at 10 states: scalars as Python floats, S^-1 without
    # np.linalg.inv's checks, the same products and sums in the same order)
    PHT = P @ H.T
    HP = H @ P
    S = H @ PHT + R
    s00 = S.item(0)
    scalar = S.shape[0] == 1 and s00 != 0.0 and math.isfinite(s00)
    SI = np.array([[1.0 / s00]]) if scalar else _inverse(S)  # LAPACK's inverse of a 1 x 1 is 1 / s
    nis = float(y @ SI @ y)
    if gate_nis > 0.0 and not nis <= gate_nis:
        return nis, False
    K = PHT @ SI
    x += K @ y
    for i in ANGLES:
        x[i] = (x.item(i) + math.pi) % (2.0 * math.pi) - math.pi
    KT = K.T
    Pn = P - K @ HP
    Pn -= PHT @ KT
    Pn += (K @ S) @ KT
    np.add(Pn, Pn.T, out=P)  # (P + P^T) / 2 written into P: the same sum, then the same product
    P *= 0.5
    return nis, True


try:  # np.linalg.inv's own parts (numpy 2: numpy.linalg._linalg)
    from numpy.linalg._linalg import _raise_linalgerror_singular, _umath_linalg
except ImportError:  # pragma: no cover - another numpy: np.linalg.inv itself
    _umath_linalg = None


def _inverse(S: np.ndarray) -> np.ndarray:
    """np.linalg.inv(S) of a 2-D float64 S: the same LAPACK call and the same error on a singular S, without
    the wrapper's checks and conversions (a third of an update's time uncompiled)."""
    if _umath_linalg is None or S.dtype != np.float64 or S.ndim != 2:
        return np.linalg.inv(S)
    with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore",
                     under="ignore"):
        return _umath_linalg.inv(S, signature="d->d")


@jitable
def _tracks_innovation_into(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, H: np.ndarray,
                            y: np.ndarray) -> None:
    # update_tracks' H (into a zeroed ``H``) and y = z - h: models.tracks_model's loops and the slip weight, the
    # same expressions, without h, H and z - h as arrays of their own
    k = x[SLIP]
    w_cmd = x[OMEGA] / k
    w = slip_resolution(x, P)
    for i in range(A.shape[0]):
        y[i] = z[i] - (A[i, 0] * x[VX] + A[i, 1] * x[VY] + A[i, 2] * w_cmd)
        H[i, VX] = A[i, 0]
        H[i, VY] = A[i, 1]
        H[i, OMEGA] = A[i, 2] / k
        H[i, SLIP] = -A[i, 2] * w_cmd / k
        if w != 1.0:
            H[i, SLIP] *= w


def _update_tracks_loops(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, R: np.ndarray,
                         gate_nis: float, y: np.ndarray) -> tuple[float, bool]:
    # compiled: H and the Joseph update's scratch in one zeroed buffer (on the stack: no allocation)
    m = z.shape[0]
    n = P.shape[0]
    buf = stack_zeros(SCRATCH, m * n + joseph_scratch(m, n))
    H = buf[0:m * n].reshape(m, n)
    _tracks_innovation_into(x, P, z, A, H, y)
    return _joseph_core(x, P, y, H, R, gate_nis, buf[m * n:])


@jitable_as(_update_tracks_loops)
def update_tracks(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float,
                  y: np.ndarray) -> tuple[float, bool]:
    """Track-speed update (``models.tracks_model``, its k column weighted by ``models.slip_resolution``); ``y``
    receives the per-track innovations [m/s]."""
    h, H = tracks_model(x, A)
    w = slip_resolution(x, P)
    if w != 1.0:  # k learned where the rotation is resolved
        for i in range(H.shape[0]):
            H[i, SLIP] *= w
    y[:] = z - h
    return joseph_update(x, P, y, H, R, gate_nis)


@jitable
def track_statistics(s: np.ndarray, RO: np.ndarray, out: np.ndarray) -> None:
    """What the pipeline needs from the track speeds before choosing their noise: ``RO`` stacks the
    least-squares residual projector (rows 0..N-1) over the yaw-rate row of pinv(A) (row N); ``out`` receives
    (sum of the squared residuals, the tracks' yaw rate, max |s|)."""
    ro = RO @ s
    n = ro.shape[0] - 1
    r = ro[:n]
    out[0] = r @ r
    out[1] = ro[n]
    out[2] = np.max(np.abs(s))


def _tracks_noise_matrix_loops(n: int, var: float, c: float, outer: np.ndarray) -> np.ndarray:
    R = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            r = var if i == j else 0.0 * var
            R[i, j] = r + c * outer[i, j] if c != 0.0 else r
    return R


@jitable_as(_tracks_noise_matrix_loops)  # compiled: the same arithmetic without the vector temporaries
def tracks_noise_matrix(n: int, var: float, c: float, outer: np.ndarray) -> np.ndarray:
    """R = var I + c ``outer`` (n x n; the c term only when c != 0)."""
    eye = _EYES.get(n)
    if eye is None:
        eye = _EYES[n] = np.eye(n)  # the identity of each size made once (np.eye costs more than the product)
        eye.flags.writeable = False
    R = eye * var
    if c != 0.0:
        R += c * outer
    return R


_EYES: dict[int, np.ndarray] = {}


def _update_tracks_noise_loops(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, var: float, c: float,
                               outer: np.ndarray, gate_nis: float, y: np.ndarray) -> tuple[float, bool]:
    # compiled: R (as _tracks_noise_matrix_loops), H and the Joseph update's scratch in one zeroed buffer (on the
    # stack: no allocation)
    m = z.shape[0]
    n = P.shape[0]
    buf = stack_zeros(SCRATCH, m * m + m * n + joseph_scratch(m, n))
    R = buf[0:m * m].reshape(m, m)
    for i in range(m):
        for j in range(m):
            r = var if i == j else 0.0 * var
            R[i, j] = r + c * outer[i, j] if c != 0.0 else r
    H = buf[m * m:m * m + m * n].reshape(m, n)
    _tracks_innovation_into(x, P, z, A, H, y)
    return _joseph_core(x, P, y, H, R, gate_nis, buf[m * m + m * n:])


@jitable_as(_update_tracks_noise_loops)
def update_tracks_noise(x: np.ndarray, P: np.ndarray, z: np.ndarray, A: np.ndarray, var: float, c: float,
                        outer: np.ndarray, gate_nis: float, y: np.ndarray) -> tuple[float, bool]:
    """:func:`update_tracks` with R = var I + c ``outer`` built here (:func:`tracks_noise_matrix`)."""
    return update_tracks(x, P, z, A, tracks_noise_matrix(z.shape[0], var, c, outer), gate_nis, y)


def _update_linear_loops(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray,
                         gate_nis: float, wrap_yaw: bool, y: np.ndarray) -> tuple[float, bool]:
    # compiled: H x as a loop over H's non-zero entries (in place of numba's BLAS call and two temporaries); the
    # same bits for the H of every linear update (rows of one or two unit entries: h = x_a or x_a + x_b, exact
    # in any order)
    for r in range(H.shape[0]):
        a = 0.0
        for k in range(H.shape[1]):
            hk = H[r, k]
            if hk != 0.0:
                a += hk * x[k]
        y[r] = z[r] - a
    if wrap_yaw:
        y[0] = (y[0] + math.pi) % (2.0 * math.pi) - math.pi
    return _joseph_core(x, P, y, H, R, gate_nis, stack_zeros(SCRATCH, joseph_scratch(H.shape[0], P.shape[0])))


@jitable_as(_update_linear_loops)
def update_linear(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                  wrap_yaw: bool, y: np.ndarray) -> tuple[float, bool]:
    """Update with a linear model h = H x (gyro, IMU yaw, body twist); ``wrap_yaw``: y is an angle."""
    y[:] = z - H @ x
    if wrap_yaw:
        y[0] = (y[0] + math.pi) % (2.0 * math.pi) - math.pi
    return joseph_update(x, P, y, H, R, gate_nis)


@jitable
def update_two_linear(x: np.ndarray, P: np.ndarray, z: np.ndarray, H1: np.ndarray, H2: np.ndarray, R: np.ndarray,
                      gates: np.ndarray, slip_bounds: np.ndarray, y: np.ndarray, result: np.ndarray) -> None:
    """Two 1-D linear updates in a row in one call (the IMU's gyro rate, then its yaw, which is an angle), each
    gated and followed by the k clamp exactly as two :func:`update_linear` calls: z, R (2, 1, 1), gates, y (2,);
    ``result`` receives (NIS 1, applied 1, NIS 2, applied 2)."""
    for i in range(2):
        nis, ok = update_linear(x, P, z[i:i + 1], H1 if i == 0 else H2, R[i], gates[i], i == 1, y[i:i + 1])
        result[2 * i] = nis
        result[2 * i + 1] = 1.0 if ok else 0.0
        if ok:
            if x[SLIP] < slip_bounds[0]:
                x[SLIP] = slip_bounds[0]
            elif x[SLIP] > slip_bounds[1]:
                x[SLIP] = slip_bounds[1]


@dataclass(frozen=True, slots=True)
class Kernels:
    """One set of step functions: ``name`` is "numba" or "numpy"."""

    name: str
    predict: Any
    update_tracks: Any
    update_linear: Any
    update_two_linear: Any
    track_statistics: Any
    update_tracks_noise: Any
    estimate_problem: Any  # validity.estimate_problem, compiled; None: run on Python floats (faster uncompiled)


_NUMBA_KERNELS: Kernels | None = None
NUMPY_KERNELS = Kernels("numpy", predict, update_tracks, update_linear, update_two_linear, track_statistics,
                        update_tracks_noise, None)


def kernels(backend: str = "auto") -> Kernels:
    """The step functions for ``backend``: "numba" (compiled, cached on disk), "numpy", or "auto"."""
    global _NUMBA_KERNELS
    if backend == "numpy" or (backend == "auto" and not NUMBA_AVAILABLE):
        return NUMPY_KERNELS
    if not NUMBA_AVAILABLE:
        raise OmnifuseError("[filter] backend = \"numba\" needs numba (pip install 'omnifuse[fast]')")
    if _NUMBA_KERNELS is None:
        from omnifuse.estimator import jit, models, state, validity

        invalidate_stale_cache(__file__, [__file__, state.__file__, models.__file__, validity.__file__,
                                          jit.__file__])  # jit: stack_zeros' code
        _NUMBA_KERNELS = Kernels("numba", njit(_predict_loops), njit(_update_tracks_loops),
                                 njit(_update_linear_loops), njit(update_two_linear), njit(track_statistics),
                                 njit(_update_tracks_noise_loops),
                                 njit(validity.estimate_problem))
    return _NUMBA_KERNELS


class EkfCore:
    """The fast path's :class:`~omnifuse.estimator.core.FilterCore`: x, P and the step functions above (numba or
    numpy), with a k clamp (``slip_bounds``) applied after each update. Its kernels fuse the steps that the
    generic cores compose (:class:`~omnifuse.estimator.core.ComposedUpdates`): the same arithmetic, one call."""

    kind = "ekf"

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: np.ndarray, max_step_s: float,
                 slip_bounds: tuple[float, float], backend: str = "auto") -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.max_step_s = float(max_step_s)
        self.slip_min, self.slip_max = slip_bounds
        self.kernels = kernels(backend)
        self.k = self.kernels  # the short name the step calls below use
        self._no_jacobian = np.zeros((0, 0))  # predict's F_total when only x and P are wanted
        self._y: dict[int, np.ndarray] = {}
        self._y2 = np.zeros(2)
        self._stats = np.zeros(3)
        self._two = np.zeros(4)
        self._slip_bounds = np.array([self.slip_min, self.slip_max], dtype=float)
        self._tracks_step: Any = None  # compiled on the first track measurement (a twist robot never needs it)
        if self.k is NUMPY_KERNELS:
            # uncompiled, the fused kernel saves no call but costs its temporaries: compose the two generic
            # updates instead (the same arithmetic in the same order, as the filterpy cores do)
            self.update_gyro_and_yaw = types.MethodType(ComposedUpdates.update_gyro_and_yaw, self)  # type: ignore[method-assign]

    @property
    def backend(self) -> str:
        """"numba" or "numpy"."""
        return self.k.name

    def predict(self, dt: float) -> None:
        """x, P <- f(x, dt), F P F^T + Q (in steps of at most ``max_step_s``)."""
        self.k.predict(self.x, self.P, dt, self.q, self.max_step_s, self._no_jacobian)

    def update_tracks(self, z: np.ndarray, A: np.ndarray, R: np.ndarray, gate_nis: float) -> tuple[float, bool,
                                                                                                   np.ndarray]:
        """Track-speed update with noise R: (NIS, applied, per-track innovations)."""
        y = self._buffer(z.shape[0])
        nis, ok = self.k.update_tracks(self.x, self.P, z, A, R, gate_nis, y)
        if ok:
            self._clamp_slip()
        return nis, ok, y

    def update_linear(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_nis: float,
                      wrap_yaw: bool = False) -> tuple[float, bool, np.ndarray]:
        """Update with h = H x; ``wrap_yaw``: the innovation is an angle. (NIS, applied, innovation)."""
        y = self._buffer(z.shape[0])
        nis, ok = self.k.update_linear(self.x, self.P, z, H, R, gate_nis, wrap_yaw, y)
        if ok:
            self._clamp_slip()
        return nis, ok, y

    def track_statistics(self, s: np.ndarray, RO: np.ndarray) -> tuple[float, float, float]:
        """:func:`track_statistics` as (squared residual sum, tracks' yaw rate, max |s|)."""
        out = self._stats
        self.k.track_statistics(s, RO, out)
        rr, omega, s_max = out.tolist()  # one conversion to Python floats
        return rr, omega, s_max

    def update_tracks_noise(self, z: np.ndarray, A: np.ndarray, var: float, c: float, outer: np.ndarray,
                            gate_nis: float) -> tuple[float, bool, np.ndarray]:
        """:meth:`update_tracks` with R = var I + c ``outer`` (built inside the kernel)."""
        y = self._buffer(z.shape[0])
        nis, ok = self.k.update_tracks_noise(self.x, self.P, z, A, var, c, outer, gate_nis, y)
        if ok:
            self._clamp_slip()
        return nis, ok, y

    def tracks_step(self, rates: np.ndarray, step: TracksStep, gyro_fresh: bool, gyro_rate: float
                    ) -> tuple[list[float], np.ndarray]:
        """The tracks' statistics, noise and update in one kernel call (:func:`tracks_step`): (``out`` as
        Python floats, the innovation buffer)."""
        y = self._buffer(step.s.shape[0])
        if self._tracks_step is None:
            self._tracks_step = tracks_step_kernel(self.k.name)
        self._tracks_step(self.x, self.P, rates, step.scale, step.RO, step.A, step.outer, step.prm, gyro_fresh,
                          gyro_rate, step.s, y, step.out)
        return step.out.tolist(), y

    def update_gyro_and_yaw(self, z: np.ndarray, H_gyro: np.ndarray, H_yaw: np.ndarray, R: np.ndarray,
                            gates: np.ndarray) -> tuple[float, bool, float, bool, float]:
        """:meth:`update_linear` for the gyro rate z[0] then the IMU yaw z[1] (an angle), in one kernel call:
        (gyro NIS, applied, yaw NIS, applied, yaw innovation)."""
        r = self._two
        self.k.update_two_linear(self.x, self.P, z, H_gyro, H_yaw, R, gates, self._slip_bounds, self._y2, r)
        nis, ok, nis_yaw, ok_yaw = r.tolist()  # one conversion to Python floats
        return nis, ok != 0.0, nis_yaw, ok_yaw != 0.0, self._y2.item(1)

    def _buffer(self, n: int) -> np.ndarray:
        """The innovation buffer of size n (reused: the returned y is valid until the next update)."""
        y = self._y.get(n)
        if y is None:
            y = self._y[n] = np.zeros(n)
        return y

    def changed(self) -> None:
        """x or P were edited in place (IMU yaw alignment): nothing to refresh for the EKF."""

    def _clamp_slip(self) -> None:
        """k into [slip_min, slip_max] (a physical fraction; the kernels' fused updates clamp the same way)."""
        x = self.x
        k = x[SLIP]
        if k < self.slip_min:
            x[SLIP] = self.slip_min
        elif k > self.slip_max:
            x[SLIP] = self.slip_max


# --- the tracks' whole step in one call ------------------------------------------------------------------------

@jitable
def tracks_step(x: np.ndarray, P: np.ndarray, rates: np.ndarray, scale: np.ndarray, RO: np.ndarray, A: np.ndarray,
                outer: np.ndarray, prm: np.ndarray, gyro_fresh: bool, gyro_rate: float, s: np.ndarray,
                y: np.ndarray, out: np.ndarray) -> None:
    """One track-encoder measurement after the prediction: speeds and statistics (``models.tracks_prepare``),
    then, unless every track is at rest, the noise (``models.tracks_noise``) and the gated update with
    R = var I + c ``outer`` (:func:`update_tracks_noise`) followed by the k clamp. ``prm``: the
    ``models.TRACKS_*`` parameters; ``s``, ``y`` receive the speeds and innovations; ``out`` receives (rr per
    degree of freedom, the tracks' yaw rate, max |s|, updated (1) or at rest (0), var, |omega disagreement|,
    NIS, applied (1/0))."""
    if tracks_prepare(rates, scale, RO, prm, s, out):
        out[3] = 0.0
        return
    omega_tracks = out[1] if prm[TRACKS_SEES_ROTATION] != 0.0 else 0.0
    var, c, disagreement = tracks_noise(out[0], omega_tracks, prm, gyro_fresh, gyro_rate, x[GYRO_BIAS], x[SLIP])
    nis, ok = update_tracks_noise(x, P, s, A, var, c, outer, prm[TRACKS_GATE], y)
    if ok:
        if x[SLIP] < prm[TRACKS_SLIP_MIN]:
            x[SLIP] = prm[TRACKS_SLIP_MIN]
        elif x[SLIP] > prm[TRACKS_SLIP_MAX]:
            x[SLIP] = prm[TRACKS_SLIP_MAX]
    out[3] = 1.0
    out[4] = var
    out[5] = disagreement
    out[6] = nis
    out[7] = 1.0 if ok else 0.0


_TRACKS_STEP: dict[str, Any] = {}


def tracks_step_kernel(backend: str) -> Any:
    """:func:`tracks_step` for the kernels named ``backend`` ("numba": compiled on first use, cached on disk)."""
    if backend != "numba":
        return tracks_step
    fn = _TRACKS_STEP.get(backend)
    if fn is None:
        fn = _TRACKS_STEP[backend] = njit(tracks_step)
    return fn
