"""``omnifuse replay IN.mcap [-o OUT.mcap]``: run the estimator over a recorded log; metrics where it has truth.

``omnifuse replay LOG... --out-dir DIR [--workers N | --scheduler ADDRESS]`` replays many logs at once
(:mod:`omnifuse.replay_batch`); both are thin command lines over :func:`omnifuse.replay.replay_log`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from omnifuse.cli.cmd_evaluate import add_align_option
from omnifuse.cli.output import add_json_flag, emit


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay", help="estimate the trajectory of a recorded MCAP log",
        description="Read a log's /joint_states (or /wheel/odom) and /imu, run the estimator, and print the final "
        "pose; with -o write /omnifuse/odom (both covariances) and /tf (odom -> base_link) to a new MCAP that "
        "ROS 2 and Foxglove open. Where the log holds /ground_truth/odom (or --truth TOPIC, or one GPS NavSatFix "
        "topic), prints the accuracy metrics. A damaged log is read as far as it goes, with a warning that counts "
        "what was lost. Given several logs and "
        "--out-dir, replays each into DIR/<stem>-est.mcap in parallel and prints one table of per-log metrics.",
    )
    parser.add_argument("input", metavar="IN.mcap", nargs="+", help="the recorded log (several with --out-dir)")
    parser.add_argument("-o", "--output", metavar="OUT.mcap", help="write the estimate to this MCAP file")
    add_log_options(parser)
    parser.add_argument("--rrd", metavar="OUT.rrd", help="also write a Rerun recording (needs the viz extra)")
    parser.add_argument("--connect", metavar="URL",
                        help="stream the replay to a Rerun viewer (rerun+http://HOST:PORT/proxy; needs the viz extra)")
    parser.add_argument("--with-input", action="store_true",
                        help="copy the input channels into the output too (one file shows both in Foxglove)")
    parser.add_argument("--smooth", action="store_true", help="offline RTS smoothing of the whole trajectory")
    parser.add_argument("--force", action="store_true", help="overwrite existing -o / --rrd files")
    parser.add_argument("--truth", metavar="TOPIC", help="reference for the metrics: nav_msgs/Odometry or "
                        "sensor_msgs/NavSatFix (GPS) topic (the same as --topic ground_truth=TOPIC)")
    add_align_option(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    many = parser.add_argument_group("many logs at once")
    many.add_argument("--out-dir", metavar="DIR", help="replay every log into DIR/<stem>-est.mcap; summary.json "
                      "and summary.csv beside them; logs whose output is complete are skipped")
    many.add_argument("--workers", type=int, help="local worker processes (default: CPU count)")
    many.add_argument("--scheduler", metavar="ADDRESS",
                      help="replay on the Dask distributed cluster at ADDRESS (tcp://host:8786)")
    add_json_flag(parser)
    parser.set_defaults(run=run_replay)


def add_log_options(parser: argparse.ArgumentParser) -> None:
    """--vehicle, --config, --topic: shared by the commands that run the estimator on a log."""
    parser.add_argument("--vehicle", metavar="V.toml",
                        help="vehicle description (default: the log's vehicle.toml attachment)")
    parser.add_argument("--config", metavar="C.toml", help="config: [topics] and [filter] (default: built-in)")
    parser.add_argument("--topic", action="append", default=[], metavar="ROLE=TOPIC",
                        help="remap a topic, e.g. --topic imu=/my/imu (roles: joint_states, imu, wheel_odom, "
                        "ground_truth, estimate, tf, tf_static); repeatable")


class ReplayProgress:
    """Progress on stderr about once a second: share of the log's time span done, and speed."""

    def __init__(self, first_ns: int | None = None, last_ns: int | None = None, enabled: bool = True) -> None:
        self.first_ns, self.last_ns = first_ns, last_ns
        self.enabled = enabled
        self.started = time.perf_counter()
        self.next_report = self.started + 1.0
        self.tty = sys.stderr.isatty()
        self.printed = False

    def start(self, first_ns: int | None, last_ns: int | None) -> None:
        """The log's time span (called by :func:`omnifuse.replay.replay_log` before the first message)."""
        self.first_ns, self.last_ns = first_ns, last_ns
        self.started = time.perf_counter()
        self.next_report = self.started + 1.0

    def __call__(self, messages: int, stamp_ns: int) -> None:
        now = time.perf_counter()
        if not self.enabled or now < self.next_report:
            return
        self.next_report = now + 1.0
        rate = messages / (now - self.started)
        done = ""
        if self.first_ns is not None and self.last_ns and self.last_ns > self.first_ns:
            share = min(1.0, max(0.0, (stamp_ns - self.first_ns) / (self.last_ns - self.first_ns)))
            done = f"{100 * share:5.1f}% "
        sim_s = (stamp_ns - (self.first_ns or stamp_ns)) * 1e-9
        line = f"replay: {done}{messages} messages, {sim_s:.1f} s of log, {rate / 1000:.0f}k msg/s"
        sys.stderr.write(("\r" + line) if self.tty else (line + "\n"))
        sys.stderr.flush()
        self.printed = True

    def done(self) -> None:
        if self.printed and self.tty:
            sys.stderr.write("\n")


