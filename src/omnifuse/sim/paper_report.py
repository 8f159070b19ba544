"""The text report of the paper experiment (:mod:`omnifuse.sim.paper`): Tables 5 and 6 beside the paper's values."""

from __future__ import annotations

import math
from typing import Any


def cell(value: Any, width: int, digits: int = 2) -> str:
    """A table cell: a float with ``digits`` decimals ("diverged" for NaN), anything else as text."""
    if isinstance(value, float):
        return f"{value:{width}.{digits}f}" if math.isfinite(value) else f"{'diverged':>{width}}"
    return f"{value!s:>{width}}"


def _compared(r: dict[str, Any]) -> str:
    """One row's RS (ours, the paper's), RK and e (ours, the paper's)."""
    return (
        f"{cell(r['RxS'], 8)} {cell(r['RyS'], 7)} | {cell(r['paper_RxS'], 9)} {cell(r['paper_RyS'], 6)} | "
        f"{cell(r['RxK'], 8)} {cell(r['RyK'], 6)} | {cell(r['e_percent'], 5)} {cell(r['paper_e_percent'], 9)}"
    )


def format_paper_report(result: dict[str, Any]) -> str:
    """Tables 5 and 6 side by side with the paper's values (RS ours and paper, RK, e ours and paper)."""
    head = f"{'RxS':>8} {'RyS':>7} | {'paper RxS':>9} {'RyS':>6} | {'RxK':>8} {'RyK':>6} | {'e %':>5} {'paper e %':>9}"
    cont = all("RxC" in r for r in result["table5"])
    lines = [
        "Table 5: end position of point R after 1 s of motion (mm, paper frame); MuJoCo beam model vs ADAMS"
        + ("; last columns: the continuous-track model" if cont else ""),
        f"{'id':>2} {'delta':>6} " + head + (f" | {'cont RxS':>8} {'RyS':>6} {'e %':>5}" if cont else ""),
    ]
    lines += [
        f"{r['id']:>2} {r.get('roller_set', ''):>6} "
        + _compared(r)
        + (f" | {cell(r['RxC'], 8)} {cell(r['RyC'], 6)} {cell(r['continuous_e_percent'], 5)}" if cont else "")
        for r in result["table5"]
    ]
    lines += ["", "Table 6: case 1 (delta 45/135, q_dot 100/-100 mm/s) at different total mass", f"{'kg':>9} " + head]
    lines += [f"{r['mass_kg']:>9g} " + _compared(r) for r in result["table6"]]
    s = result["summary"]
    st = s["settings"]
    sets = s["set_mean_e_percent"]
    if st["drive"] == "equality":
        drive = f"equality drive (solref {st['drive_timeconst_s']:g} 1)"
    else:
        drive = f"drive kp {st['slide_kp_N_per_m']:g} N/m + kv {st['slide_kv_Ns_per_m']:g} N s/m"
    lines += [
        "",
        f"mean e {cell(s['mean_e_percent'], 0)} % (paper {s['paper_mean_e_percent']:.2f} %), worst "
        f"{cell(s['worst_e_percent'], 0)} % in case {s['worst_id']} (paper {s['paper_worst_e_percent']:.2f} % in case "
        f"{s['paper_worst_id']})",
        "mean e per roller set: "
        + ", ".join(f"{k} {cell(v, 0)} % (paper {s['paper_set_mean_e_percent'][k]:.2f} %)" for k, v in sets.items())
        + f"; worst set {s['worst_roller_set']} (paper {s['paper_worst_roller_set']})",
        f"mass 60-120 kg changes e by {cell(s['mass_spread_percent_points'], 0)} points "
        f"(paper {s['paper_mass_spread_percent_points']:.2f})",
        f"MuJoCo {s.get('mujoco_version', '?')}: dt {st['timestep_s'] * 1000:g} ms, {st['cone']} cone, impratio "
        f"{st['impratio']:g}, solref {' '.join(f'{v:g}' for v in st['solref'])}, solimp "
        f"{' '.join(f'{v:g}' for v in st['solimp'])}, friction {st['friction']:g}, {drive}; "
        f"{s.get('wall_time_s', 0):.1f} s wall",
        "paper e % is recomputed from the paper's printed RS and the exact RK (its Table 5 has misprints).",
    ]
    c = s.get("continuous")
    if c and c.get("available"):
        lines.insert(
            -2,
            f"continuous-track model (docs/sim.md): mean e {c['mean_e_percent']:.2f} %, worst "
            f"{c['worst_e_percent']:.2f} % in case {c['worst_id']}, worst set {c['worst_roller_set']}",
        )
    elif c:
        lines.append(f"NOTE: {c['note']}")
    if st.get("speed_ramp_s"):
        lines.append(
            f"NOTE: the track speed ramps up over {st['speed_ramp_s']:g} s (the paper steps it), so RK is shorter "
            "than the paper's and only our e compares with it"
        )
    if s.get("diverged"):
        lines.append("WARNING: at least one run diverged (MuJoCo reported an unstable step)")
    return "\n".join(lines)
