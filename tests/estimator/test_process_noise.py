"""The process noise is integrated through each step's dynamics, so the estimate does not depend on how often
the filter predicts (state.process_noise)."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from estimator_support import trajectory, truth_trajectory

from omnifuse.estimator.ekf import NUMBA_AVAILABLE, kernels
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import DIM_X, OMEGA, YAW, initial_state, noise_densities, process_model, process_noise
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

REPO = Path(__file__).resolve().parents[2]
BACKENDS = ["numpy", *(["numba"] if NUMBA_AVAILABLE else [])]


def _predicted(backend: str, dt: float, max_step: float, x: np.ndarray, P: np.ndarray, q: np.ndarray
               ) -> np.ndarray:
    x, P = x.copy(), P.copy()
    kernels(backend).predict(x, P, dt, q, max_step, np.eye(DIM_X))
    return P


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_step_or_many_give_the_same_covariance(backend):
    x, P = initial_state(FilterSettings())
    q = noise_densities(FilterSettings())
    x[OMEGA] = 0.3  # turning, at rest in translation: yaw and omega are a linear chain (A^2 = 0), Q is exact
    one = _predicted(backend, 0.02, 0.05, x, P, q)
    many = _predicted(backend, 0.02, 0.001, x, P, q)
    block = np.ix_([YAW, OMEGA], [YAW, OMEGA])
    np.testing.assert_allclose(one[block], many[block], rtol=1e-12, atol=0.0)
    # the omega random walk reaches the yaw within the step: q h^3 / 3 and q h^2 / 2
    q_w = q[OMEGA]
    assert one[YAW, YAW] - P[YAW, YAW] - P[OMEGA, OMEGA] * 0.02**2 - q[YAW] * 0.02 == pytest.approx(
        q_w * 0.02**3 / 3.0, rel=1e-9)
    assert one[YAW, OMEGA] - P[OMEGA, OMEGA] * 0.02 == pytest.approx(q_w * 0.02**2 / 2.0, rel=1e-9)
    # moving too: the Euler steps of a turning body differ by about omega dt (0.006 here) of the entries' scale
    # sqrt(P_ii P_jj); the noise adds nothing to that
    x[3], x[4] = 0.4, -0.2
    one = _predicted(backend, 0.02, 0.05, x, P, q)
    many = _predicted(backend, 0.02, 0.001, x, P, q)
    scale = np.sqrt(np.outer(np.diag(many), np.diag(many)))
    assert np.max(np.abs(one - many) / scale) < 0.3 * 0.02 * 1.5


def test_process_noise_is_symmetric_and_reduces_to_the_densities_without_dynamics():
    q = noise_densities(FilterSettings())
    x, _ = initial_state(FilterSettings())
    x[3], x[5] = 0.5, 0.2
    Q = process_noise(process_model(x, 0.01)[1], 0.01, q)
    np.testing.assert_array_equal(Q, Q.T)
    assert np.all(np.linalg.eigvalsh(Q) > -1e-18)
    np.testing.assert_allclose(process_noise(np.eye(DIM_X), 0.01, q), np.diag(q * 0.01), rtol=0, atol=0)


def test_the_estimate_does_not_depend_on_the_prediction_rate(paper, run):
    data = generate(SyntheticSpec(paper, plan_turning(), seed=21, gyro_bias_radps=0.008, rotation_slip_factor=0.5))
    truth = truth_trajectory(data.messages)
    results = []
    for rate in (0.0, 1000.0):  # one prediction per measurement, or one every millisecond between them
        estimates, pipeline = run(paper, data.inputs(), estimate_rate_hz=rate)
        results.append((trajectory_metrics(trajectory(estimates), truth), pipeline.core.x.copy(),
                        pipeline.core.P.copy()))
    (m0, x0, P0), (m1, x1, P1) = results
    # the same final state and uncertainty (Q = diag(q) dt gave yaw RMSE 0.22 against 0.064 deg here, and a
    # yaw variance 3x apart); the RMSEs are of different samples (each message's, or every millisecond's)
    assert m1["yaw_rmse_deg"] == pytest.approx(m0["yaw_rmse_deg"], rel=0.03)
    assert abs(x1[YAW] - x0[YAW]) < 1e-9
    assert P1[YAW, YAW] == pytest.approx(P0[YAW, YAW], rel=1e-6)


def test_the_adaptive_density_is_measured_and_rate_independent(paper, run):
    """The omega walk's density measured from the gyro (sensors/omega_walk.py, the default) moves during the
    run, and the estimate still does not depend on how often the filter predicts."""
    data = generate(SyntheticSpec(paper, plan_turning(), seed=21, gyro_bias_radps=0.008, rotation_slip_factor=0.5))
    finals = []
    for rate in (0.0, 1000.0):
        _, pipeline = run(paper, data.inputs(), record=True, estimate_rate_hz=rate)
        recorded = pipeline._recording.qs
        # the recording takes a copy at every change of q: of the omega walk (per window at most) and of the
        # yaw walk (on while the tracks command rotation, off while they command none: Arbitration rule 9)
        qs = [float(q[OMEGA]) for q in recorded]
        yaws = {float(q[YAW]) for q in recorded}
        finals.append((pipeline.core.x.copy(), pipeline.core.P.copy(), qs))
    (x0, P0, q0), (x1, P1, q1) = finals
    assert q0 == q1  # the same densities, in the same order
    assert len(set(q0)) >= 2  # measured, not fixed
    assert max(q0) < 0.2**2  # far below the configured 2 (the prior) for this smooth motion between readings
    changes = sum(a != b for a, b in pairwise(q0))
    assert changes < 40  # a change of the omega walk per window at most (not per message)
    assert yaws == {0.0, FilterSettings().yaw_noise_rad_rthz**2}
    assert abs(x1[YAW] - x0[YAW]) < 1e-9
    assert P1[YAW, YAW] == pytest.approx(P0[YAW, YAW], rel=1e-6)
    # with the fixed density (yaw_accel_noise_from_gyro = false) the recording holds one density throughout
    _, fixed = run(paper, data.inputs(), record=True, yaw_accel_noise_from_gyro=False)
    assert {float(q[OMEGA]) for q in fixed._recording.qs} == {4.0}


def test_a_sample_log_gives_the_same_estimate_at_any_prediction_rate(run):
    from omnifuse.config import Config
    from omnifuse.io.mcap_reader import read_log

    log = read_log(REPO / "datasets" / "samples" / "square-magnetic.mcap", Config().topics)
    messages = list(log.messages())
    finals = []
    for rate in (0.0, 1000.0):
        _, pipeline = run(log.vehicle(), messages, estimate_rate_hz=rate)
        finals.append((pipeline.core.x.copy(), float(pipeline.core.q[OMEGA])))
    (x0, q0), (x1, q1) = finals
    assert q0 == q1
    assert abs(x1[YAW] - x0[YAW]) < 1e-9
    # the position's Euler steps of a turning body differ with the step (test above): 3e-8 m here
    np.testing.assert_allclose(x1[:2], x0[:2], rtol=0.0, atol=1e-6)


def test_omega_walk_measures_a_random_walk_and_takes_an_onset_without_gating():
    from omnifuse.estimator.sensors.omega_walk import OmegaWalk

    rng = np.random.default_rng(3)
    dt, sigma = 0.005, 0.0025
    for density in (0.1, 0.5, 2.0):
        walk = OmegaWalk(0.01**2, 10.0**2, 1.0, 64.0)
        omega = np.cumsum(rng.normal(0.0, density * np.sqrt(dt), 4000))
        z = omega + 0.01 + rng.normal(0.0, sigma, omega.size)
        for k, zk in enumerate(z):
            walk.add(k * dt, float(zk), sigma**2, dt if k else 0.0)
        assert np.sqrt(walk.density2()) == pytest.approx(density, rel=0.3)  # the grid and a window's scatter
    # at the floor, a rate step the density cannot explain: raised at once, so the reading is judged at 3 sigma
    walk = OmegaWalk(0.05**2, 10.0**2, 1.0, 64.0)
    S = 0.005**2 + 0.05**2 * dt
    add = walk.onset(0.3, S, dt)
    assert 0.3**2 / (S + add * dt) == pytest.approx(OmegaWalk.ONSET_NIS)
    assert walk.density2() >= 0.05**2 + add
    assert walk.onset(0.001, S, dt) == 0.0  # within the gate: nothing


def test_a_rate_step_is_one_held_onset_not_a_lockout(paper, run):
    """The gyro at the floor density meets a rate step that stays (+0.5 rad/s from a third of the run on): one
    onset, held for one reading (gated once) and confirmed, no spike; at a fixed density of the floor the 8 sigma
    gate locks the gyro out (as 506 times on the Jackal at a fixed 0.1)."""
    import dataclasses

    from omnifuse.estimator.sensors.omega_walk import W_ONSETS, W_SPIKES
    from omnifuse.messages import ROLE_IMU

    data = generate(SyntheticSpec(paper, plan_turning(), seed=22, gyro_bias_radps=0.002))
    messages = list(data.inputs())
    imu = [i for i, (role, _) in enumerate(messages) if role == ROLE_IMU]
    for i in imu[len(imu) // 3:]:
        role, msg = messages[i]
        w = msg.angular_velocity
        messages[i] = (role, dataclasses.replace(msg, angular_velocity=(w[0], w[1], w[2] + 0.5)))
    _, pipeline = run(paper, messages)
    assert pipeline.imu._w[W_ONSETS] == 1 and pipeline.imu._w[W_SPIKES] == 0
    assert pipeline.summary()["gated"]["gyro"] == 1
    _, fixed = run(paper, messages, yaw_accel_noise_from_gyro=False, yaw_accel_noise_radps2_rthz=0.05)
    assert fixed.summary()["gated"]["gyro"] > 1000 and fixed.summary()["health"]["gyro"]["state"] == "faulted"


def test_an_onset_is_held_then_confirmed_by_a_reading_that_agrees_or_undone_by_one_that_does_not():
    """evidence(): a reading beyond the gate raises q[OMEGA] and is held (out of the window); the next reading
    at the new rate confirms it (the raised density stays), one back at the old rate undoes it (a spike)."""
    from omnifuse.estimator.sensors.omega_walk import W_SPIKES, evidence, walk_array

    dt, var = 0.005, 0.0025**2
    for after, confirmed in ((0.3, True), (0.0, False)):
        x, _ = initial_state(FilterSettings())
        P = np.eye(DIM_X) * 1e-6
        w = walk_array(0.05**2, 10.0**2, 1.0, 64.0)
        q = noise_densities(FilterSettings())
        for k in range(50):  # quiet readings at rate 0
            evidence(x, P, q, w, dt if k else 0.0, k * dt, 0.0, var)
        floor = q[OMEGA]
        assert floor == 0.05**2
        P_before = P.copy()
        evidence(x, P, q, w, dt, 50 * dt, 0.3, var)  # beyond the 8-sigma gate
        assert q[OMEGA] > 100 * floor and np.array_equal(P, P_before)  # raised for the next prediction; P untouched
        evidence(x, P, q, w, dt, 51 * dt, after, var)
        assert (q[OMEGA] > 100 * floor) == confirmed and w[W_SPIKES] == (0 if confirmed else 1)


@pytest.mark.parametrize("backend", ["numpy", "numba"] if NUMBA_AVAILABLE else ["numpy"])
def test_a_lone_gyro_spike_is_gated_and_leaves_the_density_as_it_was(paper, backend):
    """One reading +5 rad/s off (a glitch): held as an onset, not confirmed by the next reading, so it is gated,
    the density goes back at once and the window never sees it; the yaw stays as without the spike."""
    import dataclasses

    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.sensors.omega_walk import W_DENSITY2, W_ONSETS, W_SPIKES
    from omnifuse.messages import ROLE_IMU

    data = generate(SyntheticSpec(paper, plan_turning(), seed=23, gyro_bias_radps=0.002))
    clean = list(data.inputs())
    imu = [i for i, (role, _) in enumerate(clean) if role == ROLE_IMU]
    k = imu[len(imu) // 3]
    spiked = list(clean)
    role, msg = spiked[k]
    w = msg.angular_velocity
    spiked[k] = (role, dataclasses.replace(msg, angular_velocity=(w[0], w[1], w[2] + 5.0)))
    stamp = msg.stamp_ns
    runs = {}
    for name, messages in (("clean", clean), ("spiked", spiked)):
        densities: list[float] = []  # the density in use after each message from the spike on
        out = []
        pipeline = Pipeline(paper, Config(filter=FilterSettings(backend=backend)))
        for r, m in messages:
            out.extend(pipeline.push(r, m))
            if m.stamp_ns > stamp and len(densities) < 400:
                densities.append(float(pipeline.imu._w[W_DENSITY2]))
        out.extend(pipeline.finish())
        runs[name] = (out, pipeline, densities)
    (clean_out, clean_p, clean_d), (spiked_out, spiked_p, spiked_d) = runs["clean"], runs["spiked"]
    walk = spiked_p.imu._w
    assert walk[W_SPIKES] == 1 and walk[W_ONSETS] == clean_p.imu._w[W_ONSETS] + 1
    assert spiked_p.summary()["gated"].get("gyro", 0) == clean_p.summary()["gated"].get("gyro", 0) + 1
    # raised to the cap while held, back by the next reading (the pushes lead the reordering window by 50 ms)
    assert max(spiked_d) == 10.0**2 and spiked_d[60:] == clean_d[60:]
    yaw_clean = np.array([e.yaw for e in clean_out])
    yaw_spiked = np.array([e.yaw for e in spiked_out])
    assert np.max(np.abs(np.unwrap(yaw_spiked) - np.unwrap(yaw_clean))) < 1e-3  # rad: the spike is not fused


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_sparse_forms_equal_the_dense_formula():
    """Compiled, Q and F P F^T + Q are sums over the non-zero entries of M = F - I: the dense formula's values
    to rounding, for a moving, turning state and a random P."""
    from omnifuse.estimator.jit import njit
    from omnifuse.estimator.state import covariance_step

    rng = np.random.default_rng(5)
    x, _ = initial_state(FilterSettings())
    x[2], x[3], x[4], x[5], x[9] = 0.7, 0.4, -0.2, 0.3, 1e-3
    q = noise_densities(FilterSettings()) * rng.uniform(0.5, 2.0, DIM_X)
    G = rng.normal(size=(DIM_X, DIM_X))
    P = G @ G.T * 1e-3
    F = process_model(x, 0.013)[1]
    M = F - np.eye(DIM_X)
    dense_Q = np.diag(q) * 0.013 + (M @ np.diag(q) + np.diag(q) @ M.T) * 0.013 / 2 + M @ np.diag(q) @ M.T * 0.013 / 3
    compiled_Q = njit(lambda F, dt, q: process_noise(F, dt, q))(F, 0.013, q)
    np.testing.assert_allclose(compiled_Q, dense_Q, rtol=1e-13, atol=1e-16 * np.max(np.abs(dense_Q)))
    np.testing.assert_allclose(process_noise(F, 0.013, q), dense_Q, rtol=1e-13, atol=1e-16 * np.max(np.abs(dense_Q)))
    compiled_P = P.copy()
    njit(lambda P, F, dt, q: covariance_step(P, F, dt, q))(compiled_P, F, 0.013, q)
    dense_P = F @ P @ F.T + dense_Q
    np.testing.assert_allclose(compiled_P, dense_P, rtol=1e-13, atol=1e-15 * np.max(np.abs(dense_P)))
