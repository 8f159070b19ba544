"""Write MCAP logs of ROS 2 messages (schema ``ros2msg``, messages ``cdr``, zstd chunks) from omnifuse messages.

::

    with LogWriter("out.mcap", vehicle=vehicle, metadata={"scenario": {"name": "square"}}) as log:
        log.write("/imu", imu_msg)                 # the ROS 2 type follows from the dataclass
        log.write("/omnifuse/odom", estimate.to_odometry())

The file opens in Foxglove, ``ros2 bag`` (with the mcap storage plugin), rosbags and mcap-ros2-support, and
carries the vehicle description as the attachment ``vehicle.toml`` (``application/toml``) so it is
self-describing.

Speed (a replay's ``-o``): messages are packed straight into the chunk's buffer (:class:`LeanMcapWriter`), and
the messages always written together, an estimate's /omnifuse/odom and /tf, with one ``struct`` call for both
(:meth:`LogWriter.group`, :class:`MessageGroup`), or many such groups at once from rows a caller packed with
numpy (:meth:`MessageGroup.write_rows`: the bookkeeping in bulk, the index entries as uint64 runs; rows from
:meth:`MessageGroup.rows` are packed where they go in the open chunk, other rows copied there once;
``omnifuse.io.sinks.McapSink`` holds estimates back for it, through :attr:`LogWriter.deferred`); the chunks'
CRC-32 is ISA-L's when the ``isal`` package is installed. The file stays byte for byte what mcap's own Writer
makes of the same messages at the same zstd level (tests/io/test_mcap_writer.py). The chunks are compressed at
zstd level :data:`ZSTD_LEVEL` (1; mcap's default is 3): on replay outputs level 1 takes 0.57-0.71 of level 3's
compression time for 0.99-1.01 of its size (``tools/bench_output.py --codecs-of OUT.mcap``); zstd is still most
of what an estimate costs.

Crash safety for live recording: with ``flush_interval_s`` set, the chunk in progress is closed and handed to the
operating system at least that often, so after ``kill -9`` (or a power cut after the OS wrote it) every chunk but
the last is readable; ``omnifuse log recover`` turns such a file back into a complete one.
"""

from __future__ import annotations

import struct
import sys
import time
from array import array
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
import zstandard
from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, ChunkIndex, Schema
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType, IndexType, Writer

try:  # ISA-L's CRC-32 (the same checksum as zlib's, about 10x faster: a chunk's CRC is a tenth of its zstd)
    from isal.isal_zlib import crc32
except ImportError:  # the [fast] extra not installed
    from zlib import crc32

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
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size
_INDEX_HEAD = struct.Struct("<BQHI")      # opcode, record length, channel id, length of the (time, offset) pairs
ZSTD_LEVEL = 1
"""The zstd level of :class:`LogWriter`'s chunks (every zstd reader reads any level)."""
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start and end time, size, CRC, compression's length
_U64 = struct.Struct("<Q")
_RUN = 16  # write_rows: rows from this many on in bulk, fewer one by one
_HEAD_CONSTANTS = struct.Struct("<BQH")  # _MESSAGE_HEAD's first fields (a group's are the same in every row)
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 0x05, 0x06, 0x07
_MCAP_WRITER_ATTRIBUTES = ("statistics", "chunk_size", "finalize_chunk", "compression", "enable_crcs",
                           "enable_data_crcs", "flush", "stream", "record_builder", "index_types", "chunk_indices")
"""mcap 1.6's private Writer attributes the lean path uses (without all of them it leaves mcap's path alone)."""
_BIG_ENDIAN = sys.byteorder == "big"


