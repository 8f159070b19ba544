"""Scenario files: the shipped library validates, commands ramp smoothly, bad input names file and key."""

from __future__ import annotations

import numpy as np
import pytest
from sim_testing import SCENARIOS, make_scenario, scenario_text, twist_commands

from omnifuse.errors import OmnifuseError
from omnifuse.sim.commands import twist_profile
from omnifuse.sim.scenario import load_scenario, load_scenario_text


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_validates(path):
    scenario = load_scenario(path)
    assert scenario.commands and scenario.duration_s > 0
    assert scenario.name == path.stem


def test_commands_ramp_smoothly_and_hold():
    sc = make_scenario(twist_commands((1.0, (0.2, 0.0, 0.0)), (3.0, (0.0, 0.1, 0.3))) + "[control]\nramp_s = 0.5\n")
    t = np.arange(0, 4.0, 0.001)
    tw = twist_profile(sc.commands, t)
    assert np.all(tw[t < 1.0] == 0.0)
    np.testing.assert_allclose(tw[(t > 1.5) & (t < 3.0)], [[0.2, 0.0, 0.0]] * int(((t > 1.5) & (t < 3.0)).sum()))
    np.testing.assert_allclose(tw[-1], [0.0, 0.1, 0.3])
    assert np.abs(np.diff(tw, axis=0)).max() < 0.3 * 1.5 / 500 * 1.01   # smoothstep peak slope 1.5 / ramp


def test_random_commands_are_seeded():
    body = "[random_commands]\nsegment_s = [1.0, 2.0]\n"
    a = make_scenario(body, duration_s=30.0, seed=1).commands
    b = make_scenario(body, duration_s=30.0, seed=1).commands
    c = make_scenario(body, duration_s=30.0, seed=2).commands
    assert a == b and a != c
    assert a[-1].twist == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("body", "message"), [
    ("[physics]\nfrction = 1.0\n", "frction"),
    ("[sensors.imu]\ngyro_nosie = 0.1\n", "sensors.imu.gyro_nosie"),
    ("[sensors.lidar]\nrate_hz = 10\n", "sensors.lidar"),
    ("[control]\nheading_hold = 1\n", "control.heading_hold"),
    ("[physics]\nfriction = -1.0\n", "friction"),
    ("[sensors.imu]\nrate_hz = 300.0\n", "sensors.imu.rate_hz"),
    ("[[terrain.patches]]\nx_m = [1.0, 0.0]\ny_m = [0.0, 1.0]\nfriction = 0.3\n", "terrain.patches"),
    ("colour = 'red'\n", "colour"),
    ("[control]\nheading_hold = true\n[sensors.imu]\norientation = false\n", "control.heading_hold"),
    ("[sensors.encoders]\ncounts_per_rev = 0\n", "sensors.encoders.counts_per_rev"),
    ("[terrain]\nslope_deg = 60.0\n", "terrain.slope_deg"),
    # bounds on numbers that would make a run hang or fill memory
    ("[physics]\ntimestep_s = 1e-9\n", "key 'timestep_s' must be between 1e-05 and 0.01"),
    ("[sensors.imu]\nrate_hz = 1e12\n", "key 'sensors.imu.rate_hz' must be between 0 and 100000"),
    ("[random_commands]\nsegment_s = [1e-9, 1.0]\n", "key 'random_commands.segment_s' must be at least 0.01"),
])
def test_bad_keys_and_values_name_the_file_and_key(body, message):
    text = scenario_text(twist_commands((0.0, (0.1, 0.0, 0.0))) + body)
    with pytest.raises(OmnifuseError) as err:
        load_scenario_text(text, "my-scenario.toml")
    assert "my-scenario.toml" in str(err.value) and message in str(err.value)


def test_missing_vehicle_and_commands_are_errors(tmp_path):
    with pytest.raises(OmnifuseError, match="vehicle"):
        load_scenario_text("duration_s = 1.0\n[[commands]]\nat_s = 0.0\ntwist = [0.1, 0.0, 0.0]\n", "a.toml")
    with pytest.raises(OmnifuseError, match="no such vehicle"):
        load_scenario_text('vehicle = "nope.toml"\nduration_s = 1.0\n', str(tmp_path / "b.toml"))
    with pytest.raises(OmnifuseError, match="would not move"):
        load_scenario_text(scenario_text(""), "c.toml")
    with pytest.raises(OmnifuseError, match="not valid TOML"):
        load_scenario_text("duration_s = = 1", "d.toml")


def test_a_vehicle_without_tracks_cannot_be_simulated():
    with pytest.raises(OmnifuseError, match="no \\[\\[tracks\\]\\]"):
        load_scenario_text(scenario_text(twist_commands((0.0, (0.1, 0.0, 0.0))), vehicle="twist-robot.toml"), "t.toml")

