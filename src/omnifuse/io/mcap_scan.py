"""Walk an MCAP file record by record: fast on a sound file, and recovering what is readable from a damaged one.

Why not only ``mcap.reader``: its seeking reader yields nothing from a truncated file, and its non-seeking reader
stops at the first damaged record and builds a Python object per message. This walker reads the data section in
file order, decompresses one chunk at a time (bounded memory), hands out the raw message bytes of the
wanted channels only, and on damage

- truncated file: decompresses the cut chunk as far as its bytes go and keeps every complete message in it;
- a chunk whose CRC or compression is broken: drops that chunk (its bytes cannot be trusted), counts its messages
  from the message index records that follow it, and carries on;
- unreadable bytes (a broken record length): searches forward for the next plausible chunk and carries on.

Every loss is recorded as a :class:`Damage` (where, how many bytes, how many messages when knowable). The rare
records (schemas, channels, attachments, metadata, summary) are parsed with mcap's own record classes. A chunk's
message records are found at once (numpy) from the message index records after it, where every record they
point to checks out as the one walking the records one by one would meet next; else (and for what follows them)
the records are walked one by one: the index is a hint, never trusted.

Messages come out in log-time order: each chunk is sorted by log time and merged with what is pending from earlier
chunks, releasing only messages older than every chunk not yet read (known from the summary's chunk indexes; for
a file without summary, the next chunk's start time, which is exact for files written in time order). At most
``MAX_PENDING`` messages are held back, so memory stays bounded on any file.
"""

from __future__ import annotations

import struct
import zlib
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap import records as mr
from mcap.data_stream import ReadDataStream

from omnifuse.errors import OmnifuseError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = range(1, 9)
OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET = range(9, 15)
OP_DATA_END = 15
_KNOWN_OPS = frozenset(range(1, 16))
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")             # channel id, sequence, log time, publish time
_MSG_RECORD_HEAD = struct.Struct("<BQH4xQ8x")  # opcode, length, channel id, (sequence), log time, (publish time)
_CHUNK_HEAD = struct.Struct("<QQQII")     # start, end, uncompressed size, uncompressed crc, compression length
_U64 = struct.Struct("<Q")
_INDEX_HEAD = struct.Struct("<BQHI")       # a message index record: opcode, length, channel id, pairs' byte length
_FOOTER_LEN = 9 + 20
_MAX_ATTACHMENT_KEPT = 16 * 1024 * 1024
_SCAN_BLOCK = 1 << 20
_RESYNC_OPS = (bytes([OP_CHUNK]), bytes([OP_DATA_END]), bytes([OP_ATTACHMENT]), bytes([OP_METADATA]))
_MAX_RESYNC_METADATA = 1 << 20
MIN_INDEXED = 64
"""Fewer messages in a chunk than this are walked one by one: not worth the numpy calls of :meth:`McapWalker.
_indexed_records`."""
MAX_PENDING = 250_000
"""Messages held back for log-time ordering at most; beyond it the oldest go out anyway (bounded memory even when
a file's chunks overlap in time across its whole length)."""

SIZE_ESTIMATE_DISCOUNT = 0.75
"""Losses no index counts are estimated from the lost bytes and the file's bytes per message, and reported as
"at least": the estimate is discounted by a quarter so that the spread of message sizes keeps it below the truth."""

RawMessage = tuple[int, int, bytes | memoryview]
"""(log time [ns], channel id, CDR bytes): bytes from a chunk, a memoryview for a message outside chunks (bytes
where one was held back for ordering together with a chunk's)."""

_MAX_DEAD_SHARE = 2
"""A buffer of held messages' own bytes is copied again (what its held messages use only) once it is more than this
many times as big as that: released messages' bytes are let go (bounded memory)."""
_MERGED_ANYWAY = 16 * 1024
"""Own buffers up to this many bytes in all are merged whole by :meth:`Records.compact` where nothing is sliced
out of a chunk: loose messages held back one by one end up in a few buffers, not one each."""
_KEPT, _WHOLE, _SLICED = 0, 1, 2  # what Records.compact does with a buffer


