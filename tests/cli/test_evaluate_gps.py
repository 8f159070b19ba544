"""A GPS track as the reference: a shipped sample turned into a log with NavSatFix, replayed and evaluated."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from rosbags.highlevel import AnyReader

from support import REPO, cli_env, run_omnifuse

SAMPLE = REPO / "datasets" / "samples" / "circle.mcap"


def ok(*args: str) -> dict:
    proc = run_omnifuse(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def fails(*args: str) -> str:
    proc = run_omnifuse(*args)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    return proc.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def gps_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("gps") / "circle-gps.mcap"
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "gps_from_truth.py"), str(SAMPLE), "-o", str(out),
                           "--invalid", "3", "--sigma", "0.02", "--heading-deg", "30"],
                          capture_output=True, text=True, env=cli_env(), timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def replayed_gps(gps_log):
    est = gps_log.with_name("est.mcap")
    summary = ok("replay", str(gps_log), "-o", str(est), "--with-input", "--quiet")
    return summary, est


def test_the_fixes_are_real_navsatfix_messages_for_rosbags(gps_log):
    with AnyReader([gps_log]) as reader:
        conns = [c for c in reader.connections if c.topic == "/fix"]
        assert conns and conns[0].msgtype == "sensor_msgs/msg/NavSatFix"
        fixes = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert len(fixes) == 201
    assert sum(1 for f in fixes if f.status.status == -1 and math.isnan(f.latitude)) == 3
    assert fixes[0].latitude == pytest.approx(49.0069, abs=1e-6) and fixes[0].position_covariance_type == 2


def test_replay_finds_the_gps_track_and_reports_no_yaw(replayed_gps):
    summary, _ = replayed_gps
    metrics = summary["metrics"]
    assert metrics["yaw_rmse_deg"] is None and metrics["alignment"] == "start"
    assert summary["reference"]["type"] == "navsatfix" and summary["reference"]["skipped"] == {"no_fix": 3}
    assert metrics["ate_rmse_m"] < 0.06 and metrics["reference_sigma_m"] == pytest.approx(0.02 * math.sqrt(2))
    # The circle's true path is 5.41 m; the fixes' jitter does not lengthen it.
    assert metrics["path_length_m"] == pytest.approx(5.41, abs=0.1)


def test_evaluate_against_the_fixes_rotated_about_the_start(replayed_gps, tmp_path):
    _, est = replayed_gps
    proc = run_omnifuse("evaluate", str(est), "--truth", "/fix", "--align", "start", "--plot", str(tmp_path / "g.png"))
    assert proc.returncode == 0, proc.stderr
    assert "ATE RMSE" in proc.stdout and "final error" in proc.stdout and "no yaw reference" in proc.stdout
    assert "yaw RMSE" not in proc.stdout and "3 skipped: no_fix 3" in proc.stdout
    assert (tmp_path / "g.png").read_bytes()[:4] == b"\x89PNG"
    start = ok("evaluate", str(est), "--truth", "/fix", "--align", "start")["metrics"]
    none = ok("evaluate", str(est), "--truth", "/fix", "--align", "none")["metrics"]
    se2 = ok("evaluate", str(est), "--truth", "/fix", "--align", "se2")["metrics"]
    # odom's x is 30 deg north of east: unaligned the error is the rotation's, not the estimate's.
    assert none["ate_rmse_m"] > 10 * start["ate_rmse_m"]
    assert se2["ate_rmse_m"] <= start["ate_rmse_m"] + 1e-9
    assert {start["alignment"], none["alignment"], se2["alignment"]} == {"start", "none", "se2"}
    assert start["yaw_rmse_deg"] is None and start["final_error_m"] < 0.1


def test_a_topic_that_is_neither_odometry_nor_a_fix_is_a_clear_error(replayed_gps):
    _, est = replayed_gps
    line = fails("evaluate", str(est), "--truth", "/imu")
    assert "sensor_msgs/msg/Imu" in line and "NavSatFix" in line


def test_an_odometry_truth_without_orientation_gives_no_yaw_metric(tmp_path):
    from dataclasses import replace

    from omnifuse.config import Topics
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.messages import ROLE_GROUND_TRUTH

    topics = Topics()
    log = read_log(SAMPLE, topics)
    vehicle = log.vehicle()
    blind = tmp_path / "blind.mcap"
    with LogWriter(blind, vehicle=vehicle) as writer:
        for role, msg in log.messages():
            if role == ROLE_GROUND_TRUTH:  # a position-only truth (a total station, say): orientation not given
                cov = list(msg.pose_covariance)
                cov[21] = -1.0
                msg = replace(msg, orientation=(0.0, 0.0, 0.0, 1.0), pose_covariance=tuple(cov))
            writer.write(getattr(topics, role), msg)
    metrics = ok("replay", str(blind), "--quiet")["metrics"]
    assert metrics["yaw_rmse_deg"] is None and metrics["alignment"] == "none"
    assert 0.005 < metrics["ate_rmse_m"] < 0.06
