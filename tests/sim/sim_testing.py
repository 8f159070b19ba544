"""Helpers for the simulation tests: scenarios written on the fly, logs read back with mcap + rosbags."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from omnifuse.sim.scenario import Scenario, load_scenario_text

from support import REPO, VEHICLES

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
SCENARIOS = REPO / "datasets" / "scenarios"


def scenario_text(body: str, vehicle: str = "paper-omnitrack.toml", duration_s: float = 4.0, seed: int = 1) -> str:
    return f'vehicle = "{VEHICLES / vehicle}"\nduration_s = {duration_s}\nseed = {seed}\n' + body


def make_scenario(body: str, **kwargs) -> Scenario:
    return load_scenario_text(scenario_text(body, **kwargs), "<test>")


def twist_commands(*segments: tuple[float, tuple[float, float, float]]) -> str:
    return "".join(f"[[commands]]\nat_s = {at}\ntwist = [{tw[0]}, {tw[1]}, {tw[2]}]\n" for at, tw in segments)


def read_log(path: Path) -> dict:
    """Everything in an MCAP, decoded by rosbags (independent of omnifuse's reader)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages: dict[str, list] = {}
        types: dict[str, str] = {}
        log_times: dict[str, list[int]] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append(TYPESTORE.deserialize_cdr(msg.data, schema.name))
            log_times.setdefault(channel.topic, []).append(msg.log_time)
            types[channel.topic] = f"{schema.name} {schema.encoding} {channel.message_encoding}"
        attachments = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {"messages": messages, "types": types, "attachments": attachments, "metadata": metadata,
            "log_times": log_times}


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
