"""``omnifuse tune LOG... -o tuned.toml``: fit the ``[filter]`` noise settings to logs (an Optuna study)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from omnifuse.cli.output import add_json_flag, emit


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "tune", help="fit the estimator's noise settings to logs (ground truth, or innovation consistency)",
        description="Search the [filter] noise settings that score best on the logs (Optuna TPE, seeded; the study "
        "lives in a database, SQLite next to -o by default, so rerunning the same command resumes it) and write "
        "them as a config that replay/live --config take. Objectives: ate, ate+yaw (need /ground_truth/odom) or "
        "nis (no reference: innovation consistency per sensor). --holdout K scores the last K logs, not used to "
        "fit, beside the start config. See docs/tune.md.",
    )
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap", help="the logs to fit to (and the held-out ones last)")
    parser.add_argument("-o", "--output", required=True, metavar="TUNED.toml", help="the tuned config to write")
    parser.add_argument("--vehicle", metavar="V.toml",
                        help="vehicle description (default: each log's vehicle.toml attachment)")
    parser.add_argument("--config", metavar="START.toml", help="the start config (default: built-in defaults)")
    parser.add_argument("--topic", action="append", default=[], metavar="ROLE=TOPIC",
                        help="remap a topic, e.g. --topic imu=/imu/data; repeatable")
    parser.add_argument("--params", metavar="KEY,...",
                        help="[filter] keys to tune, each KEY or KEY=LOW:HIGH (default: the noise sigmas and "
                        "densities that act on these logs)")
    parser.add_argument("--objective", choices=("ate", "ate+yaw", "nis"), default=None,
                        help="what to minimise (default: ate where every log has ground truth, else nis)")
    parser.add_argument("--trials", type=int, default=40, metavar="N", help="trials in the study in all (default 40)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=1, metavar="N",
                       help="trials in parallel on local processes (default 1: in this process, reproducible)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="run trials on the Dask cluster at ADDRESS")
    parser.add_argument("--storage", metavar="URL", help="Optuna storage URL (default: sqlite:///TUNED.optuna.db)")
    parser.add_argument("--study-name", default="tune", metavar="NAME", help="study name in the storage")
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed (default 0)")
    parser.add_argument("--holdout", type=int, default=0, metavar="K",
                        help="keep the last K logs out of the fit and report the objective on them")
    parser.add_argument("--plot", metavar="OUT.png", help="objective per trial, best so far, importances")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_json_flag(parser)
    parser.set_defaults(run=run_tune)


def _check_args(args: argparse.Namespace) -> None:
    from omnifuse.errors import OmnifuseError

    if args.trials < 1:
        raise OmnifuseError("--trials must be at least 1")
    if args.workers < 1:
        raise OmnifuseError("--workers must be at least 1")
    if not 0 <= args.holdout < len(args.logs):
        raise OmnifuseError(f"--holdout {args.holdout}: must leave at least one of the {len(args.logs)} logs to fit")
    for path in args.logs:
        if Path(path).is_dir():
            raise OmnifuseError(f"{path}: is a directory; tune takes MCAP files (LOG.mcap ...)")
        if not Path(path).is_file():
            raise OmnifuseError(f"{path}: no such log")
    if not Path(args.output).resolve().parent.is_dir():
        raise OmnifuseError(f"{args.output}: its directory does not exist")
    if Path(args.output).resolve() in {Path(p).resolve() for p in args.logs}:
        raise OmnifuseError(f"{args.output}: the output would overwrite a log")
    if args.plot is not None:  # checked before the study runs, not after it
        from omnifuse.io.outputs import check_output
        from omnifuse.plots import check_plot_format

        check_plot_format(args.plot)
        check_output(args.plot, option="--plot", inputs=[*args.logs, args.output], force=args.force)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: the study is left consistent and resumable."""


def _param_specs(params: str | None, start: Any, logs: list[Any]) -> list[Any]:
    """--params, else the noise keys that act on these logs (see omnifuse.tune.space)."""
    from omnifuse.tune.space import default_keys, parse_params, spec_for

    if params:
        return parse_params(params, start)
    covariance_roles = set.intersection(*(set(log.covariance_roles) for log in logs))
    keys = default_keys(any(log.vehicle.tracks for log in logs), any(log.vehicle.is_twist_source for log in logs),
                        covariance_roles, start.use_message_covariance)
    return [spec_for(key, start) for key in keys]


