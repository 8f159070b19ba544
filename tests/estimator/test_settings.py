"""The [filter] table: the documented example equals the defaults; bad keys and values are clear errors."""

from __future__ import annotations

import pytest
from estimator_support import REPO

from omnifuse.config import Config, config_from_dict, config_to_toml, load_config
from omnifuse.errors import OmnifuseError
from omnifuse.estimator.settings import FilterSettings


def test_the_documented_default_config_is_the_defaults():
    config = load_config(REPO / "datasets" / "config" / "default.toml")
    assert config.filter == FilterSettings() and config.topics == Config().topics


def test_config_round_trips_through_toml():
    import tomllib

    config = config_from_dict({"filter": {"kind": "ukf", "use_message_covariance": False, "gyro_sigma_radps": 1}})
    again = config_from_dict(tomllib.loads(config_to_toml(config)))
    assert again.filter == config.filter and again.filter.gyro_sigma_radps == 1.0


@pytest.mark.parametrize(("table", "message"), [
    ({"gyro_sigma": 0.1}, "unknown key(s) gyro_sigma"),
    # a key of an earlier release says what replaced it
    ({"creep_gain": 10.0}, "creep_gain is retired (the zero-rotation update's sigma now comes from evidence: "
                           "yaw_evidence_tau_s"),
    ({"kind": "kalman"}, "key 'kind' must be one of ekf, ukf, filterpy-ekf"),
    ({"backend": 3}, "key 'backend' must be a string"),
    ({"use_message_covariance": 1}, "must be true or false"),
    ({"gyro_sigma_radps": 0.0}, "key 'gyro_sigma_radps' must be positive"),
    # 0 would let evidence V = 0 (exact agreement) give R = 0 and collapse P_omega: estimates withheld
    ({"zero_rotation_sigma_radps": 0.0}, "key 'zero_rotation_sigma_radps' must be positive"),
    ({"reorder_window_s": -1.0}, "key 'reorder_window_s' must not be negative"),
    ({"imu_yaw_sigma_deg": "1"}, "must be a finite number"),
    ({"rotation_slip_min": 2.0}, "rotation_slip_max must be above rotation_slip_min"),
    ({"gyro_bias_noise_min_radps_rthz": 0.001}, "gyro_bias_noise_min_radps_rthz (0.001) must not be above "
                                                "gyro_bias_noise_radps_rthz (0.0002)"),
    # bounds: values that would hang a replay or overflow its time arithmetic
    ({"estimate_rate_hz": 1e7}, "key 'estimate_rate_hz' must be between 0 and 1000, got 1e+07"),
    ({"time_jump_s": 1e300}, "key 'time_jump_s' must be between 0 and 3600, got 1e+300"),
    ({"max_predict_step_s": 1e-9}, "key 'max_predict_step_s' must be between 0.0001 and 1"),
    ({"reorder_window_s": 1e5}, "key 'reorder_window_s' must be between 0 and 10"),
    ({"accel_noise_mps2_rthz": 1e200}, "key 'accel_noise_mps2_rthz' must be between 0 and 1e+06"),
])
def test_bad_filter_settings_name_the_file_and_key(table, message):
    with pytest.raises(OmnifuseError, match=r"my\.toml: ") as info:
        config_from_dict({"filter": table}, "my.toml")
    assert message in str(info.value)


def test_a_prior_bias_walk_below_the_default_floor_is_accepted_and_the_floor_follows_it():
    from omnifuse.estimator.sensors.imu import BiasWalk

    # the default floor written out too (as the tuner does): it follows the prior, no error
    fs = config_from_dict({"filter": {"gyro_bias_noise_radps_rthz": 2e-6, "gyro_bias_noise_min_radps_rthz": 1e-5}},
                          "my.toml").filter
    walk = BiasWalk(fs.gyro_bias_noise_radps_rthz**2, fs.gyro_bias_noise_min_radps_rthz**2)
    assert walk.floor2 == walk.density2() == 2e-6**2


def test_every_bound_admits_its_default():
    """The schema's bounds are stated once (settings.FIELDS) and the defaults sit inside them."""
    from omnifuse.estimator.settings import FIELDS

    defaults = FilterSettings()
    assert set(FIELDS) == set(defaults.__dataclass_fields__)
    for key, spec in FIELDS.items():
        value = getattr(defaults, key)
        if spec.maximum is not None:
            assert spec.minimum <= value <= spec.maximum, key
