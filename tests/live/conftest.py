"""Fixtures for the live tests: a generated dataset log, and ``omnifuse live`` started as a user starts it."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages

from support import VEHICLES, cli_env

PAPER_VEHICLE = VEHICLES / "paper-omnitrack.toml"


@dataclass
class LiveProcess:
    proc: subprocess.Popen
    port: int
    output: Path
    stderr_path: Path

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.port}"

    def finish(self, sig: int | None = None, timeout: float = 30) -> tuple[int, dict, str]:
        """Optionally signal it, wait, and return (exit code, the --json summary, stderr)."""
        if sig is not None:
            self.proc.send_signal(sig)
        stdout, _ = self.proc.communicate(timeout=timeout)
        summary = json.loads(stdout) if stdout.strip() else {}
        return self.proc.returncode, summary, self.stderr_path.read_text()


@pytest.fixture
def start_live(tmp_path: Path) -> Iterator[Callable[..., LiveProcess]]:
    """``start_live(*extra_args)`` runs ``omnifuse live`` on a free loopback port, recording to tmp_path."""
    started: list[LiveProcess] = []

    def start(*extra: str, vehicle: Path = PAPER_VEHICLE, output: Path | None = None) -> LiveProcess:
        output = output or tmp_path / f"live-{len(started)}.mcap"
        cmd = [sys.executable, "-m", "omnifuse", "live", "--listen", "udp://127.0.0.1:0", "-o", str(output),
               "--vehicle", str(vehicle), "--json", *extra]
        stderr_path = output.with_suffix(".stderr")
        with stderr_path.open("w") as err:  # a file, not a pipe that could fill up and stall the process
            proc = subprocess.Popen(cmd, env=cli_env(), stdout=subprocess.PIPE, stderr=err, text=True)
        deadline = time.monotonic() + 60
        while not (match := re.search(r"listening on udp://127\.0\.0\.1:(\d+)", stderr_path.read_text())):
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                raise AssertionError(f"omnifuse live did not start: {stderr_path.read_text()}")
            time.sleep(0.05)
        live = LiveProcess(proc, int(match.group(1)), output, stderr_path)
        started.append(live)
        return live

    yield start
    for live in started:
        if live.proc.poll() is None:
            live.proc.send_signal(signal.SIGKILL)
            live.proc.wait(5)


@pytest.fixture(scope="session")
def odometry_rows() -> Callable[..., np.ndarray]:
    """``odometry_rows(path, topic="/omnifuse/odom")``: see :func:`_read_odometry`."""
    return _read_odometry


@pytest.fixture(scope="session")
def topic_counts() -> Callable[[Path], dict[str, int]]:
    """``topic_counts(path)``: messages per topic, read with mcap_ros2 (independent of omnifuse)."""
    return _count_topics


def _read_odometry(path: Path, topic: str = "/omnifuse/odom") -> np.ndarray:
    """Rows (stamp_ns, x, y, yaw-quaternion z, w, v_x, v_y, omega, pose cov..., twist cov...) via mcap_ros2."""
    rows = []
    for m in read_ros2_messages(str(path), topics=[topic]):
        o = m.ros_msg
        stamp = o.header.stamp.sec * 1_000_000_000 + o.header.stamp.nanosec
        p, q, lin, ang = o.pose.pose.position, o.pose.pose.orientation, o.twist.twist.linear, o.twist.twist.angular
        rows.append([stamp, p.x, p.y, q.z, q.w, lin.x, lin.y, ang.z, *o.pose.covariance, *o.twist.covariance])
    return np.asarray(rows, dtype=float)


def _count_topics(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in read_ros2_messages(str(path)):
        counts[m.channel.topic] = counts.get(m.channel.topic, 0) + 1
    return counts
