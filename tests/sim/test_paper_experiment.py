"""The paper's multibody experiment (Fieden 2025, Tables 5-6) reproduced in MuJoCo, against the targets.

Targets (issue 5): every row within 3 % error, the mean within 0.5 percentage points of the paper's (recomputed
from its printed RS and the exact RK), the paper's trend (30/150 the worst roller set; mass a marginal effect).
The 13 runs of 2 s at 1 ms take about a second.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

mujoco = pytest.importorskip("mujoco")

from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.sim.paper import (  # noqa: E402
    kinematic_end_position,
    load_paper_tables,
    paper_cases,
    run_paper_experiment,
)
from omnifuse.sim.paper_model import PaperModelParams, paper_model_xml, roller_axis  # noqa: E402
from omnifuse.sim.paper_report import format_paper_report  # noqa: E402
from omnifuse.sim.paper_studies import error_trace, transient_study  # noqa: E402

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def result() -> dict:
    messages: list[str] = []
    out = run_paper_experiment(progress=messages.append)
    assert sum(m.startswith("paper: run ") for m in messages) == 13  # one progress line per run
    return out


def test_result_has_the_documented_shape(result: dict) -> None:
    assert set(result) == {"table5", "table6", "summary"}
    assert [r["id"] for r in result["table5"]] == list(range(1, 10))
    assert [r["mass_kg"] for r in result["table6"]] == [60, 80, 100, 120]
    for row in result["table5"] + result["table6"]:
        assert {"RxS", "RyS", "RxK", "RyK", "e_percent", "paper_e_percent"} <= set(row)
        assert not row["diverged"]


def test_rk_is_the_kinematics_of_the_paper_cases(result: dict) -> None:
    # RK after 1 s equals the velocity of Tables 2-4 (the JSON's v_x, v_y) times 1 s.
    for row, case in zip(result["table5"], load_paper_tables()["kinematic_cases"], strict=True):
        assert row["RxK"] == pytest.approx(case["v_x"], abs=1e-3)
        assert row["RyK"] == pytest.approx(case["v_y"], abs=1e-3)


def test_every_row_within_three_percent(result: dict) -> None:
    for row in result["table5"] + result["table6"]:
        assert row["e_percent"] < 3.0, row
        # The body moved where the kinematics says, not merely by the right amount.
        assert math.hypot(row["RxS"] - row["RxK"], row["RyS"] - row["RyK"]) < 0.03 * math.hypot(row["RxK"], row["RyK"])


def test_mean_error_within_half_a_point_of_the_papers(result: dict) -> None:
    s = result["summary"]
    paper = [r["paper_e_percent"] for r in result["table5"]]
    assert s["paper_mean_e_percent"] == pytest.approx(sum(paper) / 9, abs=1e-3)
    assert s["paper_mean_e_percent"] == pytest.approx(0.94, abs=0.01)  # from the JSON's RS and the exact RK
    assert abs(s["mean_e_percent"] - s["paper_mean_e_percent"]) < 0.5


def test_paper_trend_30_150_is_the_worst_roller_set(result: dict) -> None:
    s = result["summary"]
    assert s["paper_worst_roller_set"] == "30/150"
    assert s["worst_roller_set"] == "30/150"
    worst = max(result["table5"], key=lambda r: r["e_percent"])
    assert worst["roller_set"] == "30/150"


def test_mass_has_a_marginal_effect(result: dict) -> None:
    s = result["summary"]
    spread_over_cases = max(r["e_percent"] for r in result["table5"]) - min(r["e_percent"] for r in result["table5"])
    assert s["mass_spread_percent_points"] < 0.5
    assert s["mass_spread_percent_points"] < 0.25 * spread_over_cases


def test_report_prints_both_tables_beside_the_paper(result: dict) -> None:
    text = format_paper_report(result)
    assert "Table 5" in text and "Table 6" in text
    assert "-169.15" in text  # the paper's RS of case 4, beside ours
    assert f"{result['table5'][3]['RxS']:.2f}" in text


def test_two_millisecond_step_still_works_and_five_breaks() -> None:
    at_2ms = run_paper_experiment(timestep=0.002)
    assert max(r["e_percent"] for r in at_2ms["table5"] + at_2ms["table6"]) < 3.0
    at_5ms = run_paper_experiment(timestep=0.005)
    broken = [r for r in at_5ms["table5"] if r["diverged"] or r["e_percent"] > 3.0]
    assert len(broken) >= 5


def test_model_has_the_papers_mobility_and_masses() -> None:
    params = PaperModelParams()
    model = mujoco.MjModel.from_xml_string(paper_model_xml((45, 135, 45, 135), params))
    assert model.nv == 18  # "The model has a mobility of 18, of which 4 displacements q1..q4 are controlled"
    assert model.nu == 8  # a position actuator and a velocity feed-forward per track
    assert model.body("body_k").mass[0] == pytest.approx(86.0)
    assert sum(model.body_mass) == pytest.approx(100.0)


@pytest.mark.parametrize("deltas", [(45, 135, 45, 135), (30, 150, 30, 150), (30, 135, 30, 135)])
def test_roller_axes_are_perpendicular_to_the_free_rolling_line(deltas: tuple[float, ...]) -> None:
    model = mujoco.MjModel.from_xml_string(paper_model_xml(deltas))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for n, delta in enumerate(deltas, start=1):
        u = (math.cos(math.radians(delta)), math.sin(math.radians(delta)), 0.0)
        for k in (1, 2):
            axis = data.xaxis[model.joint(f"hinge{n}{k}").id]
            assert abs(sum(a * b for a, b in zip(axis, u, strict=True))) < 1e-9
            assert axis == pytest.approx(roller_axis(delta), abs=1e-9)


def test_slide_joint_position_is_the_papers_q() -> None:
    # q_n grows when body k moves forward (+y) relative to beam n (paper Eq. 4): the slide axis is -y.
    model = mujoco.MjModel.from_xml_string(paper_model_xml((45, 135, 45, 135)))
    data = mujoco.MjData(model)
    data.qpos[model.jnt_qposadr[model.joint("q1").id]] = 0.01
    mujoco.mj_forward(model, data)
    rel = data.xpos[model.body("body_k").id] - data.xpos[model.body("beam1").id]
    assert rel[1] == pytest.approx(0.01, abs=1e-12)


def test_bad_model_parameters_are_one_clear_error() -> None:
    with pytest.raises(OmnifuseError, match="3 roller angles given for 4 tracks"):
        paper_model_xml((45, 135, 45))
    with pytest.raises(OmnifuseError, match="no mass for body k"):
        paper_model_xml((45, 135, 45, 135), PaperModelParams(total_mass_kg=10.0))


def test_kinematic_end_position_case_1() -> None:
    assert kinematic_end_position(paper_cases()[0]) == pytest.approx((-100.0, 0.0), abs=1e-9)


def test_simulate_paper_prints_one_json_object() -> None:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run(
        [sys.executable, "-m", "omnifuse", "simulate", "paper", "--json"], capture_output=True, text=True, env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert len(doc["table5"]) == 9 and len(doc["table6"]) == 4
    assert "run 13/13" in proc.stderr


def test_error_is_a_start_up_transient_and_steady_speed_matches_the_kinematics() -> None:
    rows = {r["id"]: r for r in transient_study()}
    for r in rows.values():
        assert r["de_100ms_mm"] > 0.75 * r["de_1s_mm"], r  # most of the end error is there after 0.1 s
        assert r["steady_speed_error_body_mm_s"] < 0.1, r  # in body k's frame the kinematics holds


def test_error_trace_ends_at_the_table_row_and_plots(result: dict, tmp_path: Path) -> None:
    trace = error_trace(paper_cases()[3])
    assert len(trace) == 1000 and trace[-1][0] == pytest.approx(1.0)
    row = result["table5"][3]
    assert trace[-1][1] == pytest.approx(row["RxK"] - row["RxS"], abs=1e-2)
    assert trace[-1][2] == pytest.approx(row["RyK"] - row["RyS"], abs=1e-2)
    pytest.importorskip("matplotlib")
    from omnifuse.sim.paper_plot import plot_error_traces

    out = plot_error_traces(tmp_path / "fig16.png", case_ids=(2,))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    with pytest.raises(OmnifuseError, match="no Table 5 case 12"):
        plot_error_traces(tmp_path / "x.png", case_ids=(12,))


def test_equality_drive_also_reproduces_the_table() -> None:
    out = run_paper_experiment(params=PaperModelParams(drive="equality"))
    assert max(r["e_percent"] for r in out["table5"]) < 3.0
    assert abs(out["summary"]["mean_e_percent"] - out["summary"]["paper_mean_e_percent"]) < 0.5
    assert out["summary"]["worst_roller_set"] == "30/150"


def test_a_speed_ramp_removes_most_of_the_error(result: dict) -> None:
    # The error is start-up slip: ramping the track speed up over 0.2 s (not the paper's profile) cuts it.
    ramped = run_paper_experiment(params=PaperModelParams(speed_ramp_s=0.2))
    assert ramped["table5"][0]["RxK"] == pytest.approx(-90.0, abs=1e-6)  # 0.9 s of full speed
    assert ramped["table5"][0]["paper_e_percent"] == pytest.approx(result["table5"][0]["paper_e_percent"])
    assert ramped["summary"]["mean_e_percent"] < result["summary"]["mean_e_percent"] / 3


def test_simulate_paper_bad_option_is_one_line_and_nonzero() -> None:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run(
        [sys.executable, "-m", "omnifuse", "simulate", "paper", "--timestep", "-0.001"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        "omnifuse: error: omnifuse simulate: argument --timestep: --timestep must be a number from 1e-05 to 0.01, got "
        "-0.001 (see --help)"]


def test_continuous_model_is_reported_beside_the_beam_model(result: dict) -> None:
    c = result["summary"]["continuous"]
    assert c["available"], c
    for row in result["table5"]:
        assert {"RxC", "RyC", "continuous_e_percent"} <= set(row)
        # The continuous model also reaches the kinematic end position, and moves the same way as the beam model.
        assert row["continuous_e_percent"] < 3.0, row
        assert math.hypot(row["RxC"] - row["RxS"], row["RyC"] - row["RyS"]) < 0.03 * math.hypot(row["RxK"], row["RyK"])
    assert c["mean_e_percent"] == pytest.approx(sum(r["continuous_e_percent"] for r in result["table5"]) / 9, abs=1e-3)
    assert "cont RxS" in format_paper_report(result)
