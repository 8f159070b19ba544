"""The pipeline's behaviour: what it learns, what it rejects, how it handles time, and what it reports."""

from __future__ import annotations

import dataclasses
import json
import math
import random

import numpy as np
import pytest
from estimator_support import estimates_array, trajectory, truth_trajectory

from omnifuse.geometry import quat_from_rpy, quat_multiply, yaw_quat
from omnifuse.messages import (
    ROLE_GROUND_TRUTH,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_TF_STATIC,
    ROLE_WHEEL_ODOM,
    JointState,
    TFMessage,
    TransformStamped,
)
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import Disturbance, Outage, Segment, SyntheticSpec, generate, plan_turning
from omnifuse.vehicle import ImuMount


@pytest.fixture(scope="module")
def turning(paper):
    return generate(SyntheticSpec(paper, plan_turning(), seed=11, gyro_bias_radps=0.012, rotation_slip_factor=0.4,
                                  translation_slip_per_radps=0.05))


def test_gyro_bias_and_rotation_slip_converge(paper, turning, run):
    estimates, pipeline = run(paper, turning.inputs())
    state = pipeline.summary()["state"]
    assert state["gyro_bias"] == pytest.approx(0.012, abs=1e-3)
    assert state["rotation_slip"] == pytest.approx(0.4, abs=0.03)
    assert estimates[-1].diagnostics["slip/rotation_factor"] == pytest.approx(0.4, abs=0.03)
    first = estimates[0].diagnostics["gyro_bias_sigma"]
    assert estimates[-1].diagnostics["gyro_bias_sigma"] < first / 5


def test_straight_driving_does_not_move_the_learned_rotation_slip(paper, run):
    """k is learned in a spin and stays through 25 s of straight driving: where the body does not turn, the
    tracks' k column (dh/dk = -A_n2 omega / k^2 at the estimate's noisy omega) is weighted off
    (models.slip_resolution). Unweighted, the k update's mean P_kk E[e^2] / (k^3 S) > 0 moved it 0.42 -> 0.46
    here (seed 31; 0.49 with seed 32)."""
    plan = (Segment(2.0), Segment(6.0, 0.0, 0.0, 0.8), Segment(1.0), Segment(25.0, 0.3, 0.0), Segment(2.0))
    data = generate(SyntheticSpec(paper, plan, seed=31, gyro_bias_radps=0.01, rotation_slip_factor=0.4))
    estimates, _ = run(paper, data.inputs())
    t0 = estimates[0].stamp_ns
    after_spin = [e.diagnostics["slip/rotation_factor"] for e in estimates if e.stamp_ns - t0 < 9_000_000_000][-1]
    end = estimates[-1].diagnostics["slip/rotation_factor"]
    assert after_spin == pytest.approx(0.4, abs=0.01)
    assert abs(end - after_spin) < 0.003


def test_disturbed_imu_yaw_is_rejected_counted_and_ridden_through(paper, run):
    spec = SyntheticSpec(paper, plan_turning(), seed=12, rotation_slip_factor=0.4,
                         disturbances=(Disturbance(12.0, 6.0, 15.0), Disturbance(30.0, 4.0, -25.0)))
    data = generate(spec)
    estimates, pipeline = run(paper, data.inputs())
    imu_in_disturbance = sum(1 for r, m in data.messages if r == ROLE_IMU and (
        12.0 <= (m.stamp_ns - spec.start_ns) * 1e-9 < 18.0 or 30.0 <= (m.stamp_ns - spec.start_ns) * 1e-9 < 34.0))
    gated = pipeline.summary()["gated"]["imu_yaw"]
    # held back through each disturbance and for at most one consistency window after each of its four edges
    # (the innovation's slope over imu_yaw_window_s sees the step until it leaves the window)
    window = pipeline.settings.imu_yaw_window_s * 100  # IMU samples per window (100 Hz)
    assert imu_in_disturbance - 5 <= gated <= imu_in_disturbance + 4 * window
    assert estimates[-1].diagnostics["gated/imu_yaw"] == gated
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))
    assert metrics["yaw_max_deg"] < 1.0  # the 15 and 25 deg offsets never reached the estimate


