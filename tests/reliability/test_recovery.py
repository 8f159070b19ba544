"""Issue 13, reproduction 10: one damaged chunk length must not stop the walker; metadata near damage is kept;
losses are lower bounds ("at least"). Compared with mcap's own reader on the same files."""

from __future__ import annotations

import json
import struct

import pytest
from logs_testdata import write_motion_log
from mcap.reader import make_reader

from omnifuse.io.mcap_reader import LossReport, read_log
from omnifuse.io.mcap_scan import McapWalker
from omnifuse.io.recover import recover

from support import run_omnifuse


def _mcap_count(path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def _walk(path) -> tuple[int, LossReport, McapWalker]:
    with McapWalker(path) as walker:
        n = sum(1 for _ in walker.messages())
        return n, LossReport.from_index(walker.index, n), walker


@pytest.fixture(scope="module")
def sound(tmp_path_factory):
    path = write_motion_log(tmp_path_factory.mktemp("rec") / "sound.mcap", duration_s=12.0, chunk_size=16384)
    index = read_log(path).index
    return path, path.read_bytes(), index.chunk_indexes, _mcap_count(path)


def _damaged(tmp_path, data: bytes, offset: int, new: bytes, name: str):
    buf = bytearray(data)
    buf[offset:offset + len(new)] = new
    out = tmp_path / name
    out.write_bytes(bytes(buf))
    return out


@pytest.mark.parametrize("length_bytes", [struct.pack("<Q", 2**62), bytes.fromhex("deadbeefcafef00d"),
                                          struct.pack("<Q", 17)])
def test_a_damaged_chunk_length_resumes_from_the_summary_index(sound, tmp_path, length_bytes):
    _path, data, chunks, total = sound
    victim = chunks[len(chunks) // 3]
    bad = _damaged(tmp_path, data, victim.chunk_start_offset + 1, length_bytes, "len.mcap")
    assert _mcap_count(bad) == total          # mcap's own reader gets everything from the chunk indexes
    n, loss, _ = _walk(bad)
    assert n == total                          # on main: stopped at the damaged chunk
    assert loss.messages_lost == 0
    assert bad.read_bytes() == bytes(bytearray(data[:victim.chunk_start_offset + 1]) + length_bytes
                                     + data[victim.chunk_start_offset + 1 + 8:])


def test_recover_info_and_replay_read_everything_after_a_damaged_length(sound, tmp_path):
    _path, data, chunks, total = sound
    victim = chunks[len(chunks) // 2]
    bad = _damaged(tmp_path, data, victim.chunk_start_offset + 1, struct.pack("<Q", 2**62), "len.mcap")
    before = bad.read_bytes()
    result = recover(bad, tmp_path / "fixed.mcap")
    assert result["messages"] == total
    assert _mcap_count(tmp_path / "fixed.mcap") == total
    info = run_omnifuse("log", "info", str(bad), "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["messages"] == total
    replay = run_omnifuse("replay", str(bad), "--json", "--quiet")
    assert replay.returncode == 0, replay.stderr
    assert sum(json.loads(replay.stdout)["messages"].values()) == total
    assert bad.read_bytes() == before


def _without_summary(data: bytes, chunks) -> bytes:
    """The file cut right after its last chunk (and message indexes): as a recording killed before closing."""
    last = chunks[-1]
    end = last.chunk_start_offset + last.chunk_length + last.message_index_length
    return data[:end]


def test_without_summary_the_chunk_header_gives_the_length(sound, tmp_path):
    _path, data, chunks, total = sound
    cut = _without_summary(data, chunks)
    victim = chunks[len(chunks) // 3]
    bad = _damaged(tmp_path, cut, victim.chunk_start_offset + 1, struct.pack("<Q", 2**62), "nosummary.mcap")
    n, _loss, _ = _walk(bad)
    assert n == total


def test_without_summary_a_destroyed_chunk_is_skipped_and_counted_as_a_lower_bound(sound, tmp_path):
    path, data, chunks, total = sound
    cut = _without_summary(data, chunks)
    victim = chunks[len(chunks) // 3]
    # opcode, length and the chunk header: nothing says where this chunk ends
    bad = _damaged(tmp_path, cut, victim.chunk_start_offset, b"\xff" * 60, "destroyed.mcap")
    n, loss, _ = _walk(bad)
    with McapWalker(path) as walker:
        in_victim = sum(1 for m in walker.messages() if victim.message_start_time <= m[0] <= victim.message_end_time)
    assert total - in_victim - 50 <= n < total   # the chunks after it are read (at most a neighbour's overlap lost)
    assert loss.messages_lost is None            # unknowable without the indexes ...
    assert 0 < loss.messages_lost_estimate <= total - n   # ... so a lower bound, estimated from sizes
    assert "at least" in loss.warning(str(bad))


def test_damage_near_the_start_keeps_the_metadata_and_attachments(sound, tmp_path):
    _path, data, chunks, total = sound
    cut = _without_summary(data, chunks)
    bad = _damaged(tmp_path, cut, 8, b"\xee" * 20, "head.mcap")   # the header record
    n, _loss, walker = _walk(bad)
    assert n == total
    assert [a.name for a in walker.index.attachments] == ["vehicle.toml"]
    assert "test" in {m.name for m in walker.index.metadata}


def test_a_cut_that_leaves_nothing_of_a_chunk_is_still_counted(sound, tmp_path):
    _path, data, chunks, total = sound
    victim = chunks[int(len(chunks) * 0.8)]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:victim.chunk_start_offset + 9 + 60])   # its header, none of its messages
    n, loss, _ = _walk(cut)
    assert n < total
    assert loss.messages_lost is None
    assert loss.messages_lost_estimate > 0        # on main: "about 0 lost"
    assert "at least" in loss.warning(str(cut))
