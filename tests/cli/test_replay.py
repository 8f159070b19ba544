"""``omnifuse replay`` and ``omnifuse evaluate`` on real MCAP files, read back with rosbags."""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from support import VEHICLES, run_omnifuse

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from logs_testdata import write_motion_log

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
DURATION = 8.0


def ok(*args: str) -> dict:
    proc = run_omnifuse(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    return json.loads(proc.stdout)


def fails(*args: str) -> str:
    proc = run_omnifuse(*args)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("omnifuse: error: "), proc.stderr
    return lines[-1]


@pytest.fixture(scope="module")
def motion_log(tmp_path_factory) -> Path:
    return write_motion_log(tmp_path_factory.mktemp("replay") / "motion.mcap", duration_s=DURATION)


@pytest.fixture(scope="module")
def replayed(motion_log, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("out") / "estimate.mcap"
    return ok("replay", str(motion_log), "-o", str(out), "--with-input"), out


def test_replay_summary_has_final_pose_and_metrics(replayed):
    summary, _ = replayed
    assert set(summary["final_pose"]) == {"x", "y", "yaw"}
    metrics = summary["metrics"]
    for key in ("ate_rmse_m", "final_error_m", "path_length_m", "final_error_percent", "yaw_rmse_deg"):
        assert math.isfinite(metrics[key])
    # exact kinematics in the log: the estimate follows the truth closely over the 8 s, ~2.5 m path
    assert metrics["path_length_m"] == pytest.approx(0.3 * 2 + 0.2 * 2 + math.hypot(0.15, 0.1) * 2, rel=0.05)
    assert metrics["ate_rmse_m"] < 0.05
    assert summary["messages"] == {"imu": 1601, "joint_states": 801, "ground_truth": 801}
    assert summary["vehicle"] == "paper-omnitrack"
    assert summary["loss"]["damaged"] is False


def test_replay_output_opens_in_rosbags_with_every_contract_topic(replayed):
    summary, out = replayed
    with Reader(out) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/omnifuse/odom": "nav_msgs/msg/Odometry", "/tf": "tf2_msgs/msg/TFMessage",
                         "/ground_truth/odom": "nav_msgs/msg/Odometry", "/imu": "sensor_msgs/msg/Imu",
                         "/joint_states": "sensor_msgs/msg/JointState"}
        last_odom = last_tf = None
        n = 0
        for conn, _t, data in reader.messages():
            msg = TYPESTORE.deserialize_cdr(data, conn.msgtype)
            if conn.topic == "/omnifuse/odom":
                n += 1
                last_odom = msg
                assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
                assert msg.pose.covariance.reshape(6, 6)[0, 0] > 0
                assert msg.twist.covariance.reshape(6, 6)[0, 0] > 0
            elif conn.topic == "/tf":
                last_tf = msg.transforms[0]
                assert (last_tf.header.frame_id, last_tf.child_frame_id) == ("odom", "base_link")
        assert n == summary["estimates"]
        assert last_odom.pose.pose.position.x == pytest.approx(summary["final_pose"]["x"])
        assert last_tf.transform.translation.y == pytest.approx(summary["final_pose"]["y"])


def test_replay_output_carries_vehicle_and_config(replayed):
    from mcap.reader import make_reader

    from omnifuse.config import config_from_dict

    _, out = replayed
    with open(out, "rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert attachments["vehicle.toml"].media_type == "application/toml"
    assert "paper-omnitrack" in attachments["vehicle.toml"].data.decode()
    record = metadata["omnifuse"]
    assert record["version"] and record["command"] == "replay"
    config = config_from_dict(tomllib.loads(record["config"]))
    assert config.topics.imu == "/imu"


def test_evaluate_prints_the_same_metrics_and_plots(replayed, tmp_path):
    summary, out = replayed
    png = tmp_path / "eval.png"
    result = ok("evaluate", str(out), "--plot", str(png))
    assert result["metrics"]["ate_rmse_m"] == pytest.approx(summary["metrics"]["ate_rmse_m"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    aligned = ok("evaluate", str(out), "--align")
    assert aligned["metrics"]["alignment"] == "se2"
    assert aligned["metrics"]["ate_rmse_m"] <= summary["metrics"]["ate_rmse_m"] + 1e-9


def test_replay_without_output_and_text_mode(motion_log):
    proc = run_omnifuse("replay", str(motion_log))
    assert proc.returncode == 0, proc.stderr
    assert "final pose: x =" in proc.stdout and "ATE RMSE" in proc.stdout


def test_remapped_topics(tmp_path):
    log = write_motion_log(tmp_path / "remapped.mcap", 2.0, topics={"/imu": "/sensors/imu",
                                                                   "/joint_states": "/drive/joints"})
    line = fails("replay", str(log))
    assert "/joint_states" in line and "/drive/joints (sensor_msgs/msg/JointState)" in line and "--topic" in line
    summary = ok("replay", str(log), "--topic", "joint_states=/drive/joints", "--topic", "imu=/sensors/imu")
    assert summary["messages"]["imu"] == 401


def test_vehicle_from_the_command_line(tmp_path):
    log = write_motion_log(tmp_path / "novehicle.mcap", 1.0, with_vehicle=False)
    assert "pass --vehicle" in fails("replay", str(log))
    summary = ok("replay", str(log), "--vehicle", str(VEHICLES / "paper-omnitrack.toml"))
    assert summary["vehicle_from"].endswith("paper-omnitrack.toml")


def test_bad_inputs_are_one_clear_line(tmp_path, motion_log):
    assert "no such file" in fails("replay", str(tmp_path / "missing.mcap"))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    assert "not an MCAP file" in fails("replay", str(junk))
    assert "ROLE=TOPIC" in fails("replay", str(motion_log), "--topic", "nonsense")
    assert "overwrite the input" in fails("replay", str(motion_log), "-o", str(motion_log))
    assert "/omnifuse/odom" in fails("evaluate", str(motion_log))
    same = tmp_path / "same.toml"  # /tf configured onto the estimate's topic
    same.write_text('[topics]\ntf = "/omnifuse/odom"\n')
    assert "topic /omnifuse/odom already carries" in fails("replay", str(motion_log), "--config", str(same), "-o",
                                                           str(tmp_path / "same.mcap"))


def test_smooth_writes_the_smoothed_trajectory_and_keeps_the_filtered_one(tmp_path):
    from logs_testdata import write_synthetic_log

    log = write_synthetic_log(tmp_path / "noisy.mcap", 20.0)
    out = tmp_path / "smoothed.mcap"
    summary = ok("replay", str(log), "--smooth", "-o", str(out), "--quiet")
    smoothed, filtered = summary["metrics"], summary["metrics_filtered"]
    assert smoothed["ate_rmse_m"] <= filtered["ate_rmse_m"] * 1.05
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/omnifuse/odom"] == counts["/omnifuse/odom_filtered"] == counts["/tf"] == summary["estimates"]
    evaluated = ok("evaluate", str(out))
    assert evaluated["metrics"]["ate_rmse_m"] == pytest.approx(smoothed["ate_rmse_m"])


def test_the_shipped_sample_replays_with_metrics_and_opens_in_rosbags(tmp_path):
    from support import REPO

    sample = REPO / "datasets" / "samples" / "circle.mcap"
    out = tmp_path / "circle-estimate.mcap"
    summary = ok("replay", str(sample), "-o", str(out), "--quiet")
    assert summary["metrics"]["path_length_m"] > 1.0
    assert summary["metrics"]["final_error_percent"] < 5.0
    with Reader(out) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics == {"/omnifuse/odom": "nav_msgs/msg/Odometry", "/tf": "tf2_msgs/msg/TFMessage",
                      "/ground_truth/odom": "nav_msgs/msg/Odometry"}
    png = tmp_path / "circle.png"
    ok("evaluate", str(out), "--plot", str(png))
    assert png.stat().st_size > 20_000


def test_rrd_writes_a_rerun_recording_or_says_what_is_missing(motion_log, tmp_path):
    import importlib.util

    rrd = tmp_path / "replay.rrd"
    if importlib.util.find_spec("omnifuse.viz") is None:   # before the viz layer is part of this build
        assert "--rrd needs Rerun" in fails("replay", str(motion_log), "--rrd", str(rrd))
        return
    summary = ok("replay", str(motion_log), "--rrd", str(rrd), "--quiet")
    assert summary["rrd"] == str(rrd)
    from rerun.chunk import RrdReader

    entities = {chunk.entity_path for chunk in RrdReader(str(rrd)).stream()}
    assert len(entities) > 3
