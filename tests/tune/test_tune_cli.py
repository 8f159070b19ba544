"""``omnifuse tune`` end to end: real simulated logs, a real SQLite study, replay of the tuned config."""

from __future__ import annotations

import json
import math
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from support import REPO, VEHICLES, cli_env, run_main, run_omnifuse

FAST = "track_speed_sigma_mps,yaw_noise_rad_rthz,gyro_bias_noise_radps_rthz"


def tune_json(*args: object, process: bool = False) -> dict:
    """``omnifuse tune ARGS --json``: the command line's main in this process (Optuna and scikit-learn imported
    once, not ~2 s a run), or in a real process as a user runs it (``process=True``)."""
    proc = (run_omnifuse("tune", *map(str, args), "--json", timeout=240) if process
            else run_main("tune", *map(str, args), "--json"))
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    return json.loads(proc.stdout)


def _trials(db: Path) -> list[tuple[int, str]]:
    """(number, state) of every trial, read from the SQLite file with the standard library (not Optuna)."""
    with sqlite3.connect(db) as con:
        return con.execute("SELECT number, state FROM trials ORDER BY number").fetchall()


def test_small_study_writes_a_config_replay_takes(short_logs: list[Path], tmp_path: Path) -> None:
    out, plot = tmp_path / "tuned.toml", tmp_path / "study.png"
    result = tune_json(*short_logs, "--holdout", "1", "--trials", "4", "-o", out, "--plot", plot, process=True)
    assert result["objective"] == "ate"  # both logs have ground truth
    assert result["study"]["finished"] == 4 and result["study"]["failed"] == 0
    db = tmp_path / "tuned.optuna.db"
    assert [t[1] for t in _trials(db)] == ["COMPLETE"] * 4
    with sqlite3.connect(db) as con:  # trial 0 is the start config: its value is the "before" of the fitted log
        first = con.execute("SELECT v.value FROM trial_values v JOIN trials t USING (trial_id) WHERE t.number = 0")
        assert math.isclose(first.fetchone()[0], result["fit"]["before"]["value"], rel_tol=1e-12)
    assert result["fit"]["after"]["value"] <= result["fit"]["before"]["value"] * (1 + 1e-3)  # rounding only
    assert result["fit"]["logs"] == [short_logs[0].name] and result["holdout"]["logs"] == [short_logs[1].name]
    assert result["overfits"] == (result["holdout"]["after"]["value"] > result["holdout"]["before"]["value"])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = out.read_text()
    assert text.startswith("# omnifuse tune") and "objective ate" in text and short_logs[0].name in text
    tuned = tomllib.loads(text)["filter"]
    assert tuned == result["params"]  # the tuned keys, rounded, nothing else (the start was the defaults)
    # the written config, replayed by the replay command on the held-out log, gives the reported "after" ATE
    proc = run_omnifuse("replay", short_logs[1], "--config", out, "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    replayed = json.loads(proc.stdout)["metrics"]["ate_rmse_m"]
    assert math.isclose(replayed, result["holdout"]["after"]["figures"][0]["ate_rmse_m"], rel_tol=1e-9)
    # and the "before" figure is the defaults' replay
    proc = run_omnifuse("replay", short_logs[1], "--json", "--quiet")
    assert math.isclose(json.loads(proc.stdout)["metrics"]["ate_rmse_m"],
                        result["holdout"]["before"]["figures"][0]["ate_rmse_m"], rel_tol=1e-9)


@pytest.fixture(scope="module")
def reference(short_logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 3-trial study in this process, seed 0: what the other executors and reruns must reproduce."""
    return tune_json(short_logs[0], "--params", FAST, "--trials", "3", "--seed", "0",
                     "-o", tmp_path_factory.mktemp("reference") / "ref.toml")


def test_same_seed_one_worker_same_result(short_logs: list[Path], reference: dict, tmp_path: Path) -> None:
    again = tune_json(short_logs[0], "--params", FAST, "--trials", "3", "--seed", "0", "-o", tmp_path / "a.toml")
    assert again["params"] == reference["params"] and again["best_value"] == reference["best_value"]
    other = tune_json(short_logs[0], "--params", FAST, "--trials", "3", "--seed", "8", "-o", tmp_path / "o.toml")
    assert other["params"] != reference["params"]


def test_failed_trials_are_recorded_and_the_study_goes_on(short_logs: list[Path], tmp_path: Path) -> None:
    # rotation_slip_min above the default rotation_slip_max (1.5) is an invalid config: those trials fail
    result = tune_json(short_logs[0], "--params", "rotation_slip_min=1:3", "--trials", "4", "--seed", "1",
                       "-o", tmp_path / "t.toml")
    states = [s for _, s in _trials(tmp_path / "t.optuna.db")]
    assert len(states) == 4 and "FAIL" in states and "COMPLETE" in states
    assert result["study"]["failed"] == states.count("FAIL")
    assert result["params"]["rotation_slip_min"] < 1.5


def test_resumes_after_sigterm(short_logs: list[Path], tmp_path: Path) -> None:
    out, db = tmp_path / "r.toml", tmp_path / "r.optuna.db"
    args = [sys.executable, "-m", "omnifuse", "tune", str(short_logs[0]), "--params", FAST, "-o", str(out)]
    proc = subprocess.Popen([*args, "--trials", "200"], env=cli_env(), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if db.exists() and sum(s == "COMPLETE" for _, s in _safe_trials(db)) >= 2:
                break
            time.sleep(0.2)
        else:
            pytest.fail("the study never reached 2 trials")
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "run the same command again" in stderr and "Traceback" not in stderr
    assert not out.exists()  # nothing written for an unfinished study
    before = _trials(db)
    done = sum(s == "COMPLETE" for _, s in before)
    assert 2 <= done < 200 and all(s != "RUNNING" for _, s in before)
    result = tune_json(*args[4:], "--trials", str(done + 2))
    assert result["study"]["ran_now"] == 2 and result["study"]["finished"] == done + 2
    after = _trials(db)
    assert after[: len(before)] == before  # the first run's trials are kept as they were
    assert [s for _, s in after[len(before):]] == ["COMPLETE", "COMPLETE"]


def _safe_trials(db: Path) -> list[tuple[int, str]]:
    try:
        return _trials(db)
    except sqlite3.OperationalError:  # the table is not created yet, or the writer holds the lock
        return []


def test_dask_local_cluster(short_logs: list[Path], reference: dict, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env=cli_env()) as cluster:
        result = tune_json(short_logs[0], "--params", FAST, "--trials", "3", "--scheduler", cluster.scheduler_address,
                           "-o", tmp_path / "d.toml")
    assert result["study"]["executor"].startswith("dask ") and result["study"]["finished"] == 3
    assert [s for _, s in _trials(tmp_path / "d.optuna.db")] == ["COMPLETE"] * 3
    # one Dask thread runs the trials one by one: the same study as in this process
    assert result["params"] == reference["params"] and result["best_value"] == reference["best_value"]


def test_local_worker_processes(short_logs: list[Path], tmp_path: Path) -> None:
    result = tune_json(short_logs[0], "--params", FAST, "--trials", "4", "--workers", "2", "-o", tmp_path / "w.toml",
                       process=True)
    assert result["study"]["executor"] == "2 local processes" and result["study"]["finished"] == 4
    assert len(_trials(tmp_path / "w.optuna.db")) == 4


def test_no_reference_objective_on_the_jackal(jackal_log: Path, tmp_path: Path) -> None:
    result = tune_json(jackal_log, "--vehicle", VEHICLES / "twist-robot.toml", "--topic", "imu=/imu/data",
                       "--trials", "3", "-o", tmp_path / "j.toml")
    assert result["objective"] == "nis"  # chosen: the log has no ground truth
    before, after = result["fit"]["before"], result["fit"]["after"]
    assert set(before["parts"]["nis_over_dof"]) == {"gyro", "imu_yaw", "wheel_odom"}
    assert after["value"] <= before["value"]  # the start config is trial 0: never worse on the fitted logs
    assert "wheel_odom_linear_sigma_mps" not in result["params"]  # /wheel/odom carries its own covariance


def test_bad_input_one_line_errors(short_logs: list[Path], jackal_log: Path, tmp_path: Path) -> None:
    mine = tmp_path / "mine.toml"
    mine.write_text("[filter]\ngyro_sigma_radps = 0.01\n")
    cases = [
        ([short_logs[0], "-o", mine], "not written by omnifuse tune"),
        ([jackal_log, "--vehicle", VEHICLES / "twist-robot.toml", "--topic", "imu=/imu/data", "--objective", "ate",
          "-o", tmp_path / "x.toml"], "needs ground truth"),
        ([short_logs[0], "--holdout", "1", "-o", tmp_path / "x.toml"], "--holdout"),
        ([short_logs[0], "--params", "bogus_key", "-o", tmp_path / "x.toml"], "unknown [filter] key"),
        ([tmp_path / "missing.mcap", "-o", tmp_path / "x.toml"], "no such log"),
        ([tmp_path, "-o", tmp_path / "x.toml"], f"{tmp_path}: is a directory; tune takes MCAP files"),  # not "no such"
    ]
    for args, words in cases:  # the first in a real process, the others in this one (the same main)
        proc = (run_omnifuse if args is cases[0][0] else run_main)("tune", *map(str, args))
        assert proc.returncode == 2, (args, proc.stderr)
        line = proc.stderr.strip().splitlines()[-1]
        assert line.startswith("omnifuse: error: ") and words in line, line
    assert mine.read_text() == "[filter]\ngyro_sigma_radps = 0.01\n"
    # a study made for other logs is not mixed with this one
    tune_json(short_logs[0], "--params", FAST, "--trials", "1", "-o", tmp_path / "s.toml")
    proc = run_omnifuse("tune", short_logs[1], "--params", FAST, "--trials", "1", "-o", tmp_path / "s.toml")
    assert proc.returncode == 2 and "made for other logs" in proc.stderr
