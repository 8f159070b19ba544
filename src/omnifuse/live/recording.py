"""The live recording: every input and every estimate into a crash-safe MCAP (the logs engineer's LogWriter).

Small chunks, and the open chunk is closed and handed to the OS at least every ``flush_interval_s`` (on each
write, and from the live loop when idle), so after ``kill -9`` ``omnifuse log recover`` gets all but the last
chunk. SIGINT/SIGTERM end the run normally and :meth:`RecordingSink.close` writes the summary and footer.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from omnifuse import __version__
from omnifuse.config import Config, config_to_toml
from omnifuse.estimator import Estimate
from omnifuse.io.mcap_writer import LIVE_CHUNK_SIZE, LogWriter
from omnifuse.messages import Message, TFMessage, TransformStamped
from omnifuse.vehicle import Vehicle


class RecordingSink:
    """Writes inputs under their role's topic (``config.topics``) and estimates as /omnifuse/odom and /tf."""

    def __init__(self, writer: LogWriter, config: Config) -> None:
        self.writer = writer
        self.topics = config.topics
        self.inputs = 0
        self.estimates = 0
        self.skipped: dict[str, int] = {}
        self._dirty = False

    def on_input(self, role: str, msg: Message) -> None:
        topic = getattr(self.topics, role, None)
        if topic is None:
            self.skipped[role] = self.skipped.get(role, 0) + 1
            return
        self.writer.write(topic, msg, log_time_ns=time.time_ns())
        self.inputs += 1
        self._dirty = True

    def on_estimate(self, estimate: Estimate) -> None:
        odom = estimate.to_odometry()
        now = time.time_ns()
        self.writer.write(self.topics.estimate, odom, log_time_ns=now)
        tf = TransformStamped(odom.stamp_ns, odom.frame_id, odom.child_frame_id, odom.position, odom.orientation)
        self.writer.write(self.topics.tf, TFMessage((tf,)), log_time_ns=now)
        self.estimates += 1
        self._dirty = True

    def flush(self) -> None:
        """Close the open chunk if anything was written since the last call (the live loop calls it when idle)."""
        if self._dirty:
            self.writer.flush()
            self._dirty = False

    def close(self) -> None:
        self.writer.close()

    def counts(self) -> dict[str, Any]:
        return {"inputs": self.inputs, "estimates": self.estimates, "skipped": dict(self.skipped)}


def open_recording(path: str | Path, vehicle: Vehicle, config: Config, *, flush_interval_s: float,
                   listen: str) -> RecordingSink:
    metadata = {"omnifuse": {"command": "live", "version": __version__, "listen": listen},
                "config": {"toml": config_to_toml(config)}}
    writer = LogWriter(path, vehicle=vehicle, metadata=metadata, chunk_size=LIVE_CHUNK_SIZE,
                       flush_interval_s=flush_interval_s)
    return RecordingSink(writer, config)
