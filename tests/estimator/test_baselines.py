"""The EKF against the three dead-reckoning baselines, computed on the same data."""

from __future__ import annotations

import pytest
from estimator_support import trajectory, truth_trajectory

from omnifuse.estimator.baselines import BASELINES, dead_reckoning
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_translation, plan_turning


@pytest.mark.parametrize("case", ["translation", "turning-disturbed"])
def test_ekf_beats_every_baseline(paper, run, case):
    if case == "translation":
        spec = SyntheticSpec(paper, plan_translation(), seed=41, rotation_slip_factor=0.4)
    else:
        spec = SyntheticSpec(paper, plan_turning(), seed=42, rotation_slip_factor=0.4,
                             translation_slip_per_radps=0.05, disturbances=(Disturbance(12.0, 6.0, 15.0),))
    data = generate(spec)
    truth = truth_trajectory(data.messages)
    ekf = trajectory_metrics(trajectory(run(paper, data.inputs())[0]), truth)
    for name in BASELINES:
        base = trajectory_metrics(dead_reckoning(paper, data.inputs(), name), truth)
        assert ekf["ate_rmse_m"] < base["ate_rmse_m"], name
        assert ekf["yaw_rmse_deg"] < base["yaw_rmse_deg"], name
        if case != "translation":  # where it turns and the IMU is disturbed: by a wide margin
            assert ekf["ate_rmse_m"] < 0.5 * base["ate_rmse_m"] and ekf["yaw_rmse_deg"] < 0.2 * base["yaw_rmse_deg"]


def test_encoders_alone_overestimate_rotation_by_one_over_k(paper):
    from omnifuse.synthetic import Segment

    data = generate(SyntheticSpec(paper, (Segment(10.0, 0.0, 0.0, 0.5),), rotation_slip_factor=0.4,
                                  command_time_constant_s=0.01))
    yaw = dead_reckoning(paper, data.inputs(), "encoders").yaw
    gyro = dead_reckoning(paper, data.inputs(), "encoders+gyro").yaw
    import numpy as np

    turned_enc = np.sum(np.abs(np.diff(np.unwrap(yaw))))
    turned_gyro = np.sum(np.abs(np.diff(np.unwrap(gyro))))
    assert turned_enc / turned_gyro == pytest.approx(1 / 0.4, rel=0.05)
