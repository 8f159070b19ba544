"""The walker's log-time order where messages are held back: a file written without chunks (loose messages) and
one whose chunks overlap in time, so that what is held spans many chunks; checked against mcap's own reader
walking the records one by one in file order, put in order as the walker's rule says (chunks with a summary:
a stable sort by log time; loose messages: each lets go what is older than itself, the rest in a stable sort)."""

from __future__ import annotations

import bisect
import struct
from collections import Counter

import pytest
from logs_testdata import write_motion_log
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_scan import MAGIC, McapWalker, Records

BASE = 10**18


def _write_raw(path, messages, **kw):
    """``messages``: (channel 0 or 1, log time, payload) in file order."""
    with open(path, "wb") as f:
        w = Writer(f, **kw)
        w.start(profile="test")
        schema = w.register_schema("raw", "none", b"")
        ids = [w.register_channel(f"/c{k}", "raw", schema) for k in range(2)]
        for seq, (k, t, data) in enumerate(messages):
            w.add_message(ids[k], t, data, t, seq)
        w.finish()
    return path


def _one_by_one(path, with_header=False, loose=False):
    with open(path, "rb") as f:
        found = [r for r in StreamReader(f).records if isinstance(r, Message)]  # in file order
    head = struct.Struct("<HIQQ")
    walked = [(m.log_time, m.channel_id, (head.pack(m.channel_id, m.sequence, m.log_time, m.publish_time)
                                          if with_header else b"") + m.data) for m in found]
    if loose is None:  # in file order
        return walked
    if not loose:
        return sorted(walked, key=lambda m: m[0])
    out, held, times = [], [], []
    for m in walked:
        cut = bisect.bisect_left(times, m[0])
        out += held[:cut]
        at = bisect.bisect_right(times, m[0], cut)
        held, times = [*held[cut:at], m, *held[at:]], [*times[cut:at], m[0], *times[at:]]
    return out + held


def _overlapping():
    """Two streams, the second written after the first over the same times, ties among and across them; runs of
    a time that goes back, and of many equal times."""
    first = [(0, BASE + 10 * (i - i % 3) - 25 * (i % 7 == 0), bytes([i % 251]) * (40 + i % 17)) for i in range(700)]
    first[300:500] = [(0, BASE + 3000, bytes([i % 7]) * (20 + i % 5)) for i in range(200)]
    second = [(1, BASE + 10 * i + 5 * (i % 2), bytes([i % 13]) * (30 + i % 11)) for i in range(700)]
    return first + second


@pytest.mark.parametrize("kw", [{"use_chunking": False}, {"chunk_size": 2048}], ids=["no-chunks", "overlapping"])
def test_held_messages_come_out_as_the_walk_one_by_one(tmp_path, kw):
    path = _write_raw(tmp_path / "o.mcap", _overlapping(), **kw)
    with McapWalker(path) as walker:
        batches = list(walker.batches())
        tables = list(walker.tables())
        headed = [m for b in walker.batches(with_header=True) for m in b]
    flat = [m for b in batches for m in b]
    loose = "use_chunking" in kw
    expected = _one_by_one(path, loose=loose)
    assert [(t, c, bytes(d)) for t, c, d in flat] == expected
    assert [(t, c, bytes(d)) for t, c, d in headed] == _one_by_one(path, with_header=True, loose=loose)
    as_tuples = [m for b in tables for m in (b if type(b) is list else b.tuples())]
    assert [(t, c, bytes(d)) for t, c, d in as_tuples] == expected
    assert [len(b) for b in tables] == [len(b) for b in batches]
    if loose:  # loose messages stay views of their records, held back or not
        assert {type(d) for _, _, d in flat} == {memoryview}
    else:  # the chunks' held messages are copied into a few buffers of their own, not one per chunk
        assert len(batches) > 3 and max(len(b.bufs) for b in tables if isinstance(b, Records)) <= 12


