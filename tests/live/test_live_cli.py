"""``omnifuse live`` and ``omnifuse send`` end to end, over real loopback sockets, as a user runs them."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from omnifuse.io.mcap_writer import LogWriter
from omnifuse.live import datagram as dg
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning
from omnifuse.vehicle import load_vehicle, vehicle_to_toml

from support import REPO, VEHICLES, cli_env, run_omnifuse

PAPER_VEHICLE = VEHICLES / "paper-omnitrack.toml"


def _write_dataset(folder: Path, vehicle_name: str, plan_segments: int = 6) -> tuple[Path, Path, dict[str, int]]:
    """A generated (seeded) dataset log of a shipped vehicle turning: (log, vehicle.toml, count per role)."""
    vehicle = load_vehicle(VEHICLES / f"{vehicle_name}.toml")
    run = generate(SyntheticSpec(vehicle=vehicle, plan=plan_turning()[:plan_segments], seed=6,
                                 rotation_slip_factor=0.6))
    path = folder / f"{vehicle_name}.mcap"
    topics = {ROLE_JOINT_STATES: "/joint_states", ROLE_IMU: "/imu", ROLE_GROUND_TRUTH: "/ground_truth/odom",
              ROLE_WHEEL_ODOM: "/wheel/odom"}
    counts: dict[str, int] = {}
    with LogWriter(path, vehicle=vehicle, metadata={"dataset": {"generator": "omnifuse.synthetic", "seed": "6"}}) as w:
        for role, msg in run.messages:
            w.write(topics[role], msg)
            counts[role] = counts.get(role, 0) + 1
    vehicle_file = folder / f"{vehicle_name}.toml"
    vehicle_file.write_text(vehicle_to_toml(vehicle))
    return path, vehicle_file, counts


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, int]]:
    return _write_dataset(tmp_path_factory.mktemp("dataset"), "paper-omnitrack")


def _send(log: Path, url: str, *extra: str) -> dict:
    result = run_omnifuse("send", str(log), "--to", url, "--rate", "0", "--json", *extra)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def _shipped_sample(name: str, folder: Path) -> tuple[Path, Path, dict[str, int]]:
    """A MuJoCo dataset shipped in datasets/samples: (log, its vehicle.toml written out, count per role)."""
    from omnifuse.io.mcap_reader import read_log

    log = REPO / "datasets" / "samples" / f"{name}.mcap"
    with read_log(log) as reader:
        vehicle_file = folder / "vehicle.toml"
        vehicle_file.write_text(vehicle_to_toml(reader.vehicle()))
        counts: dict[str, int] = {}
        for role, _ in reader.messages():
            counts[role] = counts.get(role, 0) + 1
    return log, vehicle_file, counts


@pytest.mark.parametrize("source", ["sample:translate-x", "paper-omnitrack", "two-module-wide", "twist-robot"])
def test_live_gives_the_same_estimates_as_replay(source: str, dataset, start_live, tmp_path: Path,
                                                  odometry_rows, topic_counts) -> None:
    """A shipped MuJoCo dataset, and generated ones: tracks + IMU (paper), an IMU mounted upside down and turned
    (two-module), a twist source (twist-robot)."""
    if source.startswith("sample:"):
        log, vehicle_file, counts = _shipped_sample(source.split(":", 1)[1], tmp_path)
    elif source == "paper-omnitrack":
        log, vehicle_file, counts = dataset
    else:
        log, vehicle_file, counts = _write_dataset(tmp_path, source, plan_segments=4)
    live = start_live("--max-idle", "1.5", vehicle=vehicle_file)
    sent = _send(log, live.url)
    code, summary, stderr = live.finish()
    assert code == 0, stderr
    sendable = {role: n for role, n in counts.items() if role != ROLE_GROUND_TRUTH}
    assert sent["sent"] == sendable
    assert sent["skipped"] == {ROLE_GROUND_TRUTH: counts[ROLE_GROUND_TRUTH]}
    receiver = summary["receiver"]
    assert receiver["decoded"] == sendable
    assert (receiver["invalid_total"], receiver["seq_gaps"], summary["queue"]["dropped_queue_full"]) == (0, 0, 0)

    replayed = tmp_path / "replay.mcap"
    result = run_omnifuse("replay", str(log), "-o", str(replayed), "--json")
    assert result.returncode == 0, result.stderr
    expected = odometry_rows(replayed)
    got = odometry_rows(live.output)
    assert len(expected) > 100
    assert got.shape == expected.shape
    np.testing.assert_array_equal(got[:, 0], expected[:, 0])  # the same stamps
    np.testing.assert_allclose(got[:, 1:], expected[:, 1:], rtol=0, atol=1e-9)
    assert json.loads(result.stdout)["final_pose"] == pytest.approx(summary["run"]["final_pose"], abs=1e-9)
    # the recording also holds every input the pipeline saw
    topics = topic_counts(live.output)
    for role, n in sendable.items():
        assert topics[{"joint_states": "/joint_states", "imu": "/imu", "wheel_odom": "/wheel/odom"}[role]] == n


def test_bad_datagrams_are_counted_and_dropped(start_live) -> None:
    live = start_live("--max-idle", "1.0")
    names = load_vehicle(PAPER_VEHICLE).track_names
    from omnifuse.messages import JointState

    good = [dg.encode_joint_state(JointState(1_000_000 * (i + 1), names, (), (1.0, 1.0, -1.0, -1.0)), i,
                                  dg.Context(joint_names=names)) for i in range(10)]
    bad = [b"hello, world" * 3, good[0][:-3], good[0] + b"x" * 1500, b"OF\x07" + good[0][3:],
           good[0][:40] + b"\xff" * 8 + good[0][48:]]  # a motor rate of NaN
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for data in good[:5] + bad + good[5:]:
            s.sendto(data, ("127.0.0.1", live.port))
            time.sleep(0.001)
    code, summary, stderr = live.finish()
    assert code == 0, stderr
    assert summary["receiver"]["decoded"] == {ROLE_JOINT_STATES: 10}
    assert summary["receiver"]["invalid"] == {"malformed": 1, "oversized": 1, "unsupported_version": 1,
                                              "out_of_range": 1, "bad_magic": 1}
    assert summary["run"]["estimates"] >= 1
    assert summary["stop_reason"] == "idle"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_finishes_the_recording(dataset, start_live, sig: int, topic_counts) -> None:
    log, vehicle_file, _ = dataset
    live = start_live(vehicle=vehicle_file)
    sent = _send(log, live.url)
    time.sleep(0.5)
    code, summary, stderr = live.finish(sig)
    assert code == 0, stderr
    assert summary["stop_reason"] == f"signal {signal.Signals(sig).name}"
    topics = topic_counts(live.output)  # a finished file: mcap_ros2 reads it through its summary
    assert topics["/joint_states"] + topics["/imu"] == sent["sent_total"]
    assert topics["/omnifuse/odom"] == summary["run"]["estimates"] > 0


def test_kill_9_loses_at_most_the_last_chunk(dataset, start_live, tmp_path: Path, topic_counts) -> None:
    log, vehicle_file, _ = dataset
    live = start_live(vehicle=vehicle_file)
    sent = _send(log, live.url)
    time.sleep(1.5)  # idle: the live loop hands the open chunk to the OS
    live.proc.send_signal(signal.SIGKILL)
    live.proc.wait(10)
    recovered = tmp_path / "recovered.mcap"
    result = run_omnifuse("log", "recover", str(live.output), str(recovered), "--json")
    assert result.returncode == 0, result.stderr
    topics = topic_counts(recovered)
    assert topics["/joint_states"] + topics["/imu"] == sent["sent_total"]
    assert topics["/omnifuse/odom"] > 0


def test_estimates_come_back_over_udp(start_live, tmp_path: Path) -> None:
    names = load_vehicle(PAPER_VEHICLE).track_names
    from omnifuse.estimator import Estimate
    from omnifuse.messages import JointState

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as back, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        back.bind(("127.0.0.1", 0))
        back.settimeout(5)
        live = start_live("--max-idle", "1.0", "--estimate-to", f"udp://127.0.0.1:{back.getsockname()[1]}",
                          "--config", str(_zero_window_config(tmp_path)))
        ctx = dg.Context(joint_names=names)
        stamps = [1_000_000_000 + 20_000_000 * i for i in range(20)]
        for i, stamp in enumerate(stamps):
            out.sendto(dg.encode_joint_state(JointState(stamp, names, (), (30.0, 30.0, -30.0, -30.0)), i, ctx),
                       ("127.0.0.1", live.port))
            time.sleep(0.002)
        got = []
        while len(got) < 10:
            gram = dg.decode(back.recv(2048))
            assert isinstance(gram.message, Estimate)
            got.append(gram.stamp_ns)
        code, summary, stderr = live.finish()
    assert code == 0, stderr
    assert set(got) <= set(stamps)
    assert summary["estimate_to"]["sent"] == summary["run"]["estimates"]


def _zero_window_config(folder: Path) -> Path:
    path = folder / "zero-window.toml"
    path.write_text("[filter]\nreorder_window_s = 0.0\n")
    return path


def test_binding_beyond_loopback_needs_bind_any(tmp_path: Path) -> None:
    result = run_omnifuse("live", "--listen", "udp://0.0.0.0:0", "-o", str(tmp_path / "x.mcap"),
                          "--vehicle", str(PAPER_VEHICLE), "--max-idle", "0.1")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "--bind-any" in result.stderr


def test_send_reports_bad_input_in_one_line(tmp_path: Path) -> None:
    missing = run_omnifuse("send", str(tmp_path / "none.mcap"), "--to", "udp://127.0.0.1:9")
    bad_url = run_omnifuse("send", str(tmp_path / "none.mcap"), "--to", "127.0.0.1:9")
    for result in (missing, bad_url):
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "udp://HOST:PORT" in bad_url.stderr


def test_live_cli_is_bounded_by_duration(tmp_path: Path) -> None:
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "omnifuse", "live", "--listen", "udp://127.0.0.1:0", "-o",
                           str(tmp_path / "d.mcap"), "--vehicle", str(PAPER_VEHICLE), "--duration", "0.5",
                           "--json"], env=cli_env(), capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["stop_reason"] == "duration"
    assert time.monotonic() - start < 20


def test_kill_9_while_streaming_loses_at_most_the_open_chunk(dataset, start_live, tmp_path: Path) -> None:
    from mcap_ros2.reader import read_ros2_messages

    from omnifuse.io.mcap_reader import read_log
    from omnifuse.live.sender import DatagramSender, stream

    log, vehicle_file, _ = dataset
    vehicle = load_vehicle(vehicle_file)
    with read_log(log) as reader:
        inputs = [(r, m) for r, m in reader.messages() if r in (ROLE_JOINT_STATES, ROLE_IMU)]
    first = inputs[0][1].stamp_ns
    inputs = [(r, m) for r, m in inputs if m.stamp_ns < first + 2_500_000_000]  # 2.5 s of log, in real time
    live = start_live(vehicle=vehicle_file)
    sender = DatagramSender("127.0.0.1", live.port, dg.Context(joint_names=vehicle.track_names))
    stream(inputs, sender, rate=1.0)
    sender.close()
    live.proc.send_signal(signal.SIGKILL)  # no idle time: whatever is in the open chunk is lost
    live.proc.wait(10)
    recovered = tmp_path / "recovered.mcap"
    assert run_omnifuse("log", "recover", str(live.output), str(recovered)).returncode == 0
    stamps = [m.log_time_ns for m in read_ros2_messages(str(recovered), topics=["/joint_states", "/imu"])]
    # the writer hands a chunk to the OS at least every 0.5 s of wall time: at real time, at most ~0.5 s of
    # log (plus the pipeline's lag) is lost
    assert max(stamps) >= inputs[-1][1].stamp_ns - 1_000_000_000
    assert len(stamps) >= len(inputs) * 0.5


def test_send_remaps_topics_and_sends_what_the_log_holds(tmp_path: Path) -> None:
    from omnifuse.messages import JointState

    vehicle = load_vehicle(PAPER_VEHICLE)
    log = tmp_path / "remapped.mcap"
    stamps = [1_000_000_000 + 10_000_000 * i for i in range(30)]
    with LogWriter(log, vehicle=vehicle) as writer:
        for i, stamp in enumerate(stamps):
            msg = JointState(stamp, vehicle.track_names, (0.1 * i,) * 4, (3.0, 3.0, -3.0, -3.0))
            writer.write("/robot/joints", msg)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        sink.settimeout(5)
        url = f"udp://127.0.0.1:{sink.getsockname()[1]}"
        missing = run_omnifuse("send", str(log), "--to", url)  # /joint_states is not in this log
        assert missing.returncode == 2 and "/robot/joints" in missing.stderr, missing.stderr
        sent = _send(log, url, "--topic", "joint_states=/robot/joints")
        grams = [dg.decode(sink.recv(2048), dg.Context(joint_names=vehicle.track_names)) for _ in stamps]
    assert sent["sent"] == {ROLE_JOINT_STATES: 30}
    assert [g.seq for g in grams] == list(range(30))
    assert [g.message.stamp_ns for g in grams] == stamps
    assert grams[7].message.position == (0.1 * 7,) * 4
    assert len(dg.encode_joint_state(grams[0].message, 0, dg.Context(joint_names=vehicle.track_names))) == 88
