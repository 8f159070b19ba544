"""``omnifuse view``: draw any log in Rerun (its inputs, truth and estimates; the pipeline's if it has none)."""

from __future__ import annotations

import argparse
from typing import Any

from omnifuse.cli.cmd_replay import add_log_options, check_rerun_file
from omnifuse.cli.output import add_json_flag, emit, warn
from omnifuse.errors import OmnifuseError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "view", help="draw a log in Rerun (.rrd file or a running viewer)",
        description="Trajectories (estimate, truth), the vehicle posed by the estimate with its covariance "
        "ellipse, and time series (track speeds measured vs implied, gyro, yaw vs the IMU's, diagnostics) on the "
        "sensor-stamp timeline. Uses the log's /omnifuse/odom when it has one (--re-estimate runs the pipeline).",
    )
    parser.add_argument("log", metavar="LOG.mcap")
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--rrd", metavar="OUT.rrd", help="write a Rerun recording")
    out.add_argument("--connect", metavar="URL", help="stream to a viewer (rerun+http://HOST:PORT/proxy)")
    parser.add_argument("--re-estimate", action="store_true",
                        help="run the pipeline even if the log holds estimates")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --rrd file")
    add_log_options(parser)
    add_json_flag(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from omnifuse.io.outputs import Outputs

    outputs = Outputs()  # checked before anything is read; renamed into place only when complete
    rrd = outputs.add(args.rrd, option="--rrd", inputs=[args.log], force=args.force)
    with outputs:
        report = _view(args, rrd)
    report()  # "drawn to OUT" only once it is written
    return 0


def _view(args: argparse.Namespace, rrd: Any) -> Any:
    """Draw the log; returns the report to print once the output is in place."""
    from dataclasses import replace

    from omnifuse.config import load_config
    from omnifuse.estimator import Pipeline
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.messages import INPUT_ROLES, ROLE_ESTIMATE, Odometry
    from omnifuse.runner import run as run_pipeline
    from omnifuse.viz.rerun_sink import RerunSink, estimate_from_odometry

    config = load_config(args.config)
    config = replace(config, topics=apply_topic_overrides(config.topics, args.topic))
    with read_log(args.log, config.topics, roles=(*INPUT_ROLES, ROLE_ESTIMATE)) as log:
        vehicle = log.vehicle(args.vehicle)
        use_log_estimates = ROLE_ESTIMATE in log.roles_present and not args.re_estimate
        if not use_log_estimates and not log.roles_present.intersection(INPUT_ROLES):
            raise OmnifuseError(f"{args.log}: nothing to draw (no estimate and no measurement topics)")
        sink = RerunSink(vehicle, rrd_path=rrd, connect_url=args.connect, recording_name="view")
        if use_log_estimates:
            counts: dict[str, int] = {}
            try:
                for role, msg in log.messages():
                    counts[role] = counts.get(role, 0) + 1
                    if role == ROLE_ESTIMATE and isinstance(msg, Odometry):
                        sink.on_estimate(estimate_from_odometry(msg))
                    else:
                        sink.on_input(role, msg)
            finally:
                sink.close()
            summary: dict = {"messages": counts}
        else:
            messages = ((role, msg) for role, msg in log.messages() if role != ROLE_ESTIMATE)
            summary = run_pipeline(messages, Pipeline(vehicle, config), [sink])
        check_rerun_file([sink], args.rrd)
        warning = log.loss.warning(args.log)
        if warning:
            warn(warning)
    result = {"log": args.log, "estimates_from": "log" if use_log_estimates else "pipeline",
              "rerun": sink.counts(), "rrd": args.rrd, "connect": args.connect, "run": summary}
    text = (f"omnifuse view: {sink.estimates} estimates drawn ({result['estimates_from']}) to "
            f"{args.rrd or args.connect}")
    return lambda: emit(result, args.json, text)
