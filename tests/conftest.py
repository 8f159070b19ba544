"""Shared fixtures: the repository's paths, the paper's tables, and the CLI run as a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from support import REPO, VEHICLES, run_omnifuse


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def vehicles_dir() -> Path:
    return VEHICLES


@pytest.fixture(scope="session")
def paper_tables() -> dict:
    return json.loads((REPO / "src" / "omnifuse" / "data" / "paper-tables.json").read_text())


@pytest.fixture(scope="session")
def paper_vehicle_path() -> Path:
    return VEHICLES / "paper-omnitrack.toml"


@pytest.fixture
def cli():
    """``cli("kinematics", "forward", ...)`` runs ``python -m omnifuse`` in a subprocess."""
    return run_omnifuse