def run_tune(args: argparse.Namespace) -> int:
    from omnifuse import __version__
    from omnifuse.config import load_config
    from omnifuse.errors import OmnifuseError
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.tune import report
    from omnifuse.tune.logs import LogSource, load_logs
    from omnifuse.tune.objectives import NEEDS_REFERENCE
    from omnifuse.tune.space import round_value
    from omnifuse.tune.study import (
        EvalTask,
        Progress,
        best_trial,
        default_storage,
        enqueue_start,
        evaluate,
        finished_trials,
        import_optuna,
        interrupt_handlers,
        make_executor,
        open_study,
        run_study,
    )

    _check_args(args)
    import_optuna()
    report.check_output(args.output)
    base = load_config(args.config)
    base = replace(base, topics=apply_topic_overrides(base.topics, args.topic))
    source = LogSource(tuple(str(p) for p in args.logs), base.topics, args.vehicle)
    logs = load_logs(source)  # decoded once here; forked workers inherit them
    n_fit = len(logs) - args.holdout
    fit, held = tuple(range(n_fit)), tuple(range(n_fit, len(logs)))
    objective = args.objective or ("ate" if all(log.truth is not None for log in logs) else "nis")
    if objective in NEEDS_REFERENCE:
        missing = [log.path for log in logs if log.truth is None]
        if missing:
            raise OmnifuseError(f"--objective {objective} needs ground truth (/ground_truth/odom or --topic "
                                f"ground_truth=...); none in {', '.join(missing)}; use --objective nis")
    specs = _param_specs(args.params, base.filter, logs)
    storage = args.storage or default_storage(args.output)
    setup = {"logs": [str(Path(p).resolve()) for p in args.logs[:n_fit]], "objective": objective,
             "params": [s.describe() for s in specs], "topics": asdict(base.topics), "vehicle": args.vehicle,
             "start_filter": asdict(base.filter)}
    executor = make_executor(args.workers, args.scheduler)  # first: an unreachable cluster leaves no database
    try:
        study = open_study(storage, args.study_name, setup, args.seed)
        enqueue_start(study, specs, base.filter)
    except BaseException:
        executor.close()
        raise
    already = len(finished_trials(study))
    if not args.quiet:
        print(f"tune: study {args.study_name!r} in {storage}: {already} trials done, running up to {args.trials} on "
              f"{executor.label}; {len(specs)} keys: {', '.join(s.key for s in specs)}", file=sys.stderr, flush=True)
    task = EvalTask(source, base, objective)
    previous = {signum: signal.signal(signum, handler) for signum, handler in interrupt_handlers(_Terminated).items()}
    start = time.perf_counter()
    try:
        ran = run_study(study, task, specs, fit, args.trials, executor, Progress(args.trials, already,
                                                                                not args.quiet))
    except KeyboardInterrupt:
        print(f"tune: interrupted with {len(finished_trials(study))} trials in {storage}; run the same command "
              f"again to continue the study", file=sys.stderr, flush=True)
        raise
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    wall = time.perf_counter() - start

    best = best_trial(study)
    tuned = {k: round_value(v) for k, v in best.params.items()}
    start_values = {s.key: getattr(base.filter, s.key) for s in specs}
    # before/after on the same logs, in this process: the start config and the rounded values that are written
    fit_cmp = report.compare(evaluate(task, {}, fit), evaluate(task, tuned, fit))
    held_cmp = report.compare(evaluate(task, {}, held), evaluate(task, tuned, held)) if held else None
    trials = finished_trials(study)
    failed = sum(t.state.name == "FAIL" for t in trials)
    provenance = [
        f"omnifuse {__version__}; objective {objective}; {len(trials)} trials ({failed} failed), best #{best.number}; "
        f"seed {args.seed}; study {args.study_name!r} in {storage}",
        "fitted to: " + ", ".join(Path(p).name for p in args.logs[:n_fit]),
        f"start config: {args.config or 'built-in defaults'}; vehicle: {args.vehicle or 'each log attachment'}",
        f"fit logs: {objective} {fit_cmp['before']['value']:.6g} (start) -> {fit_cmp['after']['value']:.6g} (tuned)",
    ]
    if held_cmp:
        provenance.append("held out: " + ", ".join(Path(p).name for p in args.logs[n_fit:]) +
                          f": {objective} {held_cmp['before']['value']:.6g} (start) -> "
                          f"{held_cmp['after']['value']:.6g} (tuned)" + (" OVERFITS" if held_cmp["worse"] else ""))
    text = report.tuned_toml(base.topics, base.filter, tuned, provenance)
    report.write_text_atomic(args.output, text)
    written = load_config(args.output)  # what replay will read must be what was scored
    if asdict(written.filter) != asdict(replace(base.filter, **tuned)):
        raise OmnifuseError(f"{args.output}: the written config does not read back as the tuned one")

    from omnifuse.tune.plot import importances

    imp = importances(study, args.seed)
    result: dict[str, Any] = {
        "output": args.output, "objective": objective, "params": tuned, "start_values": start_values,
        "best_trial": best.number, "best_value": best.value, "seed": args.seed, "version": __version__,
        "space": [s.describe() for s in specs],
        "study": {"name": args.study_name, "storage": storage, "finished": len(trials), "failed": failed,
                  "ran_now": ran, "executor": executor.label, "wall_s": wall},
        "fit": fit_cmp, "holdout": held_cmp, "overfits": held_cmp["worse"] if held_cmp else None,
        "importances": imp, "plot": None,
    }
    if args.plot:
        from omnifuse.io.outputs import OutputFile
        from omnifuse.tune.plot import plot_study

        with OutputFile(args.plot, option="--plot", inputs=[*args.logs, args.output], force=args.force,
                        suffix=Path(args.plot).suffix) as out:  # matplotlib takes the format from the name
            plot_study(study, imp, out.path, f"omnifuse tune: {objective} on {n_fit} log(s)",
                       fit_cmp["before"]["value"])
        result["plot"] = args.plot
    emit(result, args.json, report.summary_text(result))
    return 0
