"""Replay as a library call: run the estimator over a recorded log (or over decoded messages) and get a result.

::

    from omnifuse.replay import replay_log

    result = replay_log("datasets/samples/circle.mcap", output="circle-est.mcap")
    print(result.estimates, result.final_pose, result.metrics["ate_rmse_m"])

:func:`replay_log` opens the log, takes its vehicle (the ``vehicle.toml`` attachment unless one is given) and
runs :func:`replay_messages`, the core, which takes already-decoded ``(role, message)`` pairs: a parameter
study decodes a log once and replays the list many times. ``omnifuse replay`` is a thin command line over
:func:`replay_log`; ``ReplayResult.summary`` is its ``--json`` object (keys in docs/contract.md).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from omnifuse.config import Config, load_config
from omnifuse.errors import OmnifuseError
from omnifuse.messages import ROLE_GROUND_TRUTH, Message
from omnifuse.runner import Progress, Sink, emit_estimates, run
from omnifuse.vehicle import Vehicle

SinkOrFactory = Sink | Callable[[Vehicle], Sink]
"""A sink, or a callable making one from the log's vehicle (a sink that draws the tracks needs it)."""


@dataclass(slots=True)
class ReplayResult:
    """What a replay gives back.

    ``summary`` is the JSON object of ``omnifuse replay --json``; ``metrics`` are against the log's ground truth
    (None without one), of the smoothed trajectory with ``smooth`` (then ``metrics_filtered`` are the filter's);
    ``loss`` says what a damaged log lost (:class:`omnifuse.io.mcap_reader.LossReport` as a dict, None for
    messages given directly); ``trajectory`` holds the filter's poses and the truth, ``smoothed`` the smoother's.
    """

    estimates: int
    final_pose: dict[str, float] | None
    metrics: dict[str, Any] | None
    summary: dict[str, Any]
    loss: dict[str, Any] | None = None
    metrics_filtered: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)
    problems: list[Any] = field(default_factory=list)
    trajectory: Any = None
    smoothed: Any = None


def replay_messages(messages: Iterable[tuple[str, Message]], vehicle: Vehicle, config: Config | None = None, *,
                    sinks: Sequence[Sink] = (), smoothed_sinks: Sequence[Sink] = (), smooth: bool = False,
                    progress: Progress | None = None, metrics: bool = True, source: str = "<messages>",
                    warn: Callable[[str], None] | None = None, align: str | None = None) -> ReplayResult:
    """Run the estimator over decoded ``(role, message)`` pairs; the core of every replay.

    Every estimate goes to ``sinks``; with ``smooth`` the RTS-smoothed trajectory then goes to
    ``smoothed_sinks`` (both through :mod:`omnifuse.runner`). ``metrics``: keep the trajectories and compare
    them with the ground truth where the messages hold it (off: memory stays flat in the log's length).
    ``source`` names the messages in errors; ``warn`` is called with each warning as it arises.
    A run that produces no estimate is an :class:`OmnifuseError` (after the sinks are closed).
    """
    from omnifuse.estimator import Pipeline
    from omnifuse.io.sinks import TrajectorySink

    config = config or Config()
    warnings: list[str] = []

    def warning(text: str) -> None:
        warnings.append(text)
        if warn is not None:
            warn(text)

    pipeline = _pipeline(Pipeline, vehicle, config, smooth)
    trajectory = TrajectorySink() if metrics else None
    summary = run(messages, pipeline, ([trajectory] if trajectory is not None else []) + list(sinks), progress)
    smoothed = None
    if smooth:
        smoothed = TrajectorySink()
        summary["final_pose"] = emit_estimates(pipeline.smoothed(), [smoothed, *smoothed_sinks])["final_pose"]
    clock_error = pipeline.queue.clock_error()
    if clock_error:  # one stream was dropped: an estimate from the rest would look right and be wrong
        raise OmnifuseError(f"{source}: {clock_error}")
    if summary["estimates"] == 0:
        raise OmnifuseError(
            f"{source}: no estimate produced from {summary['inputs'] or 'no input messages'}; check that the "
            f"joint names in {config.topics.joint_states} match the vehicle's tracks "
            f"({', '.join(vehicle.track_names)})")
    span = ((summary["last_stamp_ns"] or 0) - (summary["first_stamp_ns"] or 0)) * 1e-9
    wall = summary["wall_time_s"]
    result: dict[str, Any] = {
        "vehicle": vehicle.name, "messages": summary["inputs"], "estimates": summary["estimates"],
        "duration_s": span, "wall_time_s": wall, "real_time_factor": span / wall if wall > 0 else None,
        "final_pose": summary["final_pose"], "pipeline": summary["pipeline"],
    }
    out = ReplayResult(estimates=summary["estimates"], final_pose=summary["final_pose"], metrics=None,
                       summary=result, warnings=warnings, trajectory=trajectory, smoothed=smoothed)
    if trajectory is not None and len(trajectory.truth) >= 2:
        _add_metrics(out, trajectory, smoothed, warning, align)
    return out


