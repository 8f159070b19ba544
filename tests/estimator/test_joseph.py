"""The Joseph update multiplied out (``ekf.joseph_update``: numpy's vector form, compiled loops) against the
textbook form (I - K H) P (I - K H)^T + K R K^T, and its S^-1 by Cholesky against LAPACK's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.estimator import ekf
from omnifuse.estimator.jit import NUMBA_AVAILABLE, njit
from omnifuse.estimator.state import ANGLES, DIM_X, GYRO_BIAS, OMEGA, SLIP, VX, VY

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not NUMBA_AVAILABLE,
                                                                     reason="numba not installed (the fast extra)"))]


def _spd(g: np.random.Generator, n: int, scale: float) -> np.ndarray:
    B = g.normal(size=(n, n))
    return (B @ B.T + n * np.eye(n)) * scale


def _textbook(x: np.ndarray, P: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[np.ndarray,
                                                                                                     np.ndarray]:
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ y
    for i in ANGLES:
        x[i] = (x[i] + np.pi) % (2 * np.pi) - np.pi
    I_KH = np.eye(DIM_X) - K @ H
    return x, I_KH @ P @ I_KH.T + K @ R @ K.T


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("m", [1, 3, 4])
def test_the_multiplied_out_update_is_the_textbook_joseph_form(backend, m):
    update = ekf.kernels(backend).update_linear  # h = H x: joseph_update inside (compiled: its loops)
    g = np.random.default_rng(m)
    for _ in range(30):
        P = _spd(g, DIM_X, 1e-3)
        x = g.normal(size=DIM_X) * 0.1
        H = np.zeros((m, DIM_X))
        H[:, [VX, VY, OMEGA, SLIP]] = g.normal(size=(m, 4))  # the tracks' columns; the rest stays zero
        R = _spd(g, m, 1e-4)
        z = H @ x + g.normal(size=m) * 0.01
        x_ref, P_ref = _textbook(x, P, z - H @ x, H, R)
        nis, ok = update(x, P, z, H, R, 0.0, False, np.zeros(m))
        assert ok and nis > 0.0
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-13)
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-13 * np.abs(P_ref).max())
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() > 0.0


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_and_the_plain_update_agree_and_for_a_sum_of_two_states_to_the_bit():
    numba_update = ekf.kernels("numba").update_linear
    plain_update = ekf.kernels("numpy").update_linear
    g = np.random.default_rng(7)
    for m in (0, 1, 4):  # 0: h = x_a + x_b (the gyro, the IMU yaw)
        rows = max(m, 1)
        for _ in range(30):
            P = _spd(g, DIM_X, 1e-3)
            x = g.normal(size=DIM_X) * 0.1
            H = np.zeros((rows, DIM_X))
            if m == 0:
                H[0, [OMEGA, GYRO_BIAS]] = 1.0
            else:
                H[:, [VX, OMEGA, SLIP]] = g.normal(size=(rows, 3))
            R = _spd(g, rows, 1e-4)
            z = H @ x + g.normal(size=rows) * 0.01
            x2, P2 = x.copy(), P.copy()
            a = numba_update(x, P, z, H, R, 0.0, False, np.zeros(rows))
            b = plain_update(x2, P2, z, H, R, 0.0, False, np.zeros(rows))
            if m == 0:
                assert a == b and np.array_equal(x, x2) and np.array_equal(P, P2)
            else:
                assert a[1] == b[1] and a[0] == pytest.approx(b[0], rel=1e-12)
                np.testing.assert_allclose(P, P2, rtol=0, atol=1e-14 * np.abs(P2).max())


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_cholesky_inverse_is_lapacks_and_refuses_what_is_not_positive_definite():
    inverse = njit(ekf._inverse_spd)
    g = np.random.default_rng(3)
    for m in (1, 2, 4, 6):
        S = _spd(g, m, 1e-2)
        SI = np.empty((m, m))
        assert inverse(S, SI)
        np.testing.assert_allclose(SI, np.linalg.inv(S), rtol=1e-12, atol=0)
        assert np.array_equal(SI, SI.T)
    SI = np.empty((2, 2))
    assert not inverse(np.array([[1.0, 2.0], [2.0, 1.0]]), SI)  # indefinite
    assert not inverse(np.array([[0.0]]), np.empty((1, 1)))
    assert not inverse(np.array([[np.nan, 0.0], [0.0, 1.0]]), SI)


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_indefinite_s_takes_lapacks_inverse_and_a_singular_one_raises(backend):
    update = ekf.kernels(backend).update_linear
    H = np.zeros((2, DIM_X))
    H[0, VX] = H[1, VY] = 1.0
    P = np.eye(DIM_X) * 1e-2
    # S = H P H^T + R = [[0.01, 0.02], [0.02, 0.01]]: indefinite, yet invertible (the update is applied as the
    # formula says; the vector form and the loops agree)
    R = np.array([[0.0, 0.02], [0.02, 0.0]])
    x = np.zeros(DIM_X)
    x[SLIP] = 0.5
    x_ref, P_ref = _textbook(x, P, np.array([0.01, 0.0]), H, R)
    update(x, P, np.array([0.01, 0.0]), H, R, 0.0, False, np.zeros(2))
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(P, 0.5 * (P_ref + P_ref.T), rtol=0, atol=1e-15)
    with pytest.raises(np.linalg.LinAlgError):
        update(np.zeros(DIM_X), np.eye(DIM_X) * 1e-2, np.zeros(2), H, -np.eye(2) * 1e-2, 0.0, False, np.zeros(2))


def _joseph_before(x, P, y, H, R, gate_nis):
    # the compiled form before its symmetric pairs (the general form: H P computed, six sums per pair)
    # :func:`joseph_update` element by element, every sum over its index in ascending order; the products with
    # H skip its all-zero columns (adding a product with 0 changes no finite sum; a non-finite P outside H's
    # columns then stays out of S and K, where the vector form would spread it)
    n = P.shape[0]
    m = H.shape[0]
    cols = np.empty(n, dtype=np.int64)
    nc = 0
    for k in range(n):
        for r in range(m):
            if H[r, k] != 0.0:
                cols[nc] = k
                nc += 1
                break
    work = np.zeros((4, m, n))  # one allocation for (P H^T)^T, H P, K^T and (K S)^T
    PHT_T = work[0]
    HP = work[1]
    K_T = work[2]  # K = P H^T S^-1
    KS_T = work[3]
    for r in range(m):
        for c in range(nc):
            k = cols[c]
            h = H[r, k]
            for i in range(n):
                PHT_T[r, i] += P[i, k] * h
                HP[r, i] += h * P[k, i]
    SS = np.empty((2, m, m))
    S = SS[0]
    SI = SS[1]
    for r in range(m):
        for c in range(m):
            a = 0.0
            for t in range(nc):
                k = cols[t]
                a += H[r, k] * PHT_T[c, k]
            S[r, c] = a + R[r, c]
    if not ekf._inverse_spd(S, SI):
        SI[:, :] = np.linalg.inv(S)  # singular or not finite: inv (compiled, it raises on NaN where numpy's propagates)
    nis = 0.0
    for c in range(m):
        a = 0.0
        for r in range(m):
            a += y[r] * SI[r, c]
        nis += a * y[c]
    if gate_nis > 0.0 and not nis <= gate_nis:
        return nis, False
    for c in range(m):
        for r in range(m):
            si = SI[r, c]
            for i in range(n):
                K_T[c, i] += PHT_T[r, i] * si
    for i in range(n):
        a = 0.0
        for r in range(m):
            a += K_T[r, i] * y[r]
        x[i] += a
    for i in ANGLES:
        x[i] = (x[i] + math.pi) % (2.0 * math.pi) - math.pi
    for c in range(m):
        for r in range(m):
            sv = S[r, c]
            for i in range(n):
                KS_T[c, i] += K_T[r, i] * sv
    for i in range(n):  # P_ij and P_ji from the same products, each pair once (P is read before written)
        for j in range(i, n):
            a = 0.0
            b = 0.0
            d = 0.0
            a2 = 0.0
            b2 = 0.0
            d2 = 0.0
            for r in range(m):
                a += K_T[r, i] * HP[r, j]
                b += PHT_T[r, i] * K_T[r, j]
                d += KS_T[r, i] * K_T[r, j]
                a2 += K_T[r, j] * HP[r, i]
                b2 += PHT_T[r, j] * K_T[r, i]
                d2 += KS_T[r, j] * K_T[r, i]
            v = 0.5 * ((P[i, j] - a - b + d) + (P[j, i] - a2 - b2 + d2))
            P[i, j] = v
            P[j, i] = v
    return nis, True


def _tracks_noise_before(x, P, z, A, var, c, outer, gate_nis, y):
    # update_tracks_noise as compiled before: R, h, H built by their own loops, then the update above
    R = ekf.tracks_noise_matrix(z.shape[0], var, c, outer)
    h, H = ekf.tracks_model(x, A)
    w = ekf.slip_resolution(x, P)
    if w != 1.0:
        for i in range(H.shape[0]):
            H[i, SLIP] *= w
    y[:] = z - h
    return _joseph_before(x, P, y, H, R, gate_nis)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_update_and_prediction_give_the_bits_of_their_general_loops():
    """The update's shared sums where P is symmetric to the bit on H's columns, and the prediction in place over
    F's entries, are the general loops' arithmetic (the compiled forms before them): the same bits, with P
    symmetric to the bit and not, the velocities' entries of F zero and not, one step and many."""
    from omnifuse.estimator.jit import jitable

    jitable(_joseph_before)
    before = njit(_joseph_before)
    tracks_before = njit(_tracks_noise_before)
    predict_before = njit(ekf.predict)  # its plain body: process_model and covariance_step's loops
    k = ekf.kernels("numba")
    g = np.random.default_rng(11)
    A = np.array([[1.0, 1.0, -0.25], [1.0, -1.0, -0.25], [1.0, 1.0, 0.25], [1.0, -1.0, 0.25]])
    outer = A[:, 2:3] @ A[:, 2:3].T
    for t in range(300):
        P = _spd(g, DIM_X, 1e-3)
        P = 0.5 * (P + P.T)  # symmetric to the bit
        if t % 2:  # not symmetric to the bit on the tracks' columns (a prediction's rounding)
            P[VX, 0] = np.nextafter(P[VX, 0], 1.0)
            P[2, SLIP] = np.nextafter(P[2, SLIP], -1.0)
        x = g.normal(size=DIM_X) * 0.3
        x[SLIP] = 0.5
        if t % 5 == 0:
            x[VX] = x[VY] = 0.0  # F's entries with the velocities vanish (skipped)
        m = 1 + t % 4
        H = np.zeros((m, DIM_X))
        H[:, [VX, VY, OMEGA, SLIP]] = g.normal(size=(m, 4))
        R = _spd(g, m, 1e-4)
        y = np.zeros(m)
        runs = []
        for update in (k.update_linear, before):
            x2, P2 = x.copy(), P.copy()
            if update is before:
                r = before(x2, P2, y, H, R, 0.0)  # the innovation update_linear used
            else:
                r = update(x2, P2, H @ x2 + g.normal(size=m) * 0.01, H, R, 0.0, False, y)
            runs.append((r, _bits(x2), _bits(P2)))
        assert runs[0][0] == runs[1][0]
        assert np.array_equal(runs[0][1], runs[1][1]) and np.array_equal(runs[0][2], runs[1][2])
        z = A @ np.array([x[VX], x[VY], x[OMEGA] / x[SLIP]]) + g.normal(size=4) * 0.01
        c = 0.0 if t % 3 == 0 else 1e-4
        got = []
        for update in (tracks_before, k.update_tracks_noise):
            x2, P2, y2 = x.copy(), P.copy(), np.zeros(4)
            r = update(x2, P2, z, A, 1e-4, c, outer, 0.0, y2)
            got.append((r, _bits(x2), _bits(P2), _bits(y2)))
        assert got[0][0] == got[1][0]
        assert all(np.array_equal(a, b) for a, b in zip(got[0][1:], got[1][1:], strict=True))
        q = g.uniform(0.0, 1e-2, DIM_X)
        dt = (0.005, 0.01, 0.3, 0.0)[t % 4]
        states = []
        for pred in (predict_before, k.predict):
            x2, P2 = x.copy(), P.copy()
            pred(x2, P2, dt, q, 0.05, np.zeros((0, 0)))
            states.append((_bits(x2), _bits(P2)))
        assert np.array_equal(states[0][0], states[1][0]) and np.array_equal(states[0][1], states[1][1])


