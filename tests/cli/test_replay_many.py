"""``omnifuse replay LOG... --out-dir DIR``: real logs (copies of datasets/samples) in parallel, outputs read back
with the mcap reader, a corrupt and a missing log reported, a dying worker survived, a Dask LocalCluster."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

from omnifuse.replay_batch import SUMMARY_CSV, SUMMARY_JSON, plan_jobs, replay_many, replay_one

from support import REPO, run_omnifuse

SAMPLE = REPO / "datasets" / "samples" / "translate-x.mcap"


def _logs(tmp_path: Path, names: tuple[str, ...]) -> list[Path]:
    logs = tmp_path / "logs"
    logs.mkdir(exist_ok=True)
    out = []
    for name in names:
        shutil.copyfile(SAMPLE, logs / f"{name}.mcap")
        out.append(logs / f"{name}.mcap")
    return out


def _estimates(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _, channel, _ in make_reader(f).iter_messages() if channel.topic == "/omnifuse/odom")


def test_many_logs_on_two_workers_with_a_corrupt_and_a_missing_one(tmp_path):
    good = _logs(tmp_path, ("a", "b", "c"))
    corrupt = tmp_path / "logs" / "corrupt.mcap"
    corrupt.write_bytes(SAMPLE.read_bytes()[:4000])     # the header and a torn first chunk
    missing = tmp_path / "logs" / "missing.mcap"
    out = tmp_path / "out"
    proc = run_omnifuse("replay", *good, corrupt, missing, "--out-dir", out, "--workers", "2", "--json", timeout=300)
    assert proc.returncode == 1, proc.stderr           # some logs failed: non-zero, but the others are there
    doc = json.loads(proc.stdout)
    assert [Path(r["input"]).name for r in doc["logs"]] == ["a.mcap", "b.mcap", "c.mcap", "corrupt.mcap",
                                                           "missing.mcap"]
    assert doc["counts"] == {"ok": 3, "skipped": 0, "failed": 2} and doc["executor"] == "processes (2)"
    for r in doc["logs"][:3]:
        assert r["status"] == "ok" and Path(r["output"]) == out / (Path(r["input"]).stem + "-est.mcap")
        # each log's summary is the single-log replay's --json object, and the file holds every estimate
        assert r["summary"]["estimates"] == _estimates(Path(r["output"])) > 1000
        assert r["summary"]["metrics"]["ate_rmse_m"] < 0.05
    assert "no such file" in doc["logs"][4]["error"] and doc["logs"][3]["error"]
    assert sorted(p.name for p in out.iterdir()) == ["a-est.mcap", "b-est.mcap", "c-est.mcap", SUMMARY_CSV,
                                                     SUMMARY_JSON]
    assert json.loads((out / SUMMARY_JSON).read_text())["counts"] == doc["counts"]
    rows = list(csv.DictReader((out / SUMMARY_CSV).open()))
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "failed", "failed"]
    assert float(rows[0]["ate_rmse_m"]) == pytest.approx(doc["logs"][0]["summary"]["metrics"]["ate_rmse_m"])

    # again: complete outputs are skipped (their rows come from the previous summary), the table is one per log
    before = (out / "a-est.mcap").stat().st_mtime_ns
    again = run_omnifuse("replay", *good, "--out-dir", out, "--workers", "2", timeout=300)
    assert again.returncode == 0, again.stderr
    lines = again.stdout.strip().splitlines()
    assert len(lines) == 1 + 3 + 1 and all(" skipped " in line for line in lines[1:4])
    assert "0 replayed, 3 already complete, 0 failed" in lines[-1]
    assert (out / "a-est.mcap").stat().st_mtime_ns == before


def _dies_on_b(job):
    """A per-log function whose worker process dies (as in a crash in native code) on log 'b'."""
    if Path(job.input).stem == "b":
        os._exit(3)
    return replay_one(job)


def test_a_worker_that_dies_fails_only_its_log(tmp_path):
    logs = _logs(tmp_path, ("a", "b", "c"))
    out = tmp_path / "out"
    summary = replay_many(plan_jobs(logs, out), out, workers=2, report=None, job=_dies_on_b)
    status = {Path(r["input"]).stem: r["status"] for r in summary["logs"]}
    assert status == {"a": "ok", "b": "failed", "c": "ok"}
    assert "worker process died" in summary["logs"][1]["error"]
    assert not (out / "b-est.mcap").exists() and _estimates(out / "c-est.mcap") > 1000
    assert not list(out.glob("*.part"))


def test_many_logs_on_a_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    logs = _logs(tmp_path, ("a", "b"))
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1") as cluster:   # reachable from the CLI
        proc = run_omnifuse("replay", *logs, "--out-dir", out, "--scheduler", cluster.scheduler_address, "--json",
                            timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["executor"].startswith("dask") and doc["counts"]["ok"] == 2
    assert [_estimates(Path(r["output"])) for r in doc["logs"]] == [r["summary"]["estimates"] for r in doc["logs"]]


def test_bad_combinations_are_one_line(tmp_path):
    logs = _logs(tmp_path, ("a", "b"))
    for args, words in (((*logs,), "needs --out-dir"), ((logs[0], "--workers", "2"), "belong to --out-dir"),
                        ((*logs, "--out-dir", tmp_path / "o", "-o", tmp_path / "x.mcap"), "-o, --rrd"),
                        ((logs[0], tmp_path / "logs" / ".." / "logs" / "a.mcap", "--out-dir", tmp_path / "o"),
                         "would both write")):
        proc = run_omnifuse("replay", *args)
        assert proc.returncode == 2 and words in proc.stderr.strip().splitlines()[-1], proc.stderr
