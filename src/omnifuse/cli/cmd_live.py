"""``omnifuse live``: estimate from UDP datagrams as they arrive; record, send the estimate back, stream to Rerun."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any

from omnifuse.cli.bounds import number
from omnifuse.cli.output import add_json_flag, emit, warn

LIVE_FLUSH_INTERVAL_S = 0.5  # the recording's open chunk reaches the OS at least this often
MAX_QUEUE = 1_000_000  # messages (~1 KB each): beyond, a backlog is memory, not a buffer
MAX_SECONDS = 1e9  # --duration / --max-idle: 31 years is "until stopped" enough
GIL_SWITCH_INTERVAL_S = 0.0005
"""While the pipeline thread computes, the receiver thread waits for the GIL up to the switch interval (5 ms by
default) for every datagram; 0.5 ms keeps the receiver draining the socket when the pipeline has a backlog."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "live", help="live estimation from UDP datagrams (record, send the estimate back, stream to Rerun)",
        description="Receive measurements as omnifuse datagrams (docs/live.md), run the same pipeline as replay, "
        "record inputs and estimates to a crash-safe MCAP, send each estimate back over UDP, stream to Rerun. "
        "Stops on Ctrl-C/SIGTERM (the recording is finished properly), --duration or --max-idle.",
    )
    parser.add_argument("--listen", required=True, metavar="udp://HOST:PORT",
                        help="where to receive datagrams (loopback unless --bind-any)")
    parser.add_argument("-o", "--output", required=True, metavar="REC.mcap", help="the recording (MCAP)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing recording")
    parser.add_argument("--vehicle", required=True, metavar="V.toml",
                        help="vehicle description: track names and order, IMU mounting")
    parser.add_argument("--config", metavar="C.toml", help="estimator config (topics, filter settings)")
    parser.add_argument("--connect", metavar="URL", help="stream to a Rerun viewer (rerun+http://HOST:PORT/proxy)")
    parser.add_argument("--estimate-to", metavar="udp://HOST:PORT", help="send each estimate as a type-4 datagram")
    parser.add_argument("--bind-any", action="store_true",
                        help="allow --listen on a non-loopback address (e.g. udp://0.0.0.0:7400)")
    parser.add_argument("--allow", metavar="ADDR[,CIDR...]",
                        help="accept datagrams only from these senders (e.g. 10.0.0.5,10.0.0.0/24); others are "
                        "dropped and counted")
    parser.add_argument("--queue", type=number("--queue", 1, MAX_QUEUE, integer=True), default=4096, metavar="N",
                        help="bound on messages waiting for the pipeline; beyond it they are dropped and counted")
    parser.add_argument("--duration", type=number("--duration", 1e-3, MAX_SECONDS), metavar="S",
                        help="stop after S seconds")
    parser.add_argument("--max-idle", type=number("--max-idle", 1e-3, MAX_SECONDS), metavar="S",
                        help="stop S seconds after the last datagram (the clock starts with the first one)")
    parser.add_argument("--quiet", action="store_true", help="no status line on stderr (otherwise every 5 s)")
    add_json_flag(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from omnifuse.config import load_config
    from omnifuse.estimator import Pipeline
    from omnifuse.live import datagram as dg
    from omnifuse.live.guard import GuardedPipeline, drops_by_reason
    from omnifuse.live.monitor import ClockWatch, LatencySink, StatusLine
    from omnifuse.live.receiver import UdpReceiver, parse_allow, parse_udp_url
    from omnifuse.live.recording import EXIT_RECORDING_FAILED, check_recording, open_recording
    from omnifuse.live.sender import UdpEstimateSink
    from omnifuse.live.source import LiveSource
    from omnifuse.live.warmup import warm_up
    from omnifuse.runner import run as run_pipeline
    from omnifuse.vehicle import load_vehicle
    from omnifuse.viz.urls import check_connect_url, viewer_reachable

    host, port = parse_udp_url(args.listen, "--listen")
    inputs = tuple(p for p in (args.vehicle, args.config) if p)
    check_recording(args.output, force=args.force, inputs=inputs)  # refused before anything starts
    estimate_to = parse_udp_url(args.estimate_to, "--estimate-to") if args.estimate_to else None
    allow = parse_allow(args.allow) if args.allow else None
    if args.connect:
        check_connect_url(args.connect)
        if not viewer_reachable(args.connect):
            warn(f"no Rerun viewer at {args.connect} yet; estimates are streamed once one listens there")
    vehicle = load_vehicle(args.vehicle)
    config = load_config(args.config)
    ctx = dg.Context(joint_names=vehicle.track_names,
                     imu_frame_id=vehicle.imu.frame_id if vehicle.imu else "base_link")

    parts: dict[str, Any] = {}

    def on_idle() -> None:  # nothing arrives: still hand what is buffered to the disk and the viewer
        for name in ("recording", "rerun"):
            if name in parts:
                parts[name].flush()
        if "status" in parts:
            parts["status"].on_input("", None)

    source = LiveSource(args.queue, duration_s=args.duration, max_idle_s=args.max_idle, on_idle=on_idle)
    pipeline = GuardedPipeline(Pipeline(vehicle, config))  # one bad measurement never stops a live run
    # resolved once, before anything binds or is written: a name that does not resolve is one error line
    estimate_sink = UdpEstimateSink(*estimate_to) if estimate_to else None
    try:
        receiver = UdpReceiver(host, port, source, ctx, allow_remote=args.bind_any, allow=allow)  # before recording
    except BaseException:
        if estimate_sink is not None:
            estimate_sink.close()
        raise
    try:
        parts["recording"] = open_recording(args.output, vehicle, config, flush_interval_s=LIVE_FLUSH_INTERVAL_S,
                                            listen=args.listen, force=args.force, inputs=inputs)
        latency = LatencySink(source)
        sinks: list[Any] = [latency]  # first: measures before any other sink's work
        if estimate_sink is not None:
            sinks.append(estimate_sink)  # the controller gets the estimate before it is recorded or drawn
        sinks.append(parts["recording"])
        sinks.append(ClockWatch(pipeline))
        if not args.quiet:
            parts["status"] = StatusLine(receiver, source, latency)
            sinks.append(parts["status"])
        if args.connect:
            from omnifuse.viz.rerun_sink import RerunSink

            parts["rerun"] = RerunSink(vehicle, connect_url=args.connect, recording_name="live", flush_interval_s=0.2,
                                       check_viewer=False)
            sinks.append(parts["rerun"])
        if not args.quiet:
            print("omnifuse live: warming up the estimator (compiles its kernels on a fresh install)",
                  file=sys.stderr)
        warm_up(vehicle, config)
    except BaseException:
        receiver.stop()
        if estimate_sink is not None:
            estimate_sink.close()
        if "recording" in parts:
            parts["recording"].close()
        raise
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    receiver.start()

    def stop(signum: int, _frame: Any) -> None:
        if source.closed:  # a second Ctrl-C: stop waiting (the sinks are still closed on the way out)
            raise KeyboardInterrupt
        source.close(f"signal {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"omnifuse live: listening on udp://{receiver.address[0]}:{receiver.address[1]}, recording to "
          f"{args.output}", file=sys.stderr)
    wall0 = time.monotonic()
    try:
        summary = run_pipeline(source, pipeline, sinks)
    finally:
        receiver.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    result: dict[str, Any] = {
        "recording": args.output, "wall_s": time.monotonic() - wall0, "stop_reason": source.stop_reason,
        "estimates": summary["estimates"], "final_pose": summary["final_pose"],
        "receiver": receiver.counts(), "queue": source.counts(), "latency": latency.counts(),
        "run": summary,
    }
    result["dropped"] = drops_by_reason(result["receiver"], result["queue"], summary["pipeline"])
    result["warnings"] = list(summary["pipeline"].get("warnings", [])) + list(pipeline.queue.warnings)
    if estimate_sink is not None:
        result["estimate_to"] = estimate_sink.counts()
    if "rerun" in parts:
        result["rerun"] = parts["rerun"].counts()
    rc = receiver.counts()
    dropped = result["dropped"]
    text = (f"omnifuse live: {rc['datagrams']} datagrams ({rc['invalid_total']} invalid, {rc['seq_gaps']} lost"
            + (f", {rc['refused']} refused" if rc["refused"] else "")
            + f"), {summary['estimates']} estimates, {sum(dropped.values())} dropped"
            + (f" ({', '.join(f'{k} {v}' for k, v in dropped.items())})" if dropped else "")
            + f", stopped: {source.stop_reason}; recording {args.output}")
    from omnifuse.plausibility import report_problems, run_problems

    problems = run_problems(summary["pipeline"], vehicle, config.topics) if summary["inputs"] else []
    result["problems"] = [p.to_dict() for p in problems]
    result["recording_status"] = parts["recording"].counts()
    if pipeline.failures:
        n = sum(pipeline.failures.values())
        warn(f"{n} measurement(s) made the estimator raise (last: {pipeline.last_failure}): each dropped alone, "
             "the run went on; please report this")
    code = report_problems(problems)
    if parts["recording"].error is not None:
        text += f"\nrecording FAILED: {parts['recording'].error} ({parts['recording'].not_recorded} not recorded)"
        code = EXIT_RECORDING_FAILED
    emit(result, args.json, text)
    return code