class Records:
    """Messages as arrays, in their order: ``times`` (uint64 log times), ``channels`` and where each one's bytes lie,
    ``starts`` to ``ends`` (int64) in ``bufs[src[k]]`` (``src`` None: all in ``bufs[0]``), the decompressed chunks
    they came from. What :meth:`McapWalker.tables` hands out: a reader that takes the messages' bytes in bulk
    (:mod:`omnifuse.io.cdr_bulk`) slices them out with numpy, no Python object per message; :meth:`tuples` gives
    the same messages as :data:`RawMessage` (what :meth:`McapWalker.batches` hands out).

    The first ``own`` buffers hold held-back messages' own bytes only (copies :meth:`compact` made, loose messages'
    records), the rest are whole chunks: :meth:`compact` copies a message out of its chunk once."""

    __slots__ = ("bufs", "channels", "ends", "own", "src", "starts", "times")

    def __init__(self, bufs: list[bytes | memoryview], src: np.ndarray | None, times: np.ndarray,
                 channels: np.ndarray, starts: np.ndarray, ends: np.ndarray, own: int = 0) -> None:
        self.bufs, self.src, self.times, self.channels = bufs, src, times, channels
        self.starts, self.ends, self.own = starts, ends, own

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, at: slice) -> Records:
        src = self.src
        return Records(self.bufs, None if src is None else src[at], self.times[at], self.channels[at],
                       self.starts[at], self.ends[at], self.own)

    def taken(self, order: np.ndarray, bytes_only: bool = False) -> Records:
        """The messages at the positions ``order`` (an index array); with ``bytes_only`` only where their bytes lie
        (``times`` and ``channels`` None: for a reader of one channel's bytes)."""
        src = self.src
        if bytes_only:
            return Records(self.bufs, None if src is None else src[order], None, None,  # type: ignore[arg-type]
                           self.starts[order], self.ends[order], self.own)
        return Records(self.bufs, None if src is None else src[order], self.times[order], self.channels[order],
                       self.starts[order], self.ends[order], self.own)

    def datas(self) -> list[bytes | memoryview]:
        """Every message's bytes (a slice of its buffer: bytes of a chunk, a memoryview of a loose message)."""
        starts, ends = self.starts.tolist(), self.ends.tolist()
        if self.src is None:
            buf = self.bufs[0]
            return [buf[a:b] for a, b in zip(starts, ends, strict=True)]
        bufs = self.bufs
        return [bufs[k][a:b] for k, a, b in zip(self.src.tolist(), starts, ends, strict=True)]

    def tuples(self) -> list[RawMessage]:
        if len(self.starts) == 1:  # one message: no numpy lists to build
            k = 0 if self.src is None else int(self.src[0])
            return [(int(self.times[0]), int(self.channels[0]), self.bufs[k][int(self.starts[0]):int(self.ends[0])])]
        return list(zip(self.times.tolist(), self.channels.tolist(), self.datas(), strict=True))

    @staticmethod
    def of_loose(messages: list[RawMessage]) -> Records:
        """Loose messages (each its own record's bytes, a memoryview) as Records: one own buffer each, no copy."""
        n = len(messages)
        times, channels, datas = zip(*messages, strict=True)
        ends = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        return Records(list(datas), np.arange(n, dtype=np.int64), np.array(times, dtype=np.uint64),
                       np.array(channels, dtype=np.int64), np.zeros(n, dtype=np.int64), ends, n)

    def compact(self, then: Records | None = None) -> Records:
        """The same messages, none of them in a chunk any more (no more of a chunk kept alive than they hold); with
        ``then``: ``Records.join(self.compact(), then)``, each array built once.

        A message is sliced out of its chunk once, into one new own buffer. The own buffers of earlier calls stay,
        but those mostly let go (``_MAX_DEAD_SHARE``) give their messages to the new buffer the same way, and,
        newest first, those no bigger than what goes into it anyway (or ``_MERGED_ANYWAY``) go into it whole (one
        copy of their bytes): a message's buffer grows at least twofold at every copy (a few copies of its bytes at
        most, a few buffers)."""
        bufs, own, size = self.bufs, self.own, len(self.starts)
        nbufs = len(bufs)
        src = self.src if self.src is not None else np.zeros(size, dtype=np.int64)
        starts, ends = self.starts, self.ends
        live = np.bincount(src, weights=ends - starts, minlength=nbufs).tolist()  # bytes in use per buffer
        mode = [_SLICED] * nbufs  # the chunks, and the own buffers none uses or mostly let go
        amount = sum(live[own:]) or _MERGED_ANYWAY  # (nothing out of a chunk: loose messages held one by one)
        for k in range(own):
            if live[k] and len(bufs[k]) <= _MAX_DEAD_SHARE * live[k]:
                mode[k] = _KEPT
            else:
                amount += live[k]
        for k in range(own - 1, -1, -1):  # newest first
            if mode[k] == _KEPT:
                if len(bufs[k]) > amount:
                    break
                mode[k] = _WHOLE
                amount += len(bufs[k])
        kept = [k for k in range(nbufs) if mode[k] == _KEPT]
        n_kept = len(kept)
        if n_kept == nbufs:  # all in own buffers, each mostly in use
            return self if then is None else Records.join(self, then)
        # loose messages' bytes stay memoryviews (as the walker hands them out), in a buffer of their own
        views = [type(b) is memoryview for b in bufs]
        groups = (False, True) if any(views[k] for k in range(nbufs) if mode[k] != _KEPT) else (False,)
        more = 0 if then is None else len(then)
        out_src = np.empty(size + more, dtype=np.int64)
        prefix = kept == list(range(n_kept))
        if prefix:  # the common case: the buffers to copy from are the last ones
            np.minimum(src, n_kept, out=out_src[:size])
        else:
            new_index = np.full(nbufs, n_kept, dtype=np.int64)
            new_index[kept] = np.arange(n_kept, dtype=np.int64)
            np.take(new_index, src, out=out_src[:size])
        whole = [k for k in range(nbufs) if mode[k] == _WHOLE]
        of_message = None
        if whole or not prefix or len(groups) > 1:
            of_message = np.array([mode[k] + 3 * views[k] for k in range(nbufs)], dtype=np.int8)[src]
        if then is None:
            out_starts, out_ends = starts.copy(), ends.copy()
            times, channels = self.times, self.channels
        else:
            out_starts, out_ends = np.concatenate((starts, then.starts)), np.concatenate((ends, then.ends))
            times, channels = np.concatenate((self.times, then.times)), np.concatenate((self.channels, then.channels))
        base = np.zeros(nbufs, dtype=np.int64)
        new_bufs: list[bytes | memoryview] = []
        for view in groups:
            sliced = np.flatnonzero(src >= n_kept if of_message is None else of_message == _SLICED + 3 * view)
            parts: list[bytes | memoryview] = []
            offset = 0
            for k in whole:
                if views[k] == view:
                    parts.append(bufs[k])
                    base[k] = offset
                    offset += len(bufs[k])
            k_m, a_m, b_m = src[sliced].tolist(), starts[sliced].tolist(), ends[sliced].tolist()
            parts += [bufs[k][a:b] for k, a, b in zip(k_m, a_m, b_m, strict=True)]
            lengths = ends[sliced] - starts[sliced]
            new_ends = offset + np.cumsum(lengths)
            out_starts[sliced] = new_ends - lengths
            out_ends[sliced] = new_ends
            moved = None
            if offset:
                moved = np.flatnonzero(of_message == _WHOLE + 3 * view)
                shift = base[src[moved]]
                out_starts[moved] += shift
                out_ends[moved] += shift
            if view:
                out_src[sliced] = n_kept + 1
                if moved is not None:
                    out_src[moved] = n_kept + 1
            joined = b"".join(parts)
            new_bufs.append(memoryview(joined) if view else joined)
        out_bufs = [bufs[k] for k in kept] + new_bufs
        if then is not None:
            out_src[size:] = len(out_bufs) if then.src is None else then.src + len(out_bufs)
            out_bufs += then.bufs
        return Records(out_bufs, out_src, times, channels, out_starts, out_ends,
                       n_kept + len(new_bufs) + (0 if then is None else then.own))

    @staticmethod
    def join(first: Records, then: Records) -> Records:
        """``first``'s messages, then ``then``'s (own buffers stay first while ``first`` holds no chunk)."""
        if first.src is None and then.src is None and len(first.bufs) == 1 and first.bufs[0] is then.bufs[0]:
            src = None
            bufs = first.bufs
            own = first.own
        else:
            a = first.src if first.src is not None else np.zeros(len(first), dtype=np.int64)
            b = then.src if then.src is not None else np.zeros(len(then), dtype=np.int64)
            src = np.concatenate((a, b + len(first.bufs)))
            bufs = first.bufs + then.bufs
            own = first.own + then.own if first.own == len(first.bufs) else first.own
        return Records(bufs, src, np.concatenate((first.times, then.times)),
                       np.concatenate((first.channels, then.channels)), np.concatenate((first.starts, then.starts)),
                       np.concatenate((first.ends, then.ends)), own)