def _rewrite(log, dest, order, **kw):
    """``log``'s records again, the messages in ``order(messages)`` (file order), with the writer options ``kw``."""
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(c.id, m) for _, c, m in reader.iter_messages(log_time_order=False)]
        with open(dest, "wb") as out:
            w = Writer(out, **kw)
            w.start(profile="ros2")
            schema_of = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
            channel_of = {c.id: w.register_channel(c.topic, c.message_encoding, schema_of[c.schema_id], c.metadata)
                          for c in summary.channels.values()}
            for cid, m in order(messages):
                w.add_message(channel_of[cid], m.log_time, m.data, m.publish_time, m.sequence)
            w.finish()
    return dest


def test_reader_yields_the_same_without_chunks_and_with_overlapping_chunks(tmp_path):
    log = write_motion_log(tmp_path / "m.mcap", 1.0, chunk_size=4096)
    same = list(read_log(log).messages())
    loose = _rewrite(log, tmp_path / "loose.mcap", list, use_chunking=False)  # the same order: in time, with ties
    assert list(read_log(loose).messages()) == same
    assert [m for b in read_log(loose).messages().batches() for m in b] == same

    def imu_last(messages):  # the IMU's messages after all others: chunks overlapping across the file
        return [m for m in messages if m[0] != imu] + [m for m in messages if m[0] == imu]

    with open(log, "rb") as f:
        imu = next(c.id for c in make_reader(f).get_summary().channels.values() if c.topic == "/imu")
    apart = _rewrite(log, tmp_path / "apart.mcap", imu_last, chunk_size=2048)
    expected = sorted([rm for rm in same if rm[0] != "imu"] + [rm for rm in same if rm[0] == "imu"],
                      key=lambda rm: rm[1].stamp_ns)  # log time = stamp in these logs
    assert list(read_log(apart).messages()) == expected
    assert [m for b in read_log(apart).messages().batches() for m in b] == expected


def _records(path, ops):
    """The records of an MCAP file with the opcodes ``ops``, as bytes, in file order."""
    data = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op in ops:
            out.append(data[pos:pos + 9 + length])
        pos += 9 + length
    return out


def test_a_file_of_chunks_and_loose_messages_comes_out_as_its_records_say(tmp_path):
    """Chunks (each one writer's only chunk) and loose messages (of a writer without chunks) spliced into one file
    without summary: a chunk lets go what is older than its start, a loose message what is older than itself."""
    messages = _overlapping()
    parts, steps = [], []
    for k, at in enumerate(range(0, len(messages), 110)):
        chunked = k % 3 != 1
        kw = {"chunk_size": 1 << 30} if chunked else {"use_chunking": False}
        path = _write_raw(tmp_path / f"{k}.mcap", messages[at:at + 110], **kw)
        if not parts:
            parts += _records(path, (1, 3, 4))  # header, schema, channels
        parts += _records(path, (6, 7) if chunked else (5,))
        found = _one_by_one(path, loose=None)
        steps += [(min(m[0] for m in found), found)] if chunked else [(m[0], [m]) for m in found]
    spliced = tmp_path / "spliced.mcap"
    spliced.write_bytes(MAGIC + b"".join(parts) + struct.pack("<BQI", 15, 4, 0) + MAGIC)
    out, held = [], []
    for release, some in steps:
        cut = next((i for i, m in enumerate(held) if m[0] >= release), len(held))
        out += held[:cut]
        held = sorted(held[cut:] + some, key=lambda m: m[0])
    expected = out + held
    with McapWalker(spliced) as walker:
        got = [m for b in walker.batches() for m in b]
    assert [(t, c, bytes(d)) for t, c, d in got] == expected
    loose = Counter(m for release, some in steps if len(some) == 1 and release == some[0][0] for m in some)
    assert Counter((t, c, bytes(d)) for t, c, d in got if isinstance(d, memoryview)) == loose  # as loose records give
    assert all(isinstance(d, (bytes, memoryview)) for _, _, d in got) and sum(loose.values()) > 100
