"""Studies around the paper experiment (:mod:`omnifuse.sim.paper`): where its error arises (the start-up
transient, the paper's Figure 16), how it depends on the MuJoCo step, and how it depends on each setting.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

from omnifuse.sim.paper import (
    PaperCase,
    Progress,
    kinematic_end_position,
    paper_cases,
    round_floats,
    run_paper_experiment,
    simulate_case,
)
from omnifuse.sim.paper_model import PaperModelParams
from omnifuse.sim.paper_report import cell

TIMESTEP_STUDY_S = (0.0005, 0.001, 0.002, 0.003, 0.005)


def error_trace(case: PaperCase, params: PaperModelParams | None = None) -> list[tuple[float, float, float]]:
    """The paper's Figure 16 for any case: (t [s], Delta e_x, Delta e_y [mm]) with Delta e = RK(t) - RS(t).

    RK(t) is Eq. 11 at q_n = q_dot_n * t, so the curves show where the simulation leaves the kinematics.
    """
    ramp = (params or PaperModelParams()).speed_ramp_s
    run = simulate_case(case, params, trace=True)
    out = []
    for t, x, y, _yaw in run.trace:
        kx, ky = kinematic_end_position(case, t, ramp)
        out.append((t, kx - x, ky - y))
    return out


def transient_study(params: PaperModelParams | None = None) -> list[dict[str, Any]]:
    """Where the error comes from, per Table 5 case: |RK - RS| after 50 ms, 100 ms and 1 s of motion, the
    steady speed error over the last 0.5 s in the world frame and in body k's (yawed) frame, and the end yaw.
    """
    import numpy as np

    ramp = (params or PaperModelParams()).speed_ramp_s
    rows = []
    for case in paper_cases():
        run = simulate_case(case, params, trace=True)
        if run.diverged:
            rows.append({"id": case.id, "diverged": True})
            continue
        tr = np.array(run.trace)
        dt = tr[1, 0] - tr[0, 0]

        def error_at(t: float, tr: np.ndarray = tr, dt: float = dt, case: PaperCase = case) -> float:
            i = min(len(tr) - 1, round(t / dt) - 1)
            kx, ky = kinematic_end_position(case, tr[i, 0], ramp)
            return math.hypot(kx - tr[i, 1], ky - tr[i, 2])

        half = len(tr) // 2
        v_world = (tr[-1, 1:3] - tr[half - 1, 1:3]) / (tr[-1, 0] - tr[half - 1, 0])
        yaw = math.radians(float(np.mean(tr[half:, 3])))
        c, s = math.cos(yaw), math.sin(yaw)
        v_body = np.array([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]])
        vk = np.array(kinematic_end_position(case, motion_s=1.0))  # mm after 1 s = velocity in mm/s
        rows.append(
            round_floats(
                {
                    "id": case.id,
                    "de_50ms_mm": error_at(0.05),
                    "de_100ms_mm": error_at(0.1),
                    "de_1s_mm": error_at(1.0),
                    "steady_speed_error_world_mm_s": float(np.linalg.norm(v_world - vk)),
                    "steady_speed_error_body_mm_s": float(np.linalg.norm(v_body - vk)),
                    "end_yaw_deg": run.yaw_deg,
                    "diverged": False,
                }
            )
        )
    return rows


def format_transient_study(rows: list[dict[str, Any]]) -> str:
    """The transient study as a table."""
    lines = [
        "Where Table 5's error arises: |RK - RS| (mm) after 50 ms, 100 ms, 1 s of motion; steady speed error over",
        "the last 0.5 s (mm/s) in the world frame and in body k's yawed frame; body k's yaw at the end (deg)",
        f"{'id':>2} {'50 ms':>6} {'100 ms':>6} {'1 s':>6} {'v world':>8} {'v body':>7} {'yaw':>7}",
    ]
    for r in rows:
        if r.get("diverged"):
            lines.append(f"{r['id']:>2} diverged")
            continue
        lines.append(
            f"{r['id']:>2} {r['de_50ms_mm']:6.2f} {r['de_100ms_mm']:6.2f} {r['de_1s_mm']:6.2f} "
            f"{r['steady_speed_error_world_mm_s']:8.3f} {r['steady_speed_error_body_mm_s']:7.3f} "
            f"{r['end_yaw_deg']:7.3f}"
        )
    return "\n".join(lines)


# The settings FACTS.md found to matter, and the drive's gains and kind: (label, overrides of PaperModelParams).
SENSITIVITY_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("default", {}),
    ("elliptic cone", {"cone": "elliptic"}),
    ("impratio 10", {"impratio": 10.0}),
    ("solimp 0.99 0.999 0.001", {"solimp": (0.99, 0.999, 0.001)}),
    ("friction 0.5", {"friction": 0.5}),
    ("friction 0.85 (ADAMS dynamic)", {"friction": 0.85}),
    ("solref 0.01 1", {"solref": (0.01, 1.0)}),
    ("drive kp 3e5", {"slide_kp": 3.0e5}),
    ("drive kp 3e6", {"slide_kp": 3.0e6}),
    ("drive kv 0", {"slide_kv": 0.0}),
    ("drive kv 3e3", {"slide_kv": 3.0e3}),
    ("drive kv 2e4", {"slide_kv": 2.0e4}),
    ("equality drive (tc 2 ms)", {"drive": "equality"}),
    ("equality drive (tc 5 ms)", {"drive": "equality", "drive_timeconst_s": 0.005}),
    ("roller radius 45 mm", {"roller_radius_m": 0.045}),
    ("speed ramp 0.2 s (not the paper's)", {"speed_ramp_s": 0.2}),
    ("rollers 0.2 m apart", {"roller_spacing_m": 0.2}),
)


def run_sensitivity_study(
    variants: Sequence[tuple[str, dict[str, Any]]] = SENSITIVITY_VARIANTS,
    progress: Progress | None = None,
    params: PaperModelParams | None = None,
) -> dict[str, Any]:
    """Tables 5-6 under each variant of the settings: mean and worst e, worst roller set, mass spread.

    Returns ``{"paper": {...the same figures for ADAMS...}, "variants": [{"variant", "overrides", ...}, ...]}``.
    """
    say = progress or (lambda _msg: None)
    base = params or PaperModelParams()
    figures = ("mean_e_percent", "worst_e_percent", "worst_id", "worst_roller_set", "mass_spread_percent_points")
    rows, paper = [], {}
    for label, overrides in variants:
        s = run_paper_experiment(params=dataclasses.replace(base, **overrides), continuous=False)["summary"]
        paper = {k: s[f"paper_{k}"] for k in figures}
        rows.append(
            {
                "variant": label,
                "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},
                **{k: s[k] for k in figures},
                "diverged": s["diverged"],
            }
        )
        say(f"paper: variant {label}: mean e {s['mean_e_percent']} %, worst {s['worst_e_percent']} %")
    return {"paper": paper, "variants": rows}


def format_sensitivity_study(study: dict[str, Any]) -> str:
    """The sensitivity study as a table, the paper's figures last."""
    lines = [
        "Sensitivity of Tables 5-6 to the settings (each row changes one thing from the default)",
        f"{'variant':<36} {'mean e %':>8} {'worst e %':>9} {'case':>4} {'worst set':>9} {'mass spread':>11}",
    ]
    for r in [*study["variants"], {"variant": "paper (ADAMS)", **study["paper"]}]:
        lines.append(
            f"{r['variant']:<36} {cell(r['mean_e_percent'], 8)} {cell(r['worst_e_percent'], 9)} {r['worst_id']!s:>4} "
            f"{r['worst_roller_set']:>9} {cell(r['mass_spread_percent_points'], 11)}"
        )
    return "\n".join(lines)


