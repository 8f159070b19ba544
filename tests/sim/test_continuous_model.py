"""The continuous-track model in real MuJoCo runs: translation follows the kinematic model, rotation falls
short by the physical fraction, signs and the generated MJCF are right."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_testing import make_scenario, twist_commands

from omnifuse.kinematics import forward, inverse, motor_rates_to_track_speeds
from omnifuse.sim.generator import ground_truth_in_odom, simulate
from omnifuse.sim.model import build_mjcf, compile_vehicle
from omnifuse.sim.params import PhysicalParams
from omnifuse.vehicle import load_vehicle

from support import VEHICLES


def test_mjcf_is_generated_from_the_vehicle_and_parameters():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    params = PhysicalParams(rollers_per_patch=5, friction=0.7)
    xml = build_mjcf(vehicle, params)
    assert xml.count('type="capsule"') == 4 * 5
    assert xml.count("<pair ") == 4 * 5
    assert 'friction="0.7 1e-05' in xml
    cv = compile_vehicle(vehicle, params)
    assert cv.model.opt.timestep == params.timestep_s
    assert math.isclose(float(cv.model.body_subtreemass[1]), params.total_mass_kg, rel_tol=1e-9)


def test_surface_velocity_sign_is_read_from_the_compiled_model():
    """Per unit track speed, each roller's surface moves backwards along base_link x (the links' motion)."""
    import mujoco

    cv = compile_vehicle(load_vehicle(VEHICLES / "paper-omnitrack.toml"), PhysicalParams())
    data = mujoco.MjData(cv.model)
    mujoco.mj_forward(cv.model, data)
    for gid, direction in zip(cv.roller_geoms, cv.link_velocity_in_geom, strict=True):
        world = data.geom_xmat[gid].reshape(3, 3) @ direction   # body frame = world at the start
        np.testing.assert_allclose(world, [-1.0, 0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("twist", [(0.15, 0.0, 0.0), (0.0, 0.12, 0.0), (-0.08, 0.08, 0.0), (0.05, -0.1, 0.0)])
def test_translation_follows_the_kinematic_model(twist):
    sc = make_scenario(twist_commands((0.2, twist)), duration_s=2.5)
    rec = simulate(sc)
    steady = rec.times_s > 1.0
    v = rec.base_vel[steady, :2].mean(axis=0)
    speed = math.hypot(twist[0], twist[1])
    assert np.linalg.norm(v - twist[:2]) < 0.01 * speed
    assert abs(rec.base_rate[steady, 2]).max() < 1e-3
    pos, _ = ground_truth_in_odom(rec)
    # the executed track speeds give the body twist back through forward kinematics (paper Eqs. 1-2, 8)
    body = forward(sc.vehicle, rec.track_speed[-1])
    np.testing.assert_allclose(body.twist[:2], twist[:2], atol=1e-6)
    assert abs(pos[-1, 2]) < 1e-3    # stays on the ground


def test_rotation_in_place_reaches_the_physical_fraction():
    """45/135 rollers yaw at ~40 % of the command, 30/150 at ~77 % (FACTS; quasi-static Coulomb 43/80 %)."""
    fractions = {}
    for name in ("paper-omnitrack.toml", "omnitrack-30-150.toml"):
        sc = make_scenario(twist_commands((0.2, (0.0, 0.0, 0.3))), vehicle=name, duration_s=4.0)
        rec = simulate(sc)
        steady = rec.times_s > 1.5
        fractions[name] = rec.base_rate[steady, 2].mean() / 0.3
        assert np.linalg.norm(rec.base_vel[steady, :2].mean(axis=0)) < 0.02   # it turns roughly in place
    assert 0.3 < fractions["paper-omnitrack.toml"] < 0.5, fractions
    assert 0.65 < fractions["omnitrack-30-150.toml"] < 0.9, fractions


@pytest.mark.parametrize("vehicle", ["paper-omnitrack.toml", "two-module-wide.toml"])   # the second: IMU upside down
def test_heading_hold_drives_the_commanded_yaw_rate(vehicle):
    commands = twist_commands((0.2, (0.1, 0.0, 0.25)))
    free = simulate(make_scenario(commands, vehicle=vehicle, duration_s=6.0))
    held = simulate(make_scenario(commands + "[control]\nheading_hold = true\n", vehicle=vehicle, duration_s=10.0))
    steady = free.times_s > 3.0
    assert free.base_rate[steady, 2].mean() < 0.9 * 0.25      # falls short without the hold
    commanded_yaw = np.cumsum(held.twist_command[:, 2]) * held.tick_s
    true_yaw = np.cumsum(held.base_rate[:, 2]) * held.tick_s
    assert np.abs(true_yaw - commanded_yaw)[held.times_s > 7.0].max() < math.radians(2.5)
    # the held run's tracks turn faster than the kinematics asks for: they make up the scrub
    asked = inverse(held.scenario.vehicle, 0.1, 0.0, 0.25)
    assert np.abs(held.track_speed[-1]).max() > 1.05 * np.abs(asked).max()


def test_low_friction_patch_lets_the_rollers_scrub_more_easily():
    """Turning on a 0.2 patch reaches a larger fraction of the commanded yaw rate than on concrete (1.0)."""
    body = twist_commands((0.2, (0.0, 0.0, 0.3)))
    on_patch = body + "[[terrain.patches]]\nx_m = [-1.0, 1.0]\ny_m = [-1.0, 1.0]\nfriction = 0.2\n"
    concrete = simulate(make_scenario(body, duration_s=3.5))
    slippery = simulate(make_scenario(on_patch, duration_s=3.5))
    late = concrete.times_s > 1.5
    assert slippery.base_rate[late, 2].mean() > concrete.base_rate[late, 2].mean() + 0.15 * 0.3
    # a patch elsewhere changes nothing
    away = simulate(make_scenario(body + "[[terrain.patches]]\nx_m = [5.0, 6.0]\ny_m = [5.0, 6.0]\nfriction = 0.2\n",
                                  duration_s=3.5))
    np.testing.assert_array_equal(away.base_rate, concrete.base_rate)


def test_encoders_measure_the_executed_track_speeds():
    sc = make_scenario(twist_commands((0.2, (0.1, 0.05, 0.0))), duration_s=2.0)
    rec = simulate(sc)
    rates = np.gradient(rec.motor_angle, rec.tick_s, axis=0)
    speeds = np.array([motor_rates_to_track_speeds(r, sc.vehicle) for r in rates[-50:-2]])
    np.testing.assert_allclose(speeds, rec.track_speed[-51:-3], atol=2e-3)


def test_slope_tilts_gravity_the_body_and_the_path():
    """Up an 8 deg slope along x: the body pitches nose-up, climbs at v sin(8 deg), reads gravity along x."""
    from omnifuse.geometry import quat_to_rpy

    sc = make_scenario(twist_commands((0.5, (0.15, 0.0, 0.0)), (4.5, (0.0, 0.0, 0.0)))
                       + "[terrain]\nslope_deg = 8.0\n", duration_s=6.5)
    rec = simulate(sc)
    pos, quat = ground_truth_in_odom(rec)
    s = math.radians(8.0)
    np.testing.assert_allclose(pos[-1], [0.6 * math.cos(s), 0.0, 0.6 * math.sin(s)], atol=0.006)
    roll, pitch, yaw = quat_to_rpy(quat[-1])
    assert abs(pitch + s) < math.radians(0.1) and abs(roll) < 1e-3 and abs(yaw) < 1e-3
    np.testing.assert_allclose(rec.imu_accel[-1], [9.81 * math.sin(s), 0.0, 9.81 * math.cos(s)], atol=0.02)
    assert abs(rec.base_vel[-1, 0]) < 1e-3     # held by the stopped tracks (slow creep of the soft contact)


def test_odom_frame_commands_translate_in_odom_while_spinning():
    """command_frame = odom: the controller turns (v_x, v_y) by the IMU heading, so the path stays straight."""
    body = twist_commands((0.2, (0.1, 0.0, 0.3)), (6.2, (0.0, 0.0, 0.0))) + '[control]\ncommand_frame = "odom"\n'
    rec = simulate(make_scenario(body, duration_s=7.0))
    pos, _ = ground_truth_in_odom(rec)
    yaw = np.cumsum(rec.base_rate[:, 2]) * rec.tick_s
    assert yaw[-1] > math.radians(30)                      # it did spin (at the physical fraction)
    assert abs(pos[-1, 0] - 0.1 * 6.0) < 0.06 and abs(pos[-1, 1]) < 0.06
    # in body-frame mode the same command curves away
    curved, _ = ground_truth_in_odom(simulate(make_scenario(body.replace('"odom"', '"base_link"'), duration_s=7.0)))
    assert abs(curved[-1, 1]) > 0.1