def _records_of(data: bytes | memoryview, rows: list[tuple[int, int, int, int]]) -> Records:
    """Records of ``(log time, channel id, start, end)`` rows in ``data``."""
    table = np.array(rows, dtype=np.uint64).reshape(-1, 4)
    rest = table[:, 1:].astype(np.int64)
    return Records([data], None, table[:, 0].copy(), rest[:, 0].copy(), rest[:, 1].copy(), rest[:, 2].copy())


@dataclass(slots=True)
class Damage:
    """One damaged or missing part of a file."""

    offset: int
    length: int                       # file bytes that could not be used
    what: str
    chunk: bool = False               # a chunk (message data) was affected, not only an index or the summary
    messages_lost: int | None = None  # exact, where the file's own indexes say
    messages_lost_estimate: int = 0   # best estimate (from sizes) where they cannot
    data_bytes: int = 0               # file bytes of message data lost, for the size-based estimate at the end
    records_bytes: int = 0            # uncompressed bytes of message records lost, likewise


@dataclass
class LogIndex:
    """What is known about a file: from its summary when it has a sound one, else from walking it."""

    path: str
    file_size: int
    schemas: dict[int, mr.Schema] = field(default_factory=dict)
    channels: dict[int, mr.Channel] = field(default_factory=dict)
    attachments: list[mr.Attachment] = field(default_factory=list)
    metadata: list[mr.Metadata] = field(default_factory=list)
    statistics: mr.Statistics | None = None
    chunk_indexes: list[mr.ChunkIndex] = field(default_factory=list)
    has_summary: bool = False
    data_end: int = 0
    damage: list[Damage] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)   # per channel, counted by the last walk
    walked: bool = False

    def schema_name(self, channel_id: int) -> str:
        channel = self.channels[channel_id]
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""


def _parse(cls: Any, content: bytes | memoryview) -> Any:
    return cls.read(ReadDataStream(BytesIO(bytes(content))))