def replay_log(path: str | Path, vehicle: Vehicle | str | Path | None = None, config: Config | str | Path | None = None,
               sinks: Sequence[SinkOrFactory] = (), topics: Iterable[str] | None = None, smooth: bool = False,
               progress: Progress | None = None, *, output: str | Path | None = None, with_input: bool = False,
               command: str = "replay", warn: Callable[[str], None] | None = None, truth: str | None = None,
               align: str | None = None, force: bool = False) -> ReplayResult:
    """Replay the MCAP log at ``path``: evo's ``main_ape.ape()`` for omnifuse.

    ``vehicle``: a :class:`Vehicle` or a description file (default: the log's ``vehicle.toml`` attachment);
    ``config``: a :class:`Config` or a config file (default: the built-in); ``topics``: ``ROLE=TOPIC`` remaps
    (``--topic``); ``sinks``: extra sinks for the filter's estimates (or factories taking the vehicle);
    ``output``: write the estimate (``/omnifuse/odom``, ``/tf``; with ``smooth`` the smoothed one, the filter's
    on ``/omnifuse/odom_filtered``) and the ground truth (``with_input``: every input too) to this MCAP file.
    ``progress`` is called as ``progress(messages, stamp_ns)``; if it has a ``start(first_ns, last_ns)``
    method, that is called first with the log's time span. Warnings (a damaged log, no metrics) go to
    ``warn`` as they arise and into ``ReplayResult.warnings``. ``truth``: the reference topic (Odometry or
    NavSatFix; default: the config's ground truth, else the log's one GPS topic); ``align``: none, start or se2
    (default: none for an Odometry truth, start for GPS; omnifuse.truth). ``output`` is never an input, and an
    existing file is replaced only with ``force``.
    """
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.messages import ROLE_JOINT_STATES, ROLE_WHEEL_ODOM
    from omnifuse.plausibility import run_problems

    if not isinstance(config, Config):
        config = load_config(config)
    if topics:
        config = replace(config, topics=apply_topic_overrides(config.topics, topics))
    if truth:
        config = replace(config, topics=apply_topic_overrides(config.topics, [f"ground_truth={truth}"]))
    warnings: list[str] = []

    def warning(text: str) -> None:
        warnings.append(text)
        if warn is not None:
            warn(text)

    log = read_log(path, config.topics)
    gps = gps_reference_topic(log) if not truth else None
    if gps is not None:  # no Odometry truth but one GPS track: evaluate against it, and say so
        log.close()
        warning(f"no {config.topics.ground_truth} in the log; using the GPS fixes on {gps} as the reference")
        config = replace(config, topics=replace(config.topics, ground_truth=gps))
        log = read_log(path, config.topics)
    writer = None
    try:
        if isinstance(vehicle, Vehicle):
            vehicle_from = vehicle.source
        else:
            vehicle_from = str(vehicle) if vehicle is not None else "log attachment vehicle.toml"
            vehicle = log.vehicle(vehicle) if vehicle is not None else log.vehicle()
        log.require(ROLE_WHEEL_ODOM if vehicle.is_twist_source else ROLE_JOINT_STATES)
        early = log.loss.warning(log.path)
        if early:
            warning(early)
        # Sinks that may fail (a Rerun viewer not listening) come first: then no output file is opened.
        extra = [s(vehicle) if callable(s) and not hasattr(s, "on_estimate") else s for s in sinks]
        filtered_sinks, smoothed_sinks, writer = _output_sinks(output, log, config, vehicle, smooth, with_input,
                                                               command, force)
        stats = log.index.statistics
        config = backend_for_length(config, stats.message_count if stats else None)
        if progress is not None and callable(getattr(progress, "start", None)):
            progress.start(stats.message_start_time if stats else None, stats.message_end_time if stats else None)
        try:
            result = replay_messages(log.messages(), vehicle, config, sinks=[*extra, *filtered_sinks],
                                     smoothed_sinks=smoothed_sinks, smooth=smooth, progress=progress,
                                     metrics=ROLE_GROUND_TRUTH in log.roles_present, source=str(path), warn=warning,
                                     align=align)
        finally:
            if writer is not None:
                writer.close()
                writer = None
            late = log.loss.warning(log.path)
            if late and late != early:
                warning(late)
    finally:
        if writer is not None:
            writer.close()
        log.close()
    result.warnings = warnings
    result.loss = log.loss.to_dict()
    s = result.summary
    result.summary = {"input": str(path), "output": None if output is None else str(output), "vehicle": s["vehicle"],
                      "vehicle_from": vehicle_from, **{k: v for k, v in s.items() if k != "vehicle"},
                      "skipped_topics": log.skipped, "loss": result.loss}
    for key in ("metrics", "metrics_filtered"):     # last, as before
        if key in s:
            result.summary[key] = result.summary.pop(key)
    # a run that is clearly wrong (no joint matches the vehicle, a topic without messages): omnifuse.plausibility
    result.problems = run_problems(result.summary["pipeline"], vehicle, config.topics, log.skipped)
    result.summary["problems"] = [p.to_dict() for p in result.problems]
    return result


