"""Benchmark: the dataset generator's simulated seconds per wall second beside a bare ``mj_step`` loop of the
same compiled model, in one run (ratio = generator overhead; target <= 1.3x).

    PYTHONPATH=src python tools/bench_sim.py [--duration 30] [--repeat 3]

For each scenario: (a) bare: ``mj_step(model, data, nstep=1000)`` per simulated second, with the tracks'
surface velocities set once a second to the speeds the generator executed (the same motion and contacts,
no Python per step); (b) generator, stepping only: :func:`simulate` (control,
sample recording, heading hold/patches where the scenario has them); (c) generator, full: simulate + sensor
models + messages + MCAP writing (the ``omnifuse simulate`` path, including compiling and settling).
Times are this process's CPU seconds (``time.process_time``), best of ``--repeat`` interleaved runs, so other
jobs on a shared machine disturb the ratios less than wall-clock times would.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

import omnifuse.estimator  # noqa: E402, F401  (config <-> estimator import order)
from omnifuse.sim.generator import simulate  # noqa: E402
from omnifuse.sim.model import compile_vehicle  # noqa: E402
from omnifuse.sim.output import write_log  # noqa: E402
from omnifuse.sim.scenario import load_scenario  # noqa: E402

SCENARIOS = ["square.toml", "circle.toml", "low-friction.toml"]


def bare(scenario, track_speed: np.ndarray, tick_s: float) -> float:
    import mujoco

    cv = compile_vehicle(scenario.vehicle, scenario.physics)
    model, data = cv.model, mujoco.MjData(cv.model)
    mujoco.mj_step(model, data, nstep=round(scenario.physics.settle_s / scenario.physics.timestep_s))
    per_second = round(1.0 / tick_s)
    steps = round(1.0 / scenario.physics.timestep_s)
    t0 = time.process_time()
    for k in range(0, len(track_speed) - 1, per_second):
        speeds = track_speed[k:k + per_second].mean(axis=0)
        model.geom_surfacevel[cv.roller_geoms, :3] = speeds[cv.roller_track, None] * cv.link_velocity_in_geom
        mujoco.mj_step(model, data, nstep=steps)
    return time.process_time() - t0


def generator_stepping(scenario) -> float:
    t0 = time.process_time()
    simulate(scenario)
    return time.process_time() - t0


def generator_full(scenario, path: Path) -> float:
    t0 = time.process_time()
    write_log(scenario, path)
    return time.process_time() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(f"{'scenario':<14} {'bare x rt':>10} {'sim x rt':>9} {'full x rt':>10} {'sim/bare':>9} {'full/bare':>10}")
    for name in SCENARIOS:
        sc = load_scenario(REPO / "datasets" / "scenarios" / name, overrides={"duration_s": args.duration})
        record = simulate(sc)
        times: dict[str, list[float]] = {"bare": [], "sim": [], "full": []}
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.repeat):
                times["bare"].append(bare(sc, record.track_speed, record.tick_s))
                times["sim"].append(generator_stepping(sc))
                times["full"].append(generator_full(sc, Path(tmp) / f"{i}.mcap"))
        t_bare, t_sim, t_full = (min(times[k]) for k in ("bare", "sim", "full"))
        d = args.duration
        print(f"{sc.name:<14} {d / t_bare:10.1f} {d / t_sim:9.1f} {d / t_full:10.1f} {t_sim / t_bare:9.2f} "
              f"{t_full / t_bare:10.2f}")
    print("(x rt = simulated seconds per CPU second; sim = generator stepping incl. compile and settling; "
          "full = sim + sensor models + messages + MCAP)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
