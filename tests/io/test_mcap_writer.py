"""LogWriter files are read back by independent readers (rosbags, mcap-ros2-support) field for field."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from logs_rosbags import TYPESTORE, from_rosbags
from logs_testdata import motion_messages, paper_vehicle, write_motion_log
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from omnifuse.errors import OmnifuseError
from omnifuse.io import cdr
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.messages import TFMessage, TransformStamped
from omnifuse.vehicle import parse_vehicle

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return write_motion_log(tmp_path_factory.mktemp("w") / "motion.mcap", duration_s=3.0)


def test_rosbags_reads_every_message_field_for_field(log):
    expected = list(motion_messages(paper_vehicle(), 3.0))
    got = []
    with Reader(log) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/imu": "sensor_msgs/msg/Imu", "/joint_states": "sensor_msgs/msg/JointState",
            "/ground_truth/odom": "nav_msgs/msg/Odometry"}
        for conn, timestamp, data in reader.messages():
            msg = from_rosbags(TYPESTORE.deserialize_cdr(data, conn.msgtype))
            assert timestamp == msg.stamp_ns
            got.append((conn.topic, msg))
    assert len(got) == len(expected) == 3 * 200 + 1 + 2 * (3 * 100 + 1)
    assert sorted(got, key=lambda tm: (tm[1].stamp_ns, tm[0])) == sorted(expected,
                                                                         key=lambda tm: (tm[1].stamp_ns, tm[0]))


def test_mcap_ros2_decodes_every_message(log):
    expected = {(t, m.stamp_ns): m for t, m in motion_messages(paper_vehicle(), 3.0)}
    seen = 0
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        for schema, channel, message, ros_msg in reader.iter_decoded_messages():
            mine = expected[(channel.topic, message.log_time)]
            assert ros_msg.header.stamp.sec * 10**9 + ros_msg.header.stamp.nanosec == mine.stamp_ns
            if schema.name == "sensor_msgs/msg/Imu":
                assert list(ros_msg.orientation_covariance) == list(mine.orientation_covariance)
                assert (ros_msg.angular_velocity.z, ros_msg.linear_acceleration.z) == (
                    mine.angular_velocity[2], mine.linear_acceleration[2])
                assert (ros_msg.orientation.z, ros_msg.orientation.w) == mine.orientation[2:]
            elif schema.name == "sensor_msgs/msg/JointState":
                assert tuple(ros_msg.name) == mine.name
                assert tuple(ros_msg.velocity) == mine.velocity
                assert tuple(ros_msg.position) == mine.position
                assert list(ros_msg.effort) == []
            else:
                assert ros_msg.child_frame_id == mine.child_frame_id
                assert (ros_msg.pose.pose.position.x, ros_msg.pose.pose.position.y) == mine.position[:2]
                assert ros_msg.twist.twist.angular.z == mine.angular[2]
                assert tuple(ros_msg.pose.covariance) == mine.pose_covariance
            seen += 1
    assert seen == len(expected)


def test_vehicle_attachment_and_metadata(log):
    with open(log, "rb") as f:
        reader = make_reader(f)
        attachments = list(reader.iter_attachments())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert [(a.name, a.media_type) for a in attachments] == [("vehicle.toml", "application/toml")]
    assert parse_vehicle(attachments[0].data.decode()) == paper_vehicle()
    assert metadata["test"] == {"motion": "forward, sideways, turn, diagonal"}
    assert metadata["omnifuse"]["version"]


def test_tf_messages_and_raw_copies(tmp_path):
    path = tmp_path / "tf.mcap"
    tf = TFMessage((TransformStamped(5, "odom", "base_link", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),))
    with LogWriter(path, vehicle=None) as log:
        log.write("/tf", tf, log_time_ns=9)
        log.write_raw("/tf2", "tf2_msgs/msg/TFMessage", cdr.encode(tf), 10)
        with pytest.raises(OmnifuseError, match="already carries"):
            log.write("/tf", paper_joint_state())
    with Reader(path) as reader:
        rows = [(c.topic, t, from_rosbags(TYPESTORE.deserialize_cdr(d, c.msgtype))) for c, t, d in reader.messages()]
    assert rows == [("/tf", 9, tf), ("/tf2", 10, tf)]


def paper_joint_state():
    return next(m for t, m in motion_messages(paper_vehicle(), 0.01) if t == "/joint_states")


def test_unwritable_path_is_a_clear_error(tmp_path):
    with pytest.raises(OmnifuseError, match="cannot write"):
        LogWriter(tmp_path / "no" / "such" / "dir.mcap")


def test_writer_finishes_the_file_when_the_body_raises(tmp_path):
    path = tmp_path / "err.mcap"
    with pytest.raises(RuntimeError), LogWriter(path, vehicle=paper_vehicle()) as log:
        for topic, msg in motion_messages(paper_vehicle(), 0.5):
            log.write(topic, msg)
        raise RuntimeError("user code failed")
    with Reader(path) as reader:
        assert reader.message_count == 101 + 51 + 51


RECORDER = """
import sys, time
sys.path.insert(0, {tests!r})
from logs_testdata import motion_messages, paper_vehicle
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
log = LogWriter({path!r}, vehicle=paper_vehicle(), chunk_size=4096, flush_interval_s=0.05)
n = 0
for topic, msg in motion_messages(paper_vehicle(), 1000.0):
    log.write(topic, msg)
    n += 1
    if n % 50 == 0:
        time.sleep(0.005)
        print(n, flush=True)