def rerun_sink(vehicle: Any, rrd_path: str | None, connect_url: str | None) -> Any:
    """The Rerun sink writing ``rrd_path`` and/or streaming to ``connect_url`` (a clear error without viz)."""
    from omnifuse.errors import OmnifuseError

    try:
        from omnifuse.viz.rerun_sink import RerunSink
    except ImportError as exc:
        raise OmnifuseError(f"--rrd/--connect need Rerun (pip install 'omnifuse[viz]'): {exc}") from None
    return RerunSink(vehicle, rrd_path=rrd_path, connect_url=connect_url, recording_name="replay")


def run_replay(args: argparse.Namespace) -> int:
    from omnifuse.errors import OmnifuseError
    from omnifuse.io.outputs import Outputs

    if args.out_dir is not None:
        return run_replay_many(args)
    if args.workers is not None or args.scheduler:
        raise OmnifuseError("--workers and --scheduler belong to --out-dir DIR (replaying many logs)")
    if len(args.input) > 1:
        raise OmnifuseError(f"{len(args.input)} logs given: replaying several needs --out-dir DIR")
    args.input = args.input[0]
    with Outputs() as outputs:  # renamed into place only when the replay succeeded, removed on any error
        # checked before the log is read: a refused output costs nothing
        inputs = [p for p in (args.input, args.vehicle, args.config) if p]  # none of them may be overwritten
        paths = {name: outputs.add(getattr(args, name), option=option, inputs=inputs, force=args.force)
                 for name, option in (("output", "-o"), ("rrd", "--rrd"))}
        code, report = _replay(args, paths)
    report()  # "wrote OUT" only once it is written
    return code


def _replay(args: argparse.Namespace, paths: dict[str, Any]) -> tuple[int, Any]:
    """The replay into ``paths`` (temporary outputs); returns the exit code and the report to print once the
    outputs are in place."""
    from omnifuse.plausibility import report_problems
    from omnifuse.replay import print_warning, replay_log

    rerun: list[Any] = []

    def rerun_factory(vehicle: Any) -> Any:
        rerun.append(rerun_sink(vehicle, paths["rrd"], args.connect))
        return rerun[-1]

    sinks = [rerun_factory] if paths["rrd"] is not None or args.connect else []
    progress = ReplayProgress(enabled=not args.quiet)
    try:
        result = replay_log(args.input, vehicle=args.vehicle, config=args.config, sinks=sinks, topics=args.topic,
                            smooth=args.smooth, progress=progress, output=paths["output"],
                            with_input=args.with_input, warn=print_warning, truth=args.truth, align=args.align,
                            force=True)  # paths["output"]: the temporary file io.outputs made for the checked -o
    finally:
        progress.done()
    check_rerun_file(rerun, args.rrd)
    summary = with_rrd(result.summary, args.rrd)
    summary["output"] = args.output  # the user's path, not the temporary file written first
    code = report_problems(result.problems)
    return code, lambda: emit(summary, args.json, replay_text(summary, smoothed=args.smooth))


