"""read_log: roles through remappable topics, log-time order, helpful errors, and recovery of damaged files."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from logs_testdata import motion_messages, paper_vehicle, write_motion_log
from test_mcap_writer import write_with_rosbags

from omnifuse.config import Topics
from omnifuse.errors import OmnifuseError
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.io.topics import apply_topic_overrides
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES

DURATION = 4.0
EXPECTED = 4 * 200 + 1 + 2 * (4 * 100 + 1)


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return write_motion_log(tmp_path_factory.mktemp("r") / "motion.mcap", duration_s=DURATION, chunk_size=8192)


def test_reads_every_role_in_log_time_order(log):
    reader = read_log(log)
    got = list(reader.messages())
    stamps = [m.stamp_ns for _, m in got]
    assert stamps == sorted(stamps)
    expected = {(t, m.stamp_ns): m for t, m in motion_messages(paper_vehicle(), DURATION)}
    role_topic = {ROLE_IMU: "/imu", ROLE_JOINT_STATES: "/joint_states", ROLE_GROUND_TRUTH: "/ground_truth/odom"}
    assert len(got) == EXPECTED
    assert all(expected[(role_topic[r], m.stamp_ns)] == m for r, m in got)
    assert not reader.loss.damaged
    assert reader.vehicle() == paper_vehicle()
    assert reader.metadata["test"]["motion"].startswith("forward")


def test_topics_are_remappable(tmp_path):
    path = write_motion_log(tmp_path / "m.mcap", 1.0, topics={"/imu": "/my/imu", "/joint_states": "/tracks"})
    topics = apply_topic_overrides(Topics(), ["imu=/my/imu", "joint_states=/tracks"])
    reader = read_log(path, topics)
    roles = {r for r, _ in reader.messages()}
    assert roles == {ROLE_IMU, ROLE_JOINT_STATES, ROLE_GROUND_TRUTH}
    default = read_log(path)
    assert default.skipped == {"/my/imu": "sensor_msgs/msg/Imu", "/tracks": "sensor_msgs/msg/JointState"}
    with pytest.raises(OmnifuseError) as err:
        default.require(ROLE_IMU, any_of=(ROLE_JOINT_STATES, "wheel_odom"))
    assert "/my/imu (sensor_msgs/msg/Imu)" in str(err.value) and "/tracks" in str(err.value)
    assert "--topic imu=" in str(err.value)


def test_bad_topic_override_is_a_clear_error():
    with pytest.raises(OmnifuseError, match="ROLE=TOPIC"):
        apply_topic_overrides(Topics(), ["gyro=/x"])
    with pytest.raises(OmnifuseError, match="start with"):
        apply_topic_overrides(Topics(), ["imu=x"])


def test_topic_with_the_wrong_type_names_both(tmp_path):
    path = tmp_path / "wrong.mcap"
    js = next(m for t, m in motion_messages(paper_vehicle(), 0.01) if t == "/joint_states")
    with LogWriter(path) as w:
        w.write("/imu", js)
    with pytest.raises(OmnifuseError, match=r"/imu .*JointState.*expects sensor_msgs/msg/Imu"):
        read_log(path)


def test_no_vehicle_attachment_asks_for_one(tmp_path):
    path = write_motion_log(tmp_path / "nv.mcap", 0.2, with_vehicle=False)
    with pytest.raises(OmnifuseError, match=r"no vehicle\.toml attachment; pass --vehicle"):
        read_log(path).vehicle()
    assert read_log(path).vehicle(Path(__file__).resolve().parents[2] / "datasets/vehicles/paper-omnitrack.toml")


def test_reads_a_bag_rosbags_wrote(tmp_path):
    path = write_with_rosbags(tmp_path / "bag", 1.0)
    got = list(read_log(path).messages())
    expected = sorted(motion_messages(paper_vehicle(), 1.0), key=lambda tm: tm[1].stamp_ns)
    assert [m for _, m in got] == [m for _, m in expected]
    # the bag directory itself works too (ros2 bag record -s mcap writes one)
    assert sum(1 for _ in read_log(tmp_path / "bag").messages()) == len(expected)
    with pytest.raises(OmnifuseError, match=r"no \.mcap file"):
        read_log(tmp_path)


def test_not_an_mcap_file(tmp_path):
    for content, what in ((b"", "empty file"), (b"hello world, not a log", "no MCAP magic")):
        path = tmp_path / "x.mcap"
        path.write_bytes(content)
        with pytest.raises(OmnifuseError, match=what):
            read_log(path)
    with pytest.raises(OmnifuseError, match="no such file"):
        read_log(tmp_path / "missing.mcap")


def _count(path: Path) -> tuple[int, object]:
    reader = read_log(path)
    n = sum(1 for _ in reader.messages())
    return n, reader.loss


def test_truncated_at_many_offsets_yields_what_is_readable_monotonically(log, tmp_path):
    data = log.read_bytes()
    offsets = sorted({*range(0, len(data), max(1, len(data) // 60)), len(data) - 1, len(data) - 30, 9, 200})
    previous = -1
    for cut in offsets:
        path = tmp_path / "cut.mcap"
        path.write_bytes(data[:cut])
        if cut < 8:
            with pytest.raises(OmnifuseError, match="not an MCAP file"):
                read_log(path)
            continue
        n, loss = _count(path)
        assert n >= previous, f"cut at {cut}: {n} < {previous}"
        previous = n
        assert loss.damaged
        assert n + (loss.messages_lost_estimate or 0) <= EXPECTED
    assert previous >= EXPECTED - 200   # the last chunk at most


def test_corrupt_chunk_in_the_middle_loses_that_chunk_only(log, tmp_path):
    data = bytearray(log.read_bytes())
    reader = read_log(log)
    chunks = reader.index.chunk_indexes
    victim = chunks[len(chunks) // 2]
    inside = victim.chunk_start_offset + victim.chunk_length // 2
    data[inside:inside + 16] = bytes(random.Random(1).randrange(256) for _ in range(16))
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(data))
    n, loss = _count(path)
    assert loss.chunks_damaged == 1
    assert loss.messages_lost is not None and loss.messages_lost > 0
    assert n + loss.messages_lost == EXPECTED


def test_garbage_record_header_is_skipped_to_the_next_chunk(log, tmp_path):
    data = bytearray(log.read_bytes())
    chunks = read_log(log).index.chunk_indexes
    victim = chunks[3]
    data[victim.chunk_start_offset:victim.chunk_start_offset + 9] = b"\xff" * 9
    path = tmp_path / "garbage.mcap"
    path.write_bytes(bytes(data))
    n, loss = _count(path)
    assert loss.chunks_damaged >= 1
    assert EXPECTED - 300 < n < EXPECTED
    assert n + loss.messages_lost == EXPECTED


def test_out_of_order_chunks_are_merged_into_log_time_order(tmp_path):
    path = tmp_path / "ooo.mcap"
    msgs = list(motion_messages(paper_vehicle(), 2.0))
    # interleave two halves: chunks overlap in time
    half = len(msgs) // 2
    order = [m for pair in zip(msgs[half:], msgs[:half], strict=False) for m in pair]
    with LogWriter(path, chunk_size=2048) as w:
        for topic, msg in order:
            w.write(topic, msg)
    stamps = [m.stamp_ns for _, m in read_log(path).messages()]
    assert stamps == sorted(stamps) and len(stamps) == len(order)


def test_random_damage_never_raises_anything_but_a_clear_error(log, tmp_path):
    """Flip bytes and splice garbage anywhere (headers, chunk bodies, indexes, summary, footer)."""
    data = log.read_bytes()
    rng = random.Random(7)
    path = tmp_path / "fuzz.mcap"
    for trial in range(60):
        damaged = bytearray(data)
        for _ in range(1 + trial % 4):
            at = rng.randrange(len(damaged))
            width = rng.choice((1, 2, 8, 64))
            damaged[at:at + width] = bytes(rng.randrange(256) for _ in range(width))
        path.write_bytes(bytes(damaged))
        try:
            reader = read_log(path)
            n = sum(1 for _ in reader.messages())
        except OmnifuseError:
            continue
        assert 0 <= n <= EXPECTED + 5


def test_pending_messages_are_bounded_when_a_late_chunk_starts_early(tmp_path, monkeypatch):
    from omnifuse.io import mcap_scan

    monkeypatch.setattr(mcap_scan, "MAX_PENDING", 500)
    msgs = list(motion_messages(paper_vehicle(), 4.0))
    path = tmp_path / "late.mcap"
    with LogWriter(path, chunk_size=4096) as w:
        for topic, msg in msgs[1:]:
            w.write(topic, msg)
        w.write(*msgs[0])   # the earliest message, last in the file: every chunk 'could' hold earlier ones
    got = [m for _, m in read_log(path).messages()]
    assert len(got) == len(msgs)
    got.remove(msgs[0][1])   # the straggler comes out late (after what the bound released); the rest in order
    stamps = [m.stamp_ns for m in got]
    assert stamps == sorted(stamps)


def test_other_channels_are_skipped_and_listed(tmp_path):
    path = tmp_path / "mixed.mcap"
    with LogWriter(path) as w:
        for topic, msg in motion_messages(paper_vehicle(), 0.5):
            w.write(topic, msg)
        w.write_raw("/diagnostics_text", "std_msgs/msg/String", b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", 5)
    reader = read_log(path)
    assert reader.skipped == {"/diagnostics_text": "std_msgs/msg/String"}
    roles = {r for r, _ in reader.messages()}
    assert roles == {ROLE_IMU, ROLE_JOINT_STATES, ROLE_GROUND_TRUTH}
    counts = {c.topic: c.count for c in reader.channels()}
    assert counts["/diagnostics_text"] == 1 and counts["/imu"] == 101


def test_batches_decode_what_one_by_one_decodes(tmp_path):
    """The reader decodes a list of messages at once (the IMU's and joint states' in bulk where their layout
    repeats): the same messages, in the same order, as walking the file and decoding each message alone, on a
    log whose layouts change now and then (another frame, other joints, big endian) and where some messages do
    not decode (cut short, a length broken); the same count of undecodable ones. Iterating the stream and
    taking its lists give the same too."""
    import struct

    from logs_rosbags import TYPESTORE, to_rosbags

    from omnifuse.io.cdr import CdrError, decode, encode
    from omnifuse.io.mcap_scan import McapWalker
    from omnifuse.io.ros2_types import IMU, JOINT_STATE
    from omnifuse.messages import ZERO9, Imu, JointState

    rng = random.Random(5)
    path = tmp_path / "mixed.mcap"
    t0 = 1_700_000_000_000_000_000
    with LogWriter(path, chunk_size=64 * 1024) as writer:
        for k in range(6000):
            stamp = t0 + k * 5_000_000
            frame = "imu_link" if (k // 700) % 3 else "imu"
            imu = Imu(stamp, frame, (0.0, 0.0, rng.random(), 1.0), (1e-4,) + (0.0,) * 8,
                      (0.0, 0.0, rng.gauss(0, 1)), ZERO9 if k % 1000 < 900 else (rng.random(),) * 9,
                      (0.0, 0.0, 9.81), ZERO9)
            data = bytearray(encode(imu))
            if k % 1500 == 1400:
                data = bytearray(TYPESTORE.serialize_cdr(to_rosbags(imu), IMU, little_endian=False))
            if k % 997 == 13:
                del data[rng.randrange(len(data)):]  # cut short: does not decode
            writer.write_raw("/imu", IMU, bytes(data), stamp)
            if k % 2 == 0:
                names = ("a", "b", "c", "d") if (k // 900) % 2 else ("left", "right")
                js = JointState(stamp, names, tuple(rng.random() for _ in names), tuple(rng.random() for _ in names))
                data = bytearray(encode(js))
                if k % 1201 == 100:
                    data[16:20] = struct.pack("<I", 10**6)  # a broken name count
                writer.write_raw("/joint_states", JOINT_STATE, bytes(data), stamp)

    walker = McapWalker(path)
    types = {c.id: (c.topic, walker.index.schema_name(c.id)) for c in walker.index.channels.values()}
    expected, undecodable = [], 0
    for _t, cid, data in walker.messages():
        topic, ros_type = types[cid]
        try:
            msg = decode(ros_type, bytes(data))
        except (CdrError, struct.error, ValueError, IndexError):
            undecodable += 1
            continue
        expected.append((ROLE_IMU if topic == "/imu" else ROLE_JOINT_STATES, repr(msg)))
    assert undecodable > 3

    reader = read_log(path)
    pairs = list(reader.messages())
    got = [(role, repr(msg)) for role, msg in pairs]
    assert got == expected
    assert reader.loss.undecodable == undecodable
    lists = list(read_log(path).messages().batches())
    assert len(lists) > 10 and all(lists)
    assert [(role, repr(msg)) for batch in lists for role, msg in batch] == expected

    # a stream peeked at and then handed on (to the runner, which takes its lists) loses nothing
    stream = read_log(path).messages()
    first = [next(stream) for _ in range(3)]
    rest = [pair for batch in stream.batches() for pair in batch]
    assert [(role, repr(msg)) for role, msg in first + rest] == expected

    # the replay's way: the lists' messages made only when read (cdr_bulk.Batch), one at a time, in any order,
    # before or after the whole list; every way gives the eager decoders' messages to the bit
    eager = [(role, _bits(msg)) for role, msg in pairs]
    _lazy_reads_give_the_eager_messages(path, rng, eager)
    _lazy_reads_give_the_eager_messages(path, rng, [p for p in eager if p[0] == ROLE_IMU], (ROLE_IMU,))  # one channel


def _bits(msg) -> tuple:
    """A message's fields, floats as their bits (a NaN's payload, -0.0), so that equal means the same bits."""
    import dataclasses
    import struct

    def of(value):
        if isinstance(value, float):
            return struct.pack("<d", value)
        if isinstance(value, tuple):
            return tuple(map(of, value))
        return value

    return type(msg).__name__, tuple(of(getattr(msg, f.name)) for f in dataclasses.fields(msg))


def _lazy_reads_give_the_eager_messages(path: Path, rng: random.Random, eager: list,
                                        roles: tuple[str, ...] | None = None) -> None:
    """The lists of a log read with ``roles`` (a Batch each), read in several ways, against ``eager`` (role and
    :func:`_bits` of the messages read one by one)."""
    from omnifuse.io import cdr_bulk
    from omnifuse.messages import INPUT_ROLES

    roles = roles or INPUT_ROLES
    lazy = list(read_log(path, roles=roles).messages().batches())
    assert sum(isinstance(b, cdr_bulk.Batch) and b._list is None for b in lazy) > 10  # made lazily, not yet read
    at = 0
    for n, batch in enumerate(lazy):
        size = len(batch)
        want = eager[at:at + size]
        at += size
        # one at a time: a few (the run loop's stops and held messages) or more than MATERIALISE_AFTER
        reads = rng.sample(range(-size, size), min(size, (3, 12, cdr_bulk.MATERIALISE_AFTER + 8)[n % 3]))
        seen = {}
        for i in reads:
            role, msg = batch[i]
            assert (role, _bits(msg)) == want[i]
            assert batch[i][1] is seen.setdefault(i % size, msg)  # read again: the same object
        if n % 4 == 1:
            assert [(r, _bits(m)) for r, m in batch[size // 3:]] == want[size // 3:]  # a slice: all made at once
        whole = list(batch)
        assert [(r, _bits(m)) for r, m in whole] == want
        assert all(whole[i][1] is msg for i, msg in seen.items())  # those handed out stay what they were
        if n % 5 == 0:
            assert [(r, _bits(m)) for r, m in (batch[i] for i in range(size))] == want
    assert at == len(eager)


def test_a_chunk_index_that_lies_changes_nothing(tmp_path, monkeypatch):
    """The walker takes a chunk's message records at once where its message index (the records after the chunk)
    says where they start, after checking that they are what walking the records one by one meets: an index with
    an offset moved, doubled, beyond the chunk or missing gives the same messages, counts and damage as the walk
    one by one (the index is a hint only), on a sound file and on one cut short."""
    import struct

    from omnifuse.io import mcap_scan

    path = write_motion_log(tmp_path / "m.mcap", duration_s=6.0, chunk_size=64 * 1024)
    data = path.read_bytes()
    pairs = []  # (file offset of a pair's chunk offset, the pairs of its record)
    pos = 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == mcap_scan.OP_MESSAGE_INDEX:
            count = struct.unpack_from("<I", data, pos + 11)[0] // 16
            pairs += [pos + 15 + 16 * k + 8 for k in range(count)]
        if op == mcap_scan.OP_FOOTER:
            break
        pos += 9 + length
    assert len(pairs) > 1000

    def walk(blob: bytes, hinted: bool) -> tuple:
        monkeypatch.setattr(mcap_scan, "MIN_INDEXED", 64 if hinted else 10**12)
        p = tmp_path / "v.mcap"
        p.write_bytes(blob)
        with mcap_scan.McapWalker(p) as w:
            got = [list(b) for b in w.batches(lambda c: c.topic != "/ground_truth/odom")]
            return got, [(d.offset, d.what, d.messages_lost) for d in w.index.damage], w.index.message_counts

    taken = []
    indexed = mcap_scan.McapWalker._indexed_records
    monkeypatch.setattr(mcap_scan.McapWalker, "_indexed_records",
                        lambda self, *a: taken.append(indexed(self, *a)) or taken[-1])
    rng = random.Random(3)
    assert walk(data, True) == walk(data, False)
    assert len(taken) > 3 and all(taken[1:])  # the sound file's chunks taken at once (the first one holds definitions)
    for case in range(12):
        blob = bytearray(data)
        for at in rng.sample(pairs, 1 + case % 3):
            (offset,) = struct.unpack_from("<Q", blob, at)
            other = struct.unpack_from("<Q", blob, rng.choice(pairs))[0]
            moved = (offset + 1, offset - 9, other, 2**40, 0, offset + 31)[case % 6]
            struct.pack_into("<Q", blob, at, max(0, moved))
        if case >= 8:
            blob = blob[:len(blob) * (case - 3) // 10]  # cut short too
        assert walk(bytes(blob), True) == walk(bytes(blob), False), case
    blob = bytearray(data)  # the index of a chunk without its first message: the walk one by one still meets it
    firsts = [at for at in pairs if struct.unpack_from("<Q", data, at)[0] == 0 and at + 16 in pairs]
    for at in firsts:
        blob[at:at + 8] = blob[at + 16:at + 24]
    assert len(firsts) > 3 and walk(bytes(blob), True) == walk(data, False)
