"""Fixtures for the estimator tests: vehicles and the pipeline runner (helpers: estimator_support.py)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # estimator_support, under pytest's importlib mode
os.environ.setdefault("RERUN_ANALYTICS", "0")

from estimator_support import VEHICLES, run_pipeline

from omnifuse.estimator import Estimate, Pipeline
from omnifuse.vehicle import Vehicle, load_vehicle


@pytest.fixture(scope="session")
def vehicle() -> Callable[[str], Vehicle]:
    return lambda name: load_vehicle(VEHICLES / f"{name}.toml")


@pytest.fixture(scope="session")
def paper() -> Vehicle:
    return load_vehicle(VEHICLES / "paper-omnitrack.toml")


@pytest.fixture(scope="session")
def run() -> Callable[..., tuple[list[Estimate], Pipeline]]:
    return run_pipeline
