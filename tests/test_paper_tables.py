"""The paper's Tables 2-4 (b_dot, f_dot, V_R, gamma) and Table 5's kinematic end positions RK.

Tightly against the equations (the reference JSON's exact values), loosely against the printed values where
the paper rounds or misprints (the JSON's notes list them)."""

from __future__ import annotations

import math

import pytest

from omnifuse.kinematics import forward
from omnifuse.paper import module_position, module_velocity, paper_to_rep103, rep103_to_paper
from omnifuse.vehicle import Track, Vehicle

# Printed |V_R| of Tables 2-4 where the paper gives a number or a closed form (mm/s).
PRINTED_SPEED = {1: 100.0, 2: 50 * math.sqrt(2), 3: 25 * math.sqrt(10), 4: 100 * math.sqrt(3), 5: 100.0,
                 6: 50 * math.sqrt(3), 7: 129.8, 8: 89.8, 9: 87.6}
# Misprints in Table 5 per the JSON note: RyK of rows 5 and 6 printed as 0 and 5 for 50 and 75.
TABLE5_MISPRINTED = {(5, "RyK"), (6, "RyK")}


def cases(paper_tables):
    return paper_tables["kinematic_cases"]


def test_tables_2_to_4_module_solution(paper_tables):
    for case in cases(paper_tables):
        v = module_velocity(case["delta1"], case["delta2"], case["qdot1"], case["qdot2"])
        assert v.b_dot == pytest.approx(case["b_dot"], abs=1e-4), case["id"]
        assert v.f_dot == pytest.approx(case["f_dot"], abs=1e-4), case["id"]
        assert v.v_x == pytest.approx(case["v_x"], abs=1e-4), case["id"]
        assert v.v_y == pytest.approx(case["v_y"], abs=1e-4), case["id"]
        assert v.speed == pytest.approx(case["speed"], abs=1e-4), case["id"]
        assert v.gamma_deg == pytest.approx(case["gamma_deg"], abs=1e-3), case["id"]
        # Loosely against what the paper printed (Table 4 rounds 129.595 to ~129.8).
        assert v.speed == pytest.approx(PRINTED_SPEED[case["id"]], abs=0.25), case["id"]


def test_table4_closed_forms(paper_tables):
    # Table 4 prints, for q1 - q2 = 200 mm/s, b_dot = 400 sqrt3 / (sqrt6 + sqrt2) and f_dot = -400 / (sqrt3 + 1).
    for case in cases(paper_tables):
        if case["delta1"] == 30 and case["delta2"] == 135:
            v = module_velocity(30, 135, case["qdot1"], case["qdot2"])
            dq = case["qdot1"] - case["qdot2"]
            assert v.f_dot == pytest.approx(-2 * dq / (math.sqrt(3) + 1), rel=1e-12)
            assert v.b_dot == pytest.approx(2 * math.sqrt(3) * dq / (math.sqrt(6) + math.sqrt(2)), rel=1e-12)


def test_the_n_track_model_gives_the_module_solution_in_rep103(paper_tables):
    """Eqs. 8-13 in the paper frame agree with the general least-squares model (2 and 4 tracks) in REP-103."""
    for case in cases(paper_tables):
        d1, d2 = case["delta1"], case["delta2"]
        q1, q2 = case["qdot1"] / 1000, case["qdot2"] / 1000
        exact = module_velocity(d1, d2, q1, q2)
        expected = paper_to_rep103(exact.v_x, exact.v_y)
        module = Vehicle("m", (Track("1", 0.1, d1, 1, 0.05, 1), Track("2", -0.1, d2, 1, 0.05, 1)))
        body = forward(module, [q1, q2])
        assert (body.v_x, body.v_y) == pytest.approx(expected, abs=1e-9)
        four = Vehicle("v", tuple(Track(str(i), y, d, 1, 0.05, 1) for i, (y, d) in
                                  enumerate(zip([0.225, 0.075, -0.075, -0.225], [d1, d2, d1, d2], strict=True))))
        body4 = forward(four, [q1, q2, q1, q2])
        assert body4.twist == pytest.approx([*expected, 0.0], abs=1e-9)
        assert body4.residual == pytest.approx(0.0, abs=1e-12)
        assert rep103_to_paper(*expected) == pytest.approx((case["v_x"] / 1000, case["v_y"] / 1000), abs=1e-7)


def test_table5_kinematic_end_positions(paper_tables):
    table = paper_tables["table5_simulation_vs_kinematics"]
    columns = table["columns"]
    by_id = {c["id"]: c for c in cases(paper_tables)}
    for row in table["rows"]:
        printed = dict(zip(columns, row, strict=True))
        case = by_id[printed["id"]]
        # Eq. 11 with constant rates for t = 1 s: q = q_dot * 1 s.
        pos = module_position(case["delta1"], case["delta2"], case["qdot1"] * 1.0, case["qdot2"] * 1.0)
        assert pos.x == pytest.approx(case["v_x"], abs=1e-3)
        assert pos.y == pytest.approx(case["v_y"], abs=1e-3)
        for key, value in (("RxK", pos.x), ("RyK", pos.y)):
            if (printed["id"], key) in TABLE5_MISPRINTED:
                assert abs(value - printed[key]) > 40  # the typesetting error the note describes
            else:
                assert value == pytest.approx(printed[key], abs=0.1), (printed["id"], key)


def test_table5_errors_recomputed_from_the_printed_simulation(paper_tables):
    """e% = |RS - RK| / |RK| from the printed RS and the exact RK matches the printed e, except row 7, whose
    printed deviations are inconsistent with its own RS (the note: recompute from RS and the exact RK)."""
    table = paper_tables["table5_simulation_vs_kinematics"]
    by_id = {c["id"]: c for c in cases(paper_tables)}
    for row in table["rows"]:
        printed = dict(zip(table["columns"], row, strict=True))
        case = by_id[printed["id"]]
        rk = (case["v_x"], case["v_y"])
        e = 100 * math.hypot(printed["RxS"] - rk[0], printed["RyS"] - rk[1]) / math.hypot(*rk)
        if printed["id"] == 7:
            assert e == pytest.approx(0.35, abs=0.01)
        else:
            assert e == pytest.approx(printed["e_percent"], abs=0.011), printed["id"]
