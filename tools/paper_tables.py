#!/usr/bin/env python3
"""Print the paper's Tables 2-4 (and Table 5's kinematic end positions RK) side by side with the values the
paper printed, recomputed from its equations (Eqs. 7-13, Eq. 11), and flag every disagreement.

    python tools/paper_tables.py            # text tables
    python tools/paper_tables.py --json     # one JSON object

Speeds in mm/s, positions in mm, paper frame (x lateral right, y along the tracks). The printed values are
the paper's closed forms (Tables 2-4 print b_dot, f_dot and |V_R| as multiples of square roots); the text
extraction of the paper lost some minus signs, so b_dot and f_dot are compared by magnitude.
"""

from __future__ import annotations

import argparse
import json
import math

from omnifuse.paper import module_position, module_velocity

R2, R3, R6, R10 = math.sqrt(2), math.sqrt(3), math.sqrt(6), math.sqrt(10)
# id: (delta1, delta2, q1_dot, q2_dot, |b_dot| printed, |f_dot| printed, |V_R| printed, how it is printed)
PRINTED = {
    1: (45, 135, 100, -100, 100 * R2, 100 * R2, 100.0, "100√2, 100√2, 100"),
    2: (45, 135, 100, 0, 50 * R2, 50 * R2, 50 * R2, "50√2, 50√2, 50√2"),
    3: (45, 135, 100, 50, 50 * R2 / 2, 50 * R2 / 2, 50 * R10 / 2, "50√2/2, 50√2/2, 50√10/2"),
    4: (30, 150, 100, -100, 200.0, 200.0, 100 * R3, "200, -200, 100√3"),
    5: (30, 150, 100, 0, 100.0, 100.0, 100.0, "100, -100, 100"),
    6: (30, 150, 100, 50, 50.0, 50.0, 50 * R3, "50, -50, 50√3"),
    7: (30, 135, 100, -100, 400 * R3 / (R6 + R2), 400 / (R3 + 1), 129.8, "400√3/(√6+√2), 400/(√3+1), ~129.8"),
    8: (30, 135, 100, 0, 200 * R3 / (R6 + R2), 200 / (R3 + 1), 89.8, "200√3/(√6+√2), 200/(√3+1), ~89.8"),
    9: (30, 135, 100, 50, 100 * R3 / (R6 + R2), 100 / (R3 + 1), 87.6, "100√3/(√6+√2), 100/(√3+1), ~87.6"),
}
# Table 5's printed kinematic end positions RK (mm), rows 1-9.
PRINTED_RK = {1: (-100, 0), 2: (-50, 50), 3: (-25, 75), 4: (-173.2, 0), 5: (-86.65, 0), 6: (-43.37, 5),
              7: (-126.79, 26.79), 8: (-63.4, 63.4), 9: (-31.7, 81.7)}
# What a printed value can hold: closed forms are exact; "~129.8" has one decimal.
EXACT, ONE_DECIMAL = 1e-6, 0.05 + 1e-9


def printed_precision(value: float) -> float:
    """Half a unit of the last printed decimal: -86.65 holds +-0.005, -173.2 holds +-0.05."""
    decimals = len(repr(float(value)).split(".")[1].rstrip("0"))
    return 0.5 * 10.0**-decimals + 1e-9
APPROXIMATE_V_R = {7, 8, 9}


def compute() -> dict:
    rows, rk_rows, flags, rk_flags = [], [], [], []
    for case_id, (d1, d2, q1, q2, pb, pf, pv, printed) in PRINTED.items():
        v = module_velocity(d1, d2, q1, q2)
        row = {"id": case_id, "delta1": d1, "delta2": d2, "q1_dot": q1, "q2_dot": q2,
               "b_dot": v.b_dot, "f_dot": v.f_dot, "V_R": v.speed, "gamma_deg": v.gamma_deg,
               "v_x": v.v_x, "v_y": v.v_y, "printed": printed,
               "printed_b_dot": pb, "printed_f_dot": pf, "printed_V_R": pv, "flags": []}
        v_tol = ONE_DECIMAL if case_id in APPROXIMATE_V_R else EXACT
        checks = (("|b_dot|", abs(v.b_dot), pb, EXACT), ("|f_dot|", abs(v.f_dot), pf, EXACT),
                  ("|V_R|", v.speed, pv, v_tol))
        for name, ours, theirs, tol in checks:
            if abs(ours - theirs) > tol:
                row["flags"].append(f"{name}: equations {ours:.3f}, printed {theirs:.3f}")
        rows.append(row)
        flags += [f"Table {2 + (case_id - 1) // 3} row {case_id}: {f}" for f in row["flags"]]
        pos = module_position(d1, d2, q1 * 1.0, q2 * 1.0)  # Eq. 11 after t = 1 s
        px, py = PRINTED_RK[case_id]
        rk = {"id": case_id, "RxK": pos.x, "RyK": pos.y, "printed_RxK": px, "printed_RyK": py, "flags": []}
        for name, ours, theirs in (("RxK", pos.x, px), ("RyK", pos.y, py)):
            if abs(ours - theirs) > printed_precision(theirs):
                rk["flags"].append(f"{name}: equations {ours:.3f}, printed {theirs:.2f}")
        rk_rows.append(rk)
        rk_flags += [f"Table 5 row {case_id}: {f}" for f in rk["flags"]]
    return {"tables_2_4": rows, "table5_RK": rk_rows, "disagreements": flags + rk_flags}


def render(result: dict) -> str:
    out = ["Tables 2-4: module velocities from Eqs. 7-10 (mm/s), equations vs the paper's printed values", ""]
    out.append(f"{'id':>2} {'d1':>4} {'d2':>4} {'q1':>5} {'q2':>5} | {'b_dot':>9} {'f_dot':>9} {'|V_R|':>8} "
               f"{'gamma':>8} | printed (b_dot, f_dot, V_R)")
    for r in result["tables_2_4"]:
        mark = "  <-- " + "; ".join(r["flags"]) if r["flags"] else ""
        out.append(f"{r['id']:>2} {r['delta1']:>4} {r['delta2']:>4} {r['q1_dot']:>5} {r['q2_dot']:>5} | "
                   f"{r['b_dot']:>9.3f} {r['f_dot']:>9.3f} {r['V_R']:>8.3f} {r['gamma_deg']:>8.3f} | "
                   f"{r['printed']}{mark}")
    out += ["", "Table 5: kinematic end positions RK after 1 s (Eq. 11, mm), equations vs printed", ""]
    out.append(f"{'id':>2} | {'RxK':>9} {'RyK':>8} | {'printed':>16}")
    for r in result["table5_RK"]:
        mark = "  <-- " + "; ".join(r["flags"]) if r["flags"] else ""
        out.append(f"{r['id']:>2} | {r['RxK']:>9.3f} {r['RyK']:>8.3f} | "
                   f"{r['printed_RxK']:>8} {r['printed_RyK']:>7}{mark}")
    count = len(result["disagreements"])
    out += ["", f"{count} disagreement(s) between the equations and the print, beyond its printed precision:"]
    out += [f"  {d}" for d in result["disagreements"]]
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = compute()
    print(json.dumps(result, indent=2) if args.json else render(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
