"""The live recording: every input and every estimate into a crash-safe MCAP (omnifuse.io's LogWriter and McapSink).

Small chunks (``LIVE_CHUNK_SIZE``), and the open chunk is closed and handed to the OS at least every
``flush_interval_s``: by the writer on each write, and by the live loop through :meth:`RecordingSink.flush` when
no data comes. So after ``kill -9`` ``omnifuse log recover`` gets all but the last chunk. SIGINT/SIGTERM end the
run normally and ``close()`` writes the summary and footer.

The recording is written in place (not to a temporary file renamed at the end): after a crash the data is under
the name the user gave. So an existing file is refused unless ``force`` (:func:`omnifuse.io.outputs.check_output`),
and the same checks as for every output apply. A write error during the run (full disk, a pipe whose reader went
away) stops the recording, not the estimator: one warning line, the messages not recorded are counted, and
``omnifuse live`` exits :data:`EXIT_RECORDING_FAILED` at the end.
"""

from __future__ import annotations

from pathlib import Path

from omnifuse import __version__
from omnifuse.config import Config, config_to_toml
from omnifuse.errors import OmnifuseError
from omnifuse.estimator import Estimate
from omnifuse.io.mcap_writer import LIVE_CHUNK_SIZE, LogWriter
from omnifuse.io.outputs import check_output, write_error
from omnifuse.io.sinks import McapSink
from omnifuse.messages import INPUT_ROLES, Message
from omnifuse.text import warn
from omnifuse.vehicle import Vehicle

EXIT_RECORDING_FAILED = 4
"""Exit code of ``omnifuse live`` when its recording failed during the run (the estimator went on)."""


class RecordingSink(McapSink):
    """:class:`~omnifuse.io.sinks.McapSink` copying every input role, with an idle-time :meth:`flush`.

    A write error ends the recording, never the run: ``error`` holds the one line saying why, ``not_recorded``
    counts the inputs and estimates that came after it."""

    def __init__(self, writer: LogWriter, config: Config, name: str | None = None) -> None:
        topics = config.topics
        super().__init__(writer, topics.estimate, topics.tf, {role: getattr(topics, role) for role in INPUT_ROLES})
        self._dirty = False
        self.name = name or str(writer.path)
        self.error: str | None = None
        self.not_recorded = 0

    def _failed(self, exc: OSError | OmnifuseError) -> None:
        self.error = str(write_error(self.name, exc)) if isinstance(exc, OSError) else str(exc)
        warn(f"{self.error}; the recording stopped here, estimating goes on")

    def on_input(self, role: str, msg: Message) -> None:
        if self.error is not None:
            self.not_recorded += 1
            return
        try:
            super().on_input(role, msg)
        except (OSError, OmnifuseError) as exc:
            self._failed(exc)
        self._dirty = True

    def on_estimate(self, estimate: Estimate) -> None:
        if self.error is not None:
            self.not_recorded += 1
            return
        try:
            super().on_estimate(estimate)
        except (OSError, OmnifuseError) as exc:
            self._failed(exc)
        self._dirty = True

    def flush(self) -> None:
        """Close the open chunk if anything was written since the last call (the live loop calls it when idle)."""
        if self._dirty and self.error is None:
            try:
                self.writer.flush()
            except OSError as exc:
                self._failed(exc)
            self._dirty = False

    def close(self) -> None:
        try:
            super().close()
        except OSError as exc:
            if self.error is None:
                self._failed(exc)

    def counts(self) -> dict[str, object]:
        return {"error": self.error, "not_recorded": self.not_recorded}


def check_recording(path: str | Path, force: bool = False, inputs: tuple[str | Path, ...] = ()) -> Path:
    """The checks of :func:`omnifuse.io.outputs.check_output` for ``-o`` (before the socket is bound); ``inputs``
    (the vehicle and config files) are never overwritten."""
    target = check_output(path, option="-o", force=force, inputs=inputs)
    assert target is not None
    return target


def open_recording(path: str | Path, vehicle: Vehicle, config: Config, *, flush_interval_s: float,
                   listen: str, force: bool = False, inputs: tuple[str | Path, ...] = ()) -> RecordingSink:
    """The recording sink writing ``path``; a file that cannot be written at the start is one clear error."""
    target = check_recording(path, force, inputs)
    metadata = {"omnifuse": {"command": "live", "version": __version__, "listen": listen,
                             "vehicle": vehicle.name, "config": config_to_toml(config)}}
    try:
        writer = LogWriter(target, vehicle=vehicle, metadata=metadata, chunk_size=LIVE_CHUNK_SIZE,
                           flush_interval_s=flush_interval_s)
    except OSError as exc:
        raise write_error(path, exc) from None
    return RecordingSink(writer, config, name=str(path))
