"""RTS smoothing: filterpy's recursion on a linear model, and better estimates on an offline replay."""

from __future__ import annotations

import numpy as np
from estimator_support import trajectory, truth_trajectory
from filterpy.kalman import KalmanFilter

from omnifuse.estimator.smoother import rts_smooth
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning


def test_rts_matches_filterpy_rts_smoother_on_a_linear_model():
    rng = np.random.default_rng(3)
    dt = 0.1
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
    Q = np.diag([1e-4, 1e-2, 1e-4, 1e-2])
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F, kf.Q = F, Q
    kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    kf.R = np.eye(2) * 0.05
    kf.x, kf.P = np.zeros(4), np.eye(4)
    xs, Ps = [], []
    for k in range(200):
        kf.predict()
        kf.update(np.array([np.sin(0.05 * k), np.cos(0.03 * k)]) + rng.normal(0, 0.2, 2))
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    ref_x, ref_P, _, _ = kf.rts_smoother(np.array(xs), np.array(Ps), Fs=[F] * 200, Qs=[Q] * 200)

    def predict(x, P, k):
        return F @ x, F @ P @ F.T + Q, F

    got_x, got_P = rts_smooth(lambda k: xs[k], lambda k: Ps[k], 200, predict, angles=())
    np.testing.assert_allclose(np.array(got_x), ref_x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(got_P), ref_P, rtol=0, atol=1e-9)


def test_smoothed_replay_is_more_accurate_than_the_filter(paper, run):
    data = generate(SyntheticSpec(paper, plan_turning(), seed=31, rotation_slip_factor=0.4, gyro_bias_radps=0.02,
                                  imu_yaw_sigma_deg=2.0, disturbances=(Disturbance(10.0, 10.0, 30.0),)))
    estimates, pipeline = run(paper, data.inputs(), record=True, imu_yaw_sigma_deg=2.0)
    smoothed = pipeline.smoothed()
    assert [e.stamp_ns for e in smoothed] == [e.stamp_ns for e in estimates]
    truth = truth_trajectory(data.messages)
    filtered = trajectory_metrics(trajectory(estimates), truth)
    better = trajectory_metrics(trajectory(smoothed), truth)
    # the filter weighs the IMU yaw as correlated (one sample's information per imu_yaw_correlation_s), so the
    # future holds less for the smoother to add than with white IMU noise: 0.62 against 0.70 deg here
    assert better["yaw_rmse_deg"] < 0.9 * filtered["yaw_rmse_deg"]
    assert better["ate_rmse_m"] < 1.1 * filtered["ate_rmse_m"]  # position: integrated either way
    for e in smoothed[::200]:
        assert np.all(np.linalg.eigvalsh(e.pose_covariance) > 0)
    assert smoothed[100].pose_covariance[2, 2] < estimates[100].pose_covariance[2, 2]
    assert [e.x for e in pipeline.smoothed()] == [e.x for e in smoothed]  # repeatable, nothing consumed


def test_smoothing_survives_a_restarted_clock(paper, run):
    import dataclasses

    data = generate(SyntheticSpec(paper, plan_turning()[:6], seed=32, rotation_slip_factor=0.4))
    inputs = data.inputs()
    half = len(inputs) // 2
    shift = inputs[half][1].stamp_ns - inputs[0][1].stamp_ns
    restarted = [*inputs[:half], *[(r, dataclasses.replace(m, stamp_ns=m.stamp_ns - shift)) for r, m in inputs[half:]]]
    estimates, pipeline = run(paper, restarted, record=True)
    assert pipeline.summary()["time"]["backward_jumps"] == 1
    smoothed = pipeline.smoothed()
    assert len(smoothed) == len(estimates)
    assert all(np.isfinite([e.x, e.y, e.yaw]).all() for e in smoothed)


def test_the_smoother_predicts_with_the_density_each_step_was_predicted_with(paper, run):
    # three laps with rests between them: the bias walk measured at the rests changes core.q during the run;
    # the smoother's recomputed predictions must be the filter's own, bit for bit (each step with its density)
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.state import GYRO_BIAS

    laps = generate(SyntheticSpec(paper, plan_turning() * 3, seed=61, gyro_bias_radps=0.008, rotation_slip_factor=0.4))
    pipeline = Pipeline(paper, record=True)
    core = pipeline.core
    priors, walks = [], set()
    predict = core.predict

    def spy(dt: float) -> None:  # the filter's prior after every step, in order
        predict(dt)
        priors.append((core.x.copy(), core.P.copy()))
        walks.add(float(core.q[GYRO_BIAS]))

    core.predict = spy  # type: ignore[method-assign]
    for role, msg in laps.inputs():
        pipeline.push(role, msg)
    pipeline.finish()
    assert len(walks) > 2  # the density did change during the run

    recomputed = []
    kernel = core.kernels.predict

    def recording_kernel(x, P, dt, q, max_step, F):
        kernel(x, P, dt, q, max_step, F)
        recomputed.append((x.copy(), P.copy()))

    original = core.kernels
    try:
        core.kernels = type("K", (), {"predict": staticmethod(recording_kernel)})()
        pipeline.smoothed()
    finally:
        core.kernels = original
    recomputed.reverse()  # the backward pass predicts from the last step to the first
    assert len(recomputed) == len(priors)
    worst = max(float(np.abs(P1 - P2).max()) for (_, P1), (_, P2) in zip(priors, recomputed, strict=True))
    assert all(np.array_equal(x1, x2) for (x1, _), (x2, _) in zip(priors, recomputed, strict=True))
    assert worst == 0.0
