"""``omnifuse log info FILE`` and ``omnifuse log recover IN OUT``: inspect a log; rescue a damaged one."""

from __future__ import annotations

import argparse
from typing import Any

from omnifuse.cli.output import add_json_flag, emit, warn


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("log", help="inspect an MCAP log, or recover a damaged one",
                                   description="Inspect or recover MCAP logs (any channels, ROS 2 or not).")
    sub = parser.add_subparsers(title="actions", metavar="ACTION", required=True, parser_class=type(parser))
    info = sub.add_parser("info", help="channels, types, counts, rates, duration, gaps, attachments, metadata",
                          description="Describe a log. Works on a truncated or damaged file: it reports what is "
                          "readable and counts what was lost.")
    info.add_argument("file", metavar="FILE.mcap")
    add_json_flag(info)
    info.set_defaults(run=run_info)
    rec = sub.add_parser("recover", help="copy everything readable from a damaged log into a complete new file",
                         description="Read a truncated or damaged MCAP (e.g. a recording cut by a crash or a full "
                         "disk) as far as it goes and write every readable message, exactly, with its schemas, "
                         "channels, attachments and metadata, into a valid file; report what was lost.")
    rec.add_argument("input", metavar="IN.mcap")
    rec.add_argument("output", metavar="OUT.mcap")
    rec.add_argument("--force", action="store_true", help="overwrite OUT.mcap if it exists")
    add_json_flag(rec)
    rec.set_defaults(run=run_recover)


def _loss_warning(path: str, loss: dict[str, Any]) -> None:
    from omnifuse.io.mcap_reader import LossReport

    fields = LossReport.__dataclass_fields__
    line = LossReport(**{k: v for k, v in loss.items() if k in fields}).warning(path)
    if line:
        warn(line)


def _fmt(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def run_info(args: argparse.Namespace) -> int:
    from omnifuse.io.log_info import log_info
    from omnifuse.text import printable

    info = log_info(args.file)
    shown = {id(c): (printable(c["topic"]), printable(c["type"])) for c in info["channels"]}  # names from the file
    _loss_warning(args.file, info["loss"])
    lines = [f"{info['file']}: {info['size_bytes']} bytes, profile {info['profile'] or '-'}, {info['messages']} "
             f"messages over {info['duration_s']:.3f} s"
             + (f", {info['chunks']} chunks ({', '.join(info['compression'])})" if info["chunks"] is not None else
                ", no summary (unfinished or damaged file)")]
    width = max([len(shown[id(c)][0]) for c in info["channels"]] + [5])
    type_width = max([len(shown[id(c)][1]) for c in info["channels"]] + [4])
    lines.append(f"  {'topic':<{width}}  {'type':<{type_width}}  {'count':>8}  {'rate Hz':>8}  {'max gap s':>9}  gaps")
    for c in info["channels"]:
        topic, type_name = shown[id(c)]
        lines.append(f"  {topic:<{width}}  {type_name:<{type_width}}  {c['count']:>8}  "
                     f"{_fmt(c['rate_hz'], '8.2f')}  {_fmt(c['max_interval_s'], '9.3f')}  {c['gaps']}"
                     + ("".join(f"  [{g['length_s']:.3f} s at {g['at_s']:.2f} s]" for g in c["longest_gaps"][:3])))
    for a in info["attachments"]:
        lines.append(f"attachment {printable(a['name'])} ({printable(a['media_type'])}, {a['size_bytes']} bytes)")
    for name, values in info["metadata"].items():
        pairs = ", ".join(f"{printable(k)}={_short(v)}" for k, v in values.items())
        lines.append(f"metadata {printable(name)}: {pairs}")
    emit(info, args.json, "\n".join(lines))
    return 0


def _short(value: str, limit: int = 60) -> str:
    from omnifuse.text import printable

    flat = printable(value.replace("\n", " "))
    return flat if len(flat) <= limit else flat[:limit - 3] + "..."


def run_recover(args: argparse.Namespace) -> int:
    from omnifuse.io.recover import recover

    result = recover(args.input, args.output, force=args.force)
    loss = result["loss"]
    _loss_warning(args.input, loss)
    lost = (f"{loss['messages_lost']} messages lost" if loss["messages_lost"] is not None
            else f"at least {loss['messages_lost_estimate']} messages lost (estimated from sizes)")
    text = (f"recovered {result['messages']} messages on {result['channels']} channels, {result['attachments']} "
            f"attachment(s), {result['metadata']} metadata record(s) into {args.output}; {lost}, "
            f"{loss['chunks_damaged']} chunk(s) damaged, {loss['bytes_lost']} bytes unreadable")
    emit(result, args.json, text)
    return 0
