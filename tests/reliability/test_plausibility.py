"""Issue 13, reproduction 6: a wrong vehicle or a mistyped topic is a warning on stderr, a problem in the JSON,
and (where the estimate is meaningless) exit code 3 instead of plausible garbage with exit 0."""

from __future__ import annotations

import json

import pytest
from logs_testdata import write_motion_log

from omnifuse.plausibility import EXIT_IMPLAUSIBLE, check_run

from support import VEHICLES, run_omnifuse

TOPICS = {"joint_states": "/joint_states", "imu": "/imu", "wheel_odom": "/wheel/odom"}


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return write_motion_log(tmp_path_factory.mktemp("plaus") / "motion.mcap", duration_s=3.0)


def _codes(problems):
    return {p.code for p in problems}


def test_a_clean_run_has_no_problems():
    summary = {"received": {"joint_states": 4001, "imu": 8001}, "applied": {"joint_states": 4001, "imu": 8001},
               "rejected": {}, "gated": {"tracks": 3, "gyro": 1}}
    assert check_run(summary, velocity_role="joint_states", topics=TOPICS) == []


def test_each_kind_of_problem_is_found():
    wrong_vehicle = {"received": {"joint_states": 4001, "imu": 8001}, "applied": {"imu": 8001},
                     "rejected": {"joint_states": {"unknown_names": 4001}}, "gated": {}}
    problems = check_run(wrong_vehicle, velocity_role="joint_states", topics=TOPICS, track_names=("wheel_1",))
    assert _codes(problems) == {"no_matching_joints", "no_velocity_applied"}
    assert any(p.fatal for p in problems)
    no_imu = {"received": {"joint_states": 100}, "applied": {"joint_states": 100}, "rejected": {}, "gated": {}}
    problems = check_run(no_imu, velocity_role="joint_states", topics={**TOPICS, "imu": "/imu_typo"},
                         skipped={"/imu": "sensor_msgs/msg/Imu"})
    assert _codes(problems) == {"no_imu"} and not problems[0].fatal
    assert "/imu_typo" in problems[0].message and "/imu" in problems[0].message.split("log has")[1]
    bad_imu = {"received": {"joint_states": 100, "imu": 200}, "applied": {"joint_states": 100, "imu": 5},
               "rejected": {"imu_gyro": {"non_finite": 195}, "imu_orientation": {"non_finite": 195}},
               "gated": {"tracks": 95}}
    assert _codes(check_run(bad_imu, velocity_role="joint_states", topics=TOPICS)) == {"imu_rejected",
                                                                                        "tracks_gated"}
    twist = {"received": {"imu": 10}, "applied": {"imu": 10}, "rejected": {}, "gated": {}}
    assert _codes(check_run(twist, velocity_role="wheel_odom", topics=TOPICS)) == {"no_wheel_odom",
                                                                                   "no_velocity_applied"}


def test_a_vehicle_whose_tracks_match_no_joint_exits_3(log, tmp_path):
    wrong = tmp_path / "wheel.toml"
    wrong.write_text((VEHICLES / "paper-omnitrack.toml").read_text().replace("track_", "wheel_"))
    proc = run_omnifuse("replay", str(log), "--vehicle", str(wrong), "--json", "--quiet")
    assert proc.returncode == EXIT_IMPLAUSIBLE, proc.stderr      # on main: exit 0, final pose (0, 0)
    assert "name no joint of the vehicle's tracks (wheel_1" in proc.stderr
    assert "Traceback" not in proc.stderr
    problems = {p["code"]: p for p in json.loads(proc.stdout)["problems"]}
    assert problems["no_velocity_applied"]["fatal"] and "no_matching_joints" in problems


def test_a_mistyped_topic_is_a_warning_that_names_the_likely_one(log):
    proc = run_omnifuse("replay", str(log), "--topic", "imu=/imu_typo", "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if "/imu_typo" in line]
    assert warning and "the log has /imu" in warning[0]
    assert [p["code"] for p in json.loads(proc.stdout)["problems"]] == ["no_imu"]
    clean = run_omnifuse("replay", str(log), "--json", "--quiet")
    assert clean.returncode == 0 and json.loads(clean.stdout)["problems"] == []


def test_an_imu_yaw_mostly_held_back_is_a_warning_not_an_exit_code():
    held = {"received": {"joint_states": 1000, "imu": 2000}, "applied": {"joint_states": 1000, "imu": 2000},
            "rejected": {"imu_orientation": {"non_unit_quaternion": 100}}, "gated": {"imu_yaw": 1000}}
    problems = check_run(held, velocity_role="joint_states", topics=TOPICS)
    assert [(p.code, p.fatal) for p in problems] == [("imu_yaw_held_back", False)]
    assert problems[0].message.startswith("1000 of 1900 IMU orientations on /imu held back")
    # at most half held back (a disturbed stretch of the run), or an IMU without orientation: nothing to say
    half = {**held, "gated": {"imu_yaw": 950}}
    assert check_run(half, velocity_role="joint_states", topics=TOPICS) == []
    no_orientation = {**held, "rejected": {}, "gated": {"imu_yaw": 0}}
    assert check_run(no_orientation, velocity_role="joint_states", topics=TOPICS) == []


def test_replay_warns_when_a_disturbance_holds_most_of_the_imu_yaw_back(tmp_path):
    from logs_testdata import write_synthetic_log

    from omnifuse.synthetic import Disturbance

    # a 40 deg offset (steel nearby) over 17 of the 20 s: the arbitration holds it back, the yaw is the gyro's
    disturbed = write_synthetic_log(tmp_path / "disturbed.mcap", disturbances=(Disturbance(2.0, 17.0, 40.0),))
    clean = write_synthetic_log(tmp_path / "clean.mcap")
    proc = run_omnifuse("replay", str(disturbed), "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr                  # doubtful, not meaningless: no exit 3
    result = json.loads(proc.stdout)
    assert [p["code"] for p in result["problems"]] == ["imu_yaw_held_back"]
    held = result["pipeline"]["gated"]["imu_yaw"]
    assert held > 1000
    warning = [line for line in proc.stderr.splitlines() if "IMU orientations" in line]
    assert warning == [f"omnifuse: warning: {held} of 2000 IMU orientations on /imu held back, not fused: they "
                       "disagreed with the gyro (a magnetic disturbance, or the IMU's own fusion drifting), so the "
                       "yaw is mostly the gyro's"]
    proc = run_omnifuse("replay", str(clean), "--json", "--quiet")
    assert proc.returncode == 0 and json.loads(proc.stdout)["problems"] == [] and "warning" not in proc.stderr
