"""``omnifuse view`` on logs with and without estimates, read back with rerun's RrdReader."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from rerun.chunk import RrdReader

from support import run_omnifuse


def _rows(path: Path) -> Counter:
    rows: Counter = Counter()
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def test_view_runs_the_pipeline_on_a_log_without_estimates(synthetic_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "view.rrd"
    result = run_omnifuse("view", str(synthetic_log), "--rrd", str(out), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["estimates_from"] == "pipeline"
    rows = _rows(out)
    assert rows["/world/estimate"] == summary["run"]["estimates"] > 0
    assert rows["/world/truth"] == summary["run"]["inputs"]["ground_truth"]
    assert rows["/plots/gyro/z"] == summary["run"]["inputs"]["imu"]
    assert rows["/plots/track_speed/track_3/measured"] == summary["run"]["inputs"]["joint_states"]


def test_view_draws_the_estimates_a_log_holds(synthetic_log: Path, tmp_path: Path) -> None:
    replayed = tmp_path / "replayed.mcap"
    result = run_omnifuse("replay", str(synthetic_log), "-o", str(replayed), "--json")
    assert result.returncode == 0, result.stderr
    estimates = json.loads(result.stdout)["estimates"]
    out = tmp_path / "view.rrd"
    result = run_omnifuse("view", str(replayed), "--rrd", str(out), "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["estimates_from"] == "log"
    rows = _rows(out)
    assert rows["/world/estimate"] == rows["/plots/yaw/estimate"] == estimates
    assert rows["/world/truth"] > 0  # replay copies the truth into its output


def test_view_errors_are_one_line(tmp_path: Path) -> None:
    result = run_omnifuse("view", str(tmp_path / "missing.mcap"), "--rrd", str(tmp_path / "x.rrd"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    result = run_omnifuse("view", str(tmp_path / "missing.mcap"))
    assert result.returncode == 2 and "--rrd" in result.stderr


def test_replay_writes_a_rerun_recording(synthetic_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay.rrd"
    result = run_omnifuse("replay", str(synthetic_log), "--rrd", str(out), "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    timelines: dict[str, set[str]] = {}
    static: set[str] = set()
    for chunk in RrdReader(str(out)).stream():
        (static.add(chunk.entity_path) if chunk.is_static
         else timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names))
    rows = _rows(out)
    n = summary["estimates"]
    assert n > 100
    for entity in ("/world/estimate", "/plots/yaw/estimate", "/plots/twist/v_y", "/plots/track_speed/track_1/implied"):
        assert rows[entity] == n, entity
    assert rows["/plots/track_speed/track_1/measured"] == summary["messages"]["joint_states"]
    assert rows["/world/truth"] == summary["messages"]["ground_truth"]
    assert any(entity.startswith("/plots/diagnostics/") and rows[entity] == n for entity in rows)
    assert all(names == {"stamp"} for names in timelines.values())
    assert {"/world/estimate/body", "/world/estimate/tracks", "/world/paths/estimate"} <= static


def test_connect_without_a_viewer_is_a_one_line_error(synthetic_log: Path, tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for command in (("view", str(synthetic_log)), ("replay", str(synthetic_log), "-o", str(tmp_path / "o.mcap"))):
        result = run_omnifuse(*command, "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert "no Rerun viewer listening" in result.stderr
    assert not (tmp_path / "o.mcap").exists()  # refused before any output was opened
    bad = run_omnifuse("view", str(synthetic_log), "--connect", "http://127.0.0.1:9876")
    assert bad.returncode == 2 and "rerun+http://HOST:PORT/proxy" in bad.stderr
