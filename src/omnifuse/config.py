"""The estimator configuration (TOML): topic names, and the filter's settings. One loader for all commands.

A config file has two tables, both optional (defaults work on the shipped datasets)::

    [topics]          # every topic is remappable
    joint_states = "/joint_states"
    imu = "/imu"
    ...
    [filter]          # noise values with units, gates, windows: see omnifuse.estimator.settings
    ...

The config used is recorded in every output (``config_to_toml``), so a result can be reproduced.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.settings import FilterSettings, settings_from_dict
from omnifuse.tomlfile import check_unknown, read_toml_file


@dataclass(frozen=True, slots=True)
class Topics:
    """Topic name per role (see :mod:`omnifuse.messages`)."""

    joint_states: str = "/joint_states"
    imu: str = "/imu"
    wheel_odom: str = "/wheel/odom"
    ground_truth: str = "/ground_truth/odom"
    estimate: str = "/omnifuse/odom"
    tf: str = "/tf"
    tf_static: str = "/tf_static"

    def role_of(self, topic: str) -> str | None:
        """The role a topic plays, or None for a topic omnifuse does not use."""
        for f in fields(self):
            if getattr(self, f.name) == topic:
                return f.name
        return None


@dataclass(frozen=True, slots=True)
class Config:
    topics: Topics = field(default_factory=Topics)
    filter: FilterSettings = field(default_factory=FilterSettings)
    source: str = field(default="<defaults>", compare=False)

    def to_dict(self) -> dict[str, Any]:
        return {"topics": asdict(self.topics), "filter": asdict(self.filter)}


def load_config(path: str | Path | None) -> Config:
    """Read a config file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    return config_from_dict(read_toml_file(path, "config file"), str(path))


def config_from_dict(doc: dict[str, Any], source: str = "<dict>") -> Config:
    check_unknown(doc, ("topics", "filter"), source, noun="table(s)", suffix=" (allowed: topics, filter)")
    raw_topics = doc.get("topics", {})
    if not isinstance(raw_topics, dict):
        raise OmnifuseError(f"{source}: [topics] must be a table")
    check_unknown(raw_topics, (f.name for f in fields(Topics)), f"{source}: [topics]", show_allowed=True)
    for key, value in raw_topics.items():
        if not isinstance(value, str) or not value.startswith("/"):
            raise OmnifuseError(f"{source}: [topics]: key '{key}' must be a topic starting with '/', not {value!r}")
    raw_filter = doc.get("filter", {})
    if not isinstance(raw_filter, dict):
        raise OmnifuseError(f"{source}: [filter] must be a table")
    return Config(topics=Topics(**raw_topics), filter=settings_from_dict(raw_filter, source), source=source)


def config_to_toml(config: Config) -> str:
    """The config as TOML text (recorded in outputs); ``config_from_dict(tomllib.loads(text))`` inverts it."""
    out: list[str] = []
    for table, values in config.to_dict().items():
        out.append(f"[{table}]")
        for key, value in values.items():
            out.append(f"{key} = {_toml_value(value)}")
        out.append("")
    return "\n".join(out)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")