def test_outage_grows_the_covariance_and_recovers(paper, run):
    spec = SyntheticSpec(paper, (Segment(2.0), Segment(30.0, 0.2, 0.05, 0.2)), seed=13,
                         outages=(Outage(ROLE_IMU, 10.0, 8.0), Outage(ROLE_JOINT_STATES, 14.0, 2.0)))
    data = generate(spec)
    by_measurement, _ = run(paper, data.inputs())
    t = np.array([(e.stamp_ns - spec.start_ns) * 1e-9 for e in by_measurement])
    gaps = np.diff(t)
    assert np.max(gaps) == pytest.approx(2.02, abs=1e-6)  # every sensor silent 14-16 s: nothing to estimate on
    assert np.all(gaps[(t[1:] < 14.0) | (t[:-1] > 16.0)] < 0.021)
    estimates, _ = run(paper, data.inputs(), estimate_rate_hz=50.0)  # a grid: predictions through the silence
    t = np.array([(e.stamp_ns - spec.start_ns) * 1e-9 for e in estimates])
    pos_sigma = np.array([math.sqrt(e.pose_covariance[0, 0] + e.pose_covariance[1, 1]) for e in estimates])
    yaw_sigma = np.array([e.diagnostics["sigma/yaw_deg"] for e in estimates])

    def at(s: float) -> int:
        return int(np.argmin(np.abs(t - s)))

    assert yaw_sigma[at(17.9)] > 3 * yaw_sigma[at(9.9)]            # no IMU yaw: yaw uncertainty grows
    assert yaw_sigma[at(20.0)] < yaw_sigma[at(17.9)] / 2          # and shrinks when it returns
    growth = pos_sigma[at(15.9)] - pos_sigma[at(14.0)]             # no encoders either: position grows faster
    assert growth > 5 * (pos_sigma[at(13.9)] - pos_sigma[at(12.0)])
    v_sigma = [math.sqrt(e.twist_covariance[0, 0]) for e in estimates]
    assert v_sigma[at(15.9)] > 10 * v_sigma[at(13.9)] and v_sigma[at(18.0)] < v_sigma[at(15.9)] / 10
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))
    assert metrics["final_error_percent"] < 3.0


def test_out_of_order_and_duplicate_measurements_give_the_sorted_estimate(paper, turning, run):
    inputs = [rm for rm in turning.inputs()][:3000]
    reference = estimates_array(run(paper, inputs)[0])
    rng = random.Random(5)
    # each message delayed by up to 40 ms (the window is 50 ms), and one in ten sent twice
    delayed = sorted(((m.stamp_ns + rng.randrange(0, 40_000_000), i, r, m) for i, (r, m) in enumerate(inputs)))
    shuffled = []
    for _, _, r, m in delayed:
        shuffled.append((r, m))
        if rng.random() < 0.1:
            shuffled.append((r, m))
    assert [m.stamp_ns for _, m in shuffled] != sorted(m.stamp_ns for _, m in shuffled)
    estimates, pipeline = run(paper, shuffled)
    counts = pipeline.summary()["time"]
    assert counts["duplicates"] == len(shuffled) - len(inputs)
    assert counts["reordered"] > 100 and counts["too_late"] == 0
    np.testing.assert_allclose(estimates_array(estimates), reference, rtol=0, atol=1e-12)


def test_messages_later_than_the_window_are_counted_and_dropped(paper, turning, run):
    inputs = turning.inputs()[:2000]
    late = inputs[100]
    stream = [*inputs[:1000], late, *inputs[1000:]]  # ~3 s late
    _, pipeline = run(paper, stream)
    assert pipeline.summary()["time"]["too_late"] == 1


def test_a_backward_time_jump_is_counted_and_survived(paper, turning, run):
    inputs = turning.inputs()
    first, second = inputs[:3000], inputs[3000:6000]
    shift = second[0][1].stamp_ns - first[0][1].stamp_ns
    restarted = [(r, dataclasses.replace(m, stamp_ns=m.stamp_ns - shift)) for r, m in second]
    estimates, pipeline = run(paper, [*first, *restarted])
    summary = pipeline.summary()
    assert summary["time"]["backward_jumps"] == 1
    assert summary["applied"][ROLE_JOINT_STATES] == sum(1 for r, _ in inputs[:6000] if r == ROLE_JOINT_STATES)
    assert all(math.isfinite(e.x) and math.isfinite(e.yaw) for e in estimates)


