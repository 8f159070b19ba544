"""Every reading command on a log cut at many offsets: no traceback, a warning that counts the loss, and more bytes
never give fewer messages. ``log recover`` turns each cut file into one that rosbags reads."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader

from support import run_main, run_omnifuse

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from logs_testdata import write_motion_log

CUTS = 5


@pytest.fixture(scope="module")
def estimate_log(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("damaged")
    log = write_motion_log(base / "in.mcap", duration_s=6.0)
    out = base / "est.mcap"
    proc = run_omnifuse("replay", str(log), "-o", str(out), "--with-input", "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def _clean(proc, allowed=(0, 2)) -> None:
    assert proc.returncode in allowed, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr


def test_every_reading_command_survives_cuts(estimate_log, tmp_path):
    data = estimate_log.read_bytes()
    offsets = [int(len(data) * k / (CUTS + 1)) for k in range(1, CUTS + 1)] + [len(data) - 20]
    previous = -1
    for cut in offsets:
        # the first cut through real processes, as a user runs them; the others in this process (the same main)
        run = run_omnifuse if cut == offsets[0] else run_main
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        info = run("log", "info", str(path), "--json")
        _clean(info, (0,))
        report = json.loads(info.stdout)
        assert report["messages"] >= previous, cut
        previous = report["messages"]
        assert (report["loss"]["damaged"] and "damaged log" in info.stderr) or "damaged but no messages" in info.stderr
        for args in (("replay", str(path), "--quiet"), ("evaluate", str(path))):
            proc = run(*args)
            _clean(proc)
            if proc.returncode == 0:
                assert "omnifuse: warning:" in proc.stderr
        fixed = tmp_path / f"fixed{cut}.mcap"
        rec = run("log", "recover", str(path), str(fixed), "--json")
        _clean(rec, (0,))
        recovered = json.loads(rec.stdout)
        assert recovered["messages"] == report["messages"]
        with Reader(fixed) as reader:
            assert reader.message_count == report["messages"]
        fixed.unlink()
        path.unlink()
    assert previous > 0


def test_info_on_a_sound_log_counts_everything(estimate_log):
    proc = run_omnifuse("log", "info", str(estimate_log), "--json")
    _clean(proc, (0,))
    info = json.loads(proc.stdout)
    counts = {c["topic"]: c["count"] for c in info["channels"]}
    estimates = counts.pop("/omnifuse/odom")
    assert counts == {"/imu": 1201, "/joint_states": 601, "/ground_truth/odom": 601, "/tf": estimates}
    assert estimates > 100
    imu = next(c for c in info["channels"] if c["topic"] == "/imu")
    assert imu["rate_hz"] == pytest.approx(200.0)
    assert info["duration_s"] == pytest.approx(6.0)
    assert [a["name"] for a in info["attachments"]] == ["vehicle.toml"]
    assert info["metadata"]["omnifuse"]["command"] == "replay"
    assert info["compression"] == ["zstd"] and not info["loss"]["damaged"]
    assert proc.stderr == ""


def test_info_reports_gaps(tmp_path):
    from logs_testdata import motion_messages, paper_vehicle

    from omnifuse.io.mcap_writer import LogWriter

    path = tmp_path / "gappy.mcap"
    with LogWriter(path) as log:
        for topic, msg in motion_messages(paper_vehicle(), 4.0):
            t = (msg.stamp_ns - 1_700_000_000_000_000_000) * 1e-9
            if topic == "/imu" and 1.0 <= t < 1.5:
                continue   # an IMU outage of half a second
            log.write(topic, msg)
    info = json.loads(run_omnifuse("log", "info", str(path), "--json").stdout)
    imu = next(c for c in info["channels"] if c["topic"] == "/imu")
    assert imu["gaps"] == 1
    assert imu["longest_gaps"][0]["length_s"] == pytest.approx(0.505, abs=1e-6)
    assert imu["longest_gaps"][0]["at_s"] == pytest.approx(0.995, abs=1e-6)
    joints = next(c for c in info["channels"] if c["topic"] == "/joint_states")
    assert joints["gaps"] == 0


def test_recover_refuses_to_overwrite_its_input(estimate_log):
    proc = run_omnifuse("log", "recover", str(estimate_log), str(estimate_log))
    assert proc.returncode == 2 and "would overwrite the input" in proc.stderr
