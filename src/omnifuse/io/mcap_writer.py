"""Write MCAP logs of ROS 2 messages (schema ``ros2msg``, messages ``cdr``, zstd chunks) from omnifuse messages.

::

    with LogWriter("out.mcap", vehicle=vehicle, metadata={"scenario": {"name": "square"}}) as log:
        log.write("/imu", imu_msg)                 # the ROS 2 type follows from the dataclass
        log.write("/omnifuse/odom", estimate.to_odometry())

The file opens in Foxglove, ``ros2 bag`` (with the mcap storage plugin), rosbags and mcap-ros2-support, and
carries the vehicle description as the attachment ``vehicle.toml`` (``application/toml``) so it is
self-describing.

Crash safety for live recording: with ``flush_interval_s`` set, the chunk in progress is closed and handed to the
operating system at least that often, so after ``kill -9`` (or a power cut after the OS wrote it) every chunk but
the last is readable; ``omnifuse log recover`` turns such a file back into a complete one.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from omnifuse import __version__
from omnifuse.errors import OmnifuseError
from omnifuse.io.cdr import encode
from omnifuse.io.ros2_types import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    VEHICLE_ATTACHMENT,
    ros_type_of,
    schema_text,
)
from omnifuse.messages import Message
from omnifuse.vehicle import Vehicle, vehicle_to_toml

VEHICLE_MEDIA_TYPE = "application/toml"
DEFAULT_CHUNK_SIZE = 1024 * 1024
LIVE_CHUNK_SIZE = 64 * 1024
"""Smaller chunks for live recording: a crash loses at most one chunk."""


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time


class LeanMcapWriter(Writer):
    """mcap's Writer with a lean ``add_message``: the same bytes (tests compare files), about 4x less time.

    mcap's own ``add_message`` builds a record object and writes it field by field; this packs the record in one
    call. It keeps mcap's bookkeeping (statistics, chunk's message index) exactly as ``Writer.add_message`` does,
    through the attributes mcap 1.6 uses; when they are missing (another mcap version) it falls back to mcap's.
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        builder = getattr(self, "_Writer__chunk_builder", None)
        self._fast = (builder is not None and hasattr(self, "_Writer__statistics")
                      and hasattr(self, "_Writer__chunk_size") and hasattr(self, "_Writer__finalize_chunk")
                      and hasattr(getattr(builder, "record_writer", None), "_buffer"))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer = chunk.record_writer._buffer
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, buffer.tell()))
        chunk.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buffer.write(data)
        if buffer.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]


class LogWriter:
    """An MCAP file being written; use as a context manager (the file is finished on exit, even on an error).

    ``metadata`` maps a metadata record's name to its string key-values; an ``omnifuse`` record with the version
    is always written (keys given under ``"omnifuse"`` are added to it). ``chunk_size`` is the uncompressed size
    [bytes] at which a chunk is closed (default 1 MiB, or 64 KiB with ``flush_interval_s``).
    ``flush_interval_s`` (live recording) also closes the chunk in progress and flushes the file at least that
    often.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        *,
        vehicle: Vehicle | None = None,
        metadata: dict[str, dict[str, str]] | None = None,
        chunk_size: int | None = None,
        flush_interval_s: float | None = None,
    ) -> None:
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise OmnifuseError(f"flush interval must be positive, got {flush_interval_s}")
        self.path = path
        if isinstance(path, str | Path):
            try:
                self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 (closed in close())
            except OSError as exc:
                raise OmnifuseError(f"{path}: cannot write: {exc.strerror or exc}") from None
            self._owns_file = True
        else:
            self._file = path
            self._owns_file = False
        if chunk_size is None:
            chunk_size = DEFAULT_CHUNK_SIZE if flush_interval_s is None else LIVE_CHUNK_SIZE
        self._writer = LeanMcapWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"omnifuse {__version__} (mcap-python)")
        self._channels: dict[str, tuple[int, str]] = {}   # topic -> (channel id, ROS type)
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages_written = 0
        self._closed = False
        if vehicle is not None:
            self.add_attachment(VEHICLE_ATTACHMENT, VEHICLE_MEDIA_TYPE, vehicle_to_toml(vehicle).encode())
        records = {k: dict(v) for k, v in (metadata or {}).items()}
        records["omnifuse"] = {"version": __version__, **records.get("omnifuse", {})}
        for name, values in records.items():
            self.add_metadata(name, values)
        if flush_interval_s is not None:
            self._file.flush()

    # -------------------------------------------------------------------------------------------------- writing
    def channel(self, topic: str, ros_type: str) -> int:
        """The channel id for ``topic`` (registered on first use, with the schema of ``ros_type``)."""
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != ros_type:
                raise OmnifuseError(f"topic {topic} already carries {known[1]}, cannot also write {ros_type}")
            return known[0]
        schema_id = self._schemas.get(ros_type)
        if schema_id is None:
            schema_id = self._writer.register_schema(ros_type, SCHEMA_ENCODING, schema_text(ros_type))
            self._schemas[ros_type] = schema_id
        channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._channels[topic] = (channel_id, ros_type)
        self._sequence[channel_id] = 0
        return channel_id

    def write(self, topic: str, msg: Message, log_time_ns: int | None = None) -> None:
        """Append ``msg`` on ``topic``; the log time defaults to the message's stamp."""
        self.write_raw(topic, ros_type_of(msg), encode(msg), msg.stamp_ns if log_time_ns is None else log_time_ns)

    def write_raw(self, topic: str, ros_type: str, data: bytes, log_time_ns: int) -> None:
        """Append already serialised CDR bytes of ``ros_type`` (copying a channel without decoding it)."""
        if self._closed:
            raise OmnifuseError(f"{self.path}: log already closed")
        channel_id = self.channel(topic, ros_type)
        seq = self._sequence[channel_id]
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(channel_id, int(log_time_ns), data, int(log_time_ns), seq)
        self.messages_written += 1
        if self._flush_interval_s is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval_s:
                self.flush()
                self._last_flush = now

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        self._writer.add_attachment(time.time_ns(), log_time_ns, name, media_type, data)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written so far to the operating system."""
        self._writer.flush()

    # ------------------------------------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
        finally:
            if self._owns_file:
                self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
