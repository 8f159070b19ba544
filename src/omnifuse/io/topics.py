"""``--topic ROLE=TOPIC`` remapping on top of the config's ``[topics]`` table."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import fields, replace

from omnifuse.config import Topics
from omnifuse.errors import OmnifuseError


def apply_topic_overrides(topics: Topics, overrides: Iterable[str] | None) -> Topics:
    """``topics`` with each ``ROLE=TOPIC`` applied (e.g. ``imu=/my/imu``); a clear error for a bad one."""
    roles = [f.name for f in fields(topics)]
    changes: dict[str, str] = {}
    for item in overrides or ():
        role, sep, topic = item.partition("=")
        role = role.strip().replace("-", "_")
        if not sep or role not in roles:
            raise OmnifuseError(f"--topic {item!r}: expected ROLE=TOPIC with ROLE one of {', '.join(roles)}")
        if not topic.startswith("/"):
            raise OmnifuseError(f"--topic {item!r}: the topic must start with '/'")
        changes[role] = topic
    return replace(topics, **changes)
