"""Warm the estimator up before the socket opens: the first pushes load or compile its kernels (numba), which
takes a few hundred milliseconds that would otherwise back the first datagrams up into the queue."""

from __future__ import annotations

from omnifuse.config import Config
from omnifuse.estimator import Pipeline
from omnifuse.messages import (
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_WHEEL_ODOM,
    ZERO9,
    ZERO36,
    Imu,
    JointState,
    Message,
    Odometry,
)
from omnifuse.vehicle import Vehicle

_STEP_NS = 10_000_000


def warm_up(vehicle: Vehicle, config: Config, seconds: float = 0.3) -> int:
    """Run a throw-away pipeline over ``seconds`` of a vehicle at rest; returns the estimates it made."""
    pipeline = Pipeline(vehicle, config)
    frame = vehicle.imu.frame_id if vehicle.imu else "base_link"
    estimates = 0
    for i in range(1, int(seconds * 1e9 / _STEP_NS) + 1):
        stamp = i * _STEP_NS
        velocity: tuple[str, Message]
        if vehicle.tracks:
            velocity = (ROLE_JOINT_STATES, JointState(stamp, vehicle.track_names, (0.0,) * len(vehicle.tracks),
                                                      (0.0,) * len(vehicle.tracks)))
        else:
            velocity = (ROLE_WHEEL_ODOM, Odometry(stamp, "odom", "base_link", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                                                  ZERO36, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ZERO36))
        imu = Imu(stamp, frame, (0.0, 0.0, 0.0, 1.0), ZERO9, (0.0, 0.0, 0.0), ZERO9, (0.0, 0.0, 9.80665), ZERO9)
        for role, msg in (velocity, (ROLE_IMU, imu)):
            estimates += len(pipeline.push(role, msg))
    return estimates + len(pipeline.finish())