"""


def test_live_recording_survives_kill_9(tmp_path):
    path = tmp_path / "live.mcap"
    code = RECORDER.format(tests=str(Path(__file__).parent), path=str(path))
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env, text=True)
    written = 0
    deadline = time.monotonic() + 20
    while written < 3000 and time.monotonic() < deadline:
        written = int(proc.stdout.readline())
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    count = 0
    with open(path, "rb") as f:
        try:
            for schema, _channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                cdr.decode(schema.name, message.data)
                count += 1
        except Exception:  # the torn last chunk ends the stream
            pass
    assert written >= 3000
    # Everything but the last flush interval's chunk is there (at most a few hundred messages at this rate).
    assert count >= written - 600, (count, written)
    # omnifuse's own reader gets at least as much, in time order, and says the file was not finished
    reader = read_log(path)
    stamps = [m.stamp_ns for _, m in reader.messages()]
    assert len(stamps) >= count and stamps == sorted(stamps)
    assert reader.loss.summary_missing and reader.loss.warning(str(path))
    assert reader.vehicle() == paper_vehicle()


def write_with_rosbags(directory: Path, duration_s: float = 1.0) -> Path:
    """A ROS 2 bag (mcap storage) written by rosbags, as ``ros2 bag record`` would; returns the .mcap inside."""
    from logs_rosbags import to_rosbags
    from rosbags.rosbag2 import StoragePlugin, Writer

    from omnifuse.io.ros2_types import ros_type_of

    with Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for topic, msg in motion_messages(paper_vehicle(), duration_s):
            ros_type = ros_type_of(msg)
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, ros_type, typestore=TYPESTORE)
            writer.write(conns[topic], msg.stamp_ns, TYPESTORE.serialize_cdr(to_rosbags(msg), ros_type))
    return next(directory.glob("*.mcap"))


def test_omnifuse_decodes_a_log_rosbags_wrote(tmp_path):
    path = write_with_rosbags(tmp_path / "bag")
    expected = sorted(motion_messages(paper_vehicle(), 1.0), key=lambda tm: (tm[1].stamp_ns, tm[0]))
    with open(path, "rb") as f:
        got = [(c.topic, cdr.decode(s.name, m.data)) for s, c, m in make_reader(f).iter_messages()]
    assert sorted(got, key=lambda tm: (tm[1].stamp_ns, tm[0])) == expected


@pytest.mark.parametrize("compression", ["ZSTD", "LZ4", "NONE"])
def test_fast_message_path_writes_the_same_bytes_as_mcap(tmp_path, compression):
    from mcap.writer import CompressionType, Writer

    from omnifuse.io.mcap_writer import LeanMcapWriter

    records = [(topic, cdr.encode(msg), msg.stamp_ns) for topic, msg in motion_messages(paper_vehicle(), 3.0)]
    outputs = []
    for cls in (Writer, LeanMcapWriter):
        path = tmp_path / f"{cls.__name__}.mcap"
        with open(path, "wb") as f:
            writer = cls(f, chunk_size=4096, compression=CompressionType[compression])
            assert cls is Writer or writer._fast
            writer.start(profile="ros2", library="test")
            channels = {}
            for seq, (topic, data, stamp) in enumerate(records):
                if topic not in channels:
                    schema = writer.register_schema(topic, "ros2msg", b"")
                    channels[topic] = writer.register_channel(topic, "cdr", schema)
                writer.add_message(channels[topic], stamp, data, stamp + 1, seq)
            writer.finish()
        outputs.append(path.read_bytes())
    assert outputs[0] == outputs[1]


# ------------------------------------------------------------------------------- message groups (the -o hot path)
def _planar_payloads(k: int) -> tuple[tuple, tuple]:
    """An estimate's odom and tf payload values (PlanarPoseEncoder's layouts), the k-th of a run."""
    encoder = cdr.PlanarPoseEncoder("odom", "base_link")
    stamp = 1_700_000_000_000_000_000 + k * 10_000_000
    sec, nanosec = divmod(stamp, 10**9)
    pose = (0.01 * k, -0.02 * k, 0.0, 0.0, 0.1 * k, 0.9)
    odom = (encoder.odometry_head, sec, nanosec, encoder.odometry_names, *pose, *(float(i + k) for i in range(9)),
            0.3, -0.1, 0.05, *(float(i - k) for i in range(9)))
    return odom, (encoder.transform_head, sec, nanosec, encoder.transform_names, *pose)


def _write_planar_log(path: Path, use_group: bool, parts: int, chunk_size: int, flush: float | None,
                      n: int = 700) -> bytes:
    """The same messages through a MessageGroup or through write_raw, with other writes between (another topic,
    and the group's own topic) so that channels, sequences, indexes and chunk boundaries all interleave."""
    import struct

    from omnifuse.io.ros2_types import ODOMETRY, TF_MESSAGE

    encoder = cdr.PlanarPoseEncoder("odom", "base_link")
    formats = [("/omnifuse/odom", ODOMETRY, encoder.odometry_format),
               ("/tf", TF_MESSAGE, encoder.transform_format)][:parts]
    tf = cdr.encode(TFMessage((TransformStamped(5, "map", "odom", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),)))
    with LogWriter(path, metadata={"test": {"k": "v"}}, chunk_size=chunk_size, flush_interval_s=flush) as log:
        group = log.group(formats)
        for k in range(n):
            payloads = _planar_payloads(k)[:parts]
            stamp = 1_700_000_000_000_000_000 + k * 10_000_000
            if k % 7 == 3:
                log.write_raw("/tf_static", TF_MESSAGE, tf, stamp - 1)
            if k % 50 == 49:  # the group's own channel written outside the group
                log.write_raw("/omnifuse/odom", ODOMETRY, struct.pack(formats[0][2], *payloads[0]), stamp - 2)
            if use_group:
                group.write(stamp, *payloads)
            else:
                for (topic, ros_type, fmt), values in zip(formats, payloads, strict=True):
                    log.write_raw(topic, ros_type, struct.pack(fmt, *values), stamp)
    return path.read_bytes()


@pytest.mark.parametrize(("parts", "chunk_size", "flush"), [(2, 1 << 20, None), (2, 4096, None), (2, 3000, 1e-4),
                                                            (1, 4096, None)])
def test_message_group_writes_the_bytes_of_write_raw(tmp_path, parts, chunk_size, flush):
    """One struct pack per group gives the file of one write_raw per message: every byte (sequence numbers,
    statistics, chunk boundaries where a chunk closes between the two records, indexes, flushes)."""
    if flush is not None:  # the flush interval makes chunk boundaries follow the clock: the same clock for both
        clock = iter(range(10**9))
        time_monotonic = time.monotonic
        time.monotonic = lambda: next(clock) * 1e-5
    try:
        grouped = _write_planar_log(tmp_path / "group.mcap", True, parts, chunk_size, flush)
        if flush is not None:
            clock = iter(range(10**9))
        each = _write_planar_log(tmp_path / "each.mcap", False, parts, chunk_size, flush)
    finally:
        if flush is not None:
            time.monotonic = time_monotonic
    assert grouped == each
    with open(tmp_path / "group.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) > (1 if chunk_size < 1 << 20 else 0)
        messages = list(reader.iter_messages())
    assert len(messages) == 700 * parts + 100 + 14
    odom = [(m.sequence, m.log_time) for _, c, m in messages if c.topic == "/omnifuse/odom"]
    assert [s for s, _ in odom] == list(range(len(odom)))


def test_message_group_on_mcap_own_message_path(tmp_path, monkeypatch):
    """Without the mcap 1.6 attributes the lean path needs, the group writes through mcap's own path: the same
    file."""
    import omnifuse.io.mcap_writer as mcap_writer

    monkeypatch.setattr(mcap_writer, "ZSTD_LEVEL", 3)  # mcap's own path compresses at its default level
    lean = _write_planar_log(tmp_path / "lean.mcap", True, 2, 4096, None)
    monkeypatch.setattr(mcap_writer, "_MCAP_WRITER_ATTRIBUTES", ("no_such_attribute",))
    with LogWriter(tmp_path / "probe.mcap") as probe:
        assert probe._writer.chunk is None
    assert _write_planar_log(tmp_path / "mcap.mcap", True, 2, 4096, None) == lean


def test_message_group_refuses_a_closed_log_and_a_third_part(tmp_path):
    from omnifuse.io.ros2_types import ODOMETRY

    encoder = cdr.PlanarPoseEncoder("odom", "base_link")
    log = LogWriter(tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="one or two parts"):
        log.group([(f"/t{i}", ODOMETRY, encoder.odometry_format) for i in range(3)])
    group = log.group([("/omnifuse/odom", ODOMETRY, encoder.odometry_format)])
    odom, _ = _planar_payloads(1)
    group.write(10, odom)
    log.close()
    with pytest.raises(OmnifuseError, match="already closed"):
        group.write(11, odom)
    with open(tmp_path / "x.mcap", "rb") as f:
        assert [m.sequence for _, _, m in make_reader(f).iter_messages()] == [0]


def test_a_log_time_mcap_cannot_hold_is_refused_before_anything_is_booked(tmp_path):
    """write_raw refuses a log time outside 0 .. 2^64 - 1 with one error and books nothing (no index entry,
    count or sequence number), so the file still closes with everything before it; a group on one topic twice
    is the writer's own error."""
    from omnifuse.io.ros2_types import ODOMETRY, TF_MESSAGE

    encoder = cdr.PlanarPoseEncoder("odom", "base_link")
    odom, _ = _planar_payloads(1)
    payload = struct.pack(encoder.odometry_format, *odom)
    log = LogWriter(tmp_path / "t.mcap")
    log.write_raw("/omnifuse/odom", ODOMETRY, payload, 10)
    for bad in (-1, 2**64):
        with pytest.raises(OmnifuseError, match="cannot be stored in MCAP"):
            log.write_raw("/omnifuse/odom", ODOMETRY, payload, bad)
    log.write_raw("/omnifuse/odom", ODOMETRY, payload, 2**64 - 1)
    with pytest.raises(OmnifuseError, match="already carries"):
        log.group([("/omnifuse/odom", ODOMETRY, encoder.odometry_format),
                   ("/omnifuse/odom", TF_MESSAGE, encoder.transform_format)])
    log.close()
    with open(tmp_path / "t.mcap", "rb") as f:
        reader = make_reader(f)
        assert [(m.log_time, m.sequence) for _, _, m in reader.iter_messages()] == [(10, 0), (2**64 - 1, 1)]
        assert reader.get_summary().statistics.message_count == 2


def test_inputs_whose_stamps_mcap_cannot_hold_are_not_copied_but_counted_and_said(tmp_path, cli):
    """--with-input of a log whose first second is stamped before 1970: the estimator rejects those messages
    (bad_stamp), the output copies the others, says how many it could not copy, and is complete."""
    vehicle = paper_vehicle()
    names = tuple(vehicle.track_names)
    from omnifuse.messages import JointState

    with LogWriter(tmp_path / "in.mcap", vehicle=vehicle) as w:
        for i in range(200):
            stamp = -1_000_000_000 + i * 10_000_000
            w.write("/joint_states", JointState(stamp, names, velocity=(1.0, -1.0, 1.0, -1.0)),
                    log_time_ns=max(stamp, 0))
    done = cli("replay", tmp_path / "in.mcap", "--with-input", "-o", tmp_path / "out.mcap")
    assert done.returncode == 0, done.stderr
    assert "100 messages not copied to /joint_states" in done.stderr and "Traceback" not in done.stderr
    with open(tmp_path / "out.mcap", "rb") as f:
        counts = {}
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/joint_states"] == 100 and counts["/omnifuse/odom"] > 0


def test_mcap_sink_writes_the_estimates_odometry_and_tf(tmp_path):
    """McapSink's packed records are cdr.encode of Estimate.to_odometry() and its odometry_to_tf, for any yaw
    (signed zeros of the quaternion, yaw beyond pi); mcap-ros2-support decodes them."""
    import math

    import numpy as np

    from omnifuse.estimator import Estimate
    from omnifuse.io.sinks import McapSink, odometry_to_tf

    rng = np.random.default_rng(3)
    yaws = [0.0, -0.0, 1.0, -1.0, math.pi, -math.pi, 4.0, -7.5, 1e-300, -1e-300]
    estimates = []
    for k, yaw in enumerate(yaws * 3):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        estimates.append(Estimate(1_700_000_000_000_000_000 + k * 3_333_333, float(rng.normal()), -0.0 if k == 4
                                  else float(rng.normal()), yaw, rng.normal(size=3), a @ a.T, b @ b.T))
    path = tmp_path / "est.mcap"
    sink = McapSink(LogWriter(path))
    for estimate in estimates:
        sink.on_estimate(estimate)
    sink.close()
    with open(path, "rb") as f:
        got = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for _, c, m in make_reader(f).iter_messages()]
    expected = []
    for k, estimate in enumerate(estimates):
        odom = estimate.to_odometry()
        expected += [("/omnifuse/odom", odom.stamp_ns, odom.stamp_ns, k, cdr.encode(odom)),
                     ("/tf", odom.stamp_ns, odom.stamp_ns, k, cdr.encode(odometry_to_tf(odom)))]
    assert got == expected
    with open(path, "rb") as f:
        decoded = [(c.topic, ros) for _, c, _, ros in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert decoded[12][1].pose.pose.orientation.z == math.sin(4.0 / 2)  # the 7th estimate: yaw 4.0
    assert math.copysign(1.0, decoded[14][1].pose.pose.orientation.x) == -1.0  # yaw -7.5: quat_from_rpy gives -0.0
    assert decoded[15][1].transforms[0].child_frame_id == "base_link"


# ------------------------------------------------------------ McapSink's batches (the -o hot path) against one by one
def _estimates(n: int, seed: int = 5) -> list:
    """Estimates as the pipeline makes them (values arrays), some built from arrays (as the smoother's), some
    with a twist or covariance set afterwards, yaws with signed zeros and beyond pi, stamps in several seconds."""
    import numpy as np

    from omnifuse.estimator import Estimate
    from omnifuse.estimator.validity import ESTIMATE_VALUES

    rng = np.random.default_rng(seed)
    yaws = [0.0, -0.0, 1.0, -1.0, math.pi, -math.pi, 4.0, -7.5, 1e-300, -1e-300, -4.0, 7.0]  # -4, 7: qy is -0.0
    out = []
    for k in range(n):
        values = rng.normal(size=ESTIMATE_VALUES)  # the emitter's layout (validity.estimate_values)
        values[2] = yaws[k % len(yaws)] if k % 3 else values[2]
        stamp = 1_700_000_000_000_000_000 + k * 3_333_333
        if k % 17 == 5:  # built from arrays
            est = Estimate(stamp, float(values[0]), float(values[1]), float(values[2]), values[3:6].copy(),
                           values[6:15].reshape(3, 3).copy(), values[15:24].reshape(3, 3))
        else:
            est = Estimate.of_values(stamp, *values[:3].tolist(), values, {})
            if k % 23 == 7:
                est.twist = rng.normal(size=3)  # the values array no longer holds the twist
            elif k % 29 == 8:
                est.twist_covariance = np.eye(3) * k
            elif k % 31 == 9:
                _ = est.pose_covariance  # read (a view of the values), nothing changed
        out.append(est)
    return out


def _sink_log(path: Path, estimates: list, *, one_by_one: bool, monkeypatch, chunk_size: int = 4096,
              tf: bool = True, inputs_every: int = 0) -> bytes:
    """The estimates through McapSink, batched or one by one (BATCH 1: the reference path), with ground-truth
    copies between them every ``inputs_every`` estimates."""
    import omnifuse.io.sinks as sinks
    from omnifuse.io.mcap_writer import MessageGroup
    from omnifuse.io.sinks import McapSink
    from omnifuse.messages import ROLE_GROUND_TRUTH

    monkeypatch.setattr(sinks, "BATCH", 1 if one_by_one else 256)
    rows_written = []
    write_rows = MessageGroup.write_rows
    monkeypatch.setattr(MessageGroup, "write_rows", lambda self, times, *rest: (rows_written.append(len(times)),
                                                                              write_rows(self, times, *rest)))
    sink = McapSink(LogWriter(path, chunk_size=chunk_size), tf_topic="/tf" if tf else None,
                    copy_roles={ROLE_GROUND_TRUTH: "/ground_truth/odom"})
    for k, estimate in enumerate(estimates):
        if inputs_every and k % inputs_every == inputs_every - 1:
            sink.on_input(ROLE_GROUND_TRUTH, estimate.to_odometry())
        sink.on_estimate(estimate)
    sink.close()
    # batched: all but the first estimate (it registers the channels) went through write_rows
    assert sum(rows_written) == (0 if one_by_one else len(estimates) - 1)
    return path.read_bytes()


@pytest.mark.parametrize(("chunk_size", "tf", "inputs_every"), [(4096, True, 0), (1 << 20, True, 0),
                                                                (4096, False, 0), (5000, True, 37), (3000, True, 1),
                                                                (1 << 20, True, 3), (4096, True, 20)])
def test_mcap_sink_batches_write_the_bytes_of_one_by_one(tmp_path, monkeypatch, chunk_size, tf, inputs_every):
    """Held back and packed together (numpy), the estimates give the file of one by one: every byte (chunk
    boundaries, also between an estimate's two records, indexes, statistics, inputs copied between them)."""
    estimates = _estimates(1500)
    batched = _sink_log(tmp_path / "batched.mcap", estimates, one_by_one=False, monkeypatch=monkeypatch,
                        chunk_size=chunk_size, tf=tf, inputs_every=inputs_every)
    each = _sink_log(tmp_path / "each.mcap", estimates, one_by_one=True, monkeypatch=monkeypatch,
                     chunk_size=chunk_size, tf=tf, inputs_every=inputs_every)
    assert batched == each
    with open(tmp_path / "batched.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 1500 * (2 if tf else 1) + (1500 // inputs_every if inputs_every
                                                                               else 0)
        odom = [m for _, c, m in reader.iter_messages() if c.topic == "/omnifuse/odom"]
    assert [m.sequence for m in odom] == list(range(1500))
    assert odom[7].data == cdr.encode(estimates[7].to_odometry())  # a twist set after the values
    assert odom[5].data == cdr.encode(estimates[5].to_odometry())  # built from arrays


@pytest.mark.parametrize("tf", [True, False])
def test_rows_packed_in_the_chunk_give_the_bytes_of_one_by_one(tmp_path, monkeypatch, tf):
    """Batches packed straight into the open chunk (MessageGroup.rows: where the whole batch fits) and those
    packed aside (the rest, with a chunk closing inside) together give the file of one by one."""
    from omnifuse.io.mcap_writer import MessageGroup

    in_place = []
    write_rows = MessageGroup.write_rows
    monkeypatch.setattr(MessageGroup, "write_rows", lambda self, times, rows, *rest: (
        in_place.append(self._in_place is not None and self._in_place[0] is rows), write_rows(self, times, rows,
                                                                                                *rest)))
    estimates = _estimates(1200)
    batched = _sink_log(tmp_path / "batched.mcap", estimates, one_by_one=False, monkeypatch=monkeypatch,
                        chunk_size=400_000, tf=tf)
    assert True in in_place and False in in_place
    each = _sink_log(tmp_path / "each.mcap", estimates, one_by_one=True, monkeypatch=monkeypatch,
                     chunk_size=400_000, tf=tf)
    assert batched == each


def test_a_batch_that_cannot_be_packed_in_the_chunk_leaves_the_writer_working(tmp_path, monkeypatch):
    """A batch given rows in the chunk and then written one by one (an estimate only that path takes): the
    chunk's buffer can still grow for a record bigger than it (the rows' view of it held no longer matters),
    and the file holds everything in order."""
    import omnifuse.io.sinks as sinks
    from omnifuse.io.ros2_types import TF_MESSAGE
    from omnifuse.io.sinks import McapSink

    estimates = _estimates(40)
    estimates[30].stamp_ns = 2**31 * 10**9  # seconds beyond int32: the reference path's error
    monkeypatch.setattr(sinks, "BATCH", 256)
    path = tmp_path / "grow.mcap"
    writer = LogWriter(path, chunk_size=8 << 20)
    sink = McapSink(writer, close_writer=False)
    for estimate in estimates[:30]:
        sink.on_estimate(estimate)
    sink._drain()  # the first batch (channels registered), then one packed in the chunk
    for estimate in estimates[1:30]:
        sink.on_estimate(estimate)
    assert sink._group is not None
    with pytest.raises(OmnifuseError, match="stamp"):
        for estimate in estimates[30:]:
            sink.on_estimate(estimate)
        sink._drain()
    big = os.urandom(3 << 20)  # more than the chunk's buffer holds
    writer.write_raw("/big", TF_MESSAGE, big, 5)
    writer.close()
    with open(path, "rb") as f:
        got = [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    odom = [data for topic, data in got if topic == "/omnifuse/odom"]
    assert odom == [cdr.encode(e.to_odometry()) for e in estimates[:30] + estimates[1:30]]
    assert got[-1] == ("/big", big)


def test_two_sinks_on_one_writer_keep_the_order_of_the_calls(tmp_path, monkeypatch):
    """Each sink's held-back estimates are written before the other's next record: the file of one by one."""
    import omnifuse.io.sinks as sinks
    from omnifuse.io.sinks import McapSink

    estimates = _estimates(300)
    files = []
    for batch in (sinks.BATCH, 1):
        monkeypatch.setattr(sinks, "BATCH", batch)
        path = tmp_path / f"two{batch}.mcap"
        writer = LogWriter(path, chunk_size=8192)
        a, b = McapSink(writer, "/a", "/tf_a", close_writer=False), McapSink(writer, "/b", None)
        for k, estimate in enumerate(estimates):
            a.on_estimate(estimate)
            if k % 3 == 0 or k > 200:
                b.on_estimate(estimate)
        a.close()
        b.close()
        files.append(path.read_bytes())
    assert files[0] == files[1]


def test_a_bad_estimate_in_a_batch_writes_those_before_it_and_says_why(tmp_path, monkeypatch):
    """An estimate whose stamp ROS cannot hold (seconds beyond int32): the estimates before it are in the
    file, as one by one, and the error is the one of one by one (at close here, the batch's end)."""
    import omnifuse.io.sinks as sinks
    from omnifuse.io.sinks import McapSink

    estimates = _estimates(40)
    estimates[25].stamp_ns = 2**31 * 10**9  # a second too many
    for one_by_one in (False, True):
        monkeypatch.setattr(sinks, "BATCH", 1 if one_by_one else 256)
        path = tmp_path / f"bad{one_by_one}.mcap"
        sink = McapSink(LogWriter(path))
        with pytest.raises(OmnifuseError, match="stamp"):
            for estimate in estimates:
                sink.on_estimate(estimate)
            sink.close()
        sink.writer.close()
        with open(path, "rb") as f:
            odom = [m.data for _, c, m in make_reader(f).iter_messages() if c.topic == "/omnifuse/odom"]
        assert odom == [cdr.encode(e.to_odometry()) for e in estimates[:25]]


def test_a_writer_with_a_flush_interval_gets_every_estimate_at_once(tmp_path):
    """Live recording: nothing is held back (what a crash may lose stays bounded by the flush interval)."""
    from omnifuse.io.sinks import McapSink

    writer = LogWriter(tmp_path / "live.mcap", flush_interval_s=1.0)
    sink = McapSink(writer)
    for k, estimate in enumerate(_estimates(20), start=1):
        sink.on_estimate(estimate)
        assert writer.messages_written == 2 * k and writer.deferred is None
    sink.close()


def test_the_chunk_checksum_is_zlibs_crc32():
    """The writer's CRC-32 (ISA-L's with the [fast] extra) is zlib's, on a memoryview of the chunk as given."""
    import os
    import zlib

    from omnifuse.io.mcap_writer import crc32

    for size in (0, 1, 7, 4096, 1 << 20):
        data = bytearray(os.urandom(size))
        with memoryview(data) as view:
            assert crc32(view[:size]) == zlib.crc32(data)