def run_timestep_study(
    timesteps: Sequence[float] = TIMESTEP_STUDY_S,
    progress: Progress | None = None,
    params: PaperModelParams | None = None,
) -> dict[str, Any]:
    """Table 5 at several MuJoCo steps: how far each is from the finest step, and whether it diverged."""
    say = progress or (lambda _msg: None)
    runs = []
    for dt in timesteps:
        result = run_paper_experiment(timestep=dt, params=params, continuous=False)
        s = result["summary"]
        runs.append(
            {
                "timestep_s": dt,
                "e_percent": [r["e_percent"] for r in result["table5"]],
                "mean_e_percent": s["mean_e_percent"],
                "worst_e_percent": s["worst_e_percent"],
                "diverged": s["diverged"],
                "wall_time_s": s["wall_time_s"],
            }
        )
        say(f"paper: timestep {dt * 1000:g} ms: mean e {s['mean_e_percent']} %, diverged {s['diverged']}")
    ref = min(runs, key=lambda r: r["timestep_s"])["e_percent"]
    for r in runs:
        diffs = [abs(a - b) for a, b in zip(r["e_percent"], ref, strict=True)]
        r["max_change_vs_finest_percent_points"] = round(max(diffs), 3) if not r["diverged"] else None
    return {"reference_timestep_s": min(timesteps), "runs": runs}


def format_timestep_study(study: dict[str, Any]) -> str:
    """The timestep study as a table: e per case at each step, and the largest change from the finest step."""
    lines = [
        "Timestep study: Table 5's e (%) at each MuJoCo step",
        f"{'dt ms':>6} " + " ".join(f"{i:>5}" for i in range(1, 10)) + f" {'mean':>6} {'worst':>6} {'max dif':>7}",
    ]
    for r in study["runs"]:
        change = r["max_change_vs_finest_percent_points"]
        lines.append(
            f"{r['timestep_s'] * 1000:>6g} "
            + " ".join(cell(e, 5) for e in r["e_percent"])
            + f" {cell(r['mean_e_percent'], 6)} {cell(r['worst_e_percent'], 6)} "
            + (f"{change:>7.2f}" if change is not None else f"{'-':>7}")
        )
    lines.append(
        f"max dif: largest |e(dt) - e({study['reference_timestep_s'] * 1000:g} ms)| over the 9 cases, "
        "in percentage points; 'diverged': MuJoCo reported an unstable step"
    )
    return "\n".join(lines)