def test_bad_values_are_counted_per_sensor_and_skipped(paper, turning, run):
    inputs = turning.inputs()[:2000]
    joint = next(m for r, m in inputs if r == ROLE_JOINT_STATES)
    imu = next(m for r, m in inputs if r == ROLE_IMU)
    nan = float("nan")
    bad = [
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=(nan, 0.0, 0.0, 0.0))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=(1.0, 2.0))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, name=("a", "b", "c", "d"))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=(float("inf"), 0.0, 0.0, 0.0))),
        (ROLE_IMU, dataclasses.replace(imu, orientation=(0.0, 0.0, 0.0, 0.0), angular_velocity=(nan, 0.0, 0.0))),
        (ROLE_IMU, dataclasses.replace(imu, orientation=(0.0, 0.0, 0.5, 0.5), angular_velocity=(0.0, nan, 0.0))),
        (ROLE_WHEEL_ODOM, None),
    ]
    stream = list(inputs)
    for k, (role, msg) in enumerate(bad):
        if msg is None:
            continue
        # at stamps of their own (1 us after a real message), so skipping them must leave the estimate unchanged
        at = 200 + 150 * k
        stream.insert(at, (role, dataclasses.replace(msg, stamp_ns=stream[at][1].stamp_ns + 1000)))
    stream.insert(50, (ROLE_JOINT_STATES, "not a message"))
    estimates, pipeline = run(paper, stream)
    rejected = pipeline.summary()["rejected"]
    assert rejected[ROLE_JOINT_STATES] == {"not_finite": 2, "wrong_length": 1, "unknown_names": 1, "wrong_type": 1}
    assert rejected["imu_gyro"] == {"not_finite": 2}
    assert rejected["imu_orientation"] == {"zero_quaternion": 1, "non_unit_quaternion": 1}
    np.testing.assert_allclose(estimates_array(estimates), estimates_array(run(paper, inputs)[0]), atol=1e-12)


def test_bad_covariances_fall_back_to_the_configured_noise(paper, turning, run):
    inputs = turning.inputs()[:1500]
    broken = [(r, dataclasses.replace(m, orientation_covariance=(0.0,) * 9,
                                      angular_velocity_covariance=(-1.0, 0, 0, 0, -1.0, 0, 0, 0, -1.0)))
              if r == ROLE_IMU else (r, m) for r, m in inputs]
    configured = run(paper, inputs, use_message_covariance=False, imu_yaw_sigma_deg=0.5, gyro_sigma_radps=0.003)
    estimates, pipeline = run(paper, broken, imu_yaw_sigma_deg=0.5, gyro_sigma_radps=0.003)
    replaced = pipeline.summary()["covariance_replaced"]
    n_imu = sum(1 for r, _ in inputs if r == ROLE_IMU)
    assert replaced == {"imu_gyro": n_imu, "imu_orientation": n_imu}
    np.testing.assert_allclose(estimates_array(estimates), estimates_array(configured[0]), atol=1e-12)


def test_imu_mounting_from_the_description_or_tf_static_gives_the_same_estimate(vehicle, run):
    wide = vehicle("two-module-wide")
    data = generate(SyntheticSpec(wide, plan_turning()[:5], seed=14, rotation_slip_factor=0.45))
    with_mount, p1 = run(wide, data.inputs())
    assert p1.summary()["warnings"] == [] and p1.summary()["imu"]["mount_source"] == "vehicle"
    bare = dataclasses.replace(wide, imu=None)
    tf = TFMessage((TransformStamped(0, "base_link", "imu_link", (0.1, 0.0, 0.2),
                                     quat_from_rpy(math.pi, 0.0, math.pi / 2)),))
    via_tf, p2 = run(bare, [(ROLE_TF_STATIC, tf), *data.inputs()])
    assert p2.summary()["imu"]["mount_source"] == "tf_static" and p2.summary()["warnings"] == []
    np.testing.assert_allclose(estimates_array(via_tf), estimates_array(with_mount), atol=1e-9)
    metrics = trajectory_metrics(trajectory(with_mount), truth_trajectory(data.messages))
    assert metrics["yaw_rmse_deg"] < 0.5


def test_a_wrong_imu_mounting_gets_a_gravity_warning(vehicle, run):
    wide = vehicle("two-module-wide")
    data = generate(SyntheticSpec(wide, plan_turning()[:3], seed=15))
    wrong = dataclasses.replace(wide, imu=ImuMount("imu_link", (0.0, 0.0, 90.0)))
    _, pipeline = run(wrong, data.inputs())
    summary = pipeline.summary()
    assert summary["warnings_count"] == 1 and "gravity" in summary["warnings"][0]
    assert summary["imu"]["gravity_angle_deg"] == pytest.approx(180.0, abs=2.0)


