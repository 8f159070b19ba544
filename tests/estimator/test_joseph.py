"""The Joseph update multiplied out (``ekf.joseph_update``: numpy's vector form, compiled loops) against the
textbook form (I - K H) P (I - K H)^T + K R K^T, and its S^-1 by Cholesky against LAPACK's."""

from __future__ import annotations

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
