"""Decode a log once per process: its input messages, its ground truth, its vehicle (the I/O edge of tuning).

A trial runs a fresh pipeline over the decoded messages, so a study pays the MCAP decoding once per log and
process, not once per trial. :func:`load_logs` keeps what it decoded in a per-process cache keyed by what the
decoding depends on (path, size and mtime, topics, vehicle file), so worker processes (local or Dask) decode
each log on their first trial and reuse it after.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from omnifuse.config import Topics
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM, Imu, Message, Odometry
from omnifuse.metrics import Trajectory
from omnifuse.vehicle import Vehicle


@dataclass(frozen=True, slots=True)
class DecodedLog:
    """One log ready for trials: ``messages`` (every input role but the truth, log order), ``truth`` (or None)."""

    path: str
    vehicle: Vehicle
    messages: tuple[tuple[str, Message], ...]
    truth: Trajectory | None
    covariance_roles: frozenset[str]  # roles whose messages carry a valid covariance of their own
    duration_s: float

    @property
    def name(self) -> str:
        return Path(self.path).name


@dataclass(frozen=True, slots=True)
class LogSource:
    """What a worker needs to decode the logs itself (picklable: paths and names only)."""

    paths: tuple[str, ...]
    topics: Topics
    vehicle_path: str | None = None


_CACHE: dict[tuple, DecodedLog] = {}


def _key(path: str, topics: Topics, vehicle_path: str | None) -> tuple:
    st = os.stat(path)
    return (os.path.abspath(path), st.st_size, st.st_mtime_ns, topics, vehicle_path)


def _valid_cov(cov: tuple[float, ...], index: int) -> bool:
    value = cov[index] if len(cov) > index else -1.0
    return value == value and value > 0  # NaN fails the first test


def decode_log(path: str, topics: Topics, vehicle_path: str | None = None, warn: bool = True) -> DecodedLog:
    """Read ``path`` fully (a damaged log as far as it goes, with one warning line)."""
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.sinks import PoseRecorder

    log = read_log(path, topics)
    try:
        vehicle = log.vehicle(vehicle_path)
        log.require(ROLE_WHEEL_ODOM if vehicle.is_twist_source else ROLE_JOINT_STATES)
        truth = PoseRecorder()
        messages: list[tuple[str, Message]] = []
        imu_cov = odom_cov = True
        saw_imu = saw_odom = False
        for role, msg in log.messages():
            if role == ROLE_GROUND_TRUTH:
                if isinstance(msg, Odometry):
                    truth.add_odometry(msg)
                continue
            if role == ROLE_IMU and isinstance(msg, Imu):
                saw_imu = True
                imu_cov = imu_cov and _valid_cov(msg.angular_velocity_covariance, 8) and _valid_cov(
                    msg.orientation_covariance, 8)
            elif role == ROLE_WHEEL_ODOM and isinstance(msg, Odometry):
                saw_odom = True
                odom_cov = odom_cov and _valid_cov(msg.twist_covariance, 0) and _valid_cov(msg.twist_covariance, 35)
            messages.append((role, msg))
    finally:
        log.close()
    warning = log.loss.warning(log.path)
    if warning and warn:
        print(f"omnifuse: warning: {warning}", file=sys.stderr)
    stamps = [m.stamp_ns for _, m in messages]
    duration = (max(stamps) - min(stamps)) * 1e-9 if stamps else 0.0
    roles = {r for r, ok, seen in ((ROLE_IMU, imu_cov, saw_imu), (ROLE_WHEEL_ODOM, odom_cov, saw_odom)) if ok and seen}
    return DecodedLog(str(path), vehicle, tuple(messages), truth.trajectory() if len(truth) >= 2 else None,
                      frozenset(roles), duration)


def load_logs(source: LogSource, warn: bool = True) -> list[DecodedLog]:
    """The decoded logs of ``source``, from this process's cache where it has them."""
    out = []
    for path in source.paths:
        key = _key(path, source.topics, source.vehicle_path)
        if key not in _CACHE:
            _CACHE[key] = decode_log(path, source.topics, source.vehicle_path, warn=warn)
        out.append(_CACHE[key])
    return out