def test_imu_yaw_is_relative_to_its_first_reading_whatever_the_offset(paper, run):
    plan = (Segment(2.0), Segment(10.0, 0.2, 0.0, 0.3))
    for offset in (0.0, 179.9, -120.0):
        data = generate(SyntheticSpec(paper, plan, seed=16, imu_yaw_offset_deg=offset, tilt_amplitude_deg=8.0))
        estimates, pipeline = run(paper, data.inputs())
        # psi from the first reading, refined by one sample's information per imu_yaw_correlation_s: within
        # about one sample's noise (1 deg) of the offset
        assert pipeline.summary()["imu"]["yaw_offset_deg"] == pytest.approx(offset, abs=1.0) or \
            abs(abs(pipeline.summary()["imu"]["yaw_offset_deg"]) - 180.0) < 1.0
        metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))
        assert metrics["yaw_max_deg"] < 0.6


def test_a_twist_robot_fuses_its_wheel_odometry_with_the_imu(vehicle, run):
    robot = vehicle("twist-robot")
    data = generate(SyntheticSpec(robot, plan_turning(), seed=17, wheel_odom_sigma_radps=0.05,
                                  disturbances=(Disturbance(15.0, 5.0, 15.0),)))
    estimates, pipeline = run(robot, data.inputs())
    summary = pipeline.summary()
    assert summary["applied"][ROLE_WHEEL_ODOM] == summary["received"][ROLE_WHEEL_ODOM]
    assert summary["gated"]["imu_yaw"] >= 490
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))
    # yaw 0.59 deg: the IMU yaw weighed as correlated (this simulator's is white: 0.08 deg if weighed as white,
    # imu_yaw_correlation_s = 0, which loses on every MuJoCo log; docs/estimator.md)
    assert metrics["final_error_percent"] < 0.5 and metrics["yaw_rmse_deg"] < 0.7


def test_a_fixed_estimate_rate_gives_a_grid_through_outages(paper, run):
    spec = SyntheticSpec(paper, (Segment(2.0), Segment(10.0, 0.2, 0.05, 0.2)), seed=19,
                         outages=(Outage(ROLE_JOINT_STATES, 4.0, 2.0), Outage(ROLE_IMU, 5.0, 2.0)))
    estimates, _ = run(paper, generate(spec).inputs(), estimate_rate_hz=50.0)
    t = np.array([(e.stamp_ns - spec.start_ns) * 1e-9 for e in estimates])
    assert np.all(np.abs(np.diff(t) - 0.02) < 1e-9) and t[0] == 0.0


def test_estimate_rate_zero_gives_one_estimate_per_velocity_measurement(paper, turning, run):
    inputs = turning.inputs()[:1000]
    estimates, _ = run(paper, inputs, estimate_rate_hz=0.0)
    joints = [m.stamp_ns for r, m in inputs if r == ROLE_JOINT_STATES]
    assert [e.stamp_ns for e in estimates] == joints


def test_diagnostics_have_the_documented_names(paper, turning, run):
    estimates, _ = run(paper, turning.inputs()[:3000])
    names = set(estimates[-1].diagnostics)
    expected = {f"innovation/{n}" for n in paper.track_names} | {
        "nis/tracks", "nis/gyro", "nis/imu_yaw", "innovation/imu_yaw", "slip/rotation_factor",
        "slip/rotation_factor_sigma", "slip/track_residual_mps", "slip/gyro_disagreement_radps",
        "slip/track_noise_scale", "gyro_bias", "gyro_bias_sigma", "sigma/yaw_deg", "imu_yaw_offset_deg"}
    assert expected <= names
    assert all(isinstance(v, float) and math.isfinite(v) for v in estimates[-1].diagnostics.values())


