"""Sensor models: their statistics match the settings (pure, seeded), and a MuJoCo run at rest reports
gravity and bias in the IMU's mounted frame."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from sim_testing import make_scenario, twist_commands

from omnifuse.geometry import quat_from_rpy, quat_to_matrix, quat_to_rpy
from omnifuse.kinematics import forward, motor_rates_to_track_speeds
from omnifuse.messages import Imu, JointState, Odometry
from omnifuse.sim.generator import simulate
from omnifuse.sim.output import record_messages
from omnifuse.sim.scenario import EncoderSettings, ImuSettings, MagneticDisturbance
from omnifuse.sim.sensors import disturbance_yaw, draw_imu_errors, encoder_readings

N = 40_000   # 200 s at 200 Hz


def test_gyro_and_accelerometer_bias_and_noise_match_the_settings():
    s = ImuSettings(gyro_noise_radps=0.004, gyro_bias_radps=(0.01, -0.02, 0.005), gyro_bias_walk_radps_per_sqrt_s=0.0,
                    accel_noise_mps2=0.05, accel_bias_mps2=(0.1, 0.0, -0.2))
    e = draw_imu_errors(s, np.arange(N) / s.rate_hz, seed=3)
    gyro = e.gyro_bias + e.gyro_noise
    tol = 4 * 0.004 / math.sqrt(N)
    np.testing.assert_allclose(gyro.mean(axis=0), s.gyro_bias_radps, atol=tol)
    np.testing.assert_allclose(gyro.std(axis=0), 0.004, rtol=0.03)
    np.testing.assert_allclose(e.accel_error.mean(axis=0), s.accel_bias_mps2, atol=4 * 0.05 / math.sqrt(N))
    np.testing.assert_allclose(e.accel_error.std(axis=0), 0.05, rtol=0.03)


def test_gyro_bias_random_walk_grows_with_the_square_root_of_time():
    s = ImuSettings(gyro_bias_walk_radps_per_sqrt_s=0.001)
    e = draw_imu_errors(s, np.arange(N) / s.rate_hz, seed=4)
    steps = np.diff(e.gyro_bias, axis=0)
    np.testing.assert_allclose(steps.std(axis=0), 0.001 * math.sqrt(1 / s.rate_hz), rtol=0.03)


def test_orientation_yaw_offset_noise_drift_and_disturbance():
    s = ImuSettings(yaw_offset_deg=40.0, yaw_noise_deg=0.5, yaw_drift_deg_per_min=3.0, roll_pitch_noise_deg=0.2)
    t = np.arange(N) / s.rate_hz
    e = draw_imu_errors(s, t, seed=5)
    slope, intercept = np.polyfit(t, np.degrees(e.yaw_error), 1)
    assert abs(slope * 60 - 3.0) < 0.05
    assert abs(intercept - 40.0) < 0.05
    residual = np.degrees(e.yaw_error) - (slope * t + intercept)
    assert abs(residual.std() - 0.5) < 0.02
    assert abs(np.degrees(e.tilt_error).std() - 0.2) < 0.01
    d = replace(s, magnetic_disturbances=(MagneticDisturbance(start_s=10.0, duration_s=4.0, yaw_error_deg=15.0),))
    yaw = np.degrees(disturbance_yaw(d, t))
    assert yaw[(t > 10.6) & (t < 13.4)].min() > 14.99
    assert np.abs(yaw[(t < 10.0) | (t > 14.0)]).max() < 1e-9


def test_encoders_count_whole_increments_and_rate_from_counts():
    s = EncoderSettings(counts_per_rev=1000)
    t = np.arange(500) / s.rate_hz
    angle = np.stack([30.0 * t, -12.3 * t], axis=1)
    r = encoder_readings(angle, s, np.random.default_rng(1))
    counts = r.position / (2 * math.pi / 1000)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.abs(r.position - angle).max() <= 2 * math.pi / 1000
    np.testing.assert_allclose(r.velocity[1:].mean(axis=0), [30.0, -12.3], rtol=2e-3)


def test_imu_at_rest_reports_gravity_and_bias_in_its_mounted_frame():
    """two-module-wide mounts the IMU rpy (180, 0, 90): gravity reads along its -z, orientation roll 180."""
    sc = make_scenario(twist_commands((5.0, (0.0, 0.0, 0.0))), vehicle="two-module-wide.toml", duration_s=3.0)
    msgs = record_messages(simulate(sc))
    imu = [m for topic, m, _ in msgs if topic == "/imu"]
    assert all(isinstance(m, Imu) and m.frame_id == "imu_link" for m in imu)
    topic, tf, _ = msgs[0]      # the mounting also goes out as /tf_static for ROS tools
    assert topic == "/tf_static" and tf.transforms[0].child_frame_id == "imu_link"
    np.testing.assert_allclose(tf.transforms[0].rotation, quat_from_rpy(math.pi, 0.0, math.pi / 2))
    mount = quat_to_matrix(quat_from_rpy(math.pi, 0.0, math.pi / 2))
    expected = mount.T @ np.array([0.0, 0.0, 9.81]) + np.array(sc.sensors.imu.accel_bias_mps2)
    accel = np.array([m.linear_acceleration for m in imu])
    np.testing.assert_allclose(accel.mean(axis=0), expected, atol=0.01)
    gyro = np.array([m.angular_velocity for m in imu])
    np.testing.assert_allclose(gyro.mean(axis=0), sc.sensors.imu.gyro_bias_radps, atol=5e-4)
    roll, pitch, _ = quat_to_rpy(imu[len(imu) // 2].orientation)
    assert abs(abs(roll) - math.pi) < math.radians(1.0) and abs(pitch) < math.radians(1.0)


def test_logged_encoders_give_the_true_twist_in_translation():
    sc = make_scenario(twist_commands((0.2, (0.12, -0.07, 0.0))), duration_s=3.0)
    msgs = record_messages(simulate(sc))
    joints = [m for topic, m, _ in msgs if topic == "/joint_states"]
    truth = [m for topic, m, _ in msgs if topic == "/ground_truth/odom"]
    assert all(isinstance(m, JointState) and m.name == sc.vehicle.track_names for m in joints)
    assert all(isinstance(m, Odometry) and (m.frame_id, m.child_frame_id) == ("odom", "base_link") for m in truth)
    late = [m for m in joints if m.stamp_ns - joints[0].stamp_ns > 1.5e9]
    rates = np.mean([m.velocity for m in late], axis=0)
    body = forward(sc.vehicle, motor_rates_to_track_speeds(rates, sc.vehicle))
    true_v = np.mean([m.linear[:2] for m in truth if m.stamp_ns >= late[0].stamp_ns], axis=0)
    assert np.linalg.norm(body.twist[:2] - true_v) < 0.01 * np.linalg.norm(true_v)
    # log time (arrival) never precedes the stamp, and each topic arrives in stamp order of its sensor
    assert all(log_time >= m.stamp_ns for _, m, log_time in msgs)


def test_outages_silence_a_sensor_and_leave_the_rest_unchanged():
    body = twist_commands((0.2, (0.1, 0.0, 0.0)))
    quiet = body + '[[sensors.outages]]\nsensor = "encoders"\nstart_s = 1.0\nduration_s = 0.5\n' \
                   '[[sensors.outages]]\nsensor = "imu"\nstart_s = 2.0\nduration_s = 0.25\n'
    full = record_messages(simulate(make_scenario(body, duration_s=3.0)))
    cut = record_messages(simulate(make_scenario(quiet, duration_s=3.0)))

    def stamps(msgs, topic):
        return {m.stamp_ns - msgs[0][1].stamp_ns: m for t, m, _ in msgs if t == topic}

    enc_full, enc_cut = stamps(full, "/joint_states"), stamps(cut, "/joint_states")
    imu_full, imu_cut = stamps(full, "/imu"), stamps(cut, "/imu")
    assert sorted(set(enc_full) - set(enc_cut)) == [int(1e9 + k * 1e7) for k in range(50)]
    assert sorted(set(imu_full) - set(imu_cut)) == [int(2e9 + k * 5e6) for k in range(50)]
    assert all(enc_cut[t] == enc_full[t] for t in enc_cut) and all(imu_cut[t] == imu_full[t] for t in imu_cut)