class McapWalker:
    """One MCAP file opened for walking. ``index`` holds what is known so far."""

    def __init__(self, path: str | Path) -> None:
        path = resolve_log_path(path)
        self.path = str(path)
        try:
            self._file = open(path, "rb")  # noqa: SIM115 (closed in close())
        except FileNotFoundError:
            raise OmnifuseError(f"{path}: no such file") from None
        except OSError as exc:
            raise OmnifuseError(f"{path}: cannot read: {exc.strerror or exc}") from None
        self._file.seek(0, 2)
        size = self._file.tell()
        self._file.seek(0)
        head = self._file.read(8)
        if head != MAGIC:
            self._file.close()
            what = "empty file" if size == 0 else "no MCAP magic at the start"
            raise OmnifuseError(f"{path}: not an MCAP file ({what})")
        self.index = LogIndex(self.path, size, data_end=size)
        self._summary_damage: list[Damage] = []   # records the summary points to that are unreadable
        self._chunk_at: dict[int, mr.ChunkIndex] = {}
        self._skip = 22
        self.profile = self._read_profile()
        self._read_summary()

    def _read_profile(self) -> str:
        """The header record's profile (``ros2`` for ROS 2 logs), or "" when unreadable."""
        head = self._file.read(9)
        try:
            op, length = _REC.unpack(head)
            header = _parse(mr.Header, self._file.read(min(length, 4096))) if op == OP_HEADER else None
        except Exception:  # a damaged header record: the profile is only informative
            return ""
        return header.profile if header is not None else ""

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> McapWalker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------------------------------- summary
    def _read_summary(self) -> None:
        index, f = self.index, self._file
        if index.file_size < 8 + _FOOTER_LEN + 8:
            return
        f.seek(index.file_size - 8 - _FOOTER_LEN)
        tail = f.read(_FOOTER_LEN + 8)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER or _U64.unpack_from(tail, 1)[0] != 20:
            return
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
        footer_at = index.file_size - 8 - _FOOTER_LEN
        if not 8 <= summary_start <= footer_at:
            return
        f.seek(summary_start)
        data = f.read(footer_at - summary_start)
        if summary_crc:
            crc = zlib.crc32(struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start),
                             zlib.crc32(data))
            if crc != summary_crc:
                return
        try:
            self._parse_summary(data)
        except Exception:  # a summary that does not parse is as good as none: walk the file instead
            index.schemas.clear(), index.channels.clear(), index.attachments.clear(), index.metadata.clear()
            index.chunk_indexes.clear()
            index.statistics = None
            self._summary_damage.clear()
            return
        index.has_summary = True
        index.data_end = summary_start
        self._chunk_at = {c.chunk_start_offset: c for c in index.chunk_indexes}

    def _parse_summary(self, data: bytes) -> None:
        index = self.index
        attachment_refs, metadata_refs = [], []
        pos = 0
        while pos + 9 <= len(data):
            op, length = _REC.unpack_from(data, pos)
            content = data[pos + 9:pos + 9 + length]
            if len(content) != length:
                raise ValueError("summary record runs past the footer")
            if op == OP_SCHEMA:
                schema = _parse(mr.Schema, content)
                index.schemas[schema.id] = schema
            elif op == OP_CHANNEL:
                channel = _parse(mr.Channel, content)
                index.channels[channel.id] = channel
            elif op == OP_STATISTICS:
                index.statistics = _parse(mr.Statistics, content)
            elif op == OP_CHUNK_INDEX:
                index.chunk_indexes.append(_parse(mr.ChunkIndex, content))
            elif op == OP_ATTACHMENT_INDEX:
                attachment_refs.append(_parse(mr.AttachmentIndex, content))
            elif op == OP_METADATA_INDEX:
                metadata_refs.append(_parse(mr.MetadataIndex, content))
            pos += 9 + length
        index.chunk_indexes.sort(key=lambda c: c.chunk_start_offset)
        for ref in attachment_refs:
            if ref.data_size <= _MAX_ATTACHMENT_KEPT:
                self._indexed_record(ref.offset, OP_ATTACHMENT, mr.Attachment, index.attachments)
        for ref in metadata_refs:
            self._indexed_record(ref.offset, OP_METADATA, mr.Metadata, index.metadata)

    def _indexed_record(self, offset: int, opcode: int, cls: Any, into: list[Any]) -> None:
        """Append the record the summary points to; a damaged one is lost alone (the summary stays in use)."""
        try:
            into.append(self._record_at(offset, opcode, cls))
        except Exception:
            self._summary_damage.append(Damage(offset, 0, f"unreadable {cls.__name__.lower()} record at offset "
                                                          f"{offset}"))

    def _record_at(self, offset: int, opcode: int, cls: Any) -> Any:
        self._file.seek(offset)
        head = self._file.read(9)
        op, length = _REC.unpack(head)
        if op != opcode or offset + 9 + length > self.index.file_size:
            raise ValueError(f"expected record {opcode} at {offset}, found {op}")
        content = self._file.read(length)
        if opcode == OP_ATTACHMENT and len(content) >= 4:
            (crc,) = struct.unpack_from("<I", content, len(content) - 4)
            if crc and zlib.crc32(content[:-4]) != crc:
                raise ValueError(f"attachment at {offset}: CRC mismatch")
        return _parse(cls, content)

    # ------------------------------------------------------------------------------------------------- walking
    def messages(self, wanted: Callable[[mr.Channel], bool] | None = None,
                 with_header: bool = False) -> Iterator[RawMessage]:
        """Every readable message of the channels ``wanted`` accepts (all when None), in log-time order.

        The bytes are the message's data, or with ``with_header`` the whole message record (channel id u16,
        sequence u32, log time u64, publish time u64, data), for copying a message exactly.

        Walking resets and refills ``index.damage`` and ``index.message_counts`` (all channels, wanted or not),
        and fills the schemas, channels, attachments and metadata a file without summary carries.
        """
        for batch in self.batches(wanted, with_header):
            yield from batch

    def batches(self, wanted: Callable[[mr.Channel], bool] | None = None,
                with_header: bool = False) -> Iterator[list[RawMessage]]:
        """:meth:`messages` as lists (a chunk's or less): the same messages in the same order, for a reader that
        handles each message in its own loop rather than through one more generator per message."""
        for records in self.tables(wanted, with_header):
            yield records if type(records) is list else records.tuples()

    def tables(self, wanted: Callable[[mr.Channel], bool] | None = None,
               with_header: bool = False) -> Iterator[Records | list[RawMessage]]:
        """:meth:`batches` as :class:`Records` (arrays over the chunks' bytes): the same messages in the same
        lists. Messages outside chunks (a file written without them) come as :meth:`batches`' lists while none of
        a chunk's are held back with them: no arrays for a message or two."""
        index = self.index
        index.damage = list(self._summary_damage)
        index.message_counts = {}
        self._chunk_bytes = self._chunk_records_bytes = self._chunk_messages = 0   # to estimate from lost bytes
        wanted_ids: set[int] = set()
        decided: set[int] = set()

        def accept(channel_id: int) -> bool:
            if channel_id not in decided:
                decided.add(channel_id)
                channel = index.channels.get(channel_id)
                if channel is not None and (wanted is None or wanted(channel)):
                    wanted_ids.add(channel_id)
            return channel_id in wanted_ids

        thresholds = self._release_thresholds()
        pending: Records | list[RawMessage] | None = None
        pending_times: list[int] = []  # a list's log times
        self._skip = 0 if with_header else 22
        for release_before, batch in self._batches(accept, wanted_ids, thresholds):
            rest: Records | list[RawMessage] | None = None
            if pending is not None:
                # what is older than release_before goes (bisect_left); the common case: all of it
                if type(pending) is list:
                    size = len(pending)
                    cut = size if pending_times[-1] < release_before else bisect_left(pending_times, release_before)
                else:
                    held = pending.times
                    size = len(held)
                    cut = size if int(held[size - 1]) < release_before else int(held.searchsorted(release_before))
                if cut == size:
                    yield pending
                elif cut:
                    yield pending[:cut]
                    rest = pending[cut:]
                    if type(rest) is list:
                        pending_times = pending_times[cut:]
                else:
                    rest = pending  # not handed out: a list of loose messages grows in place
            if type(batch) is list:  # one loose message
                if rest is None:
                    pending, pending_times = batch, [batch[0][0]]
                    continue
                if type(rest) is list:
                    # where the stable sort of ``rest + batch`` by log time puts it (the common case: last)
                    message = batch[0]
                    at = len(rest) if pending_times[-1] <= message[0] else bisect_right(pending_times, message[0])
                    rest.insert(at, message)
                    pending_times.insert(at, message[0])
                    pending = rest
                    if len(rest) > MAX_PENDING:
                        yield rest[:1]
                        pending, pending_times = rest[1:], pending_times[1:]
                    continue
                batch = Records.of_loose(batch)
            elif type(rest) is list:
                rest = Records.of_loose(rest)
            times = batch.times
            in_order = len(times) < 2 or bool((times[1:] >= times[:-1]).all())
            if rest is None and in_order:
                pending = batch  # the common case: a chunk in time order after the last
            else:
                # what is held back keeps no more of its chunk alive than its own bytes (bounded memory)
                merged = batch if rest is None else rest.compact(batch)
                if not (in_order and (rest is None or rest.times[-1] <= times[0])):
                    # a stable sort: what came first stays first among messages of the same time
                    merged = merged.taken(np.argsort(merged.times, kind="stable"))
                pending = merged
            if len(pending.times) > MAX_PENDING:
                excess = len(pending.times) - MAX_PENDING
                yield pending[:excess]
                pending = pending[excess:]
        if pending is not None and len(pending):
            yield pending
        self._estimate_from_sizes()
        index.walked = True

    def _estimate_from_sizes(self) -> None:
        """Messages lost where no index counts them: lost bytes times the messages per byte of the chunks read."""
        if not self._chunk_bytes or not self._chunk_records_bytes:
            return
        per_file_byte = self._chunk_messages / self._chunk_bytes
        per_record_byte = self._chunk_messages / self._chunk_records_bytes
        for d in self.index.damage:
            if d.chunk and d.messages_lost is None:
                guess = int(SIZE_ESTIMATE_DISCOUNT * (d.data_bytes * per_file_byte + d.records_bytes * per_record_byte))
                d.messages_lost_estimate = max(d.messages_lost_estimate, guess)

    def _release_thresholds(self) -> dict[int, int]:
        """Chunk offset -> the earliest start time of it and every later chunk (from the summary)."""
        out: dict[int, int] = {}
        earliest = 2**64
        for chunk in reversed(self.index.chunk_indexes):
            earliest = min(earliest, chunk.message_start_time)
            out[chunk.chunk_start_offset] = earliest
        return out

    def _batches(self, accept: Callable[[int], bool], wanted_ids: set[int],
                 thresholds: dict[int, int]) -> Iterator[tuple[int, Records | list[RawMessage]]]:
        """(release-before time, messages) per chunk (Records), or per loose message (a list of one), in file
        order."""
        index, f = self.index, self._file
        counts = index.message_counts
        collect_meta = not index.has_summary
        end = index.data_end
        pos = 8
        last_bad_chunk: Damage | None = None
        while pos < end:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                self._lost_tail(pos, "file ends inside a record header")
                return
            op, length = _REC.unpack(head)
            if op == OP_CHUNK:
                length = self._chunk_length(pos, length)
                f.seek(pos + 9)
            if op not in _KNOWN_OPS or (op == OP_FOOTER and pos + 9 + length + 8 != index.file_size):
                resume = self._resume_after(pos)
                index.damage.append(Damage(pos, resume - pos, f"unreadable bytes at offset {pos}", chunk=True,
                                           messages_lost=None, data_bytes=resume - pos))
                last_bad_chunk = index.damage[-1]
                pos = resume
                continue
            if pos + 9 + length > index.file_size:
                content = f.read()
                if op == OP_CHUNK:
                    yield from self._chunk(memoryview(content), pos, accept, wanted_ids, thresholds, truncated=True)
                else:
                    self._lost_tail(pos, "file ends inside a record")
                return
            if op == OP_CHUNK:
                content = f.read(length)
                hint = self._message_offsets(pos + 9 + length)
                batches = list(self._chunk(memoryview(content), pos, accept, wanted_ids, thresholds, hint=hint))
                last_bad_chunk = index.damage[-1] if index.damage and index.damage[-1].offset == pos else None
                yield from batches
            elif op == OP_MESSAGE_INDEX and length >= 6:
                self._chunk_bytes += 9 + length  # a lost region holds these too: part of the bytes per message
                if last_bad_chunk is not None and last_bad_chunk.messages_lost is not None:
                    # channel id u16, then a u32 byte length of (u64 time, u64 offset) pairs
                    entries = struct.unpack_from("<HI", f.read(6))[1] // 16
                    last_bad_chunk.messages_lost += entries
            elif op == OP_MESSAGE and length >= 22:
                content = f.read(length)
                channel_id, _seq, log_time, _pub = _MSG.unpack_from(content)
                counts[channel_id] = counts.get(channel_id, 0) + 1
                if accept(channel_id):
                    yield log_time, [(log_time, channel_id, memoryview(content)[self._skip:])]
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._definition(op, f.read(length))
            elif op == OP_ATTACHMENT and collect_meta:
                if length <= _MAX_ATTACHMENT_KEPT + 1024:
                    self._safely(lambda c: index.attachments.append(_parse(mr.Attachment, c)), f.read(length), pos)
            elif op == OP_METADATA and collect_meta:
                self._safely(lambda c: index.metadata.append(_parse(mr.Metadata, c)), f.read(length), pos)
            elif op == OP_DATA_END:
                if not index.has_summary:
                    index.damage.append(Damage(pos, 0, "summary or footer missing or damaged; message data complete"))
                return
            pos += 9 + length
        if not index.has_summary:
            index.damage.append(Damage(end, 0, "file ends without a data-end record, summary or footer"))

    def _chunk_length(self, pos: int, length: int) -> int:
        """The length of the chunk record at ``pos``: its length field, unless that is damaged.

        The summary's chunk index knows every chunk's length (as mcap's own reader uses it); without one the
        chunk's header tells it (compression and records lengths), when that header is consistent and fits."""
        indexed = self._chunk_at.get(pos)
        if indexed is not None:
            known = indexed.chunk_length - 9   # the index counts the whole record, opcode and length included
            if known != length:
                self.index.damage.append(Damage(pos, 0, f"chunk at offset {pos}: damaged length field {length}; "
                                                        "used the summary's chunk index"))
            return known
        derived = self._header_length(pos)
        if derived is None or derived == length:
            return length
        if pos + 9 + length <= self.index.data_end and self._next_record_plausible(pos + 9 + length):
            return length  # the field leads to a sound record: trust it (the header is what is broken)
        self.index.damage.append(Damage(pos, 0, f"chunk at offset {pos}: damaged length field {length}; used the "
                                                "length its header gives"))
        return derived

    def _header_length(self, pos: int) -> int | None:
        """40 + compression length + records length from the chunk header at ``pos``, if it is plausible and fits."""
        f = self._file
        f.seek(pos + 9)
        head = f.read(32 + 4 + 8)
        if len(head) < 40:
            return None
        start, end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(head)
        if clen not in (0, 3, 4) or start > end or usize > 1 << 34:
            return None
        f.seek(pos + 9 + 32)
        rest = f.read(clen + 8)
        if len(rest) < clen + 8 or rest[:clen] not in (b"", b"lz4", b"zstd"):
            return None
        (rlen,) = _U64.unpack_from(rest, clen)
        derived = 40 + clen + rlen
        return derived if pos + 9 + derived <= self.index.data_end else None

    def _next_record_plausible(self, pos: int) -> bool:
        if pos == self.index.data_end:
            return True
        self._file.seek(pos)
        head = self._file.read(9)
        if len(head) < 9:
            return False
        op, length = _REC.unpack(head)
        return op in _KNOWN_OPS and pos + 9 + length <= self.index.file_size

    def _resume_after(self, pos: int) -> int:
        """Where to go on after unreadable bytes at ``pos``: the next chunk the summary's index lists, or the next
        plausible record found by scanning."""
        later = [offset for offset in self._chunk_at if offset > pos]
        if later:
            return min(later)
        return self._resync(pos + 1)

    def _safely(self, parse: Callable[[bytes], None], content: bytes, pos: int) -> None:
        try:
            parse(content)
        except Exception:  # a damaged attachment or metadata record loses that record only
            self.index.damage.append(Damage(pos, len(content) + 9, f"unreadable record at offset {pos}"))

    def _definition(self, op: int, content: bytes | memoryview) -> None:
        index = self.index
        try:
            if op == OP_SCHEMA:
                schema = _parse(mr.Schema, content)
                index.schemas.setdefault(schema.id, schema)
            else:
                channel = _parse(mr.Channel, content)
                index.channels.setdefault(channel.id, channel)
        except Exception:  # a garbled definition (a chunk without CRC): its channel's messages are skipped
            index.damage.append(Damage(0, 0, "unreadable schema or channel record"))

    def _lost_tail(self, pos: int, what: str) -> None:
        self.index.damage.append(Damage(pos, self.index.file_size - pos, f"{what} at offset {pos}"))

    def _message_offsets(self, at: int) -> bytes | None:
        """The (log time, offset) pairs of the message index records at ``at`` (those that follow a chunk), joined:
        a hint of where the chunk's messages start, which :meth:`_chunk_records` checks in full before it uses it."""
        f, end = self._file, self.index.data_end
        parts = []
        while at + 15 <= end:
            f.seek(at)
            head = f.read(15)
            if len(head) < 15:
                break
            op, length, _channel, pairs = _INDEX_HEAD.unpack(head)
            if op != OP_MESSAGE_INDEX or pairs != length - 6 or pairs % 16 or at + 9 + length > end:
                break
            parts.append(f.read(pairs))
            at += 9 + length
        return b"".join(parts) if parts else None

    def _chunk(self, content: memoryview, pos: int, accept: Callable[[int], bool], wanted_ids: set[int],
               thresholds: dict[int, int], truncated: bool = False,
               hint: bytes | None = None) -> Iterator[tuple[int, Records]]:
        index = self.index
        damage = Damage(pos, len(content) + 9, "", chunk=True)
        try:
            start, _end, usize, crc, clen = _CHUNK_HEAD.unpack_from(content)
            compression = bytes(content[32:32 + clen]).decode()
            (rlen,) = _U64.unpack_from(content, 32 + clen)
            body = content[40 + clen:40 + clen + rlen]
        except (struct.error, UnicodeDecodeError):
            damage.what = f"chunk at offset {pos}: " + ("header cut off" if truncated else "bad header")
            damage.messages_lost, damage.data_bytes = None, len(content)
            index.damage.append(damage)
            return
        data, problem = _decompress(compression, body, usize, complete=not truncated)
        if problem is None and not truncated and crc and _chunk_crc(data) != crc:
            problem = "CRC mismatch"
        if problem is not None and not truncated:
            damage.what = f"chunk at offset {pos}: {problem}; dropped"
            damage.messages_lost = 0   # counted from the message index records that follow it
            damage.messages_lost_estimate = 0
            index.damage.append(damage)
            return
        batch, parsed_bytes, total = self._chunk_records(data, accept, wanted_ids, hint)
        if truncated:
            # Only estimates are possible: the cut chunk's message index went with the rest of the file.
            per_message = parsed_bytes / total if total else 0.0
            damage.what = (f"file cut inside the chunk at offset {pos}: kept its first {total} messages" +
                           (f" ({problem})" if problem else ""))
            used = round(len(body) * parsed_bytes / len(data)) if data else 0
            damage.length = max(0, len(content) + 9 - used)
            damage.messages_lost = None
            damage.messages_lost_estimate = round(max(0, usize - parsed_bytes) / per_message) if per_message else 0
            if not per_message:  # nothing of it was readable: estimate from its size at the end
                damage.records_bytes = max(0, usize - parsed_bytes)
            index.damage.append(damage)
        else:
            self._chunk_bytes += len(content) + 9
            self._chunk_records_bytes += len(data)
            self._chunk_messages += total
        release_before = thresholds.get(pos, start)
        if batch is not None:
            yield release_before, batch

    def _chunk_records(self, data: bytes, accept: Callable[[int], bool], wanted_ids: set[int],
                       hint: bytes | None = None) -> tuple[Records | None, int, int]:
        """The wanted messages of a chunk's records (None: none), how many bytes of complete records it held, how
        many messages.

        The messages are :class:`Records` over ``data`` (the decompressed chunk); :meth:`Records.tuples` slices
        each one's bytes out as a copy (bytes), not a memoryview: bytes are no work for the garbage collector,
        which walks every memoryview (and the tuple holding it) of a chunk again and again while they wait to be
        read (measured: an eighth of walking a chunk).

        ``hint``, the chunk's message index (:meth:`_message_offsets`), lets :meth:`_indexed_records` take the
        records it lists at once (numpy) where they are what walking the records one by one meets first; the walk
        below goes on after them (or from the start, where the hint does not hold)."""
        counts = self.index.message_counts
        rec_unpack, head_unpack = _REC.unpack_from, _MSG_RECORD_HEAD.unpack_from
        seen: dict[int, list] = {}  # per channel in this chunk, in the order first met: [wanted, messages]
        taken: list[tuple[np.ndarray, ...]] = []   # what _indexed_records took: (times, channels, starts, ends)
        rows: list[tuple[int, int, int, int]] = []  # what the walk one by one takes: (time, channel, start, end)
        size = len(data)
        pos = 0
        skip = self._skip
        if hint is not None and len(hint) >= 16 * MIN_INDEXED:
            pos = self._indexed_records(data, hint, accept, wanted_ids, seen, taken)
        append = rows.append
        while pos + 31 <= size:
            # one unpack for the record header and the message header (most records are messages)
            op, length, channel_id, log_time = head_unpack(data, pos)
            end = pos + 9 + length
            if end > size:
                break
            if op == OP_MESSAGE and length >= 22:
                channel = seen.get(channel_id)
                if channel is None:
                    channel = seen[channel_id] = [channel_id in wanted_ids or accept(channel_id), 0]
                channel[1] += 1
                if channel[0]:
                    append((log_time, channel_id, pos + 9 + skip, end))
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._definition(op, data[pos + 9:end])
            pos = end
        total = 0
        for channel_id, (_, n) in seen.items():  # counted per chunk, in the order the channels came
            counts[channel_id] = counts.get(channel_id, 0) + n
            total += n
        while pos + 9 <= size:   # the last few bytes: records shorter than a message header
            op, length = rec_unpack(data, pos)
            end = pos + 9 + length
            if end > size:
                break
            if op in (OP_SCHEMA, OP_CHANNEL):
                self._definition(op, data[pos + 9:end])
            pos = end
        out = Records([data], None, *taken[0]) if taken else None
        if rows:
            walked = _records_of(data, rows)
            out = walked if out is None else Records.join(out, walked)
        return out, pos, total

    def _indexed_records(self, data: bytes, hint: bytes, accept: Callable[[int], bool], wanted_ids: set[int],
                         seen: dict[int, list], out: list[tuple[np.ndarray, ...]]) -> int:
        """:meth:`_chunk_records`' walk over the message records ``hint`` lists, all at once: where they are a run of
        records from the chunk's start, each a message record (opcode, a length of at least its header) that ends
        where the next begins, within the chunk, they are exactly the records the walk one by one meets first (no
        other record lies between them), and their messages are taken as it takes them: channels decided in the
        order first met (``seen``), the wanted ones' messages into ``out`` in record order (one tuple of arrays:
        log times, channels, starts and ends of their bytes). Returns where the walk goes on: after the last of
        them, or 0 (nothing taken) where the hint does not hold."""
        size = len(data)
        # stable: a merge of the channels' sorted runs (the index lists each channel's records in order)
        starts = np.sort(np.frombuffer(hint, dtype="<u8")[1::2], kind="stable")
        if (starts[1:] == starts[:-1]).any():  # an offset listed twice (a damaged index): once is enough
            starts = np.unique(starts)
        n = len(starts)
        if n < MIN_INDEXED or starts[0] != 0 or int(starts[-1]) + 31 > size:
            return 0
        starts = starts.astype(np.int64)
        bytes_ = np.frombuffer(data, dtype=np.uint8)
        words = np.ndarray((size - 7,), dtype="<u8", buffer=data, strides=(1,))  # the u64 at every byte offset
        lengths = words[starts + 1]
        if not ((bytes_[starts] == OP_MESSAGE).all() and (lengths >= 22).all() and (lengths <= size).all()):
            return 0
        ends = starts + 9 + lengths.astype(np.int64)
        if not ((ends[:-1] == starts[1:]).all() and int(ends[-1]) <= size):
            return 0
        channels = bytes_[starts + 9].astype(np.int64) | (bytes_[starts + 10].astype(np.int64) << 8)
        counts = np.bincount(channels)
        ids = np.flatnonzero(counts)
        if len(ids) <= 8:  # the few channels of a chunk: cheaper than np.unique's sort
            first = np.array([int((channels == i).argmax()) for i in ids.tolist()], dtype=np.int64)
            counts = counts[ids]
        else:
            ids, first, counts = np.unique(channels, return_index=True, return_counts=True)
        wanted = []
        for j in np.argsort(first, kind="stable").tolist():
            channel_id = int(ids[j])
            keep = channel_id in wanted_ids or accept(channel_id)
            seen[channel_id] = [keep, int(counts[j])]
            if keep:
                wanted.append(channel_id)
        if wanted:
            mine = slice(None) if len(wanted) == len(ids) else np.isin(channels, wanted)
            at = starts[mine]
            out.append((words[at + 15].astype(np.uint64), channels[mine], at + (9 + self._skip), ends[mine]))
        return int(ends[-1])

    def _resync(self, start: int) -> int:
        """The offset of the next plausible record at or after ``start``, else the data end: a chunk (consistent
        header), a data-end record, or (so that damage near the start keeps them) an attachment (sound CRC) or a
        metadata record that parses and is followed by a plausible record."""
        f, size = self._file, self.index.data_end
        pos = start
        while pos < size:
            f.seek(pos)
            block = f.read(_SCAN_BLOCK + 64)
            if not block:
                break
            i = 0
            while True:
                hits = [j for j in (block.find(op, i) for op in _RESYNC_OPS) if 0 <= j < _SCAN_BLOCK]
                if not hits:
                    break
                j = min(hits)
                if self._plausible(pos + j):
                    return pos + j
                i = j + 1
            pos += _SCAN_BLOCK
        return size

    def _plausible(self, pos: int) -> bool:
        f, size = self._file, self.index.file_size
        f.seek(pos)
        head = f.read(9 + 40 + 4)
        if len(head) < 9:
            return False
        op, length = _REC.unpack_from(head)
        if op == OP_DATA_END:
            return length == 4
        if op in (OP_ATTACHMENT, OP_METADATA):
            return self._plausible_record(pos, op, length)
        if pos + 9 + length > size or len(head) < 9 + 40:
            return False
        start, end, usize, _crc, clen = _CHUNK_HEAD.unpack_from(head, 9)
        if clen not in (0, 3, 4) or start > end or usize > 1 << 34:
            return False
        compression = head[9 + 32:9 + 32 + clen]
        if compression not in (b"", b"lz4", b"zstd"):
            return False
        f.seek(pos + 9 + 32 + clen)
        (rlen,) = _U64.unpack(f.read(8))
        return rlen == length - 40 - clen


    def _plausible_record(self, pos: int, op: int, length: int) -> bool:
        limit = _MAX_ATTACHMENT_KEPT + 1024 if op == OP_ATTACHMENT else _MAX_RESYNC_METADATA
        if length < 8 or length > limit or pos + 9 + length > self.index.data_end:
            return False
        self._file.seek(pos + 9)
        content = self._file.read(length)
        if op == OP_ATTACHMENT:
            (crc,) = struct.unpack_from("<I", content, length - 4)
            if crc and zlib.crc32(content[:-4]) != crc:
                return False
        try:
            _parse(mr.Attachment if op == OP_ATTACHMENT else mr.Metadata, content)
        except Exception:
            return False
        return self._next_record_plausible(pos + 9 + length)


