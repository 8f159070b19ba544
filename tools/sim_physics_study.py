"""The two roller models side by side: rotation slip, translation slip and the yaw creep of straight travel.

    PYTHONPATH=src python tools/sim_physics_study.py [--speed 0.15] [--omega 0.3] [--markdown]
    PYTHONPATH=src python tools/sim_physics_study.py --stepping     # bare stepping speed of each model

For each physics variant (the fixed-roller model, the hinged model and its options) it runs short MuJoCo
scenarios from rest and reports, in steady state (after 1.5 s):

- rotation slip: achieved / commanded yaw rate, rotation in place at ``--omega`` with 45/135 and 30/150 rollers;
- translation slip: the body speed along the commanded direction / the commanded speed, in four directions
  (+x, +y, +45 deg, -45 deg; paper vehicle 45/135);
- yaw creep: the body's yaw per metre travelled while the tracks command pure translation [deg/m], the same
  four runs (the kinematics says 0).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.sim.generator import simulate  # noqa: E402
from omnifuse.sim.scenario import load_scenario_text  # noqa: E402

VEHICLES = REPO / "datasets" / "vehicles"
DIRECTIONS_DEG = (0.0, 90.0, 45.0, -45.0)
VARIANTS: list[tuple[str, dict[str, object]]] = [
    ("fixed (default)", {}),
    ("hinged, sphere (default)", {"roller_model": "hinged"}),
    ("hinged, capsule", {"roller_model": "hinged", "roller_shape": "capsule"}),
    ("hinged, drag 0.08 N m", {"roller_model": "hinged", "roller_bearing_drag": 0.08}),
    ("hinged, CoM (0.05, 0.03) m", {"roller_model": "hinged", "com_offset_m": [0.05, 0.03]}),
    ("hinged, load_imbalance 0.4", {"roller_model": "hinged", "load_imbalance": 0.4}),
    ("hinged, CoM + 0.4 + drag 0.08", {"roller_model": "hinged", "com_offset_m": [0.05, 0.03],
                                       "load_imbalance": 0.4, "roller_bearing_drag": 0.08}),
]


def _toml(value: object) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(str(v) for v in value) + "]"
    return str(value)


def steady_run(vehicle: str, twist: tuple[float, float, float], physics: dict[str, object],
               duration_s: float = 6.0) -> tuple[np.ndarray, float, float]:
    """(mean body velocity (x, y) in base_link, mean yaw rate, simulated s per wall s) after 1.5 s."""
    table = "".join(f"{k} = {_toml(v)}\n" for k, v in physics.items())
    text = (f'vehicle = "{VEHICLES / vehicle}"\nduration_s = {duration_s}\n[physics]\n{table}'
            f"[[commands]]\nat_s = 0.2\ntwist = [{twist[0]}, {twist[1]}, {twist[2]}]\n")
    t0 = time.perf_counter()
    record = simulate(load_scenario_text(text, "<study>"))
    wall = time.perf_counter() - t0
    steady = record.times_s > 1.5
    return record.base_vel[steady, :2].mean(axis=0), float(record.base_rate[steady, 2].mean()), duration_s / wall


def study(physics: dict[str, object], speed: float, omega: float) -> dict[str, list[float] | float]:
    rotation, rtf = [], []
    for vehicle in ("paper-omnitrack.toml", "omnitrack-30-150.toml"):
        _, rate, factor = steady_run(vehicle, (0.0, 0.0, omega), physics)
        rotation.append(rate / omega)
        rtf.append(factor)
    slip, creep = [], []
    for heading in DIRECTIONS_DEG:
        u = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
        v, rate, factor = steady_run("paper-omnitrack.toml", (speed * u[0], speed * u[1], 0.0), physics)
        slip.append(float(v @ u) / speed)
        creep.append(math.degrees(rate / float(np.linalg.norm(v))))
        rtf.append(factor)
    return {"rotation": rotation, "slip": slip, "creep": creep, "rtf": float(np.median(rtf))}


def stepping_rate(physics: dict[str, object], twist: tuple[float, float, float]) -> tuple[float, float]:
    """(simulated s per wall s, mean Newton iterations) of 2 s of ``mj_step`` in 5 ms ticks, after 1.5 s."""
    import mujoco

    from omnifuse.kinematics import constraint_matrix
    from omnifuse.sim.model import compile_vehicle
    from omnifuse.sim.params import params_from_dict
    from omnifuse.vehicle import load_vehicle

    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    cv = compile_vehicle(vehicle, params_from_dict(physics, "<study>"))
    data = mujoco.MjData(cv.model)
    mujoco.mj_step(cv.model, data, nstep=500)
    cv.set_track_speeds(data, constraint_matrix(vehicle) @ np.array(twist))
    mujoco.mj_step(cv.model, data, nstep=1000)
    iterations = []
    t0 = time.perf_counter()
    for _ in range(400):
        mujoco.mj_step(cv.model, data, nstep=5)
        cv.after_step(data)
        iterations.append(int(data.solver_niter[0]))
    return 2.0 / (time.perf_counter() - t0), float(np.mean(iterations))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--speed", type=float, default=0.15, help="translation speed [m/s]")
    parser.add_argument("--omega", type=float, default=0.3, help="rotation in place [rad/s]")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table")
    parser.add_argument("--stepping", action="store_true", help="only the bare stepping speed of each model")
    args = parser.parse_args()
    if args.stepping:
        for name, physics in VARIANTS[:3]:
            cells = []
            for what, twist in (("translation", (args.speed, 0.0, 0.0)), ("rotation", (0.0, 0.0, args.omega))):
                rate, iterations = stepping_rate(physics, twist)
                cells.append(f"{what} {rate:5.1f}x real time ({iterations:.1f} solver iterations)")
            print(f"{name:28} " + "  ".join(cells), flush=True)
        return 0
    dirs = " ".join(f"{d:+.0f}" for d in DIRECTIONS_DEG)
    if args.markdown:
        print("| model | rotation 45/135 | rotation 30/150 | translation slip (" + dirs + " deg) "
              "| yaw creep [deg/m] (" + dirs + " deg) | real-time factor |")
        print("| --- | --- | --- | --- | --- | --- |")
    else:
        print(f"rotation at {args.omega} rad/s, translation at {args.speed} m/s (directions {dirs} deg)")
    for name, physics in VARIANTS:
        r = study(physics, args.speed, args.omega)
        slip = " ".join(f"{s:.4f}" for s in r["slip"])
        creep = " ".join(f"{c:+.3f}" for c in r["creep"])
        rot = r["rotation"]
        if args.markdown:
            print(f"| {name} | {rot[0]:.2f} | {rot[1]:.2f} | {slip} | {creep} | {r['rtf']:.1f} |", flush=True)
        else:
            print(f"{name:32} rotation {rot[0]:.2f} {rot[1]:.2f}  slip {slip}  creep {creep}  "
                  f"rtf {r['rtf']:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