def check_rerun_file(sinks: list[Any], rrd: str | None) -> None:
    """One clear error when the Rerun sink's file writer failed (a full disk): the .rrd is not kept."""
    from omnifuse.errors import OmnifuseError

    for sink in sinks:
        failed = getattr(sink, "file_error", None)
        if failed:
            raise OmnifuseError(f"{rrd}: cannot write the Rerun recording ({failed}; Rerun's message above says "
                                "why)")


def with_rrd(summary: dict[str, Any], rrd: str | None) -> dict[str, Any]:
    """The summary with the ``rrd`` key after ``output`` (the JSON keys' order of docs/contract.md)."""
    out: dict[str, Any] = {}
    for key, value in summary.items():
        out[key] = value
        if key == "output":
            out["rrd"] = rrd
    return out


def replay_text(summary: dict[str, Any], smoothed: bool = False) -> str:
    """The text of a replay for a person (from its --json object)."""
    from omnifuse.cli.cmd_evaluate import metrics_text
    from omnifuse.text import printable

    span = summary["duration_s"]
    text = [f"replayed {summary['input']}: {sum(summary['messages'].values())} messages, {span:.1f} s of log in "
            f"{summary['wall_time_s']:.2f} s ({summary['real_time_factor'] or 0:.0f}x real time), "
            f"vehicle {summary['vehicle']}"]
    pose = summary["final_pose"]
    text.append(f"final pose: x = {pose['x']:.3f} m, y = {pose['y']:.3f} m, yaw = {math.degrees(pose['yaw']):.2f} deg")
    if "metrics" in summary:
        text.append(("smoothed: " if smoothed else "") + metrics_text(summary["metrics"]))
    if "metrics_filtered" in summary:
        text.append("filtered: " + metrics_text(summary["metrics_filtered"]))
    skipped = summary["skipped_topics"]
    if skipped:
        text.append("skipped topics: " + ", ".join(f"{printable(t)} ({printable(ty)})" for t, ty in skipped.items()))
    for written in (summary["output"], summary.get("rrd")):
        if written:
            text.append(f"wrote {written}")
    return "\n".join(text)


def run_replay_many(args: argparse.Namespace) -> int:
    """``replay LOG... --out-dir DIR``: every log into its own output, one table (or one JSON object)."""
    from omnifuse.errors import OmnifuseError
    from omnifuse.replay_batch import plan_jobs, replay_many, stderr_report, table_text

    if args.output or args.rrd or args.connect:
        raise OmnifuseError("-o, --rrd and --connect replay one log; with --out-dir each log's output is "
                            "DIR/<stem>-est.mcap")
    if args.workers is not None and args.workers < 1:
        raise OmnifuseError(f"--workers must be at least 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise OmnifuseError("give either --workers or --scheduler, not both")
    for option in (args.vehicle, args.config):   # shared by every log: a bad one fails once, up front
        if option is not None and not Path(option).is_file():
            raise OmnifuseError(f"{option}: no such file")
    if args.config is not None:
        from omnifuse.config import load_config

        load_config(args.config)
    jobs = plan_jobs(args.input, args.out_dir, vehicle=_absolute(args.vehicle), config=_absolute(args.config),
                     topics=tuple(args.topic), smooth=args.smooth, with_input=args.with_input)
    summary = replay_many(jobs, args.out_dir, workers=args.workers, scheduler=args.scheduler,
                          report=None if args.quiet else stderr_report)
    emit(summary, args.json, table_text(summary))
    return 1 if summary["counts"]["failed"] else 0


def _absolute(path: str | None) -> str | None:
    return None if path is None else str(Path(path).resolve())
