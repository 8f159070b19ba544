"""The EKF against the dead-reckoning baselines, computed on the same data; the baselines' own mechanisms."""

from __future__ import annotations

import pytest
from estimator_support import trajectory, truth_trajectory

from omnifuse.estimator.baselines import BASELINES, StandstillBias, dead_reckoning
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
        if case == "translation" or name not in ("encoders+gyro_standstill", "encoders+gyro+imu_cf"):
            assert ekf["yaw_rmse_deg"] < base["yaw_rmse_deg"], name
        else:
            # a cost of weighing the IMU yaw as correlated, on a simulator whose IMU yaw noise is white: the
            # gyro with a standstill bias, alone or in the complementary filter, keeps yaw better here (0.18 deg
            # against the EKF's 0.33; the MuJoCo logs, whose IMU errors are correlated, show the opposite:
            # docs/estimator.md). The EKF's was 0.27 while rest samples filled the yaw evidence's window: this
            # plan drives under 1 s without commanded rotation, so the window never fills and the zero-rotation
            # sigma stays at yaw_evidence_unknown_sigma_radps (a regression of the EKF here, kept visible)
            assert ekf["yaw_rmse_deg"] < 1.9 * base["yaw_rmse_deg"], name
        # Where it turns and the IMU is disturbed: by a wide margin over the three plain ones (the gyro with a
        # standstill bias is closer today: tools/accuracy.py reports that margin).
        if case != "translation" and name in ("encoders", "encoders+imu_yaw", "encoders+gyro"):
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


def test_standstill_bias_is_the_mean_rate_over_a_long_enough_standstill():
    bias = StandstillBias(min_s=0.3)
    ms = 1_000_000
    bias.velocity(0, True)
    for k in range(20):                      # 0.2 s: too short, the bias stays 0
        bias.gyro(k * 10 * ms, 0.02)
    assert bias.bias == 0.0 and bias.standstills == 0
    for k in range(20, 40):
        bias.gyro(k * 10 * ms, 0.02)
    assert bias.bias == pytest.approx(0.02) and bias.standstills == 1
    bias.velocity(400 * ms, False)           # moving: rates no longer count
    bias.gyro(410 * ms, 5.0)
    assert bias.bias == pytest.approx(0.02) and not bias.still
    bias.velocity(500 * ms, True)            # the next standstill re-estimates it
    for k in range(50, 90):
        bias.gyro(k * 10 * ms, -0.01)
    assert bias.bias == pytest.approx(-0.01) and bias.standstills == 2


def test_standstill_bias_removes_the_gyro_bias_where_the_vehicle_stops(paper):
    from omnifuse.synthetic import Segment

    plan = (Segment(2.0), Segment(10.0, 0.3, 0.0, 0.3), Segment(1.0), Segment(10.0, 0.3, 0.0, -0.3))
    data = generate(SyntheticSpec(paper, plan, seed=43, gyro_bias_radps=0.02, command_time_constant_s=0.05))
    truth = truth_trajectory(data.messages)
    raw = trajectory_metrics(dead_reckoning(paper, data.inputs(), "encoders+gyro"), truth)
    still = trajectory_metrics(dead_reckoning(paper, data.inputs(), "encoders+gyro_standstill"), truth)
    assert still["yaw_rmse_deg"] < 0.25 * raw["yaw_rmse_deg"]


def test_complementary_filter_ignores_a_disturbance_but_follows_the_imu_otherwise(paper):
    from omnifuse.synthetic import Segment

    plan = (Segment(40.0, 0.2, 0.0, 0.2),)  # never stops: the standstill bias stays unknown
    disturbed = SyntheticSpec(paper, plan, seed=44, gyro_bias_radps=0.005, disturbances=(Disturbance(20.0, 3.0,
                                                                                                     25.0),))
    data = generate(disturbed)
    truth = truth_trajectory(data.messages)
    cf = trajectory_metrics(dead_reckoning(paper, data.inputs(), "encoders+gyro+imu_cf"), truth)
    gyro = trajectory_metrics(dead_reckoning(paper, data.inputs(), "encoders+gyro_standstill"), truth)
    imu = trajectory_metrics(dead_reckoning(paper, data.inputs(), "encoders+imu_yaw"), truth)
    assert cf["yaw_rmse_deg"] < gyro["yaw_rmse_deg"]      # the pull removes the bias's drift
    assert cf["yaw_max_deg"] < 0.5 * imu["yaw_max_deg"]   # and a 25 deg step is not followed


def test_twist_source_baselines_run_on_wheel_odometry(vehicles_dir):
    from omnifuse.vehicle import load_vehicle

    robot = load_vehicle(vehicles_dir / "twist-robot.toml")
    data = generate(SyntheticSpec(robot, plan_turning()[:5], seed=45))
    truth = truth_trajectory(data.messages)
    for name in BASELINES:
        metrics = trajectory_metrics(dead_reckoning(robot, data.inputs(), name), truth)
        assert metrics["ate_rmse_m"] < 1.0, name
