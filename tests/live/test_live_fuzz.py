"""Issue 13: hostile datagrams mixed into a real stream, over real loopback sockets.

``omnifuse live`` gets the joint states and IMU of ``datasets/samples/circle.mcap`` (sent with the sender API,
as ``omnifuse send`` sends them) mixed with 10,000 random-bytes datagrams and 10,000 datagrams in the valid format
with random stamps and values. It must keep running, every estimate it sends back must decode with omnifuse's own
decoder, its final estimate must be that of the clean stream within a few centimetres, and every drop must be
counted by reason. Also: the stamp that stopped it (2^62 ns), stamps a year ahead, --allow, and send's failures.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest

from omnifuse.estimator import Pipeline
from omnifuse.io.mcap_reader import read_log
from omnifuse.live import datagram as dg
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES
from omnifuse.runner import run

from support import REPO, run_omnifuse

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"
YEAR_NS = 365 * 86400 * 10**9
SEND_RATE_HZ = 5000  # datagrams per second at most, all kinds
IN_FLIGHT = 50  # joint states sent but not yet answered by an estimate


@pytest.fixture(scope="module")
def circle() -> tuple[list[tuple[str, object]], dg.Context, dict]:
    """The sample's measurements in log order, the datagram context of its vehicle, and its clean estimate."""
    with read_log(CIRCLE) as log:
        vehicle = log.vehicle()
        messages = [(r, m) for r, m in log.messages() if r != ROLE_GROUND_TRUTH]
    ctx = dg.Context(joint_names=vehicle.track_names,
                     imu_frame_id=vehicle.imu.frame_id if vehicle.imu else "base_link")
    clean = run(messages, Pipeline(vehicle), [])
    return messages, ctx, clean["final_pose"]