def _tracks_before(x, P, z, A, R, gate_nis, y):
    # update_tracks as compiled before: h, H by models.tracks_model's loops, then the general update above
    h, H = ekf.tracks_model(x, A)
    w = ekf.slip_resolution(x, P)
    if w != 1.0:
        for i in range(H.shape[0]):
            H[i, SLIP] *= w
    y[:] = z - h
    return _joseph_before(x, P, y, H, R, gate_nis)


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_update_of_any_number_of_tracks_and_rows_gives_the_bits_of_the_general_loops():
    """The Joseph update's pair loops written out for 1 and 4 rows, its general loops for the others, and the
    tracks' update with its noise given (H and y without arrays of their own, one scratch): the bits of the
    general loops before them, for 1 to 6 tracks, P symmetric to the bit or not, a gate passed or not."""
    from omnifuse.estimator.jit import jitable

    jitable(_joseph_before)
    jitable(_tracks_before)
    before = njit(_tracks_before)
    k = ekf.kernels("numba")
    g = np.random.default_rng(5)
    for t in range(120):
        n = 1 + t % 6
        A = np.column_stack([np.ones(n), g.normal(size=n), g.normal(size=n) * 0.3])
        if t % 7 == 0:
            A[:, 1] = 0.0  # a column of H all zero (skipped)
        P = _spd(g, DIM_X, 1e-3)
        P = 0.5 * (P + P.T)
        if t % 2:
            P[VY, 3] = np.nextafter(P[VY, 3], 1.0)
        x = g.normal(size=DIM_X) * 0.3
        x[SLIP] = 0.6
        z = A @ np.array([x[VX], x[VY], x[OMEGA] / x[SLIP]]) + g.normal(size=n) * 0.01
        R = _spd(g, n, 1e-4)
        gate = 0.0 if t % 3 else 2.0
        got = []
        for update in (before, k.update_tracks):
            x2, P2, y2 = x.copy(), P.copy(), np.zeros(n)
            r = update(x2, P2, z, A, R, gate, y2)
            got.append((r, _bits(x2), _bits(P2), _bits(y2)))
        assert got[0][0] == got[1][0]
        assert all(np.array_equal(a, b) for a, b in zip(got[0][1:], got[1][1:], strict=True))


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_track_statistics_are_the_vector_forms_to_rounding():
    """models.tracks_prepare compiled (its loops: RO s and r.r summed in ascending order) against its numpy form:
    the speeds and max |s| to the bit, the residual and the yaw rate to rounding (BLAS orders its sums its own
    way), the at-rest answer the same."""
    from omnifuse.estimator import models
    from omnifuse.estimator.jit import jitable

    def call(rates, scale, RO, prm, s, out):
        return models.tracks_prepare(rates, scale, RO, prm, s, out)

    jitable(call)
    compiled = njit(call)
    g = np.random.default_rng(9)
    for t in range(60):
        n = 2 + t % 5
        A = np.column_stack([np.ones(n), g.normal(size=n), g.normal(size=n) * 0.3])
        pinv = np.linalg.pinv(A)
        RO = np.vstack([np.eye(n) - A @ pinv, pinv[2:3]])
        scale = g.uniform(0.01, 0.1, n)
        rates = g.normal(size=n) * (1e-3 if t % 4 == 0 else 5.0)
        prm = np.zeros(models.TRACKS_PARAMS)
        prm[models.TRACKS_DOF] = float(n - 3 if n > 3 else 0)
        prm[models.TRACKS_REST_MPS] = 1e-3
        res = []
        for fn in (models.tracks_prepare, compiled):
            s, out = np.zeros(n), np.zeros(3)
            res.append((fn(rates, scale, RO, prm, s, out), s, out))
        assert res[0][0] == res[1][0]
        assert np.array_equal(res[0][1], res[1][1]) and res[0][2][2] == res[1][2][2]
        np.testing.assert_allclose(res[1][2][:2], res[0][2][:2], rtol=1e-12, atol=1e-15)
