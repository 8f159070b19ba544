"""``omnifuse replay IN.mcap [-o OUT.mcap]``: run the estimator over a recorded log; metrics where it has truth."""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from omnifuse.cli.cmd_evaluate import add_align_option
from omnifuse.cli.output import add_json_flag, emit


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay", help="estimate the trajectory of a recorded MCAP log",
        description="Read a log's /joint_states (or /wheel/odom) and /imu, run the estimator, and print the final "
        "pose; with -o write /omnifuse/odom (both covariances) and /tf (odom -> base_link) to a new MCAP that "
        "ROS 2 and Foxglove open. Where the log holds /ground_truth/odom (or --truth TOPIC, or one GPS "
        "NavSatFix topic), prints the accuracy metrics. A damaged log is read as far as it goes, with a warning "
        "that counts what was lost.",
    )
    parser.add_argument("input", metavar="IN.mcap", help="the recorded log")
    parser.add_argument("-o", "--output", metavar="OUT.mcap", help="write the estimate to this MCAP file")
    add_log_options(parser)
    parser.add_argument("--rrd", metavar="OUT.rrd", help="also write a Rerun recording (needs the viz extra)")
    parser.add_argument("--connect", metavar="URL",
                        help="stream the replay to a Rerun viewer (rerun+http://HOST:PORT/proxy; needs the viz extra)")
    parser.add_argument("--with-input", action="store_true",
                        help="copy the input channels into the output too (one file shows both in Foxglove)")
    parser.add_argument("--smooth", action="store_true", help="offline RTS smoothing of the whole trajectory")
    parser.add_argument("--truth", metavar="TOPIC", help="reference for the metrics: nav_msgs/Odometry or "
                        "sensor_msgs/NavSatFix (GPS) topic (the same as --topic ground_truth=TOPIC)")
    add_align_option(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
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

    def __init__(self, first_ns: int | None, last_ns: int | None, enabled: bool = True) -> None:
        self.first_ns, self.last_ns = first_ns, last_ns
        self.enabled = enabled
        self.start = time.perf_counter()
        self.next_report = self.start + 1.0
        self.tty = sys.stderr.isatty()
        self.printed = False

    def __call__(self, messages: int, stamp_ns: int) -> None:
        now = time.perf_counter()
        if not self.enabled or now < self.next_report:
            return
        self.next_report = now + 1.0
        rate = messages / (now - self.start)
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


def open_log_for_estimation(args: argparse.Namespace):
    """Config with the --topic remaps, the opened log (inputs checked) and the vehicle: shared with live tools."""
    from omnifuse.config import load_config
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.messages import ROLE_JOINT_STATES, ROLE_WHEEL_ODOM

    config = load_config(args.config)
    config = replace(config, topics=apply_topic_overrides(config.topics, args.topic))
    if getattr(args, "truth", None):
        config = replace(config, topics=apply_topic_overrides(config.topics, [f"ground_truth={args.truth}"]))
    log = read_log(args.input, config.topics)
    gps = gps_reference_topic(log) if hasattr(args, "truth") and not args.truth else None
    if gps is not None:  # no Odometry truth but one GPS track: evaluate against it, and say so
        log.close()
        print(f"omnifuse: no {config.topics.ground_truth} in the log; using the GPS fixes on {gps} as the reference",
              file=sys.stderr)
        config = replace(config, topics=replace(config.topics, ground_truth=gps))
        log = read_log(args.input, config.topics)
    vehicle = log.vehicle(args.vehicle)
    log.require(ROLE_WHEEL_ODOM if vehicle.is_twist_source else ROLE_JOINT_STATES)
    return config, log, vehicle


def gps_reference_topic(log: Any) -> str | None:
    """The one NavSatFix topic of a log that has no ground truth (None when it has truth, or 0 or 2+ GPS)."""
    from omnifuse.io.ros2_types import NAV_SAT_FIX
    from omnifuse.messages import ROLE_GROUND_TRUTH

    if ROLE_GROUND_TRUTH in log.roles_present:
        return None
    fixes = [c.topic for c in log.channels() if c.type == NAV_SAT_FIX and c.role is None]
    return fixes[0] if len(fixes) == 1 else None


def rerun_sink(vehicle: Any, rrd_path: str | None, connect_url: str | None) -> Any:
    """The Rerun sink writing ``rrd_path`` and/or streaming to ``connect_url`` (a clear error without viz)."""
    from omnifuse.errors import OmnifuseError

    try:
        from omnifuse.viz.rerun_sink import RerunSink
    except ImportError as exc:
        raise OmnifuseError(f"--rrd/--connect need Rerun (pip install 'omnifuse[viz]'): {exc}") from None
    return RerunSink(vehicle, rrd_path=rrd_path, connect_url=connect_url, recording_name="replay")


def make_pipeline(pipeline_class: Any, vehicle: Any, config: Any, smooth: bool) -> Any:
    """The pipeline; with ``smooth`` one that records what the RTS smoother needs (a clear error if it cannot)."""
    from omnifuse.errors import OmnifuseError

    if not smooth:
        return pipeline_class(vehicle, config)
    if not callable(getattr(pipeline_class, "smoothed", None)):
        raise OmnifuseError("--smooth: this build's estimator has no RTS smoother (Pipeline.smoothed)")
    return pipeline_class(vehicle, config, record=True)


def output_sinks(args: argparse.Namespace, config: Any, log: Any, vehicle: Any) -> tuple[Any, list[Any]]:
    """The -o writer (or None) and its sink, the Rerun sink for --rrd / --connect.

    The Rerun sink comes first: with no viewer listening, replay stops with one line before opening any file."""
    from omnifuse import __version__
    from omnifuse.config import config_to_toml
    from omnifuse.errors import OmnifuseError
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.io.sinks import McapSink
    from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_TF_STATIC, ROLE_WHEEL_ODOM

    sinks: list[Any] = []
    if args.rrd or args.connect:
        sinks.append(rerun_sink(vehicle, args.rrd, args.connect))
    writer = None
    if args.output:
        if Path(args.output).resolve() == Path(log.path).resolve():
            raise OmnifuseError(f"{args.output}: the output would overwrite the input log")
        topics = config.topics
        copy = {ROLE_GROUND_TRUTH: topics.ground_truth} if ROLE_GROUND_TRUTH in log.roles_present else {}
        if args.with_input:
            copy.update({r: getattr(topics, r) for r in (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM,
                                                         ROLE_TF_STATIC) if r in log.roles_present})
        metadata = {"omnifuse": {"version": __version__, "command": "replay" + (" --smooth" if args.smooth else ""),
                                 "input": str(args.input), "vehicle": vehicle.name, "config": config_to_toml(config)}}
        writer = LogWriter(args.output, vehicle=vehicle, metadata=metadata)
        # With --smooth the filter's estimates go to <estimate>_filtered and the smoothed ones to the estimate topic.
        sinks.append(McapSink(writer, topics.estimate + ("_filtered" if args.smooth else ""),
                              None if args.smooth else topics.tf, copy, close_writer=False))
    return writer, sinks


def run_replay(args: argparse.Namespace) -> int:
    from omnifuse.errors import OmnifuseError
    from omnifuse.estimator import Pipeline
    from omnifuse.io.sinks import McapSink, TrajectorySink
    from omnifuse.messages import ROLE_GROUND_TRUTH
    from omnifuse.runner import run

    config, log, vehicle = open_log_for_estimation(args)
    early = log.loss.warning(log.path)
    if early:
        print(f"omnifuse: warning: {early}", file=sys.stderr)
    pipeline = make_pipeline(Pipeline, vehicle, config, smooth=args.smooth)
    # Trajectories are kept only for the metrics (32 bytes a pose); without truth memory stays flat.
    trajectory = TrajectorySink() if ROLE_GROUND_TRUTH in log.roles_present else None
    writer, sinks = output_sinks(args, config, log, vehicle)
    if trajectory is not None:
        sinks.insert(0, trajectory)

    stats = log.index.statistics
    progress = ReplayProgress(stats.message_start_time if stats else None, stats.message_end_time if stats else None,
                              enabled=not args.quiet)
    smoothed = None
    try:
        summary = run(log.messages(), pipeline, sinks, progress)
        if args.smooth:
            smoothed = TrajectorySink()
            smoothed_sinks: list[Any] = [smoothed]
            if writer is not None:
                smoothed_sinks.append(McapSink(writer, config.topics.estimate, config.topics.tf, close_writer=False))
            for estimate in pipeline.smoothed():
                for sink in smoothed_sinks:
                    sink.on_estimate(estimate)
            summary["final_pose"] = smoothed.estimate.final_pose()
    finally:
        progress.done()
        if writer is not None:
            writer.close()
        log.close()

    loss_line = log.loss.warning(log.path)
    if loss_line and loss_line != early:
        print(f"omnifuse: warning: {loss_line}", file=sys.stderr)
    if summary["estimates"] == 0:
        raise OmnifuseError(
            f"{args.input}: no estimate produced from {summary['inputs'] or 'no input messages'}; check that the "
            f"joint names in {config.topics.joint_states} match the vehicle's tracks "
            f"({', '.join(vehicle.track_names)})")
    result, text = replay_report(args, vehicle, log, summary, trajectory, smoothed)
    emit(result, args.json, text)
    return 0


def replay_report(args: argparse.Namespace, vehicle: Any, log: Any, summary: dict[str, Any], trajectory: Any,
                  smoothed: Any) -> tuple[dict[str, Any], str]:
    """The --json object and the text of a replay."""
    from omnifuse.cli.cmd_evaluate import metrics_text
    from omnifuse.errors import OmnifuseError
    from omnifuse.truth import evaluate_against

    span = ((summary["last_stamp_ns"] or 0) - (summary["first_stamp_ns"] or 0)) * 1e-9
    result: dict[str, Any] = {
        "input": str(args.input), "output": args.output, "rrd": args.rrd, "vehicle": vehicle.name,
        "vehicle_from": args.vehicle or "log attachment vehicle.toml",
        "messages": summary["inputs"], "estimates": summary["estimates"], "duration_s": span,
        "wall_time_s": summary["wall_time_s"],
        "real_time_factor": span / summary["wall_time_s"] if summary["wall_time_s"] > 0 else None,
        "final_pose": summary["final_pose"],
        "skipped_topics": log.skipped, "loss": log.loss.to_dict(), "pipeline": summary["pipeline"],
    }
    text = [f"replayed {args.input}: {sum(summary['inputs'].values())} messages, {span:.1f} s of log in "
            f"{summary['wall_time_s']:.2f} s ({result['real_time_factor'] or 0:.0f}x real time), "
            f"vehicle {vehicle.name}"]
    pose = summary["final_pose"]
    text.append(f"final pose: x = {pose['x']:.3f} m, y = {pose['y']:.3f} m, yaw = {math.degrees(pose['yaw']):.2f} deg")
    if trajectory is not None and len(trajectory.truth) >= 2:
        best = smoothed if smoothed is not None else trajectory
        align = getattr(args, "align", None)
        try:
            reference = trajectory.truth.reference()
            result["metrics"] = evaluate_against(best.estimate.trajectory(), reference, align)
            result["reference"] = reference.to_dict()
            text.append(("smoothed: " if smoothed is not None else "") + metrics_text(result["metrics"]))
            if smoothed is not None:
                result["metrics_filtered"] = evaluate_against(trajectory.estimate.trajectory(), reference, align)
                text.append("filtered: " + metrics_text(result["metrics_filtered"]))
        except OmnifuseError as exc:  # the replay itself worked: say why there are no metrics
            print(f"omnifuse: warning: no metrics: {exc}", file=sys.stderr)
    if log.skipped:
        text.append("skipped topics: " + ", ".join(f"{t} ({ty})" for t, ty in log.skipped.items()))
    for written in (args.output, args.rrd):
        if written:
            text.append(f"wrote {written}")
    return result, "\n".join(text)
