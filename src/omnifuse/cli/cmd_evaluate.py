"""``omnifuse evaluate EST.mcap``: accuracy of an estimate against the ground truth in the same log."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from omnifuse.cli.output import add_json_flag, emit


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate", help="metrics of an estimate against ground truth (ATE, drift, yaw, final error)",
        description="Compare the estimate (/omnifuse/odom) with the ground truth (/ground_truth/odom) in one MCAP "
        "file, e.g. the output of 'omnifuse replay -o': ATE RMSE (no alignment by default: both start at the "
        "origin of odom), relative drift per metre travelled (evo's point_distance_error_ratio), yaw error, "
        "final error as a share of the path length.",
    )
    parser.add_argument("input", metavar="EST.mcap", help="a log holding the estimate and the ground truth")
    parser.add_argument("--truth", metavar="TOPIC", default="/ground_truth/odom", help="ground-truth topic")
    parser.add_argument("--estimate-topic", metavar="TOPIC", default="/omnifuse/odom", help="estimate topic")
    parser.add_argument("--align", action="store_true", help="SE(2)-align the estimate to the truth first (Umeyama)")
    parser.add_argument("--plot", metavar="OUT.png", help="write a PNG: paths overlaid, position and yaw error "
                        "(.pdf, .svg also work: the format follows the extension)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    add_json_flag(parser)
    parser.set_defaults(run=run_evaluate)


def metrics_text(metrics: dict[str, Any]) -> str:
    """The metrics for a person (shared with replay)."""

    def num(key: str, fmt: str, unit: str) -> str:
        value = metrics.get(key)
        return "n/a" if value is None else f"{value:{fmt}} {unit}".rstrip()

    return (f"ATE RMSE {num('ate_rmse_m', '.3f', 'm')} (max {num('ate_max_m', '.3f', 'm')}), "
            f"final error {num('final_error_m', '.3f', 'm')} = {num('final_error_percent', '.2f', '%')} of "
            f"{num('path_length_m', '.2f', 'm')} path, yaw RMSE {num('yaw_rmse_deg', '.2f', 'deg')}, "
            f"drift {num('drift_percent_per_m', '.2f', '% per m')}"
            + (" (SE(2)-aligned)" if metrics.get("aligned") else ""))


def run_evaluate(args: argparse.Namespace) -> int:
    from omnifuse.io.outputs import Outputs
    from omnifuse.plots import check_plot_format

    plot_format = check_plot_format(args.plot) if args.plot else None
    outputs = Outputs()  # checked before the log is read; renamed into place only when complete
    plot_path = outputs.add(args.plot, option="--plot", inputs=[args.input], force=args.force)
    with outputs:
        report = _evaluate(args, plot_path, plot_format)
    report()  # "wrote PLOT" only once it is written
    return 0


def _evaluate(args: argparse.Namespace, plot_path: Path | None, plot_format: str | None) -> Any:
    """The metrics (and plot); returns the report to print once the plot is in place."""
    from omnifuse.config import Topics
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.sinks import PoseRecorder
    from omnifuse.messages import ROLE_ESTIMATE, ROLE_GROUND_TRUTH
    from omnifuse.metrics import trajectory_metrics

    topics = Topics(ground_truth=args.truth, estimate=args.estimate_topic)
    log = read_log(args.input, topics, roles=(ROLE_ESTIMATE, ROLE_GROUND_TRUTH))
    log.require(ROLE_ESTIMATE, ROLE_GROUND_TRUTH)
    recorders = {ROLE_ESTIMATE: PoseRecorder(), ROLE_GROUND_TRUTH: PoseRecorder()}
    for role, msg in log.messages():
        recorders[role].add_odometry(msg)
    warning = log.loss.warning(log.path)
    if warning:
        print(f"omnifuse: warning: {warning}", file=sys.stderr)
    estimate = recorders[ROLE_ESTIMATE].trajectory()
    truth = recorders[ROLE_GROUND_TRUTH].trajectory()
    metrics = trajectory_metrics(estimate, truth, align=args.align)
    result: dict[str, Any] = {"input": str(args.input), "estimate_topic": args.estimate_topic,
                              "truth_topic": args.truth, "metrics": metrics, "loss": log.loss.to_dict()}
    text = [f"{args.input}: {len(estimate)} estimates vs {len(truth)} truth poses", metrics_text(metrics)]
    if plot_path is not None:
        from omnifuse.plots import plot_evaluation

        plot_evaluation(estimate, truth, metrics, plot_path, title=Path(args.input).name, align=args.align,
                        fmt=plot_format, shown_as=args.plot)
        result["plot"] = args.plot
        text.append(f"wrote {args.plot}")
    return lambda: emit(result, args.json, "\n".join(text))
