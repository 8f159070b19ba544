"""Warm the estimator up before the socket opens: the first pushes load or compile its kernels (numba), which
takes from a few hundred milliseconds (cached) to seconds (a fresh install), time that would otherwise back the
first datagrams up into the queue. A throw-away pipeline is driven through a short synthetic manoeuvre that
translates and turns, so every measurement path (tracks or wheel twist, gyro, IMU orientation) runs once."""

from __future__ import annotations

from omnifuse.config import Config
from omnifuse.estimator import Pipeline
from omnifuse.synthetic import Segment, SyntheticSpec, generate
from omnifuse.vehicle import Vehicle

_PLAN = (Segment(0.3), Segment(0.7, 0.2, 0.1, 0.0), Segment(0.7, 0.1, 0.0, 0.6), Segment(0.3))


def warm_up(vehicle: Vehicle, config: Config) -> int:
    """Run a throw-away pipeline over two seconds of synthetic driving; returns the estimates it made."""
    pipeline = Pipeline(vehicle, config)
    estimates = 0
    for role, msg in generate(SyntheticSpec(vehicle=vehicle, plan=_PLAN, seed=0)).inputs():
        estimates += len(pipeline.push(role, msg))
    return estimates + len(pipeline.finish())
