"""Sweeps: scenarios x seeds x parameters on a Dask LocalCluster and on local processes; every file is read
back; a re-run skips complete outputs; a failed run is reported and the others still complete."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sim_testing import read_log, scenario_text, twist_commands

from omnifuse.errors import OmnifuseError
from omnifuse.sim.sweep import MANIFEST, load_sweep, run_sweep


def _write_sweep(tmp_path, parameters: str, seeds: str = "[1, 2]"):
    scenario = tmp_path / "short.toml"
    scenario.write_text(scenario_text(twist_commands((0.1, (0.1, 0.05, 0.0)))))
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'scenarios = ["short.toml"]\nseeds = {seeds}\nduration_s = 1.0\n[parameters]\n{parameters}')
    return sweep


def test_sweep_on_a_dask_local_cluster_writes_every_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    sweep = _write_sweep(tmp_path, '"physics.friction" = [0.6, 1.0]\n'
                                   '"vehicle.roller_delta_deg" = [[45, 135, 45, 135], [90, 90, 90, 90]]\n')
    out = tmp_path / "out"
    runs = load_sweep(sweep, out)
    assert len(runs) == 2 * 2 * 2 and len({r.name for r in runs}) == 8
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as c:
        manifest = run_sweep(runs, out, scheduler=c.scheduler_address, report=None)
    # the singular 90-deg layout fails at run time; it is reported and the other runs complete
    assert manifest["counts"] == {"ok": 4, "skipped": 0, "failed": 4}
    for run in manifest["runs"]:
        if run["parameters"]["vehicle.roller_delta_deg"][0] == 90:
            assert run["status"] == "failed" and "90 deg" in run["error"]
            continue
        log = read_log(run["output"])
        assert {t: len(m) for t, m in log["messages"].items()} == {"/imu": 201, "/joint_states": 101,
                                                                   "/ground_truth/odom": 101}
        assert log["metadata"]["scenario"]["seed"] == str(run["seed"])
        assert float(log["metadata"]["physics"]["friction"]) == run["parameters"]["physics.friction"]
    assert not list(out.glob("*.part"))
    on_disk = json.loads((out / MANIFEST).read_text())
    assert on_disk["counts"] == manifest["counts"]


def test_rerun_skips_complete_outputs_on_local_processes(tmp_path, cli):
    sweep = _write_sweep(tmp_path, '"sensors.imu.gyro_noise_radps" = [0.001, 0.01]\n', seeds="[3]")
    out = tmp_path / "out"
    first = cli("simulate", "--sweep", sweep, "--out", out, "--workers", "2", "--json")
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["counts"] == {"ok": 2, "skipped": 0, "failed": 0}
    assert "[2/2]" in first.stderr
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")}
    second = cli("simulate", "--sweep", sweep, "--out", out, "--json")
    assert json.loads(second.stdout)["counts"] == {"ok": 0, "skipped": 2, "failed": 0}
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")} == stamps


def test_bad_sweep_files_are_errors(tmp_path):
    with pytest.raises(OmnifuseError, match="unknown key"):
        bad = tmp_path / "bad.toml"
        bad.write_text('scenarios = ["x.toml"]\nseed = [1]\n')
        load_sweep(bad, tmp_path)
    with pytest.raises(OmnifuseError, match="frction"):
        load_sweep(_write_sweep(tmp_path, '"physics.frction" = [1.0]\n'), tmp_path)


@pytest.mark.parametrize("name", ["small.toml", "noise-mass.toml"])
def test_shipped_sweeps_expand(name, tmp_path):
    from sim_testing import SCENARIOS

    runs = load_sweep(SCENARIOS / "sweeps" / name, tmp_path)
    assert len(runs) in (16, 18) and len({r.output for r in runs}) == len(runs)


def test_cli_sweep_with_scheduler_runs_on_the_cluster(tmp_path, cli):
    distributed = pytest.importorskip("distributed")
    sweep = _write_sweep(tmp_path, '"physics.friction" = [0.8]\n', seeds="[5, 6]")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1") as c:   # reachable from the CLI's process
        result = cli("simulate", "--sweep", sweep, "--out", out, "--scheduler", c.scheduler_address, "--json")
    assert result.returncode == 0, result.stderr
    manifest = json.loads(result.stdout)
    assert manifest["counts"]["ok"] == 2 and manifest["executor"].startswith("dask")
    assert sorted(int(read_log(r["output"])["metadata"]["scenario"]["seed"]) for r in manifest["runs"]) == [5, 6]


def test_cli_sweep_with_an_unreachable_scheduler_is_one_line(tmp_path, cli):
    pytest.importorskip("distributed")
    sweep = _write_sweep(tmp_path, '"physics.friction" = [0.8]\n', seeds="[5]")
    result = cli("simulate", "--sweep", sweep, "--out", tmp_path / "o", "--scheduler", "nosuch://127.0.0.1:9")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1].startswith("omnifuse: error: cannot reach the Dask scheduler")


def test_a_worker_that_dies_is_recorded_and_the_other_runs_complete(tmp_path, monkeypatch):
    """Issue 13: ``os._exit`` in one run broke the process pool, lost the sweep and wrote no manifest."""
    import multiprocessing
    import os

    from omnifuse.sim import sweep as sweep_module

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the dying run is injected into forked workers")
    sweep = _write_sweep(tmp_path, '"sensors.imu.gyro_noise_radps" = [0.001, 0.002, 0.003]\n', seeds="[1, 2]")
    out = tmp_path / "out"
    runs = load_sweep(sweep, out)
    doomed = runs[2].name
    real = sweep_module.run_one

    def dies_once_for_the_doomed(spec):
        if spec.name == doomed:
            os._exit(7)  # what a segfault in native code or the OOM killer looks like to the pool
        return real(spec)

    monkeypatch.setattr(sweep_module, "run_one", dies_once_for_the_doomed)
    manifest = run_sweep(runs, out, workers=2, report=None)
    assert manifest["counts"] == {"ok": 5, "skipped": 0, "failed": 1}
    by_name = {r["name"]: r for r in manifest["runs"]}
    assert by_name[doomed]["status"] == "failed" and "worker process" in by_name[doomed]["error"]
    assert [r["name"] for r in manifest["runs"]] == [r.name for r in runs]
    for spec in runs:
        assert Path(spec.output).exists() == (spec.name != doomed)
    assert json.loads((out / MANIFEST).read_text())["counts"] == manifest["counts"]
    assert not list(out.glob("*.part"))


def test_a_run_completed_just_before_the_pool_broke_is_ok_not_skipped(tmp_path, monkeypatch):
    """A worker that finishes its run and then dies takes the result with the pool; the run is done again and
    finds its output complete: this sweep made it, so it is "ok" (with a note), not "skipped" (CI saw the race)."""
    import multiprocessing
    import os

    from omnifuse.parallel import LOST_WITH_POOL
    from omnifuse.sim import sweep as sweep_module

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the dying run is injected into forked workers")
    sweep = _write_sweep(tmp_path, '"sensors.imu.gyro_noise_radps" = [0.001, 0.002]\n', seeds="[1]")
    out = tmp_path / "out"
    runs = load_sweep(sweep, out)
    marked = runs[0].name
    marker = tmp_path / "died-once"
    real = sweep_module.run_one

    def completes_then_dies_once(spec):
        result = real(spec)
        if spec.name == marked and not marker.exists():
            marker.touch()
            os._exit(7)  # after the output was renamed complete: the result is lost with the pool
        return result

    monkeypatch.setattr(sweep_module, "run_one", completes_then_dies_once)
    manifest = run_sweep(runs, out, workers=2, report=None)
    assert marker.exists() and manifest["counts"] == {"ok": 2, "skipped": 0, "failed": 0}
    by_name = {r["name"]: r for r in manifest["runs"]}
    assert by_name[marked]["note"] == LOST_WITH_POOL and "note" not in by_name[runs[1].name]
    again = run_sweep(runs, out, workers=2, report=None)  # complete before this sweep: skipped, as always
    assert again["counts"] == {"ok": 0, "skipped": 2, "failed": 0}
