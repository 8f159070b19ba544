"""``omnifuse evaluate EST.mcap``: accuracy of an estimate against the ground truth in the same log."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from omnifuse.cli.output import add_json_flag, emit, warn


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate", help="metrics of an estimate against ground truth (ATE, drift, yaw, final error)",
        description="Compare the estimate (/omnifuse/odom) with a reference in one MCAP file, e.g. the output of "
        "'omnifuse replay -o': the ground truth (/ground_truth/odom, nav_msgs/Odometry) or a GPS track (--truth "
        "/fix, sensor_msgs/NavSatFix, in the WGS-84 tangent plane at its first valid fix). ATE RMSE, final error "
        "as a share of the path length, yaw error (not for a position-only reference), and evo's "
        "point_distance_error_ratio for 1 m (mean, all pairs).",
    )
    parser.add_argument("input", metavar="EST.mcap", help="a log holding the estimate and the ground truth")
    parser.add_argument("--truth", metavar="TOPIC", default="/ground_truth/odom",
                        help="reference topic: nav_msgs/Odometry or sensor_msgs/NavSatFix (default: %(default)s)")
    parser.add_argument("--estimate-topic", metavar="TOPIC", default="/omnifuse/odom", help="estimate topic")
    add_align_option(parser)
    parser.add_argument("--plot", metavar="OUT.png", help="write a PNG: paths overlaid, position and yaw error "
                        "(.pdf, .svg also work: the format follows the extension)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    add_json_flag(parser)
    parser.set_defaults(run=run_evaluate)


def add_align_option(parser: argparse.ArgumentParser) -> None:
    """--align none|start|se2 (shared with replay); a bare --align means se2, also before the log (``--align
    est.mcap``: see ``omnifuse.cli._Parser``)."""
    parser.add_argument("--align", nargs="?", const="se2", choices=("none", "start", "se2"), default=None,
                        help="align the estimate to the reference first: none, start (put its start on the "
                        "reference's and rotate about it), se2 (rotation + translation, Umeyama); a bare --align "
                        "is se2. Default: none for an Odometry truth, start for a GPS track")


def metrics_text(metrics: dict[str, Any]) -> str:
    """The metrics for a person (shared with replay)."""

    def num(key: str, fmt: str, unit: str) -> str:
        value = metrics.get(key)
        return "n/a" if value is None else f"{value:{fmt}} {unit}".rstrip()

    yaw = ("no yaw reference" if metrics.get("yaw_rmse_deg") is None
           else f"yaw RMSE {num('yaw_rmse_deg', '.2f', 'deg')}")
    alignment = metrics.get("alignment", "none")
    notes = [] if alignment == "none" else [{"start": "rotated about the start", "se2": "SE(2)-aligned"}.get(
        alignment, str(alignment))]
    if metrics.get("reference_sigma_m") is not None:
        notes.append(f"reference sigma {metrics['reference_sigma_m']:.3f} m")
    return (f"ATE RMSE {num('ate_rmse_m', '.3f', 'm')} (max {num('ate_max_m', '.3f', 'm')}), "
            f"final error {num('final_error_m', '.3f', 'm')} = {num('final_error_percent', '.2f', '%')} of "
            f"{num('path_length_m', '.2f', 'm')} path, {yaw}, "
            f"distance error {num('drift_percent_per_m', '.2f', '% at 1 m')}"
            + (f" ({', '.join(notes)})" if notes else ""))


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
    from omnifuse.truth import TruthRecorder, evaluate_against

    topics = Topics(ground_truth=args.truth, estimate=args.estimate_topic)
    log = read_log(args.input, topics, roles=(ROLE_ESTIMATE, ROLE_GROUND_TRUTH))
    log.require(ROLE_ESTIMATE, ROLE_GROUND_TRUTH)
    estimates = PoseRecorder()
    truth = TruthRecorder()
    for role, msg in log.messages():
        if role == ROLE_ESTIMATE:
            estimates.add_odometry(msg)  # type: ignore[arg-type]
        else:
            truth.add(msg)  # type: ignore[arg-type]
    warning = log.loss.warning(log.path)
    if warning:
        warn(warning)
    estimate = estimates.trajectory()
    reference = truth.reference()
    metrics = evaluate_against(estimate, reference, args.align)
    result: dict[str, Any] = {"input": str(args.input), "estimate_topic": args.estimate_topic,
                              "truth_topic": args.truth, "metrics": metrics, "reference": reference.to_dict(),
                              "loss": log.loss.to_dict()}
    text = [f"{args.input}: {len(estimate)} estimates vs {len(reference.trajectory)} {reference_words(reference)}",
            metrics_text(metrics)]
    if plot_path is not None:
        from omnifuse.plots import plot_evaluation

        plot_evaluation(estimate, reference.trajectory, metrics, plot_path, title=Path(args.input).name,
                        align=metrics["alignment"], truth_label=f"reference {args.truth}", fmt=plot_format,
                        shown_as=args.plot)
        result["plot"] = args.plot
        text.append(f"wrote {args.plot}")
    return lambda: emit(result, args.json, "\n".join(text))


def reference_words(reference: Any) -> str:
    """``truth poses`` / ``GPS fixes (3 skipped: no_fix 3)``: what the reference is, for a person."""
    if reference.kind == "navsatfix":
        skipped = {k: v for k, v in reference.skipped.items() if k != "covariance_unknown"}
        words = "GPS fixes"
        if skipped:
            words += f" ({sum(skipped.values())} skipped: " + ", ".join(f"{k} {v}" for k, v in skipped.items()) + ")"
        return words
    return "truth positions (no orientation)" if reference.position_only else "truth poses"
