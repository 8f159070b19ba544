"""Short real logs for the tune tests: ``omnifuse simulate`` (MuJoCo) of a 6 s circle, two seeds."""

from __future__ import annotations

from pathlib import Path

import pytest

from support import REPO, VEHICLES, run_omnifuse

SCENARIO = """description = "tune tests: a short circle"
vehicle = "{vehicle}"
duration_s = 6.0
seed = 1

[[commands]]
at_s = 0.5
twist = [0.15, 0.0, 0.25]
[[commands]]
at_s = 5.0
twist = [0.0, 0.0, 0.0]
"""

JACKAL_PATHS = (REPO / "datasets" / "real" / "jackal-rl-test2.mcap",)


@pytest.fixture(scope="session")
def short_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    pytest.importorskip("mujoco")
    pytest.importorskip("optuna")
    root = tmp_path_factory.mktemp("tune-logs")
    scenario = root / "short-circle.toml"
    scenario.write_text(SCENARIO.format(vehicle=(VEHICLES / "paper-omnitrack.toml").as_posix()))
    logs = []
    for seed in (1, 2):
        out = root / f"circle-{seed}.mcap"
        proc = run_omnifuse("simulate", scenario, "--seed", str(seed), "-o", out, timeout=300)
        assert proc.returncode == 0, proc.stderr
        logs.append(out)
    return logs


@pytest.fixture(scope="session")
def jackal_log() -> Path:
    for path in JACKAL_PATHS:
        if path.is_file():
            return path
    pytest.skip("the Jackal log (datasets/real/jackal-rl-test2.mcap) is not here")

