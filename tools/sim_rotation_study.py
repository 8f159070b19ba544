"""How far the continuous-track model yaws when told to rotate in place: the fraction of the commanded yaw rate
reached in steady state, against contact-patch length, roller layout and friction.

    PYTHONPATH=src python tools/sim_rotation_study.py [--omega 0.3]

Why it falls short: a roller at x_r along its track must move at ``s_n = v_x - omega*y_n + tan(delta_n)*(v_y +
omega*x_r)`` to roll without slip, but a track has one speed for all its rollers, so when omega != 0 the
rollers ahead of and behind the centre scrub along their axes; friction then resists the yaw. The scrub grows
with tan(delta) * patch length, so short patches and rollers near 0/180 deg turn better.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.sim.generator import simulate  # noqa: E402
from omnifuse.sim.scenario import load_scenario_text  # noqa: E402

VEHICLES = REPO / "datasets" / "vehicles"


def fraction(vehicle: str, omega: float, **physics: float) -> tuple[float, float]:
    """(yaw-rate fraction, drift speed [m/s]) in steady state of a 4 s rotation in place."""
    table = "".join(f"{k} = {v}\n" for k, v in physics.items())
    text = (f'vehicle = "{VEHICLES / vehicle}"\nduration_s = 4.0\n[physics]\n{table}'
            f"[[commands]]\nat_s = 0.2\ntwist = [0.0, 0.0, {omega}]\n")
    record = simulate(load_scenario_text(text, "<study>"))
    steady = record.times_s > 1.5
    drift = float(np.linalg.norm(record.base_vel[steady, :2].mean(axis=0)))
    return float(record.base_rate[steady, 2].mean() / omega), drift


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--omega", type=float, default=0.3, help="commanded yaw rate [rad/s]")
    args = parser.parse_args()
    layouts = [("paper-omnitrack.toml", "45/135"), ("omnitrack-30-150.toml", "30/150"),
               ("omnitrack-30-135.toml", "30/135"), ("two-module-wide.toml", "wide")]
    print(f"rotation in place at {args.omega} rad/s: steady yaw rate / commanded (6 rollers per patch)")
    print(f"{'patch [m]':>10} {'friction':>9} " + " ".join(f"{name:>8}" for _, name in layouts))
    for patch in (0.1, 0.2, 0.3, 0.4, 0.5):
        for mu in (0.5, 1.0):
            cells = [fraction(v, args.omega, contact_patch_length_m=patch, friction=mu)[0] for v, _ in layouts]
            print(f"{patch:10.2f} {mu:9.1f} " + " ".join(f"{c:8.2f}" for c in cells))
    print("defaults (patch 0.4 m, friction 1.0, solref 0.05 2): 8 rollers per patch instead of 6:")
    cells = [fraction(v, args.omega, rollers_per_patch=8)[0] for v, _ in layouts]
    print(f"{'':>20} " + " ".join(f"{c:8.2f}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