class EstimateListener:
    """The controller's side of ``--estimate-to``: a loopback socket that decodes everything it gets."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.url = f"udp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.estimates: list[dg.Datagram] = []
        self.undecodable: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            try:
                self.estimates.append(dg.decode(data))
            except dg.DatagramError as exc:
                self.undecodable.append(str(exc))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def random_valid_format(rng: random.Random, clock_ns: int) -> bytes:
    """A datagram in the valid format (right sizes and flags) with a random stamp and random values."""
    msg_type = rng.choice((1, 1, 2, 2, 3, 4))
    pick = rng.random()
    if pick < 0.3:
        stamp = rng.randrange(1, dg.MAX_STAMP_NS + 1)  # anywhere in a ROS stamp's range
    elif pick < 0.6:
        stamp = clock_ns + rng.choice((-1, 1)) * rng.randrange(2 * 10**9, 10**17)  # off the clock by 2 s to 3 years
    elif pick < 0.8:
        stamp = rng.randrange(-(2**63), 2**63)  # anything an int64 holds
    else:
        stamp = rng.choice((0, -1, 2**62, dg.MAX_STAMP_NS + 1, 2**63 - 1))
    stamp = max(-(2**63), min(2**63 - 1, stamp))

    def value() -> float:
        r = rng.random()
        if r < 0.05:
            return rng.choice((math.nan, math.inf, -math.inf, 1e300, -1e300))
        return rng.uniform(-20.0, 20.0)

    flags = 0
    if msg_type == 1:
        flags = dg.FLAG_POSITION | dg.FLAG_VELOCITY
        body = struct.pack("<B3x", 4) + struct.pack("<8d", *(value() for _ in range(8)))
    elif msg_type == 2:
        q = np.array([rng.gauss(0, 1) for _ in range(4)])
        q /= np.linalg.norm(q)
        body = struct.pack("<19d", *q, *(abs(value()) * 1e-3 for _ in range(3)), *(value() for _ in range(3)),
                           *(abs(value()) * 1e-3 for _ in range(3)), *(value() for _ in range(3)),
                           *(abs(value()) * 1e-3 for _ in range(3)))
    elif msg_type == 3:
        body = struct.pack("<12d", *(value() for _ in range(6)), *(abs(value()) for _ in range(6)))
    else:
        body = struct.pack("<24d", *(value() for _ in range(24)))
    return struct.pack("<2sBBIqHH", b"OF", 1, msg_type, rng.randrange(2**32), stamp, len(body), flags) + body


def test_hostile_datagrams_mixed_into_a_real_stream(start_live, circle):
    messages, ctx, clean_pose = circle
    listener = EstimateListener()
    live = start_live("--estimate-to", listener.url, "--max-idle", "3", "--quiet")
    rng = random.Random(13)
    valid = [dg.encode(role, msg, seq, ctx) for seq, (role, msg) in enumerate(messages)]
    clock0 = messages[0][1].stamp_ns
    junk = [os.urandom(rng.randrange(0, 1500)) for _ in range(10_000)]
    junk += [random_valid_format(rng, clock0 + rng.randrange(0, 40 * 10**9)) for _ in range(10_000)]
    rng.shuffle(junk)
    # valid ones in their order, junk spread evenly between them
    stream: list[tuple[bool, bytes]] = []
    per = len(junk) / len(valid)
    j = 0.0
    for k, data in enumerate(valid):
        stream.append((True, data))
        while j < (k + 1) * per and int(j) < len(junk):
            stream.append((False, junk[int(j)]))
            j += 1
    assert len(stream) == len(valid) + len(junk) == len(messages) + 20_000
    good, bad = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", live.port)
    t0 = time.perf_counter()
    joints_sent = 0
    for i, (is_valid, data) in enumerate(stream):
        if is_valid and data[3] == dg.TYPE_JOINT_STATE:
            # flow control: an estimate comes back per joint state, so the sender stays at most IN_FLIGHT joint
            # states ahead of the estimator, whatever the machine's load (the kernel's buffer never overflows)
            joints_sent += 1
            deadline = time.monotonic() + 10.0
            while joints_sent - len(listener.estimates) > IN_FLIGHT and time.monotonic() < deadline:
                time.sleep(0.001)
        (good if is_valid else bad).sendto(data, target)
        if i % 50 == 49:
            delay = t0 + (i + 1) / SEND_RATE_HZ - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    good.close()
    bad.close()
    code, summary, err = live.finish(timeout=60)
    listener.close()
    assert code == 0, err
    assert "Traceback" not in err and "internal error" not in err

    receiver = summary["receiver"]
    assert receiver["datagrams"] <= len(stream)
    # count what is compared: the valid stream arrived (a few kernel drops at most), decoded and was applied
    # (sequence gaps say nothing here: the junk carries random sequence numbers)
    applied = summary["run"]["pipeline"]["applied"]
    for role in (ROLE_JOINT_STATES, ROLE_IMU):
        assert applied[role] > 0.98 * sum(1 for r, _ in messages if r == role), (applied, summary["dropped"],
                                                                                 receiver, summary["queue"])
    pose = summary["final_pose"]
    assert math.hypot(pose["x"] - clean_pose["x"], pose["y"] - clean_pose["y"]) < 0.03, (pose, clean_pose)
    assert abs(math.remainder(pose["yaw"] - clean_pose["yaw"], 2 * math.pi)) < math.radians(1.0)

    # every estimate sent back decodes (finite, bounded covariance) and the last one is the final estimate
    sent_back = summary["estimate_to"]["sent"]
    assert listener.undecodable == [] and sent_back > 3000
    assert len(listener.estimates) > 0.99 * sent_back
    last = listener.estimates[-1].message
    assert all(np.isfinite([e.message.x, e.message.y, e.message.yaw]).all() for e in listener.estimates)
    assert math.hypot(last.x - pose["x"], last.y - pose["y"]) < 0.01

    # every drop counted by reason: garbage by datagram kind, random stamps by the clock's verdict
    dropped = summary["dropped"]
    assert dropped.get("datagram_bad_magic", 0) > 9000
    assert dropped.get("datagram_out_of_range", 0) > 1000
    assert dropped.get("future_stamps", 0) + dropped.get("too_late", 0) > 1000
    assert summary["run"]["pipeline"]["time"]["backward_jumps"] == 0
    assert summary["run"]["pipeline"]["time"]["clock_set_forward"] == 0
    invalid = receiver["invalid_total"] + receiver["ignored_estimates"]
    decoded = sum(receiver["decoded"].values())
    assert invalid + decoded == receiver["datagrams"]
    # nothing vanishes uncounted: each junk datagram is dropped by the receiver or by the clock checks
    time_drops = sum(dropped.get(k, 0) for k in ("future_stamps", "too_late", "duplicates", "other_clock"))
    datagram_drops = sum(v for k, v in dropped.items() if k.startswith("datagram_"))
    assert datagram_drops + time_drops >= len(junk) - (len(stream) - receiver["datagrams"])


def test_the_stamp_that_stopped_live_is_dropped_and_counted(start_live, circle):
    """Reproduction 1: a joint state stamped 2^62 ns once stopped the recorder (exit 2, no summary)."""
    messages, ctx, _ = circle
    live = start_live("--max-idle", "1", "--quiet")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(struct.pack("<2sBBIqHH", b"OF", 1, 1, 0, 2**62, 68, 0x30) + struct.pack("<B3x", 4) + bytes(64),
                 ("127.0.0.1", live.port))
        for seq, (role, msg) in enumerate(messages[:100], start=1):  # then the stream goes on
            s.sendto(dg.encode(role, msg, seq, ctx), ("127.0.0.1", live.port))
            time.sleep(0.0005)
    code, summary, err = live.finish(timeout=30)
    assert code == 0, err
    assert summary["dropped"] == {"datagram_out_of_range": 1}
    assert "ROS stamp" in summary["receiver"]["last_error"]
    assert summary["run"]["pipeline"]["applied"][ROLE_JOINT_STATES] > 25


def test_two_datagrams_a_year_ahead_do_not_move_the_live_estimate(start_live, circle):
    messages, ctx, clean_pose = circle
    listener = EstimateListener()
    live = start_live("--estimate-to", listener.url, "--max-idle", "2", "--quiet")
    joints = [i for i, (r, _) in enumerate(messages) if r == ROLE_JOINT_STATES]
    bad = {joints[1000], joints[1001]}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for seq, (role, msg) in enumerate(messages):
            if seq in bad:
                msg = dataclasses.replace(msg, stamp_ns=msg.stamp_ns + YEAR_NS)
            s.sendto(dg.encode(role, msg, seq, ctx), ("127.0.0.1", live.port))
            if seq % 20 == 19:
                time.sleep(0.004)
    code, summary, err = live.finish(timeout=60)
    listener.close()
    assert code == 0, err
    assert summary["run"]["pipeline"]["time"]["future_stamps"] == 2
    pose = summary["final_pose"]
    assert math.hypot(pose["x"] - clean_pose["x"], pose["y"] - clean_pose["y"]) < 0.03
    assert listener.undecodable == [] and len(listener.estimates) > 0.99 * summary["estimate_to"]["sent"]


def test_allow_list_drops_and_counts_other_senders(start_live, circle):
    messages, ctx, _ = circle
    live = start_live("--allow", "127.0.0.2,10.0.0.0/24", "--max-idle", "1", "--quiet")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listed:
        listed.bind(("127.0.0.2", 0))  # all of 127/8 is loopback: a second sender address on this machine
        for seq, (role, msg) in enumerate(messages[:200]):
            other.sendto(dg.encode(role, msg, seq, ctx), ("127.0.0.1", live.port))
        for seq, (role, msg) in enumerate(messages[:200]):
            listed.sendto(dg.encode(role, msg, seq, ctx), ("127.0.0.1", live.port))
            time.sleep(0.0005)
    code, summary, err = live.finish(timeout=30)
    assert code == 0, err
    assert summary["receiver"]["refused"] == 200 and sum(summary["receiver"]["decoded"].values()) == 200
    assert summary["dropped"] == {"refused_sender": 200} and summary["estimates"] > 50
    assert summary["receiver"]["allow"] == ["127.0.0.2/32", "10.0.0.0/24"]


@pytest.mark.parametrize("args", [
    ("--allow", "10.0.0.300"), ("--allow", "10.0.0.0/33"), ("--queue", "0"), ("--queue", "1e12"),
    ("--duration", "nan"), ("--max-idle", "-1"), ("--estimate-to", "udp://no-such-host.invalid:7401"),
    ("--estimate-to", "udp://127.0.0.1:0"),
])
def test_bad_live_flags_are_one_clear_error(tmp_path, args):
    out = tmp_path / "r.mcap"
    proc = run_omnifuse("live", "--listen", "udp://127.0.0.1:0", "-o", out, "--vehicle",
                        REPO / "datasets" / "vehicles" / "paper-omnitrack.toml", "--duration", "5", *args, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omnifuse: error: ") and "Traceback" not in proc.stderr
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize(("url", "message"), [("udp://255.255.255.255:7400", "none of the"),
                                              ("udp://127.0.0.1:0", "port 0"),
                                              ("udp://no-such-host.invalid:7400", "cannot resolve")])
def test_send_that_sends_nothing_fails_with_one_line(url, message):
    proc = run_omnifuse("send", CIRCLE, "--to", url, "--rate", "0", "--max-rate", "1000000", timeout=120)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("omnifuse: error: ")]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args", [("--rate", "1e-300"), ("--rate", "-1"), ("--rate", "inf"), ("--max-rate", "0"),
                                  ("--max-rate", "1e300"), ("--rate", "nan")])
def test_bad_send_flags_are_one_clear_error(args):
    proc = run_omnifuse("send", CIRCLE, "--to", "udp://127.0.0.1:7400", *args, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and proc.stderr.startswith("omnifuse: error:")


def test_simulate_seed_out_of_range_is_one_clear_error():
    proc = run_omnifuse("simulate", REPO / "datasets" / "scenarios" / "circle.toml", "-o", "/nonexistent/x.mcap",
                        "--seed", "-1", timeout=60)
    assert proc.returncode == 2 and "--seed must be an integer from 0" in proc.stderr


def test_signal_still_stops_live_cleanly(start_live):
    live = start_live("--quiet")
    code, summary, err = live.finish(sig=signal.SIGINT, timeout=30)
    assert code == 0, err
    assert summary["stop_reason"] == "signal SIGINT" and summary["dropped"] == {}


def test_a_sensor_on_another_clock_is_one_warning_and_live_goes_on(start_live, circle):
    """Reproduction 3, live: joint states 7 h ahead of the IMU (each stream self-consistent)."""
    messages, ctx, _ = circle
    live = start_live("--max-idle", "1", "--quiet")
    offset = 7 * 3600 * 10**9
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for seq, (role, msg) in enumerate(messages[:3000]):
            if role == ROLE_JOINT_STATES:
                msg = dataclasses.replace(msg, stamp_ns=msg.stamp_ns + offset)
            s.sendto(dg.encode(role, msg, seq, ctx), ("127.0.0.1", live.port))
            if seq % 20 == 19:
                time.sleep(0.004)
    code, summary, err = live.finish(timeout=60)
    # it ran to the end (no stop); with every joint state dropped, the run's estimate is meaningless: exit 3
    assert code == 3 and "no velocity measurement was applied" in err, err
    warnings = [line for line in err.splitlines() if "different clocks" in line]
    assert len(warnings) == 1 and warnings[0].startswith("omnifuse: warning: ")
    assert "stamps are 25200 s" in warnings[0]
    joints = sum(1 for r, _ in messages[:3000] if r == ROLE_JOINT_STATES)
    dropped = summary["dropped"]
    assert dropped["other_clock"] + dropped.get("too_late", 0) + dropped.get("future_stamps", 0) >= joints - 3
    assert summary["run"]["pipeline"]["time"]["streams_on_other_clocks"] == 1 and len(summary["warnings"]) == 1
    assert all(math.isfinite(summary["final_pose"][k]) for k in ("x", "y", "yaw"))
