"""Rerun test fixtures: analytics off, the paper's vehicle, and a short drive built from its kinematics."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from omnifuse.geometry import quat_from_rpy
from omnifuse.kinematics import inverse, track_speeds_to_motor_rates
from omnifuse.messages import (
    ROLE_GROUND_TRUTH,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ZERO9,
    ZERO36,
    Imu,
    JointState,
    Message,
    Odometry,
)
from omnifuse.vehicle import Vehicle, load_vehicle

REPO = Path(__file__).resolve().parents[2]
os.environ["RERUN_ANALYTICS"] = "0"
os.environ["CI"] = os.environ.get("CI", "1")  # rerun-sdk 0.41 turns analytics off when CI is set


@pytest.fixture(scope="session")
def vehicle() -> Vehicle:
    return load_vehicle(REPO / "datasets/vehicles/paper-omnitrack.toml")


@pytest.fixture(scope="session")
def drive() -> Callable[..., list[tuple[str, Message]]]:
    """``drive(vehicle, seconds, rate_hz)``: see :func:`_drive`."""
    return _drive


def _drive(vehicle: Vehicle, seconds: float = 2.0, rate_hz: int = 100) -> list[tuple[str, Message]]:
    """Joint states and IMU at ``rate_hz`` and truth at half that, for a constant (0.2, 0.1, 0.3) twist."""
    twist = (0.2, 0.1, 0.3)
    rates = track_speeds_to_motor_rates(inverse(vehicle, *twist), vehicle).tolist()
    out: list[tuple[str, Message]] = []
    x = y = yaw = 0.0
    dt = 1.0 / rate_hz
    for i in range(int(seconds * rate_hz)):
        t = 1_000_000_000 + i * int(1e9 * dt)
        if i % 2 == 0:
            out.append((ROLE_GROUND_TRUTH, Odometry(t, "odom", "base_link", (x, y, 0.0), quat_from_rpy(0, 0, yaw),
                                                    ZERO36, (twist[0], twist[1], 0.0), (0, 0, twist[2]), ZERO36)))
        out.append((ROLE_JOINT_STATES, JointState(t, vehicle.track_names, (), tuple(rates))))
        out.append((ROLE_IMU, Imu(t, "base_link", quat_from_rpy(0, 0, yaw + 1.0), ZERO9, (0.0, 0.0, twist[2]),
                                  ZERO9, (0.0, 0.0, 9.81), ZERO9)))
        c, s = math.cos(yaw), math.sin(yaw)
        x += dt * (c * twist[0] - s * twist[1])
        y += dt * (s * twist[0] + c * twist[1])
        yaw += dt * twist[2]
    return out


@pytest.fixture(scope="session")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory, vehicle: Vehicle) -> Path:
    """A seeded synthetic dataset (joint states, IMU, truth) written as an MCAP with its vehicle attachment."""
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

    run = generate(SyntheticSpec(vehicle=vehicle, plan=plan_turning()[:4], seed=3))
    path = tmp_path_factory.mktemp("viz") / "turning.mcap"
    topics = {ROLE_JOINT_STATES: "/joint_states", ROLE_IMU: "/imu", ROLE_GROUND_TRUTH: "/ground_truth/odom"}
    with LogWriter(path, vehicle=vehicle) as writer:
        for role, msg in run.messages:
            writer.write(topics[role], msg)
    return path


@pytest.fixture
def rerun_viewer(tmp_path: Path) -> Iterator[Callable[[], tuple[str, Callable[[], Path]]]]:
    """``url, stop = rerun_viewer()``: the wheel's bundled viewer binary (started directly, not through the Python
    wrapper, which would leave the binary running) serving gRPC on a free loopback port and saving what it
    receives; ``stop()`` SIGINTs it and returns the saved .rrd."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).parent / "rerun"
    procs: list[subprocess.Popen] = []

    def start() -> tuple[str, Callable[[], Path]]:
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        saved = tmp_path / f"viewer-{port}.rrd"
        env = dict(os.environ, RERUN_ANALYTICS="0", CI="1", XDG_CONFIG_HOME=str(tmp_path / "rerun-config"))
        proc = subprocess.Popen([str(binary), "--port", str(port), "--bind", "127.0.0.1", "--save", str(saved)],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(proc)
        deadline = time.monotonic() + 20
        while True:  # until its gRPC port accepts connections
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert proc.poll() is None and time.monotonic() < deadline, "the Rerun viewer did not start"
            time.sleep(0.1)

        def stop() -> Path:
            proc.send_signal(signal.SIGINT)  # the viewer finishes the .rrd it saves
            proc.wait(15)
            return saved

        return f"rerun+http://127.0.0.1:{port}/proxy", stop

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
