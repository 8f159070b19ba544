"""The tracks' "no rotation" weighed by evidence (sensors/yaw_evidence.py, at_rest.py): exact tracks earn the
floor's weight, tracks the gyro contradicts lose it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from estimator_support import REPO, trajectory, truth_trajectory

from omnifuse.estimator.baselines import dead_reckoning
from omnifuse.estimator.sensors.yaw_evidence import GyroNoise, YawRateEvidence
from omnifuse.messages import ROLE_IMU
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import SyntheticSpec, generate, plan_translation
from omnifuse.vehicle import load_vehicle

NS = 10_000_000  # 100 Hz


def _fed(d: np.ndarray, tau: float = 10.0, correlation: float = 10.0) -> YawRateEvidence:
    ev = YawRateEvidence(tau, correlation)
    for i, x in enumerate(d):
        ev.add(i * NS, float(x), 100_000_000)
    return ev


def test_white_agreement_is_no_error_and_a_persistent_mean_costs_like_a_bias():
    rng = np.random.default_rng(0)
    gyro = 0.0025 * rng.standard_normal(3000)
    noise = GyroNoise(10.0)
    for i, g in enumerate(gyro):
        noise.add(i * NS, float(g), 100_000_000)
    assert math.isclose(noise.variance(1.0), 0.0025**2, rel_tol=0.15)   # measured, not the fallback
    exact = _fed(gyro)
    assert exact.ready and exact.variance(noise.variance(1.0)) < (0.0005) ** 2
    # tracks with a white error of 0.004 rad/s of their own: V is that error's variance
    slipping = _fed(gyro + 0.004 * rng.standard_normal(3000))
    assert math.isclose(slipping.variance(0.0025**2), 0.004**2, rel_tol=0.3)
    # a creep of 0.002 rad/s: one sample per correlation time, i.e. per 100 Hz sample 1000x its square
    creep = _fed(gyro + 0.002)
    assert creep.variance(0.0025**2) > 300 * 0.002**2
    # the same mean inside the reference's uncertainty (the bias known to 0.002 rad/s) is no evidence
    assert creep.variance(0.0025**2, reference_var=0.002**2) < (0.0005) ** 2


def _translation(seed: int, gyro_wobble_radps: float = 0.0) -> tuple:
    """Kinematically exact tracks, a noisy gyro (4x the tracks' yaw-rate information); the gyro optionally
    sees a body wobble the tracks do not (a yaw rate of +-``gyro_wobble_radps`` at 0.5 Hz: rotation slip the
    tracks cannot report)."""
    paper = load_vehicle(REPO / "datasets" / "vehicles" / "paper-omnitrack.toml")
    data = generate(SyntheticSpec(paper, plan_translation(), seed=seed, track_speed_sigma_mps=0.001,
                                  gyro_sigma_radps=0.005, imu_orientation=False))
    messages = data.messages
    if gyro_wobble_radps:
        t0 = messages[0][1].stamp_ns
        out = []
        for role, msg in messages:
            if role == ROLE_IMU:
                w = list(msg.angular_velocity)
                w[2] += gyro_wobble_radps * math.sin(math.pi * (msg.stamp_ns - t0) * 1e-9)
                msg = dataclasses.replace(msg, angular_velocity=tuple(w))
            out.append((role, msg))
        messages = out
    return paper, messages


def test_exact_tracks_keep_the_encoders_yaw(run):
    paper, messages = _translation(51)
    truth = truth_trajectory(messages)
    inputs = [(r, m) for r, m in messages if r != "ground_truth"]
    estimates, pipeline = run(paper, inputs)
    ekf = trajectory_metrics(trajectory(estimates), truth)
    encoders = trajectory_metrics(dead_reckoning(paper, inputs, "encoders"), truth)
    gyro = trajectory_metrics(dead_reckoning(paper, inputs, "encoders+gyro_standstill"), truth)
    assert pipeline.summary()["zero_rotation_updates"] > 500
    sigma = estimates[-1].diagnostics["slip/zero_rotation_sigma_radps"]
    assert sigma == 0.001  # the floor: the tracks agree with the gyro to within its (measured) noise
    assert ekf["yaw_rmse_deg"] < encoders["yaw_rmse_deg"] + 0.05
    assert ekf["yaw_rmse_deg"] < 0.5 * gyro["yaw_rmse_deg"]


def test_tracks_the_gyro_contradicts_get_no_weight(run):
    paper, messages = _translation(52, gyro_wobble_radps=0.015)
    inputs = [(r, m) for r, m in messages if r != "ground_truth"]
    estimates, _ = run(paper, inputs)
    sigma = [e.diagnostics["slip/zero_rotation_sigma_radps"] for e in estimates[len(estimates) // 2:]]
    # the wobble is the body's yaw rate as far as the evidence can tell (RMS 0.011 rad/s): the zero-rotation
    # update's sigma follows it, above the gyro's own 0.005, so the gyro decides
    assert min(sigma) > 0.004 and float(np.median(sigma)) > 0.007
