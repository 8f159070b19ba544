"""``omnifuse kinematics`` and the CLI's error behaviour, run in a subprocess as a user runs them."""

from __future__ import annotations

import json

import pytest

from omnifuse import __version__


def test_version(cli):
    result = cli("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == f"omnifuse {__version__}"


def test_forward_prints_table2_row1_in_rep103(cli, paper_vehicle_path):
    result = cli("kinematics", "forward", "--vehicle", paper_vehicle_path, "--track-speeds", "0.1", "-0.1", "0.1",
                 "-0.1", "--json")
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert (out["v_x"], out["v_y"], out["omega"], out["residual"]) == (0.0, 0.1, 0.0, 0.0)


def test_forward_human_output(cli, paper_vehicle_path):
    result = cli("kinematics", "forward", "--vehicle", paper_vehicle_path, "--track-speeds", "0.1", "0", "0.1", "0")
    assert result.returncode == 0
    assert "v_x   =  0.050000 m/s" in result.stdout
    assert "v_y   =  0.050000 m/s" in result.stdout


def test_inverse_gives_track_speeds_and_motor_rates(cli, paper_vehicle_path):
    result = cli("kinematics", "inverse", "--vehicle", paper_vehicle_path, "--twist", "0", "0.1", "0", "--json")
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["track_speeds"] == pytest.approx([0.1, -0.1, 0.1, -0.1])
    # Eq. 2 inverted with gear 15, wheel 0.045 m and the right-hand motors' sign -1.
    assert out["motor_rates"] == pytest.approx([0.1 * 15 / 0.045, -0.1 * 15 / 0.045, -0.1 * 15 / 0.045,
                                                0.1 * 15 / 0.045])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["kinematics", "forward", "--vehicle", "nope.toml", "--track-speeds", "1", "2"], "no such vehicle"),
        (["kinematics", "forward", "--vehicle", "{paper}", "--track-speeds", "1", "2"], "has 4 tracks"),
        (["kinematics", "forward", "--vehicle", "{paper}", "--track-speeds", "nan", "0", "0", "0"], "finite"),
        (["kinematics", "forward", "--vehicle", "{paper}", "--track-speeds", "x"], "invalid float value"),
        (["kinematics", "inverse", "--vehicle", "{twist}", "--twist", "0", "0", "0"], "describes no tracks"),
        (["kinematics", "forward", "--vehicle", "{bad}", "--track-speeds", "1", "2"], "key 'direction'"),
        (["kinematics"], "required"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(cli, tmp_path, paper_vehicle_path, vehicles_dir, args, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text(paper_vehicle_path.read_text().replace("direction = -1", "direction = 3", 1))
    names = {"paper": paper_vehicle_path, "twist": vehicles_dir / "twist-robot.toml", "bad": bad}
    result = cli(*[a.format(**names) for a in args])
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omnifuse: error:"), result.stderr
    assert needle in lines[0]
    assert result.stdout == ""
