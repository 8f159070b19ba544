"""The seeded synthetic generator: deterministic, and its sensors carry the effects they claim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.geometry import wrap_angle, yaw_from_quat
from omnifuse.kinematics import forward, motor_rates_to_track_speeds
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM
from omnifuse.synthetic import Disturbance, Outage, Segment, SyntheticSpec, generate, plan_turning


def test_same_seed_gives_the_same_messages_and_another_seed_does_not(paper):
    spec = SyntheticSpec(paper, plan_turning()[:4], seed=3)
    a, b = generate(spec).messages, generate(spec).messages
    assert a == b
    c = generate(SyntheticSpec(paper, plan_turning()[:4], seed=4)).messages
    assert [m for _, m in c] != [m for _, m in a]


def test_messages_are_in_stamp_order_with_truth(paper):
    run = generate(SyntheticSpec(paper, plan_turning()[:4]))
    stamps = [m.stamp_ns for _, m in run.messages]
    assert stamps == sorted(stamps)
    roles = {r for r, _ in run.messages}
    assert roles == {ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES}


def test_encoders_see_the_commanded_yaw_rate_and_the_body_only_k_of_it(paper):
    run = generate(SyntheticSpec(paper, (Segment(6.0, 0.0, 0.0, 0.8),), rotation_slip_factor=0.4,
                                 track_speed_sigma_mps=1e-6, gyro_bias_radps=0.0, gyro_sigma_radps=1e-6))
    joints = [m for r, m in run.messages if r == ROLE_JOINT_STATES]
    speeds = motor_rates_to_track_speeds(joints[-1].velocity, paper)
    assert forward(paper, speeds).omega == pytest.approx(0.8, abs=1e-3)
    gyro = [m for r, m in run.messages if r == ROLE_IMU][-1].angular_velocity[2]
    assert gyro == pytest.approx(0.32, abs=1e-3)


def test_imu_yaw_carries_the_offset_and_the_disturbance(paper):
    run = generate(SyntheticSpec(paper, (Segment(10.0, 0.2),), imu_yaw_offset_deg=37.0, imu_yaw_sigma_deg=1e-6,
                                 disturbances=(Disturbance(4.0, 2.0, 15.0),)))
    truth_yaw = dict(zip(run.truth_t_s.round(6), run.truth_pose[:, 2], strict=True))
    for m in [m for r, m in run.messages if r == ROLE_IMU]:
        t = round((m.stamp_ns - run.spec.start_ns) * 1e-9, 6)
        expected = 37.0 + (15.0 if 4.0 <= t < 6.0 else 0.0)
        got = math.degrees(wrap_angle(yaw_from_quat(m.orientation) - truth_yaw[t]))
        assert got == pytest.approx(expected, abs=1e-3)


def test_outage_silences_that_role_only(paper):
    run = generate(SyntheticSpec(paper, (Segment(10.0, 0.2),), outages=(Outage(ROLE_IMU, 3.0, 2.0),)))
    t = {r: np.array([(m.stamp_ns - run.spec.start_ns) * 1e-9 for rr, m in run.messages if rr == r])
         for r in (ROLE_IMU, ROLE_JOINT_STATES)}
    assert not np.any((t[ROLE_IMU] >= 3.0) & (t[ROLE_IMU] < 5.0))
    assert np.any((t[ROLE_JOINT_STATES] >= 3.0) & (t[ROLE_JOINT_STATES] < 5.0))


def test_twist_robot_gets_wheel_odometry(vehicle):
    run = generate(SyntheticSpec(vehicle("twist-robot"), (Segment(3.0, 0.2, 0.0, 0.3),)))
    roles = {r for r, _ in run.messages}
    assert ROLE_WHEEL_ODOM in roles and ROLE_JOINT_STATES not in roles
