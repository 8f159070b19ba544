"""The parameter space and the objectives' math (pure functions, no logs)."""

from __future__ import annotations

import math

import pytest

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.settings import FilterSettings
from omnifuse.tune.objectives import nis_parts, objective_value
from omnifuse.tune.space import SPAN, apply_values, default_keys, parse_params, round_value


def test_default_keys_follow_the_sensors_and_their_covariances() -> None:
    tracked = default_keys(has_tracks=True, has_twist=False, covariance_roles={"imu"})
    assert "track_speed_sigma_mps" in tracked and "rotation_slip_noise_rthz" in tracked
    assert "gyro_sigma_radps" not in tracked  # the IMU's own covariance is used instead
    assert "wheel_odom_linear_sigma_mps" not in tracked
    twist = default_keys(has_tracks=False, has_twist=True, covariance_roles=set())
    assert "track_speed_sigma_mps" not in twist and "rotation_slip_noise_rthz" not in twist
    assert {"gyro_sigma_radps", "imu_yaw_sigma_deg", "wheel_odom_angular_sigma_radps"} <= set(twist)
    # without message covariances the configured sigmas act again
    assert "gyro_sigma_radps" in default_keys(True, False, {"imu"}, use_message_covariance=False)


def test_parse_params_bounds_kinds_and_errors() -> None:
    start = FilterSettings()
    specs = {s.key: s for s in parse_params("accel_noise_mps2_rthz, gyro_gate_mahalanobis=2:10,"
                                            "use_message_covariance,kind", start)}
    accel = specs["accel_noise_mps2_rthz"]
    assert accel.log and math.isclose(accel.low, 1.0 / SPAN) and math.isclose(accel.high, SPAN)
    assert (specs["gyro_gate_mahalanobis"].low, specs["gyro_gate_mahalanobis"].high) == (2.0, 10.0)
    assert specs["use_message_covariance"].choices == (False, True)
    assert specs["kind"].choices == ("ekf", "ukf")
    for bad, words in [("nope", "unknown"), ("accel_noise_mps2_rthz=3", "LOW:HIGH"),
                       ("accel_noise_mps2_rthz=5:1", "LOW < HIGH"), ("imu_yaw_drift_noise_radps_rthz", "starts at 0"),
                       ("kind=1:2", "no bounds"), ("accel_noise_mps2_rthz,accel_noise_mps2_rthz", "twice")]:
        with pytest.raises(OmnifuseError, match=words):
            parse_params(bad, start)


def test_apply_values_validates_like_a_config_file() -> None:
    assert apply_values(FilterSettings(), {"gyro_sigma_radps": 0.01}).gyro_sigma_radps == 0.01
    with pytest.raises(OmnifuseError, match="rotation_slip_max"):
        apply_values(FilterSettings(), {"rotation_slip_min": 2.0})
    assert round_value(0.0123456) == 0.01235 and round_value(True) is True


def _figures(log: str, means: dict[str, tuple[int, float, int]]) -> dict:
    return {"log": log, "nis": {s: {"dof": dof, "count": n, "sum": n * mean, "mean": mean, "nll_count": 0,
                                    "nll_sum": 0.0} for s, (dof, mean, n) in means.items()}}


def test_nis_objective_is_zero_when_consistent_and_pools_logs() -> None:
    consistent = [_figures("a", {"tracks": (4, 4.0, 10), "gyro": (1, 1.0, 5)})]
    value, parts = objective_value("nis", consistent)
    assert value == 0.0 and parts["nis_over_dof"] == {"tracks": 1.0, "gyro": 1.0}
    # pooled: 10 updates at mean 2 and 10 at mean 0.5 give mean 1.25 (not the mean of the logs' ratios' logs)
    pooled = nis_parts([_figures("a", {"gyro": (1, 2.0, 10)}), _figures("b", {"gyro": (1, 0.5, 10)})])
    assert math.isclose(pooled["consistency"], math.log(1.25) ** 2)
    with pytest.raises(OmnifuseError, match="ground truth"):
        objective_value("ate", consistent)


def test_ate_objectives_average_over_logs() -> None:
    figures = [{"log": "a", "ate_rmse_m": 0.02, "yaw_rmse_deg": 0.5, "nis": {}},
               {"log": "b", "ate_rmse_m": 0.04, "yaw_rmse_deg": 1.5, "nis": {}}]
    assert math.isclose(objective_value("ate", figures)[0], 0.03)
    assert math.isclose(objective_value("ate+yaw", figures)[0], 0.03 + 0.1 * 1.0)