_crc32: list[Callable[[bytes], int]] = []  # the CRC-32 of the chunks read, chosen at the first (see _chunk_crc)


def _chunk_crc(data: bytes) -> int:
    """CRC-32 of a chunk's records: ISA-L's where the [fast] extra is installed (the same checksum as zlib's,
    about 10x faster: zlib's cost an eighth of walking a chunk), imported at the first chunk."""
    if not _crc32:
        try:
            from isal.isal_zlib import crc32
        except ImportError:  # the [fast] extra not installed
            crc32 = zlib.crc32
        _crc32.append(crc32)
    return _crc32[0](data)


def resolve_log_path(path: str | Path) -> Path:
    """``path``, or for a ROS 2 bag directory (``ros2 bag record -s mcap``) the one ``.mcap`` file inside it."""
    path = Path(path)
    if not path.is_dir():
        return path
    files = sorted(path.glob("*.mcap"))
    if len(files) == 1:
        return files[0]
    if not files:
        raise OmnifuseError(f"{path}: a directory with no .mcap file in it")
    names = ", ".join(f.name for f in files[:5]) + (" ..." if len(files) > 5 else "")
    raise OmnifuseError(f"{path}: a bag split into {len(files)} files ({names}); give one file, or merge them first")


def _decompress(compression: str, body: memoryview, usize: int, complete: bool) -> tuple[bytes, str | None]:
    """Decompressed chunk records and a problem (None when fine). A truncated body gives what it holds."""
    if compression == "":
        return bytes(body), None
    if compression == "zstd":
        if complete:
            try:
                return zstandard.ZstdDecompressor().decompress(body, max_output_size=usize), None
            except zstandard.ZstdError as exc:
                return b"", f"zstd: {exc}"
        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(body)), None
        except zstandard.ZstdError as exc:
            return b"", f"zstd: {exc}"
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            return b"", "lz4 compression needs the lz4 package (pip install lz4)"
        try:
            if complete:
                return lz4.frame.decompress(bytes(body)), None
            return lz4.frame.LZ4FrameDecompressor().decompress(bytes(body)), None
        except RuntimeError as exc:
            return b"", f"lz4: {exc}"
    return b"", f"unknown compression {compression!r}"
