"""Dataset generation at scale: scenarios x seeds x parameter ranges, run in parallel.

A sweep file (TOML; paths relative to it, unknown keys are errors)::

    scenarios = ["../scenarios/square.toml", "../scenarios/circle.toml"]
    seeds = [1, 2, 3]
    duration_s = 20.0                          # optional: shorten every scenario (quick sweeps)
    [parameters]                               # dotted scenario keys, each a list of values (Cartesian product)
    "physics.friction" = [0.6, 1.0]
    "physics.body_mass_kg" = [66.0, 86.0]
    "vehicle.roller_delta_deg" = [[45, 135, 45, 135], [30, 150, 30, 150]]   # one value per track
    "sensors.imu.gyro_noise_radps" = [0.001, 0.005]

Every run writes ``DIR/<name>.mcap`` (first as ``<name>.mcap.part``, renamed when complete), so re-running a
sweep skips complete outputs; ``DIR/manifest.json`` lists every run with its scenario, seed, parameters,
status (``ok``, ``skipped``, ``failed`` with the error) and summary. A failed run does not stop the others.
Runs go to local processes (``concurrent.futures``) or, given a scheduler address, to a Dask cluster.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.parallel import completed_here, run_jobs
from omnifuse.tomlfile import check_unknown, read_toml_file

MANIFEST = "manifest.json"
_KEYS = ("scenarios", "seeds", "duration_s", "parameters")


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of a sweep (plain data: it travels to worker processes and Dask workers)."""

    name: str
    scenario: str
    seed: int
    overrides: tuple[tuple[str, Any], ...]
    output: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "scenario": self.scenario, "seed": self.seed,
                "parameters": dict(self.overrides), "output": self.output}


def load_sweep(path: str | Path, out_dir: str | Path) -> list[RunSpec]:
    """Expand a sweep file into its runs (validating every scenario with its overrides up front)."""
    from omnifuse.sim.scenario import load_scenario

    path = Path(path)
    doc = read_toml_file(path, "sweep file")
    check_unknown(doc, _KEYS, str(path), suffix=f" (allowed: {', '.join(_KEYS)})")
    scenarios = doc.get("scenarios")
    if not isinstance(scenarios, list) or not scenarios or not all(isinstance(s, str) for s in scenarios):
        raise OmnifuseError(f"{path}: key 'scenarios' must be a non-empty list of scenario files")
    seeds = doc.get("seeds", [None])
    if not isinstance(seeds, list) or not seeds or not all(s is None or (isinstance(s, int) and
                                                                        not isinstance(s, bool)) for s in seeds):
        raise OmnifuseError(f"{path}: key 'seeds' must be a non-empty list of whole numbers")
    params = doc.get("parameters", {})
    if not isinstance(params, dict) or not all(isinstance(v, list) and v for v in params.values()):
        raise OmnifuseError(f"{path}: [parameters] must map dotted keys to non-empty lists of values")
    if "duration_s" in doc:
        params = {**params, "duration_s": [doc["duration_s"]]}
    keys = sorted(params)
    out_dir = Path(out_dir).resolve()     # absolute: Dask workers may run elsewhere
    runs = []
    for scenario_ref in scenarios:
        scenario_path = (path.parent / scenario_ref).resolve()   # an absolute scenario_ref stays as it is
        for seed in seeds:
            for values in itertools.product(*(params[k] for k in keys)):
                overrides = tuple(zip(keys, values, strict=True))
                try:
                    scenario = load_scenario(scenario_path, seed=seed, overrides=dict(overrides))
                except OmnifuseError as exc:
                    raise OmnifuseError(f"{path}: run {scenario_ref} seed {seed} {dict(overrides)}: {exc}") from None
                digest = hashlib.sha1(json.dumps([scenario_ref, seed, overrides]).encode()).hexdigest()[:8]
                name = f"{scenario_path.stem}__seed{scenario.seed}__{digest}"
                runs.append(RunSpec(name=name, scenario=str(scenario_path), seed=scenario.seed,
                                    overrides=overrides, output=str(out_dir / f"{name}.mcap")))
    return runs


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Run one spec unless its output is complete; never raises (a failure is a result with the error)."""
    output = Path(spec.output)
    result: dict[str, Any] = spec.to_dict()
    if output.exists():
        return {**result, "status": "skipped"}
    partial = output.with_name(output.name + ".part")
    start = time.perf_counter()
    try:
        from omnifuse.sim.output import write_log
        from omnifuse.sim.scenario import load_scenario

        scenario = load_scenario(spec.scenario, seed=spec.seed, overrides=dict(spec.overrides))
        summary = write_log(scenario, partial)
        os.replace(partial, output)
        summary["output"] = str(output)
        return {**result, "status": "ok", "summary": summary, "wall_s": time.perf_counter() - start}
    except Exception as exc:  # a failed run is reported, the sweep goes on
        partial.unlink(missing_ok=True)
        detail = str(exc) if isinstance(exc, OmnifuseError) else f"{type(exc).__name__}: {exc}"
        if os.environ.get("OMNIFUSE_DEBUG"):
            detail += "\n" + traceback.format_exc()
        return {**result, "status": "failed", "error": detail, "wall_s": time.perf_counter() - start}


def _failed(spec: RunSpec, detail: str) -> dict[str, Any]:
    return {**spec.to_dict(), "status": "failed", "error": detail}


Report = Callable[[int, int, dict[str, Any]], None]


def _stderr_report(done: int, total: int, result: dict[str, Any]) -> None:
    extra = result.get("error", "") if result["status"] == "failed" else ""
    wall = f" {result['wall_s']:.1f} s" if "wall_s" in result else ""
    print(f"sweep: [{done}/{total}] {result['name']} {result['status']}{wall} {extra}".rstrip(), file=sys.stderr,
          flush=True)


def _run_one(spec: RunSpec) -> dict[str, Any]:
    """:func:`run_one`, looked up when the worker runs it (a job function must pickle by its module name)."""
    return run_one(spec)


def run_sweep(runs: list[RunSpec], out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, report: Report | None = _stderr_report) -> dict[str, Any]:
    """Run every spec (local processes, or the Dask cluster at ``scheduler``); write and return the manifest."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OmnifuseError(f"{out_dir}: cannot create output directory: {exc.strerror or exc}") from None
    results: list[dict[str, Any]] = []
    existed = {spec.name for spec in runs if Path(spec.output).exists()}  # "skipped" means complete before

    def collect(result: dict[str, Any]) -> None:
        result = completed_here(result, result["name"] in existed)
        results.append(result)
        if report is not None:
            report(len(results), len(runs), result)

    start = time.perf_counter()
    executor = run_jobs(_run_one, runs, collect, _failed, workers=workers, scheduler=scheduler,
                        in_process=workers == 1 or len(runs) <= 1)
    order = {spec.name: i for i, spec in enumerate(runs)}
    results.sort(key=lambda r: order[r["name"]])
    counts = {s: sum(r["status"] == s for r in results) for s in ("ok", "skipped", "failed")}
    manifest = {"runs": results, "counts": counts, "total": len(runs), "wall_s": time.perf_counter() - start,
                "executor": executor}
    tmp = out_dir / (MANIFEST + ".part")
    tmp.write_text(json.dumps(manifest, indent=2, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, out_dir / MANIFEST)
    return manifest
