"""The live recording: every input and every estimate into a crash-safe MCAP (omnifuse.io's LogWriter and McapSink).

Small chunks (``LIVE_CHUNK_SIZE``), and the open chunk is closed and handed to the OS at least every
``flush_interval_s``: by the writer on each write, and by the live loop through :meth:`RecordingSink.flush` when
no data comes. So after ``kill -9`` ``omnifuse log recover`` gets all but the last chunk. SIGINT/SIGTERM end the
run normally and ``close()`` writes the summary and footer.
"""

from __future__ import annotations

from pathlib import Path

from omnifuse import __version__
from omnifuse.config import Config, config_to_toml
from omnifuse.estimator import Estimate
from omnifuse.io.mcap_writer import LIVE_CHUNK_SIZE, LogWriter
from omnifuse.io.sinks import McapSink
from omnifuse.messages import INPUT_ROLES, Message
from omnifuse.vehicle import Vehicle


class RecordingSink(McapSink):
    """:class:`~omnifuse.io.sinks.McapSink` copying every input role, with an idle-time :meth:`flush`."""

    def __init__(self, writer: LogWriter, config: Config) -> None:
        topics = config.topics
        super().__init__(writer, topics.estimate, topics.tf, {role: getattr(topics, role) for role in INPUT_ROLES})
        self._dirty = False

    def on_input(self, role: str, msg: Message) -> None:
        super().on_input(role, msg)
        self._dirty = True

    def on_estimate(self, estimate: Estimate) -> None:
        super().on_estimate(estimate)
        self._dirty = True

    def flush(self) -> None:
        """Close the open chunk if anything was written since the last call (the live loop calls it when idle)."""
        if self._dirty:
            self.writer.flush()
            self._dirty = False


def open_recording(path: str | Path, vehicle: Vehicle, config: Config, *, flush_interval_s: float,
                   listen: str) -> RecordingSink:
    metadata = {"omnifuse": {"command": "live", "version": __version__, "listen": listen,
                             "vehicle": vehicle.name, "config": config_to_toml(config)}}
    writer = LogWriter(path, vehicle=vehicle, metadata=metadata, chunk_size=LIVE_CHUNK_SIZE,
                       flush_interval_s=flush_interval_s)
    return RecordingSink(writer, config)
