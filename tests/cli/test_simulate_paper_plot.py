"""``omnifuse simulate paper --plot``: an existing file is kept without --force, like every other output."""

from __future__ import annotations

import json

import pytest

from support import run_omnifuse

PNG = b"\x89PNG\r\n\x1a\n"

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")


def _one_error_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("omnifuse: error: "), proc.stderr
    return lines[0]


def test_an_existing_plot_is_refused_before_anything_runs(tmp_path):
    kept = tmp_path / "fig16.png"
    kept.write_bytes(b"the user's own picture")
    proc = run_omnifuse("simulate", "paper", "--transient", "--plot", str(kept))
    line = _one_error_line(proc)
    assert str(kept) in line and "--force" in line
    assert kept.read_bytes() == b"the user's own picture"
    assert "simulate paper:" not in proc.stderr  # refused before the first simulation
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig16.png"]  # no temporary file left


def test_force_replaces_it_and_a_new_file_is_written_whole(tmp_path):
    kept = tmp_path / "fig16.png"
    kept.write_bytes(b"old")
    proc = run_omnifuse("simulate", "paper", "--transient", "--plot", str(kept), "--force", "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert kept.read_bytes()[:8] == PNG and kept.stat().st_size > 10_000
    assert f"simulate paper: wrote {kept}" in proc.stderr
    assert len(json.loads(proc.stdout)["transient"]) == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig16.png"]


@pytest.mark.parametrize("name", ["adir", "fig16.txt", "missing/fig16.png"])
def test_a_bad_plot_path_is_one_line(tmp_path, name):
    (tmp_path / "adir").mkdir()
    proc = run_omnifuse("simulate", "paper", "--transient", "--plot", str(tmp_path / name))
    _one_error_line(proc)
    assert "simulate paper:" not in proc.stderr


@pytest.mark.parametrize("option", [("--timestep", "nan"), ("--timestep", "1"), ("--timestep", "0"),
                                    ("--kp", "-1"), ("--kv", "inf"), ("--ramp", "-0.5"), ("--ramp", "inf")])
def test_a_model_option_out_of_range_is_one_line(option):
    """Before: nan or 1 s steps ended in an internal error deep in the run, a negative gain ran to exit 0."""
    line = _one_error_line(run_omnifuse("simulate", "paper", "--transient", *option))
    assert option[0] in line