def _pipeline(pipeline_class: Any, vehicle: Vehicle, config: Config, smooth: bool) -> Any:
    """The pipeline; with ``smooth`` one that records what the RTS smoother needs (a clear error if it cannot)."""
    if not smooth:
        return pipeline_class(vehicle, config)
    if not callable(getattr(pipeline_class, "smoothed", None)):
        raise OmnifuseError("--smooth: this build's estimator has no RTS smoother (Pipeline.smoothed)")
    return pipeline_class(vehicle, config, record=True)


def _output_sinks(output: str | Path | None, log: Any, config: Config, vehicle: Vehicle, smooth: bool,
                  with_input: bool, command: str, force: bool) -> tuple[list[Sink], list[Sink], Any]:
    """The MCAP output's sinks: for the filter's estimates, for the smoothed ones, and its writer (or None)."""
    if output is None:
        return [], [], None
    from omnifuse import __version__
    from omnifuse.config import config_to_toml
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.io.outputs import check_output
    from omnifuse.io.sinks import McapSink
    from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, ROLE_TF_STATIC, ROLE_WHEEL_ODOM

    check_output(output, option="output", inputs=[log.path], force=force)  # never the input (device and inode)
    topics = config.topics
    copy = {ROLE_GROUND_TRUTH: topics.ground_truth} if ROLE_GROUND_TRUTH in log.roles_present else {}
    if with_input:
        copy.update({r: getattr(topics, r) for r in (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM, ROLE_TF_STATIC)
                     if r in log.roles_present})
    metadata = {"omnifuse": {"version": __version__, "command": command + (" --smooth" if smooth else ""),
                             "input": str(log.path), "vehicle": vehicle.name, "config": config_to_toml(config)}}
    writer = LogWriter(output, vehicle=vehicle, metadata=metadata)
    # With smoothing the filter's estimates go to <estimate>_filtered and the smoothed ones to the estimate topic.
    filtered = McapSink(writer, topics.estimate + ("_filtered" if smooth else ""), None if smooth else topics.tf,
                        copy, close_writer=False)
    smoothed = [McapSink(writer, topics.estimate, topics.tf, close_writer=False)] if smooth else []
    return [filtered], smoothed, writer


def _add_metrics(out: ReplayResult, trajectory: Any, smoothed: Any, warning: Callable[[str], None],
                 align: str | None) -> None:
    """Metrics against the reference (ground truth or GPS; omnifuse.truth), of the smoothed trajectory if any."""
    from omnifuse.truth import evaluate_against

    best = smoothed if smoothed is not None else trajectory
    try:
        reference = trajectory.truth.reference()
        out.metrics = evaluate_against(best.estimate.trajectory(), reference, align)
        out.summary["reference"] = reference.to_dict()
        out.summary["metrics"] = out.metrics
        if smoothed is not None:
            out.metrics_filtered = evaluate_against(trajectory.estimate.trajectory(), reference, align)
            out.summary["metrics_filtered"] = out.metrics_filtered
    except OmnifuseError as exc:  # the replay itself worked: say why there are no metrics
        warning(f"no metrics: {exc}")


SHORT_LOG_MESSAGES = 8_000
"""Below this many messages ``backend = "auto"`` replays on numpy: numba's start-up (its import and loading the
cached kernels) costs more than it saves on a short log; measured, the two cost the same at about 7 000-7 500
messages (``tools/bench_startup.py --numba --seconds 20`` to ``30``: docs/estimator.md, Speed)."""


def backend_for_length(config: Config, messages: int | None) -> Config:
    """``config`` with ``backend = "auto"`` resolved to numpy for a log of fewer than :data:`SHORT_LOG_MESSAGES`
    messages (a shell loop over many small logs is then not dominated by numba's start-up)."""
    if config.filter.backend != "auto" or messages is None or messages >= SHORT_LOG_MESSAGES:
        return config
    return replace(config, filter=replace(config.filter, backend="numpy"))


def gps_reference_topic(log: Any) -> str | None:
    """The one NavSatFix topic of a log that has no ground truth (None when it has truth, or 0 or 2+ GPS)."""
    from omnifuse.io.ros2_types import NAV_SAT_FIX

    if ROLE_GROUND_TRUTH in log.roles_present:
        return None
    fixes = [c.topic for c in log.channels() if c.type == NAV_SAT_FIX and c.role is None]
    return fixes[0] if len(fixes) == 1 else None


def print_warning(text: str) -> None:
    """``warn`` for command lines: one ``omnifuse: warning:`` line on stderr."""
    print(f"omnifuse: warning: {text}", file=sys.stderr, flush=True)