def test_adaptive_track_noise_rises_when_one_track_slips(paper, turning, run):
    inputs = turning.inputs()[:2500]
    slipping, slipped = [], set()
    for r, m in inputs:
        if r == ROLE_JOINT_STATES and 1500 <= len(slipping) < 1700:
            m = dataclasses.replace(m, velocity=(m.velocity[0] + 30.0, *m.velocity[1:]))  # +0.09 m/s
            slipped.add(m.stamp_ns)
        slipping.append((r, m))
    estimates, _ = run(paper, slipping, estimate_rate_hz=0.0)
    clean, _ = run(paper, inputs, estimate_rate_hz=0.0)
    scale = np.array([e.diagnostics["slip/track_noise_scale"] for e in estimates])
    scale_clean = np.array([e.diagnostics["slip/track_noise_scale"] for e in clean])
    changed = np.array([e.stamp_ns in slipped for e in estimates])
    assert changed.sum() > 50 and np.all(scale[changed] > scale_clean[changed] + 1.0)
    residual = np.array([e.diagnostics["slip/track_residual_mps"] for e in estimates])
    residual_clean = np.array([e.diagnostics["slip/track_residual_mps"] for e in clean])
    assert np.all(residual[changed] > 3 * residual_clean[changed])


def test_to_odometry_fills_both_covariances(paper, turning, run):
    estimates, _ = run(paper, turning.inputs()[:500])
    e = estimates[-1]
    odom = e.to_odometry()
    pose6 = np.array(odom.pose_covariance).reshape(6, 6)
    assert pose6[0, 0] == e.pose_covariance[0, 0] and pose6[5, 5] == e.pose_covariance[2, 2]
    assert np.array(odom.twist_covariance).reshape(6, 6)[5, 5] == e.twist_covariance[2, 2]
    assert odom.frame_id == "odom" and odom.child_frame_id == "base_link"


def test_ground_truth_and_unknown_roles_are_ignored(paper, turning, run):
    estimates, pipeline = run(paper, [(ROLE_GROUND_TRUTH, turning.truth()[0]), ("mystery", object()),
                                      *turning.inputs()[:300]])
    assert pipeline.summary()["ignored"] == 2 and estimates


def test_joint_positions_alone_give_rates_by_differencing(paper, turning, run):
    inputs = turning.inputs()[:3000]
    positions_only = [(r, JointState(m.stamp_ns, m.name, m.position, ())) if r == ROLE_JOINT_STATES else (r, m)
                      for r, m in inputs]
    est_pos, _ = run(paper, positions_only)
    est_vel, _ = run(paper, inputs)
    a, b = estimates_array(est_pos), estimates_array(est_vel)
    assert abs(a[-1, 1] - b[-1, 1]) < 0.05 and abs(a[-1, 2] - b[-1, 2]) < 0.05


def test_a_disturbed_first_alignment_is_recovered_by_realignment(paper, run):
    plan = (Segment(2.0), Segment(60.0, 0.2, 0.0, 0.2))
    data = generate(SyntheticSpec(paper, plan, seed=18, disturbances=(Disturbance(0.0, 3.0, 20.0),)))
    estimates, pipeline = run(paper, data.inputs(), imu_yaw_realign_s=20.0)
    summary = pipeline.summary()
    assert summary["imu"]["yaw_realigned"] == 1
    assert summary["imu"]["yaw_offset_deg"] == pytest.approx(37.0, abs=1.0)
    assert estimates[-1].diagnostics["nis/imu_yaw"] < 16.0  # the IMU is back in use
    _, p2 = run(paper, data.inputs(), imu_yaw_realign_s=0.0)
    assert p2.summary()["imu"]["yaw_realigned"] == 0
    assert p2.summary()["gated"]["imu_yaw"] > summary["gated"]["imu_yaw"] + 3000


def test_a_push_that_the_tracks_do_not_command_is_followed_not_suppressed(paper, run):
    """The zero-rotation update must lose to a rotation the gyro and the IMU see (the body pushed round)."""
    plan_pushed = (Segment(2.0), Segment(8.0, 0.0, 0.0, 0.3), Segment(2.0))
    plan_still = (Segment(2.0), Segment(8.0), Segment(2.0))
    pushed = generate(SyntheticSpec(paper, plan_pushed, seed=20))
    still = generate(SyntheticSpec(paper, plan_still, seed=20))
    mixed = sorted([(r, m) for r, m in pushed.inputs() if r == ROLE_IMU]
                   + [(r, m) for r, m in still.inputs() if r == ROLE_JOINT_STATES], key=lambda rm: rm[1].stamp_ns)
    estimates, pipeline = run(paper, mixed)
    assert pipeline.summary()["gated"]["zero_velocity"] > 100  # its tracks stood still the whole time
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(pushed.messages))
    assert metrics["yaw_max_deg"] < 2.0  # it turned 137 deg: followed


