"""``omnifuse send``: stream a log's measurements as omnifuse datagrams (to test a set-up, or drive ``live``)."""

from __future__ import annotations

import argparse
import sys

from omnifuse.cli.bounds import number
from omnifuse.cli.cmd_replay import add_log_options
from omnifuse.cli.output import add_json_flag, emit, warn
from omnifuse.errors import OmnifuseError

MIN_RATE = 1e-3   # --rate below: a second of log would take over a quarter of an hour
MAX_RATE = 1e6
MAX_RATE_HZ = 1e6  # --max-rate above: no pacing left to speak of


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "send", help="stream a log's measurements as UDP datagrams (docs/live.md)",
        description="Send the joint states, IMU and wheel-twist messages of an MCAP log, in log order, as "
        "omnifuse datagrams. --rate X paces them at X times real time by their stamps; --rate 0 sends as fast as "
        "--max-rate allows (pacing keeps a loopback receiver from dropping).",
    )
    parser.add_argument("log", metavar="LOG.mcap")
    parser.add_argument("--to", required=True, metavar="udp://HOST:PORT", help="where omnifuse live listens")
    parser.add_argument("--rate", type=number("--rate", MIN_RATE, MAX_RATE, zero=True), default=1.0, metavar="X",
                        help=f"multiple of real time (default 1, {MIN_RATE:g} to {MAX_RATE:g}); 0 = as fast as "
                        "--max-rate allows")
    parser.add_argument("--max-rate", type=number("--max-rate", 1.0, MAX_RATE_HZ), default=4000.0, metavar="HZ",
                        help=f"at most this many datagrams per second (default 4000, at most {MAX_RATE_HZ:g})")
    add_log_options(parser)  # --vehicle (its track order lets joint states go in the compact index form)
    add_json_flag(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from omnifuse.config import load_config
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.live import datagram as dg
    from omnifuse.live.receiver import parse_udp_url
    from omnifuse.live.sender import SENDABLE_ROLES, DatagramSender, stream
    from omnifuse.messages import INPUT_ROLES

    host, port = parse_udp_url(args.to, "--to")
    config = load_config(args.config)
    config = replace(config, topics=apply_topic_overrides(config.topics, args.topic))
    with read_log(args.log, config.topics, roles=INPUT_ROLES) as log:  # the rest is counted as skipped
        log.require(any_of=SENDABLE_ROLES)
        try:
            vehicle = log.vehicle(args.vehicle)
            ctx = dg.Context(joint_names=vehicle.track_names,
                             imu_frame_id=vehicle.imu.frame_id if vehicle.imu else "base_link")
        except OmnifuseError:
            if args.vehicle:
                raise
            ctx = dg.DEFAULT_CONTEXT  # no description: names go inline
        sender = DatagramSender(host, port, ctx, what=f"--to {args.to}")  # resolved once: a bad name fails here
        try:
            result = stream(log.messages(), sender, rate=args.rate or None, max_rate_hz=args.max_rate,
                            progress=True)
        finally:
            sender.close()
        warning = log.loss.warning(args.log)
        if warning:
            warn(warning)
        result["loss"] = log.loss.to_dict()
    result["to"] = args.to
    failed = result["send_errors"]
    emit(result, args.json, f"omnifuse send: {result['sent_total']} datagrams to {args.to} in "
                            f"{result['wall_s']:.2f} s ({', '.join(f'{k} {v}' for k, v in result['sent'].items())})"
                            + (f", {failed} failed" if failed else ""))
    if failed and not result["sent_total"]:
        print(f"omnifuse: error: --to {args.to}: none of the {failed} datagrams could be sent "
              f"({result['last_error']})", file=sys.stderr)
        return 2
    if failed:
        warn(f"{failed} datagrams could not be sent "
             f"({', '.join(f'{k} {v}' for k, v in result['failed'].items())}; last: {result['last_error']})")
    return 0
