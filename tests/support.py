"""Test support importable from every test module (``from support import run_omnifuse, REPO``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VEHICLES = REPO / "datasets" / "vehicles"

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


def cli_env() -> dict[str, str]:
    """The environment for running ``python -m omnifuse`` from this checkout, installed or not."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("RERUN_ANALYTICS", "0")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def run_omnifuse(*args: str, timeout: float = 120, cwd: Path | None = None,
                 input: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run the command line in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "omnifuse", *map(str, args)], capture_output=True, text=True,
        timeout=timeout, env=cli_env(), cwd=cwd or REPO, input=input,
    )