def test_at_rest_the_gyro_bias_is_learned_in_seconds(paper, run):
    data = generate(SyntheticSpec(paper, (Segment(5.0),), seed=21, gyro_bias_radps=0.015))
    _, pipeline = run(paper, data.inputs())
    assert pipeline.summary()["zero_velocity_updates"] > 200
    assert pipeline.summary()["state"]["gyro_bias"] == pytest.approx(0.015, abs=3e-4)


def test_malformed_messages_never_raise(paper, turning, run):
    inputs = turning.inputs()[:400]
    joint = next(m for r, m in inputs if r == ROLE_JOINT_STATES)
    imu = next(m for r, m in inputs if r == ROLE_IMU)
    odom = turning.truth()[0]
    bad = [
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=("a", "b", "c", "d"))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, name=None)),
        (ROLE_IMU, dataclasses.replace(imu, angular_velocity=(0.1,), orientation=(1.0, 0.0))),
        (ROLE_IMU, dataclasses.replace(imu, orientation_covariance=(), angular_velocity_covariance=(1.0,))),
        (ROLE_IMU, dataclasses.replace(imu, linear_acceleration=(None, 0.0, 0.0))),
        (ROLE_WHEEL_ODOM, dataclasses.replace(odom, linear=(0.1,), angular=())),
        (ROLE_WHEEL_ODOM, dataclasses.replace(odom, twist_covariance=(float("nan"),) * 36)),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, stamp_ns=-5)),
        (ROLE_IMU, dataclasses.replace(imu, stamp_ns=1.5)),
    ]
    stream = list(inputs)
    for k, (role, msg) in enumerate(bad):
        at = 100 + 30 * k
        if isinstance(msg.stamp_ns, int) and msg.stamp_ns > 0:
            msg = dataclasses.replace(msg, stamp_ns=stream[at][1].stamp_ns + 7)
        stream.insert(at, (role, msg))
    estimates, pipeline = run(paper, stream)
    summary = pipeline.summary()
    assert summary["rejected"] == {"joint_states": {"malformed": 2, "bad_stamp": 1}, "imu": {"bad_stamp": 1},
                                   "imu_gyro": {"not_finite": 1}, "imu_orientation": {"not_finite": 1},
                                   "wheel_odom": {"malformed": 1}}
    assert summary["covariance_replaced"]["wheel_odom"] == 1 and summary["time"]["too_late"] == 0 and estimates
    assert all(math.isfinite(e.x) for e in estimates)


def test_a_two_track_module_that_cannot_see_rotation_relies_on_the_gyro(paper, run):
    module = dataclasses.replace(paper, name="module-L12", tracks=paper.tracks[:2])
    data = generate(SyntheticSpec(module, plan_turning(), seed=22, rotation_slip_factor=1.0))
    estimates, pipeline = run(module, data.inputs())
    assert pipeline.summary()["zero_rotation_updates"] == 0
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))
    assert metrics["yaw_rmse_deg"] < 0.5 and metrics["final_error_percent"] < 3.0
    json.dumps(pipeline.summary())  # JSON-able as it is


def test_a_push_the_gyro_sees_wins_over_the_zero_rotation_update(paper, run):
    # exact tracks commanding no rotation while the body is turned (pushed): the gyro wins, the yaw follows it
    data = generate(SyntheticSpec(paper, (Segment(2.0), Segment(6.0, 0.3, 0.0), Segment(2.0)), seed=32,
                                  track_speed_sigma_mps=0.0))
    t0 = data.inputs()[0][1].stamp_ns
    push = math.radians(30.0)  # 30 deg over 1 s, from 4 s on, that the tracks do not see

    def turned(t_ns: int) -> float:
        t = (t_ns - t0) * 1e-9
        return push * min(max(t - 4.0, 0.0), 1.0)

    messages = []
    for role, msg in data.inputs():
        if role == ROLE_IMU:
            t = (msg.stamp_ns - t0) * 1e-9
            rate = push if 4.0 <= t < 5.0 else 0.0
            msg = dataclasses.replace(msg, orientation=quat_multiply(yaw_quat(turned(msg.stamp_ns)), msg.orientation),
                                      angular_velocity=(msg.angular_velocity[0], msg.angular_velocity[1],
                                                        msg.angular_velocity[2] + rate))
        messages.append((role, msg))
    estimates, pipeline = run(paper, messages)
    assert math.degrees(estimates[-1].yaw) == pytest.approx(30.0, abs=1.5)
    assert pipeline.summary()["gated"]["zero_rotation"] > 0
