"""recover(): a damaged log's readable messages, exactly, in a complete file that rosbags reads."""

from __future__ import annotations

from logs_testdata import write_motion_log
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from omnifuse.io.mcap_reader import read_log
from omnifuse.io.recover import recover


def test_recover_a_log_with_a_corrupt_chunk(tmp_path):
    log = write_motion_log(tmp_path / "in.mcap", 4.0, chunk_size=8192)
    data = bytearray(log.read_bytes())
    victim = read_log(log).index.chunk_indexes[2]
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle:middle + 8] = b"\x00" * 8
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    result = recover(damaged, tmp_path / "fixed.mcap")
    total = 4 * 200 + 1 + 2 * (4 * 100 + 1)
    assert result["loss"]["chunks_damaged"] == 1
    assert result["messages"] + result["loss"]["messages_lost"] == total
    with Reader(tmp_path / "fixed.mcap") as reader:
        assert reader.message_count == result["messages"]
        assert {c.topic for c in reader.connections} == {"/imu", "/joint_states", "/ground_truth/odom"}
    with open(tmp_path / "fixed.mcap", "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert [a.name for a in reader.iter_attachments()] == ["vehicle.toml"]
        originals = {(c.topic, m.log_time, m.sequence): m.data for _, c, m in reader.iter_messages()}
    assert meta["omnifuse.recovery"]["messages_lost"] == str(result["loss"]["messages_lost"])
    assert meta["test"]["motion"].startswith("forward")
    with open(log, "rb") as f:
        source = {(c.topic, m.log_time, m.sequence): m.data for _, c, m in make_reader(f).iter_messages()}
    assert all(source[key] == value for key, value in originals.items())   # exact bytes, times, sequences
