"""The UDP receiver and the bounded live source, over real sockets on 127.0.0.1."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from omnifuse.errors import OmnifuseError
from omnifuse.estimator import Estimate
from omnifuse.live import datagram as dg
from omnifuse.live.receiver import UdpReceiver, parse_udp_url
from omnifuse.live.sender import DatagramSender, UdpEstimateSink, stream
from omnifuse.live.source import LiveSource
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_JOINT_STATES, JointState

NAMES = ("track_1", "track_2", "track_3", "track_4")
CTX = dg.Context(joint_names=NAMES)


def _joint(i: int) -> JointState:
    return JointState(1_000_000 + i * 5_000_000, NAMES, (), (float(i), 2.0, -3.0, 4.0))


def _wait(predicate, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.01)


def test_messages_arrive_in_order_and_bad_datagrams_are_counted() -> None:
    source = LiveSource(64, max_idle_s=0.5)
    receiver = UdpReceiver("127.0.0.1", 0, source, CTX).start()
    sender = DatagramSender(*receiver.address, CTX)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for i in range(20):
            sender.send(ROLE_JOINT_STATES, _joint(i))
        raw.sendto(b"garbage", receiver.address)
        raw.sendto(b"OF\x01\x01" + bytes(40), receiver.address)
        raw.sendto(b"\x00" * 3000, receiver.address)
        _wait(lambda: receiver.datagrams == 23)
        got = list(source)
    finally:
        receiver.stop()
        sender.close()
        raw.close()
    assert [m for _, m in got] == [_joint(i) for i in range(20)]
    counts = receiver.counts()
    assert counts["decoded"] == {ROLE_JOINT_STATES: 20}
    assert counts["invalid"] == {"malformed": 2, "oversized": 1}
    assert counts["seq_gaps"] == 0
    assert source.stop_reason == "idle"


def test_a_full_queue_drops_and_counts_instead_of_growing() -> None:
    source = LiveSource(8, max_idle_s=0.3)
    receiver = UdpReceiver("127.0.0.1", 0, source, CTX).start()
    sender = DatagramSender(*receiver.address, CTX)
    try:
        summary = stream(((ROLE_JOINT_STATES, _joint(i)) for i in range(200)), sender, rate=None, max_rate_hz=20000)
        _wait(lambda: receiver.datagrams + receiver.seq_gaps >= 200)
        delivered = list(source)  # nobody consumed while sending: only the first 8 fit
    finally:
        receiver.stop()
        sender.close()
    assert summary["sent_total"] == 200
    assert len(delivered) == 8
    assert source.max_queue_depth == 8
    assert source.dropped_queue_full == receiver.datagrams - 8 > 0


def test_seq_gaps_are_counted() -> None:
    source = LiveSource(64)
    receiver = UdpReceiver("127.0.0.1", 0, source, CTX)
    for seq in (0, 1, 5, 3, 6):
        receiver.handle(dg.encode_joint_state(_joint(seq), seq, CTX), ("peer", 1), 0.0)
    assert (receiver.seq_gaps, receiver.seq_out_of_order) == (3, 1)
    receiver.stop()


def test_python_api_push_and_close_from_another_thread() -> None:
    source = LiveSource(16)
    received: list[str] = []

    def consume() -> None:
        received.extend(role for role, _ in source)

    thread = threading.Thread(target=consume)
    thread.start()
    for i in range(10):
        assert source.push(ROLE_JOINT_STATES, _joint(i))
    source.close()
    thread.join(5)
    assert received == [ROLE_JOINT_STATES] * 10
    assert not source.push(ROLE_JOINT_STATES, _joint(11))


def test_non_loopback_bind_needs_explicit_permission() -> None:
    with pytest.raises(OmnifuseError, match="--bind-any"):
        UdpReceiver("0.0.0.0", 0, LiveSource(), CTX)


@pytest.mark.parametrize("url", ["127.0.0.1:5", "tcp://h:5", "udp://h", "udp://h:99999", "udp://:5"])
def test_bad_urls_are_one_line_errors(url: str) -> None:
    with pytest.raises(OmnifuseError, match="udp://HOST:PORT"):
        parse_udp_url(url, "--listen")


def test_estimate_sink_sends_decodable_estimates_and_stream_skips_truth() -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2)
    sink = UdpEstimateSink(*sock.getsockname())
    est = Estimate(42, 1.0, 2.0, 0.5, np.array([0.1, 0.2, 0.3]), np.eye(3), np.eye(3) * 2)
    sink.on_estimate(est)
    out = dg.decode(sock.recv(2048)).message
    sink.close()
    sock.close()
    assert isinstance(out, Estimate)
    assert (out.stamp_ns, out.x, out.yaw) == (42, 1.0, 0.5)
    summary = stream([(ROLE_GROUND_TRUTH, _joint(0))], DatagramSender("127.0.0.1", 9, CTX))
    assert summary["skipped"] == {ROLE_GROUND_TRUTH: 1}


def test_stream_paces_by_stamps_at_the_rate_given() -> None:
    source = LiveSource(256, max_idle_s=0.3)
    receiver = UdpReceiver("127.0.0.1", 0, source, CTX).start()
    sender = DatagramSender(*receiver.address, CTX)
    try:
        # 41 joint states 5 ms apart: 0.2 s of log, sent at 2x real time -> at least 0.1 s of wall time
        summary = stream(((ROLE_JOINT_STATES, _joint(i)) for i in range(41)), sender, rate=2.0)
        _wait(lambda: receiver.datagrams == 41)
    finally:
        receiver.stop()
        sender.close()
    # the pacer sends a datagram due within 0.5 ms at once (omnifuse.live.sender.stream): after a late wake-up
    # on a busy machine the last one may leave up to 0.5 ms before its time
    assert summary["wall_s"] >= 0.1 - 0.0005
    fast = stream(((ROLE_JOINT_STATES, _joint(i)) for i in range(41)), DatagramSender("127.0.0.1", 9, CTX),
                  rate=None, max_rate_hz=400.0)
    assert fast["wall_s"] >= 40 / 400.0 * 0.9  # the datagram-rate cap holds without a rate


def test_python_api_equals_pushing_into_the_pipeline_directly() -> None:
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.live.api import LiveEstimator
    from omnifuse.synthetic import SyntheticSpec, generate, plan_turning
    from omnifuse.vehicle import load_vehicle

    from support import VEHICLES

    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    inputs = generate(SyntheticSpec(vehicle=vehicle, plan=plan_turning()[:3], seed=1)).inputs()
    direct = Pipeline(vehicle, Config())
    expected = [e for role, msg in inputs for e in direct.push(role, msg)] + direct.finish()

    got: list[Estimate] = []
    with LiveEstimator(vehicle, Config(), on_estimate=got.append, maxsize=len(inputs)) as estimator:
        for role, msg in inputs:  # user code pushing from its own thread
            assert estimator.push(role, msg)
    assert estimator.summary["estimates"] == len(got) == len(expected) > 50
    assert estimator.summary["queue"]["dropped_queue_full"] == 0
    for a, b in zip(got, expected, strict=True):
        assert (a.stamp_ns, a.x, a.y, a.yaw) == (b.stamp_ns, b.x, b.y, b.yaw)


def test_signals_while_idle_do_not_hang_the_source() -> None:
    """Signals interrupt the waiting get() many times; the idle limit must still end the iteration."""
    code = """
import os, signal, threading, time
from omnifuse.live.source import LiveSource
signal.signal(signal.SIGUSR1, lambda *a: None)
stop = threading.Event()
def pester():
    while not stop.is_set():
        os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0.003)
threading.Thread(target=pester, daemon=True).start()
for _ in range(5):
    source = LiveSource(8, max_idle_s=0.25)
    source.push("imu", None)
    assert len(list(source)) == 1 and source.stop_reason == "idle"
stop.set()
print("ok")
"""
    import subprocess
    import sys

    from support import cli_env

    result = subprocess.run([sys.executable, "-c", code], env=cli_env(), capture_output=True, text=True, timeout=30)
    assert result.stdout.strip() == "ok", result.stderr


def test_the_idle_clock_starts_with_the_first_message() -> None:
    source = LiveSource(8, max_idle_s=0.2)
    late = threading.Timer(0.6, lambda: source.push(ROLE_JOINT_STATES, _joint(0)))
    late.start()
    start = time.monotonic()
    assert len(list(source)) == 1  # did not give up before its sender started
    assert time.monotonic() - start >= 0.75 and source.stop_reason == "idle"