class _ChannelIndex:
    """A chunk's message index of one channel, packed in one piece (mcap's ``MessageIndex.write`` packs every
    entry with two calls): the same bytes.

    ``entries`` are Python ints (log time, offset, log time, offset, ...), ``blocks`` runs of pairs booked in bulk
    (:meth:`MessageGroup.write_rows`): ``(i, pairs)``, little-endian uint64 pairs that come after ``entries[:i]``
    (``i`` ascending)."""

    __slots__ = ("blocks", "channel_id", "entries")

    def __init__(self, channel_id: int, entries: list[int], blocks: Sequence[tuple[int, np.ndarray]] = ()) -> None:
        self.channel_id = channel_id
        self.entries = entries
        self.blocks = blocks

    def _flat(self) -> list[int]:
        """Every log time and offset, in order, as Python ints."""
        if not self.blocks:
            return self.entries
        out: list[int] = []
        at = 0
        for i, pairs in self.blocks:
            out += self.entries[at:i]
            out += pairs.tolist()
            at = i
        return out + self.entries[at:]

    @property
    def records(self) -> list[tuple[int, int]]:
        """(log time, offset) pairs, as mcap's ``MessageIndex.records``."""
        flat = self._flat()
        return list(zip(flat[0::2], flat[1::2], strict=True))

    def write(self, stream: RecordBuilder) -> None:
        pieces: list[bytes] = []
        at = 0
        for i, pairs in (*self.blocks, (len(self.entries), None)):
            if i > at:
                ints = array("Q", self.entries[at:i])
                if _BIG_ENDIAN:
                    ints.byteswap()
                pieces.append(ints.tobytes())
                at = i
            if pairs is not None:
                pieces.append(pairs.tobytes())  # little-endian already
        data = b"".join(pieces)
        size = len(data)
        stream.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + size, self.channel_id, size))
        stream.write(data)


MAX_LOG_TIME_NS = 2**64 - 1
"""The largest log time an MCAP message record holds (unsigned 64-bit nanoseconds)."""


