"""Consistency: NEES inside the chi-square 95% bounds on data simulated from the model; P stays SPD."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

from omnifuse.estimator.ekf import EkfCore
from omnifuse.estimator.models import gyro_jacobian, tracks_model, yaw_jacobian
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import (
    DIM_X,
    IMU_YAW_OFFSET,
    SLIP,
    YAW,
    initial_state,
    noise_densities,
    process_model,
    process_noise,
)
from omnifuse.kinematics import constraint_matrix


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _monte_carlo_run(rng: np.random.Generator, A: np.ndarray, steps: int, dt: float = 0.01) -> np.ndarray:
    """One run: truth from the process model with its noise, measurements from the models with theirs."""
    settings = FilterSettings(initial_imu_yaw_drift_sigma_radps=3e-4, imu_yaw_drift_noise_radps_rthz=1e-5)
    q = noise_densities(settings)
    x0, P0 = initial_state(settings)
    x0[SLIP], P0[SLIP, SLIP] = 0.5, 0.05**2
    x0[IMU_YAW_OFFSET], P0[IMU_YAW_OFFSET, IMU_YAW_OFFSET] = 0.3, 0.01**2
    truth = rng.multivariate_normal(x0, P0)
    core = EkfCore(x0, P0, q, 0.05, (1e-3, 10.0))
    r_track, r_gyro, r_yaw = 0.01**2, 0.005**2, math.radians(1.0) ** 2
    Hg, Hy = gyro_jacobian(), yaw_jacobian()
    nees = np.empty(steps)
    zero = np.zeros(DIM_X)
    for k in range(steps):
        truth, F = process_model(truth, dt)
        truth = truth + rng.multivariate_normal(zero, process_noise(F, dt, q), method="eigh")
        core.predict(dt)
        core.update_linear(np.array([truth[5] + truth[6] + rng.normal(0, math.sqrt(r_gyro))]), Hg,
                           np.eye(1) * r_gyro, 0.0)
        core.update_linear(np.array([_wrap(truth[YAW] + truth[IMU_YAW_OFFSET] + rng.normal(0, math.sqrt(r_yaw)))]),
                           Hy, np.eye(1) * r_yaw, 0.0, True)
        if k % 2 == 0:
            z = tracks_model(truth, A)[0] + rng.normal(0.0, math.sqrt(r_track), A.shape[0])
            core.update_tracks(z, A, np.eye(A.shape[0]) * r_track, 0.0)
        e = truth - core.x
        e[YAW], e[IMU_YAW_OFFSET] = _wrap(e[YAW]), _wrap(e[IMU_YAW_OFFSET])
        nees[k] = e @ np.linalg.solve(core.P, e)
    return nees


def test_nees_stays_inside_the_chi_square_95_percent_bounds(paper):
    rng = np.random.default_rng(42)
    A = constraint_matrix(paper)
    runs, steps = 30, 400
    nees = np.array([_monte_carlo_run(rng, A, steps) for _ in range(runs)])
    anees = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs * DIM_X) / runs
    inside = np.mean((anees >= lo) & (anees <= hi))
    assert inside >= 0.9, f"ANEES inside [{lo:.2f}, {hi:.2f}] at only {inside:.0%} of the steps"
    assert abs(anees.mean() - DIM_X) < 0.15 * DIM_X


def test_covariance_stays_symmetric_positive_definite_over_a_long_run(paper):
    rng = np.random.default_rng(7)
    A = constraint_matrix(paper)
    settings = FilterSettings()
    x0, P0 = initial_state(settings)
    core = EkfCore(x0, P0, noise_densities(settings), 0.05, (0.05, 1.5))
    Hg, Hy = gyro_jacobian(), yaw_jacobian()
    Rg, Ry, Rt = np.eye(1) * 2.5e-5, np.eye(1) * 3e-4, np.eye(4) * 1e-4
    zg, zy = np.zeros(1), np.zeros(1)
    noise = rng.normal(0.0, 1.0, (4096, 6))
    steps = 300_000  # 50 minutes at 100 Hz
    for k in range(steps):
        t = k * 0.01
        w = 0.6 * math.sin(0.05 * t)
        n = noise[k % 4096]
        core.predict(0.01)
        zg[0] = 0.4 * w + 0.01 + 0.005 * n[0]
        core.update_linear(zg, Hg, Rg, 0.0)
        zy[0] = _wrap(0.4 * (-12.0 * math.cos(0.05 * t)) + 0.017 * n[1])
        core.update_linear(zy, Hy, Ry, 16.0, True)
        if k % 2 == 0:
            core.update_tracks(A @ np.array([0.2, 0.1 * math.cos(0.1 * t), w]) + 0.01 * n[2:], A, Rt, 0.0)
        if k % 50_000 == 0:
            assert np.array_equal(core.P, core.P.T) and np.linalg.eigvalsh(core.P).min() > 0
    assert np.array_equal(core.P, core.P.T)
    assert np.linalg.eigvalsh(core.P).min() > 0
    assert np.all(np.isfinite(core.x)) and abs(core.x[SLIP] - 0.4) < 0.02
