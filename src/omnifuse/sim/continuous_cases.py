"""The paper's 9 cases (Fieden 2025, Section 2.3, Table 5) on the continuous-track model, for comparison
with the beam model of :mod:`omnifuse.sim.paper`: 1 s of settling, then 1 s at constant track speeds
q1 = q3 and q2 = q4 (a step from rest, like the paper's linear displacement), end position of point R (the
body centre) in the paper's frame [mm] against the kinematic Eq. 11."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from importlib import resources
from typing import Any

import numpy as np

from omnifuse.paper import module_position, rep103_to_paper
from omnifuse.sim.model import compile_vehicle
from omnifuse.sim.params import PhysicalParams
from omnifuse.vehicle import Track, Vehicle


def _paper_tables() -> dict[str, Any]:
    text = resources.files("omnifuse").joinpath("data/paper-tables.json").read_text(encoding="utf-8")
    return json.loads(text)


def _vehicle(delta1: float, delta2: float) -> Vehicle:
    """The paper vehicle's layout (datasets/vehicles/paper-omnitrack.toml offsets) with rollers delta1/delta2."""
    offsets = (0.225, 0.075, -0.075, -0.225)
    deltas = (delta1, delta2, delta1, delta2)
    tracks = tuple(Track(f"track_{i + 1}", y, d, 1.0, 1.0, 1) for i, (y, d) in enumerate(zip(offsets, deltas,
                                                                                             strict=True)))
    return Vehicle(name=f"paper-{delta1:g}-{delta2:g}", tracks=tracks)


def run_case(delta1: float, delta2: float, q1_mps: float, q2_mps: float,
             params: PhysicalParams | None = None, settle_s: float = 1.0, motion_s: float = 1.0) -> tuple[float, float]:
    """End position (x, y) [m] of the body centre in the paper's frame after ``motion_s`` at speeds q1, q2."""
    import mujoco

    params = replace(params or PhysicalParams(), motor_time_constant_s=0.0)
    cv = compile_vehicle(_vehicle(delta1, delta2), params)
    model, data = cv.model, mujoco.MjData(cv.model)
    mujoco.mj_step(model, data, nstep=round(settle_s / params.timestep_s))
    start = data.qpos[:2].copy()
    speeds = np.array([q1_mps, q2_mps, q1_mps, q2_mps])
    model.geom_surfacevel[cv.roller_geoms, :3] = speeds[cv.roller_track, None] * cv.link_velocity_in_geom
    mujoco.mj_step(model, data, nstep=round(motion_s / params.timestep_s))
    dx, dy = data.qpos[:2] - start
    return rep103_to_paper(float(dx), float(dy))


PAPER_CONTACT = {"solref": (0.02, 1.0)}
"""The contact of the beam-model prototype (FACTS.md): stiffer than the datasets' default (0.05, 2.0)."""


def continuous_paper_cases(params: PhysicalParams | None = None) -> list[dict[str, Any]]:
    """Table 5's 9 cases on the continuous model, one dict per case.

    Keys: ``id, delta1, delta2, qdot1, qdot2, RxS, RyS, RxK, RyK, e_percent, paper_e_percent``; positions in mm
    (paper frame), e = |R_S - R_K| / |R_K| (the paper's Table 5 definition), ``paper_e_percent`` its ADAMS
    result. ``params`` defaults to the datasets' parameters with the paper's contact (solref 0.02 1, dt 1 ms,
    friction 1), the settings the beam model uses.
    """
    params = params or replace(PhysicalParams(), **PAPER_CONTACT)
    tables = _paper_tables()
    table5 = tables["table5_simulation_vs_kinematics"]
    paper_e = {row[0]: row[table5["columns"].index("e_percent")] for row in table5["rows"]}
    rows = []
    for case in tables["kinematic_cases"]:
        q1, q2 = case["qdot1"] / 1000.0, case["qdot2"] / 1000.0
        xs, ys = run_case(case["delta1"], case["delta2"], q1, q2, params)
        kin = module_position(case["delta1"], case["delta2"], case["qdot1"], case["qdot2"])   # mm after 1 s
        err = math.hypot(xs * 1000 - kin.x, ys * 1000 - kin.y)
        rows.append({"id": case["id"], "delta1": case["delta1"], "delta2": case["delta2"],
                     "qdot1": case["qdot1"], "qdot2": case["qdot2"], "RxS": xs * 1000, "RyS": ys * 1000,
                     "RxK": kin.x, "RyK": kin.y, "e_percent": 100.0 * err / math.hypot(kin.x, kin.y),
                     "paper_e_percent": paper_e[case["id"]]})
    return rows


__all__ = ["continuous_paper_cases", "run_case"]