class _Chunk:
    """The chunk being built, in one growing ``bytearray``: what mcap 1.6's ``ChunkBuilder`` is to its ``Writer``
    (``count``, ``end``, ``reset``, ``num_messages``, the message times and ``message_indices``), with messages
    packed straight into the buffer.

    ``entries`` keeps one list per channel for the whole file (cleared per chunk, so a writer may hold on to it),
    ``blocks`` one list of runs booked in bulk per channel (:class:`_ChannelIndex`; a channel's first entry in a
    chunk is always in ``entries``, so that ``entries`` is empty exactly while the channel has none);
    ``order`` is the channels in the order of their first message in this chunk (mcap's index order)."""

    __slots__ = ("blocks", "buffer", "entries", "message_end_time", "message_start_time", "num_messages", "order",
                 "used")

    def __init__(self) -> None:
        self.buffer = bytearray(64 * 1024)
        self.used = 0
        self.num_messages = 0
        self.message_start_time = 0
        self.message_end_time = 0
        self.entries: dict[int, list[int]] = {}
        self.blocks: dict[int, list[tuple[int, np.ndarray]]] = {}
        self.order: list[int] = []

    @property
    def count(self) -> int:
        return self.used

    @property
    def message_indices(self) -> dict[int, _ChannelIndex]:
        return {c: _ChannelIndex(c, self.entries[c], self.blocks.get(c, ())) for c in self.order}

    def channel_entries(self, channel_id: int) -> list[int]:
        entries = self.entries.get(channel_id)
        if entries is None:
            entries = self.entries[channel_id] = []
        return entries

    def channel_blocks(self, channel_id: int) -> list[tuple[int, np.ndarray]]:
        blocks = self.blocks.get(channel_id)
        if blocks is None:
            blocks = self.blocks[channel_id] = []
        return blocks

    def room(self, size: int) -> int:
        """The offset at which ``size`` more bytes fit (the buffer grown if needed)."""
        end = self.used + size
        if end > len(self.buffer):
            grown = bytes(max(end, 2 * len(self.buffer)) - len(self.buffer))
            try:
                self.buffer.extend(grown)
            except BufferError:  # a view of it still held (MessageGroup.rows' after a failure): a new buffer
                self.buffer = self.buffer + grown
        return self.used

    def write(self, data: bytes | bytearray | memoryview) -> None:
        start = self.room(len(data))
        self.used = start + len(data)
        self.buffer[start:self.used] = data

    def _record(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self.write(builder.end())

    add_schema = _record
    add_channel = _record

    def add_message(self, message: McapMessage) -> None:  # mcap's ChunkBuilder interface (LeanMcapWriter packs)
        if self.num_messages == 0 or message.log_time < self.message_start_time:
            self.message_start_time = message.log_time
        if message.log_time > self.message_end_time:
            self.message_end_time = message.log_time
        entries = self.channel_entries(message.channel_id)
        if not entries:
            self.order.append(message.channel_id)
        entries += (message.log_time, self.used)
        self.num_messages += 1
        builder = RecordBuilder()
        message.write(builder)
        self.write(builder.end())

    def end(self) -> bytes:
        with memoryview(self.buffer) as view:
            data = bytes(view[:self.used])
        self.used = 0
        return data

    def reset(self) -> None:
        self.used = 0
        self.num_messages = 0
        self.message_start_time = 0
        self.message_end_time = 0
        blocks = self.blocks
        for channel_id in self.order:
            self.entries[channel_id].clear()
            if channel_id in blocks:
                blocks[channel_id].clear()
        self.order.clear()


class LeanMcapWriter(Writer):
    """mcap's Writer with a lean message path: the same bytes (tests compare files), several times less time.

    mcap's own ``add_message`` builds a record object and writes it field by field, and its chunk's message index
    packs every entry with two calls; here the chunk is one ``bytearray`` (:class:`_Chunk`) a message is packed
    into with one call, and an index is packed in one piece. It keeps mcap's bookkeeping (statistics, chunk
    times and index order) exactly as ``Writer.add_message`` does, through the attributes mcap 1.6 uses; when they
    are missing (another mcap version) it falls back to mcap's own path (``chunk`` is then None).
    """

    def __init__(self, *args: object, zstd_level: int = 3, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.chunk: _Chunk | None = None
        if not (isinstance(getattr(self, "_Writer__chunk_builder", None), ChunkBuilder)
                and all(hasattr(self, "_Writer__" + name) for name in _MCAP_WRITER_ATTRIBUTES)):
            return
        self.chunk = _Chunk()
        self._Writer__chunk_builder = self.chunk
        self.statistics = self._Writer__statistics  # type: ignore[attr-defined]
        self.chunk_size: int = self._Writer__chunk_size  # type: ignore[attr-defined]
        self.finalize_chunk = self._Writer__finalize_chunk  # type: ignore[attr-defined]
        compression = self._Writer__compression  # type: ignore[attr-defined]
        compressor = {CompressionType.ZSTD: ("zstd", lambda: zstandard.ZstdCompressor(level=zstd_level).compress),
                      CompressionType.NONE: ("", lambda: bytes)}.get(compression)
        if compressor is not None and not self._Writer__enable_data_crcs:  # type: ignore[attr-defined]
            # mcap's name-mangled call self.__finalize_chunk() finds this instance attribute first
            self._compression, self._compress = compressor[0], compressor[1]()
            self._Writer__finalize_chunk = self.finalize_chunk = self._finalize_chunk

    def _finalize_chunk(self) -> None:
        """mcap 1.6's ``Writer.__finalize_chunk`` (the same records, bytes and chunk index), with one reused zstd
        compressor (mcap makes one per chunk: a third of its time for 1 MiB chunks; the same bytes), the chunk
        compressed and checksummed straight from the buffer and written to the file without a copy. As mcap's,
        the chunk is taken out of the builder before anything is written (a failed write loses it, never writes
        it twice)."""
        chunk = self.chunk
        assert chunk is not None
        if chunk.num_messages == 0:
            return
        self.statistics.chunk_count += 1
        size = chunk.used
        with memoryview(chunk.buffer) as whole, whole[:size] as data:
            compressed = self._compress(data)
            crc = crc32(data) if self._Writer__enable_crcs else 0  # type: ignore[attr-defined]
        start_time, end_time = chunk.message_start_time, chunk.message_end_time
        indexes: list[tuple[int, bytes]] = []
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for channel_id, channel_index in chunk.message_indices.items():
                builder = RecordBuilder()
                channel_index.write(builder)
                indexes.append((channel_id, builder.end()))
        chunk.reset()
        self._Writer__flush()  # type: ignore[attr-defined]
        stream = self._Writer__stream  # type: ignore[attr-defined]
        chunk_start = stream.tell()
        name = self._compression.encode()
        head = _CHUNK_HEAD.pack(_OP_CHUNK, 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(compressed), start_time, end_time,
                                size, crc, len(name)) + name + _U64.pack(len(compressed))
        stream.write(head)
        stream.write(compressed)
        index = ChunkIndex(message_start_time=start_time, message_end_time=end_time, chunk_start_offset=chunk_start,
                           chunk_length=len(head) + len(compressed), message_index_offsets={},
                           message_index_length=sum(len(record) for _, record in indexes),
                           compression=self._compression, compressed_size=len(compressed), uncompressed_size=size)
        at = chunk_start + index.chunk_length
        for channel_id, record in indexes:
            index.message_index_offsets[channel_id] = at
            at += len(record)
        stream.write(b"".join(record for _, record in indexes))
        self._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]

    @property
    def _fast(self) -> bool:
        return self.chunk is not None

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        chunk = self.chunk
        if chunk is None:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self.statistics
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        entries = chunk.entries.get(channel_id)
        if entries is None:
            entries = chunk.channel_entries(channel_id)
        if not entries:
            chunk.order.append(channel_id)
        size = len(data)
        offset = chunk.room(_MESSAGE_HEAD_SIZE + size)
        entries += (log_time, offset)
        chunk.num_messages += 1
        buffer = chunk.buffer
        _MESSAGE_HEAD.pack_into(buffer, offset, _OP_MESSAGE, 22 + size, channel_id, sequence, log_time, publish_time)
        start = offset + _MESSAGE_HEAD_SIZE
        chunk.used = end = start + size
        buffer[start:end] = data
        if end > self.chunk_size:
            self.finalize_chunk()


class MessageGroup:
    """One or two messages of fixed layouts, always written together with one log time (an estimate's
    /omnifuse/odom and /tf): both records packed into the chunk with one ``struct`` call.

    ``parts`` are ``(topic, ros_type, payload_format)``, the format a little-endian ``struct`` format (``<``
    first) of the whole CDR payload; :meth:`write` takes the log time and each part's payload values. The file is
    byte for byte the one :meth:`LogWriter.write_raw` of each payload would give (the same sequence numbers,
    statistics, chunk boundaries and indexes; tests/io/test_mcap_writer.py compares them).
    """

    def __init__(self, log: LogWriter, parts: Sequence[tuple[str, str, str]]) -> None:
        if not 1 <= len(parts) <= 2:
            raise ValueError("a message group has one or two parts")
        if len(parts) == 2 and parts[0][0] == parts[1][0]:  # a configuration's topics: the writer's own error
            topic, first, second = parts[0][0], parts[0][1], parts[1][1]
            raise OmnifuseError(f"topic {topic} already carries {first}, cannot also write {second}" if first != second
                                else f"topic {topic} is given for two outputs of {first}")
        self._log = log
        self._parts = list(parts)
        self._payloads = [struct.Struct(fmt) for _, _, fmt in parts]
        self._channels: list[int] = []  # registered by the first write, part by part, as write_raw would
        self._entries: list[list[int]] = []  # the chunk's index entries of each channel (lists kept per file)
        self._blocks: list[list[tuple[int, np.ndarray]]] = []  # and its runs booked in bulk (_Chunk.blocks)
        self._in_place: tuple[np.ndarray, _Chunk, int] | None = None  # rows(): the rows in the chunk, where
        self._lengths = [22 + p.size for p in self._payloads]  # each message record's length field
        record = "BQHIQQ"  # a message record's head; "<": no alignment, so the formats concatenate
        self._struct = struct.Struct("<" + "".join(record + fmt.lstrip("<") for _, _, fmt in parts))
        self._size = self._struct.size
        self._l1 = self._lengths[0]
        self._l2 = self._lengths[-1]
        self._second = _MESSAGE_HEAD_SIZE + self._payloads[0].size  # offset of the second record
        # Packed in one piece only when no chunk would close between the records (mcap checks after each).
        self._cut = self._second if len(parts) == 2 else 0
        self.write = self._write1 if len(parts) == 1 else self._write2  # type: ignore[method-assign]

    def write(self, log_time: int, *payloads: tuple) -> None:
        """Append the group's messages at ``log_time``, one payload tuple per part."""

    @property
    def row_size(self) -> int:
        """The bytes of one group's records (:meth:`write_rows`' row)."""
        return self._size

    @property
    def payload_offsets(self) -> tuple[int, ...]:
        """Where each part's CDR payload starts in a row (after its message record's head)."""
        return (_MESSAGE_HEAD_SIZE, self._second + _MESSAGE_HEAD_SIZE)[:len(self._parts)]

    @property
    def started(self) -> bool:
        """True once the first :meth:`write` registered the channels (:meth:`write_rows` needs them)."""
        return bool(self._channels)

    def rows(self, n: int) -> np.ndarray:
        """An ``(n, row_size)`` uint8 array for :meth:`write_rows`' rows, of undefined content: in the open chunk's
        buffer, where the next ``n`` groups go, when they will all pack there whole (then :meth:`write_rows` of
        it, with nothing written in between, books them without copying them), else a new one. Requires
        :attr:`started`."""
        self._in_place = None
        log = self._log
        writer = log._writer
        chunk = writer.chunk
        size = self._size
        if (n <= 0 or chunk is None or log._closed or log._flush_interval_s is not None
                or chunk.used + (n - 1) * size + self._cut > writer.chunk_size):
            return np.empty((n, size), np.uint8)
        start = chunk.room(n * size)
        rows = np.frombuffer(chunk.buffer, np.uint8, n * size, start).reshape(n, size)
        self._in_place = (rows, chunk, start)
        return rows

    def write_rows(self, log_times: np.ndarray, rows: np.ndarray,
                   between: Sequence[tuple[int, str, Message]] = ()) -> None:
        """Append ``len(log_times)`` groups at once: row ``i`` of ``rows`` (uint8, ``row_size`` bytes a row) holds
        group ``i``'s payloads at :attr:`payload_offsets`, its message heads are filled in here; ``log_times``
        (int64, 0 or more) one log time a group. ``between``: ``(i, topic, message)``, ``i`` ascending, each
        written with :meth:`LogWriter.write` just before row ``i`` (``len(log_times)``: after the last), on
        other topics than the group's. Requires :attr:`started`.

        The file is byte for byte that of one :meth:`write` a group and the writes between (what :meth:`_write2`
        books for one group, booked here for every run of groups that fits in the open chunk: one copy into
        the chunk, the index entries, statistics and sequence numbers in bulk; a short run row by row); a group
        whose records a chunk closes between goes part by part, as with :meth:`write`. Rows from :meth:`rows` in
        the chunk are booked where they are (a copy of them is written otherwise)."""
        n = len(log_times)
        log = self._log
        writer = log._writer
        in_place, self._in_place = self._in_place, None
        if in_place is not None and in_place[0] is rows:
            if (not between and writer.chunk is in_place[1] and in_place[1].used == in_place[2] and n
                    and len(rows) == n and log.deferred is None and not log._closed and int(log_times.min()) >= 0):
                times = log_times.astype(np.uint64)
                self._heads(times, rows)
                self._place_run(times, memoryview(b""), 0, n, in_place=True)
                return
            rows = rows.copy()  # (the writes below go where it lies)
        if (log._closed or writer.chunk is None or not self._channels or log._flush_interval_s is not None
                or log.deferred is not None or (n and int(log_times.min()) < 0)):
            at = 0  # the part-by-part path, which also says why it cannot write
            for i, topic, message in (*between, (n, None, None)):
                for k in range(at, i):
                    self._write_row_each(int(log_times[k]), rows[k])
                at = max(at, i)
                if topic is not None:
                    log.write(topic, message)
            return
        times = log_times.astype(np.uint64)
        self._heads(times, rows)
        self._place(times, log_times.tolist(), rows, memoryview(rows.reshape(-1)), between)

    def _heads(self, times: np.ndarray, rows: np.ndarray) -> None:
        """The message heads of rows at ``times`` (uint64), the sequence numbers counted on from the log's."""
        seqs = self._log._sequence
        n = len(times)
        at = 0
        for channel_id, length in zip(self._channels, self._lengths, strict=False):
            # every row's heads: opcode, length, channel, sequence numbers counted on from the log's, log and
            # publish time (each field a one-dimensional view: numpy copies it in one loop, not one a row)
            rows[:, at:at + 11] = np.frombuffer(_HEAD_CONSTANTS.pack(_OP_MESSAGE, length, channel_id), np.uint8)
            seq = seqs[channel_id]
            rows[:, at + 11:at + 15].view("<u4")[:, 0] = np.arange(seq, seq + n, dtype=np.uint32)
            rows[:, at + 15:at + 23].view("<u8")[:, 0] = times
            rows[:, at + 23:at + 31].view("<u8")[:, 0] = times
            at = self._second

    def _place_run(self, times: np.ndarray, flat: memoryview, a: int, b: int, in_place: bool = False) -> None:
        """Rows ``a`` to ``b`` (heads filled) into the chunk: each run that fits in one copy, booked in bulk
        (``in_place``: rows already where they go in the chunk, :meth:`rows`', all in one run)."""
        log = self._log
        writer = log._writer
        seqs = log._sequence
        channels = self._channels
        size = self._size
        cut = self._cut
        stats = writer.statistics
        counts = stats.channel_message_counts
        parts = len(channels)
        i = a
        while i < b:
            chunk = writer.chunk
            room = writer.chunk_size - cut - chunk.used  # a group packs whole while its first record ends in it
            if room < 0:  # a chunk closes between this group's records: part by part
                self._write_row_each(int(times[i]), flat[i * size:(i + 1) * size])
                i += 1
                continue
            k = min(b - i, room // size + 1)
            block = times[i:i + k]
            start = chunk.used
            offsets = np.arange(start, start + k * size, size, dtype=np.uint64)
            if not in_place:
                chunk.room(k * size)
                with memoryview(chunk.buffer) as whole:  # (a bytearray's slice assignment from another object
                    whole[start:start + k * size] = flat[i * size:(i + k) * size]  # copies it twice)
            chunk.used = end = start + k * size
            first, last = int(block.min()), int(block.max())
            first_time = int(block[0])
            if chunk.num_messages == 0 or first < chunk.message_start_time:
                chunk.message_start_time = first
            if last > chunk.message_end_time:
                chunk.message_end_time = last
            chunk.num_messages += parts * k
            for channel_id, entries, blocks, shift in zip(channels, self._entries, self._blocks, (0, self._second),
                                                          strict=False):
                if not entries:
                    chunk.order.append(channel_id)
                entries += (first_time, start + shift)  # the first in the list (_Chunk), the rest in bulk
                if k > 1:
                    pairs = np.empty((k - 1, 2), "<u8")
                    pairs[:, 0] = block[1:]
                    pairs[:, 1] = offsets[1:] + shift if shift else offsets[1:]
                    blocks.append((len(entries), pairs))
                seqs[channel_id] += k
                counts[channel_id] += k
            if stats.message_count == 0 or first < stats.message_start_time:
                stats.message_start_time = first
            if last > stats.message_end_time:
                stats.message_end_time = last
            stats.message_count += parts * k
            log.messages_written += parts * k
            i += k
            if end > writer.chunk_size:
                writer.finalize_chunk()

    def _place(self, times: np.ndarray, log_times: list[int], rows: np.ndarray, flat: memoryview,
               between: Sequence[tuple[int, str, Message]]) -> None:
        """The rows (heads filled) into the chunk, with the writes between: a run of many rows in bulk
        (:meth:`_place_run`), a short one row by row, here inline (a call a row would cost as much as the row);
        the row by row bookkeeping is :meth:`_write2`'s."""
        log = self._log
        writer = log._writer
        seqs = log._sequence
        size = self._size
        cut = self._cut
        stats = writer.statistics
        counts = stats.channel_message_counts
        parts = list(zip(self._channels, self._entries, (0, self._second), strict=False))
        n_parts = len(parts)
        n = len(log_times)
        at = 0
        for until, topic, message in (*between, (n, None, None)):
            if until - at >= _RUN:
                self._place_run(times, flat, at, until)
                at = until
            while at < until:
                log_time = log_times[at]
                chunk = writer.chunk
                start = chunk.used
                if start + cut > writer.chunk_size:
                    self._write_row_each(log_time, rows[at])
                    at += 1
                    continue
                end = start + size
                if end > len(chunk.buffer):
                    chunk.room(size)
                chunk.buffer[start:end] = flat[at * size:(at + 1) * size]
                chunk.used = end
                if chunk.num_messages == 0 or log_time < chunk.message_start_time:
                    chunk.message_start_time = log_time
                if log_time > chunk.message_end_time:
                    chunk.message_end_time = log_time
                chunk.num_messages += n_parts
                for channel_id, entries, shift in parts:
                    if not entries:
                        chunk.order.append(channel_id)
                    entries += (log_time, start + shift)
                    seqs[channel_id] += 1
                    counts[channel_id] += 1
                if stats.message_count == 0 or log_time < stats.message_start_time:
                    stats.message_start_time = log_time
                if log_time > stats.message_end_time:
                    stats.message_end_time = log_time
                stats.message_count += n_parts
                log.messages_written += n_parts
                at += 1
                if end > writer.chunk_size:
                    writer.finalize_chunk()
            if topic is not None:
                log.write(topic, message)

    def _write_row_each(self, log_time: int, row: np.ndarray | memoryview) -> None:
        """One row of :meth:`write_rows`, part by part through write_raw."""
        data = bytes(row)
        at = 0
        for (topic, ros_type, _), payload in zip(self._parts, self._payloads, strict=True):
            start = at + _MESSAGE_HEAD_SIZE
            self._log.write_raw(topic, ros_type, data[start:start + payload.size], log_time)
            at = self._second

    def _fits(self) -> _Chunk | None:
        """The chunk to pack into, or None for the part-by-part path (another mcap; a chunk closing between the
        records; a closed log, which that path reports; a flush interval, which write_raw checks after each
        message: live recording, bounded by real time)."""
        log = self._log
        chunk = log._writer.chunk
        if (log._closed or chunk is None or chunk.used + self._cut > log._writer.chunk_size
                or log._flush_interval_s is not None or log.deferred is not None):
            return None
        return chunk

    def _write_each(self, log_time: int, payloads: tuple[tuple, ...]) -> None:
        """Part by part through write_raw: the first write (which registers each schema and channel just before
        its first message, as without the group), another mcap, a chunk closing between the records."""
        for (topic, ros_type, _), fmt, values in zip(self._parts, self._payloads, payloads, strict=True):
            self._log.write_raw(topic, ros_type, fmt.pack(*values), log_time)
        if not self._channels:
            self._channels = [self._log.channel(topic, ros_type) for topic, ros_type, _ in self._parts]
            chunk = self._log._writer.chunk
            if chunk is not None:
                self._entries = [chunk.channel_entries(c) for c in self._channels]
                self._blocks = [chunk.channel_blocks(c) for c in self._channels]

    def _write1(self, log_time: int, first: tuple) -> None:
        chunk = self._fits() if self._channels else None
        if chunk is None:
            self._write_each(log_time, (first,))
            return
        log = self._log
        seqs = log._sequence
        (c1,) = self._channels
        s1 = seqs[c1]
        offset = chunk.room(self._struct.size)
        self._struct.pack_into(chunk.buffer, offset, _OP_MESSAGE, self._lengths[0], c1, s1, log_time, log_time,
                               *first)
        seqs[c1] = s1 + 1
        self._commit(chunk, log_time, offset, 1)

    def _write2(self, log_time: int, first: tuple, second: tuple) -> None:
        # The hot path of a replay with -o: everything inline (each call costs about as much as a line here).
        log = self._log
        writer = log._writer
        chunk = writer.chunk
        if (log._closed or chunk is None or not self._channels or chunk.used + self._cut > writer.chunk_size
                or log._flush_interval_s is not None or log.deferred is not None):
            self._write_each(log_time, (first, second))
            return
        seqs = log._sequence
        c1, c2 = self._channels
        s1 = seqs[c1]
        s2 = seqs[c2]
        offset = chunk.used
        end = offset + self._size
        if end > len(chunk.buffer):
            chunk.room(self._size)
        buffer = chunk.buffer
        self._struct.pack_into(buffer, offset, _OP_MESSAGE, self._l1, c1, s1, log_time, log_time, *first,
                               _OP_MESSAGE, self._l2, c2, s2, log_time, log_time, *second)
        seqs[c1] = s1 + 1
        seqs[c2] = s2 + 1
        chunk.used = end
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        chunk.num_messages += 2
        entries = self._entries
        if not entries[0]:
            chunk.order.append(c1)
        entries[0] += (log_time, offset)
        if not entries[1]:
            chunk.order.append(c2)
        entries[1] += (log_time, offset + self._second)
        stats = writer.statistics
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.message_count += 2
        counts = stats.channel_message_counts
        counts[c1] += 1
        counts[c2] += 1
        log.messages_written += 2
        if end > writer.chunk_size:
            writer.finalize_chunk()

    def _commit(self, chunk: _Chunk, log_time: int, offset: int, n: int) -> None:
        """The bookkeeping of ``n`` records packed at ``offset``: what LeanMcapWriter.add_message does for each."""
        log = self._log
        writer = log._writer
        stats = writer.statistics
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.message_count += n
        counts = stats.channel_message_counts
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        chunk.num_messages += n
        at = offset
        for channel_id, entries in zip(self._channels[:n], self._entries, strict=False):
            counts[channel_id] += 1
            if not entries:
                chunk.order.append(channel_id)
            entries += (log_time, at)
            at = offset + self._second
        chunk.used = end = offset + self._struct.size
        log.messages_written += n
        if end > writer.chunk_size:
            writer.finalize_chunk()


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
        self._writer = LeanMcapWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                      zstd_level=ZSTD_LEVEL)
        self._writer.start(profile="ros2", library=f"omnifuse {__version__} (mcap-python)")
        self._channels: dict[str, tuple[int, str]] = {}   # topic -> (channel id, ROS type)
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages_written = 0
        self._closed = False
        self.deferred: Callable[[], None] | None = None
        """Writes held back by a writer of this log (McapSink's batch of estimates): called, after being set to
        None, before anything else is written, so that the file holds everything in the order it was given."""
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
        self._settle()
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
        if self.deferred is not None:
            self._settle()
        if self._closed:
            raise OmnifuseError(f"{self.path}: log already closed")
        log_time = int(log_time_ns)
        if not 0 <= log_time <= MAX_LOG_TIME_NS:  # checked before anything is booked (an index entry, a count)
            raise OmnifuseError(f"{topic}: log time {log_time} ns cannot be stored in MCAP (0 to 2^64 - 1 ns)")
        channel_id = self.channel(topic, ros_type)
        seq = self._sequence[channel_id]
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(channel_id, log_time, data, log_time, seq)
        self.messages_written += 1
        self._after_write()

    def group(self, parts: Sequence[tuple[str, str, str]]) -> MessageGroup:
        """A :class:`MessageGroup` of ``(topic, ros_type, payload_format)`` parts on this log."""
        return MessageGroup(self, parts)

    def _settle(self) -> None:
        """Write what :attr:`deferred` holds back, before anything else."""
        deferred = self.deferred
        if deferred is not None:
            self.deferred = None
            deferred()

    def _after_write(self) -> None:
        if self._flush_interval_s is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval_s:
                self.flush()
                self._last_flush = now

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        self._settle()
        self._writer.add_attachment(time.time_ns(), log_time_ns, name, media_type, data)

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        self._settle()
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written so far to the operating system."""
        self._settle()
        self._writer.flush()

    # ------------------------------------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Finish the file (summary, indexes, footer). Safe to call twice."""
        if self._closed:
            return
        try:
            self._settle()
        finally:  # finished even when the held-back writes fail (a full disk), as after a failed write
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
