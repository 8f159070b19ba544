"""Replay many logs at once: each into its own output, in parallel, with one table of per-log metrics.

::

    omnifuse replay LOG... --out-dir DIR [--workers N | --scheduler ADDRESS] [--json]

Each ``LOG.mcap`` is replayed (:func:`omnifuse.replay.replay_log`) into ``DIR/<stem>-est.mcap``, first written
as ``<stem>-est.mcap.part`` and renamed when complete, so a re-run skips the logs whose output is complete
(their row comes from the previous ``summary.json``). ``DIR/summary.json`` (every log's replay summary or its
error) and ``DIR/summary.csv`` (one row of metrics per log) are written beside the outputs. A failed log (missing,
corrupt, or its worker process died) is reported and the others go on. The jobs run on local processes or on a
Dask cluster (:mod:`omnifuse.parallel`, the sweeps' convention).
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.parallel import completed_here, run_jobs

SUMMARY_JSON = "summary.json"
SUMMARY_CSV = "summary.csv"
OUTPUT_SUFFIX = "-est.mcap"
COLUMNS = ("log", "status", "estimates", "duration_s", "ate_rmse_m", "final_error_percent", "yaw_rmse_deg",
           "drift_percent_per_m", "wall_s", "output", "error")


@dataclass(frozen=True, slots=True)
class ReplayJob:
    """One log to replay (plain data: it travels to worker processes and Dask workers)."""

    input: str
    output: str
    vehicle: str | None = None
    config: str | None = None
    topics: tuple[str, ...] = ()
    smooth: bool = False
    with_input: bool = False


def output_path(log: str | Path, out_dir: str | Path) -> Path:
    """Where the estimate of ``log`` goes: ``DIR/<stem>-est.mcap``."""
    return Path(out_dir) / (Path(log).stem + OUTPUT_SUFFIX)


def plan_jobs(logs: Sequence[str | Path], out_dir: str | Path, **options: Any) -> list[ReplayJob]:
    """One job per log (absolute paths: Dask workers may run elsewhere); two logs of one name are an error."""
    out_dir = Path(out_dir).resolve()
    jobs: list[ReplayJob] = []
    seen: dict[Path, str] = {}
    inputs = {Path(log).resolve() for log in logs}
    for log in logs:
        output = output_path(log, out_dir)
        if output in inputs:
            raise OmnifuseError(f"{output} is one of the logs given and the output of {log}: replay into another "
                                "--out-dir")
        if output in seen:
            raise OmnifuseError(f"{log} and {seen[output]} would both write {output}: rename one of them")
        seen[output] = str(log)
        jobs.append(ReplayJob(input=str(Path(log).resolve()), output=str(output), **options))
    return jobs


def replay_one(job: ReplayJob) -> dict[str, Any]:
    """Replay one log unless its output is complete; never raises (a failure is a result with the error)."""
    from omnifuse.replay import replay_log

    output = Path(job.output)
    result: dict[str, Any] = {"input": job.input, "output": job.output}
    if output.exists():
        return {**result, "status": "skipped"}
    partial = output.with_name(output.name + ".part")
    warnings: list[str] = []
    start = time.perf_counter()
    try:
        replayed = replay_log(job.input, vehicle=job.vehicle, config=job.config, topics=job.topics,
                              smooth=job.smooth, output=partial, with_input=job.with_input, warn=warnings.append,
                              force=True)  # a .part left by an interrupted run is ours to replace
        os.replace(partial, output)
        summary = {**replayed.summary, "output": str(output)}
        return {**result, "status": "ok", "summary": summary, "warnings": warnings,
                "wall_s": time.perf_counter() - start}
    except Exception as exc:  # a failed log is reported, the others go on
        partial.unlink(missing_ok=True)
        detail = str(exc) if isinstance(exc, OmnifuseError) else f"{type(exc).__name__}: {exc}"
        if os.environ.get("OMNIFUSE_DEBUG"):
            detail += "\n" + traceback.format_exc()
        return {**result, "status": "failed", "error": detail, "warnings": warnings,
                "wall_s": time.perf_counter() - start}


def _failed(job: ReplayJob, detail: str) -> dict[str, Any]:
    return {"input": job.input, "output": job.output, "status": "failed", "error": detail}


Report = Callable[[int, int, dict[str, Any]], None]


def stderr_report(done: int, total: int, result: dict[str, Any]) -> None:
    """One progress line per finished log on stderr."""
    extra = result.get("error", "") if result["status"] == "failed" else ""
    wall = f" {result['wall_s']:.1f} s" if "wall_s" in result else ""
    print(f"replay: [{done}/{total}] {Path(result['input']).name} {result['status']}{wall} {extra}".rstrip(),
          file=sys.stderr, flush=True)


def replay_many(jobs: Sequence[ReplayJob], out_dir: str | Path, *, workers: int | None = None,
                scheduler: str | None = None, report: Report | None = stderr_report,
                job: Callable[[ReplayJob], dict[str, Any]] = replay_one) -> dict[str, Any]:
    """Replay every job (local processes, or the Dask cluster at ``scheduler``); write and return the summary.

    The summary: ``logs`` (per log, in the given order: ``input``, ``output``, ``status`` ok/skipped/failed,
    ``summary`` (the replay's JSON object) or ``error``, ``warnings``, ``wall_s``), ``counts``, ``total``,
    ``out_dir``, ``executor``, ``wall_s``. ``job`` replaces the per-log function (tests make one die).
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OmnifuseError(f"{out_dir}: cannot create output directory: {exc.strerror or exc}") from None
    previous = _previous_summaries(out_dir)
    results: list[dict[str, Any]] = []

    existed = {j.input for j in jobs if Path(j.output).exists()}  # "skipped" means complete before the batch

    def collect(result: dict[str, Any]) -> None:
        result = completed_here(result, result["input"] in existed)
        if result["status"] == "skipped" and result["input"] in previous:
            result = {**previous[result["input"]], "status": "skipped"}
        results.append(result)
        if report is not None:
            report(len(results), len(jobs), result)

    start = time.perf_counter()
    if not scheduler:
        warm_up_before_fork(jobs)
    executor = run_jobs(job, jobs, collect, _failed, workers=workers, scheduler=scheduler)
    order = {j.input: i for i, j in enumerate(jobs)}
    results.sort(key=lambda r: order[r["input"]])
    counts = {s: sum(r["status"] == s for r in results) for s in ("ok", "skipped", "failed")}
    summary = {"logs": results, "counts": counts, "total": len(jobs), "out_dir": str(out_dir),
               "executor": executor, "wall_s": time.perf_counter() - start}
    _write_atomically(out_dir / SUMMARY_JSON, json.dumps(summary, indent=2, default=str) + "\n")
    _write_atomically(out_dir / SUMMARY_CSV, table_csv(results))
    return summary


def warm_up_before_fork(jobs: Sequence[ReplayJob]) -> None:
    """Import the replay's modules and load the estimator's kernels here, once: the local worker processes are
    forked from this one and inherit them, instead of each paying about a second of start-up."""
    from omnifuse import metrics, replay  # noqa: F401  (imported for the forked workers)
    from omnifuse.config import load_config
    from omnifuse.io import mcap_writer  # noqa: F401
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.live.warmup import warm_up

    for job in jobs[:1]:
        try:
            with read_log(job.input) as log:
                vehicle = log.vehicle(job.vehicle)
            warm_up(vehicle, load_config(job.config))
        except Exception:
            pass


def _previous_summaries(out_dir: Path) -> dict[str, dict[str, Any]]:
    """The rows of an earlier run's summary.json (for logs skipped now), by input; none if unreadable."""
    try:
        doc = json.loads((out_dir / SUMMARY_JSON).read_text(encoding="utf-8"))
        return {r["input"]: r for r in doc["logs"] if r.get("status") in ("ok", "skipped") and "summary" in r}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def table_rows(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per log: the :data:`COLUMNS` (metrics empty where the log has no ground truth)."""
    rows = []
    for r in results:
        s = r.get("summary") or {}
        m = s.get("metrics") or {}
        rows.append({"log": r["input"], "status": r["status"], "estimates": s.get("estimates"),
                     "duration_s": s.get("duration_s"), "ate_rmse_m": m.get("ate_rmse_m"),
                     "final_error_percent": m.get("final_error_percent"), "yaw_rmse_deg": m.get("yaw_rmse_deg"),
                     "drift_percent_per_m": m.get("drift_percent_per_m"), "wall_s": r.get("wall_s"),
                     "output": r["output"] if r["status"] != "failed" else None, "error": r.get("error")})
    return rows


def table_csv(results: Sequence[dict[str, Any]]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in table_rows(results):
        writer.writerow({k: "" if v is None else v for k, v in row.items()})
    return out.getvalue()


def table_text(summary: dict[str, Any]) -> str:
    """The table for a person: one line per log, then the counts and the failures."""

    def num(value: Any, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    rows = table_rows(summary["logs"])
    width = max([len("log")] + [len(Path(r["log"]).name) for r in rows])
    lines = [f"{'log':<{width}} {'status':>7} {'estimates':>9} {'log s':>7} {'ATE m':>7} {'final %':>7} "
             f"{'yaw deg':>7} {'drift %/m':>9} {'wall s':>6}"]
    for r in rows:
        lines.append(f"{Path(r['log']).name:<{width}} {r['status']:>7} {num(r['estimates'], 'd'):>9} "
                     f"{num(r['duration_s'], '.1f'):>7} {num(r['ate_rmse_m'], '.3f'):>7} "
                     f"{num(r['final_error_percent'], '.2f'):>7} {num(r['yaw_rmse_deg'], '.2f'):>7} "
                     f"{num(r['drift_percent_per_m'], '.2f'):>9} {num(r['wall_s'], '.1f'):>6}")
    c = summary["counts"]
    lines.append(f"{c['ok']} replayed, {c['skipped']} already complete, {c['failed']} failed "
                 f"({summary['wall_s']:.1f} s, {summary['executor']}); "
                 f"{Path(summary['out_dir']) / SUMMARY_JSON}, {SUMMARY_CSV}")
    lines += [f"  failed: {r['error'] if r['log'] in (r['error'] or '') else r['log'] + ': ' + str(r['error'])}"
              for r in rows if r["status"] == "failed"]
    return "\n".join(lines)
