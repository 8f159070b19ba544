"""The real Jackal log (robot_localization's test2 bag) replays with its vehicle and the IMU topic remapped."""

from __future__ import annotations

import json
import math

from support import REPO, VEHICLES, run_omnifuse

JACKAL = REPO / "datasets" / "real" / "jackal-rl-test2.mcap"


def test_the_jackal_log_replays_from_the_command_line():
    proc = run_omnifuse("replay", str(JACKAL), "--vehicle", str(VEHICLES / "jackal.toml"), "--topic",
                        "imu=/imu/data", "--quiet", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["messages"] == {"wheel_odom": 3060, "imu": 3061}
    assert summary["estimates"] >= 3000 and "metrics" not in summary  # no truth in this log
    pose = summary["final_pose"]
    assert math.isfinite(pose["x"]) and math.isfinite(pose["y"])


def test_without_the_remap_the_unused_imu_topic_is_named():
    proc = run_omnifuse("replay", str(JACKAL), "--vehicle", str(VEHICLES / "jackal.toml"), "--quiet")
    # The IMU is optional for the estimator (wheel odometry alone runs); the unused topic is listed.
    assert proc.returncode == 0, proc.stderr
    assert "skipped topics: /imu/data (sensor_msgs/msg/Imu)" in proc.stdout
