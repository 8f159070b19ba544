"""Helpers for the estimator tests (a uniquely named module: other test folders have their own conftest)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from omnifuse.config import Config
from omnifuse.estimator import Estimate, Pipeline
from omnifuse.estimator.settings import FilterSettings
from omnifuse.geometry import yaw_from_quat
from omnifuse.messages import Message
from omnifuse.metrics import Trajectory
from omnifuse.vehicle import Vehicle

REPO = Path(__file__).resolve().parents[2]
VEHICLES = REPO / "datasets" / "vehicles"


def run_pipeline(vehicle: Vehicle, messages: Iterable[tuple[str, Message]], record: bool = False,
                 **settings: object) -> tuple[list[Estimate], Pipeline]:
    pipeline = Pipeline(vehicle, Config(filter=FilterSettings(**settings)), record=record)  # type: ignore[arg-type]
    out: list[Estimate] = []
    for role, msg in messages:
        out.extend(pipeline.push(role, msg))
    out.extend(pipeline.finish())
    return out, pipeline


def estimates_array(estimates: list[Estimate]) -> np.ndarray:
    """(n, 1 + 3 + 3 + 9 + 9): stamp, pose, twist, both covariances."""
    return np.array([[e.stamp_ns * 1e-9, e.x, e.y, e.yaw, *e.twist, *e.pose_covariance.ravel(),
                      *e.twist_covariance.ravel()] for e in estimates])


def trajectory(estimates: list[Estimate]) -> Trajectory:
    return Trajectory.from_lists([e.stamp_ns for e in estimates], [e.x for e in estimates],
                                 [e.y for e in estimates], [e.yaw for e in estimates])


def truth_trajectory(messages: list) -> Trajectory:
    truth = [m for r, m in messages if r == "ground_truth"]
    return Trajectory.from_lists([m.stamp_ns for m in truth], [m.position[0] for m in truth],
                                 [m.position[1] for m in truth], [yaw_from_quat(m.orientation) for m in truth])
