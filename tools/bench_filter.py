"""Microseconds per measurement: omnifuse's EKF core (numba and numpy) beside a plain filterpy
ExtendedKalmanFilter of the same model, in one run, on the same measurements, with the results compared; and,
with ``--baseline-src``, the same figures of another checkout's sources side by side (e.g. the code before a
change), measured alternately in the same run so that both see the same machine load.

    PYTHONPATH=src python tools/bench_filter.py [--steps 20000] [--repeat 3] [--json]
    git worktree add /tmp/old-main COMMIT
    PYTHONPATH=src python tools/bench_filter.py --baseline-src /tmp/old-main/src

A "measurement" is one predict to its stamp plus its update (tracks: 4-D, gyro: 1-D, IMU yaw: 1-D), in the
order a synthetic run of the paper's vehicle delivers them (joint_states 50 Hz, IMU 100 Hz with gyro and
orientation). Also times the whole ``Pipeline.push`` (input checks, ordering, adaptive noise, an estimate
per joint_states message) per message: on a synthetic run, and on the MuJoCo sample ``--sample`` (default
datasets/samples/circle.mcap: IMU 200 Hz, joint_states 100 Hz), read into memory first, only its IMU and
joint_states messages pushed (the 300 messages/s of issue 4's budget). CPU time (time.process_time), best of
``--repeat`` runs in each of ``--rounds`` child processes per source tree, one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def measurements(steps: int, seed: int = 0) -> list[tuple[float, str, np.ndarray, np.ndarray]]:
    """(dt, kind, z, R) for a turning, slipping vehicle: tracks / gyro / yaw, as the pipeline would feed them."""
    rng = np.random.default_rng(seed)
    out = []
    t_track = t_imu = 0.0
    t = 0.0
    while len(out) < steps:
        if t_track <= t_imu:
            dt, t_track = t_track - t, t_track + 0.02
            t += dt
            w = 0.5 * math.sin(0.3 * t)
            z = np.array([0.2 + 0.1 * math.sin(0.2 * t)] * 4) + np.array([-0.225, -0.075, 0.075, 0.225]) * w / 0.4
            out.append((dt, "tracks", z + rng.normal(0, 0.01, 4), np.eye(4) * 1e-4))
        else:
            dt, t_imu = t_imu - t, t_imu + 0.01
            t += dt
            w = 0.5 * math.sin(0.3 * t)
            out.append((dt, "gyro", np.array([w + 0.01 + rng.normal(0, 0.005)]), np.eye(1) * 2.5e-5))
            if len(out) < steps:
                out.append((0.0, "yaw", np.array([(-1.666 * math.cos(0.3 * t) + 1.666 + 0.5) % (2 * math.pi)
                                                  - math.pi + rng.normal(0, 0.01)]), np.eye(1) * 1e-4))
    return out


def run_core(core: Any, meas: list, A: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """CPU seconds of predict + update over ``meas`` on ``core``; its final x and P."""
    from omnifuse.estimator.models import gyro_jacobian, yaw_jacobian

    Hg, Hy = gyro_jacobian(), yaw_jacobian()
    t0 = time.process_time()
    for dt, kind, z, R in meas:
        if dt > 0:
            core.predict(dt)
        if kind == "tracks":
            core.update_tracks(z, A, R, 0.0)
        elif kind == "gyro":
            core.update_linear(z, Hg, R, 0.0)
        else:
            core.update_linear(z, Hy, R, 0.0, True)
    return time.process_time() - t0, core.x.copy(), core.P.copy()


def time_pipeline(vehicle: Any, inputs: list, backend: str, repeat: int) -> tuple[float, list[float]]:
    """CPU microseconds per message of ``Pipeline.push`` (and ``finish``) over ``inputs``, best of ``repeat``;
    and the final state."""
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.settings import FilterSettings

    best = math.inf
    for _ in range(repeat):
        pipeline = Pipeline(vehicle, Config(filter=FilterSettings(backend=backend)))
        t0 = time.process_time()
        for role, msg in inputs:
            pipeline.push(role, msg)
        pipeline.finish()
        best = min(best, time.process_time() - t0)
    return best / len(inputs) * 1e6, pipeline.state.tolist()


def measure(steps: int, repeat: int, sample_path: Path) -> dict[str, Any]:
    """Every figure of the sources on sys.path (run in a child process per source tree)."""
    from omnifuse.estimator.ekf import EkfCore
    from omnifuse.estimator.reference import FilterpyEkfCore
    from omnifuse.estimator.settings import FilterSettings
    from omnifuse.estimator.state import IMU_YAW_OFFSET, initial_state, noise_densities
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.kinematics import constraint_matrix
    from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES
    from omnifuse.synthetic import SyntheticSpec, generate, plan_long
    from omnifuse.vehicle import load_vehicle

    vehicle = load_vehicle(REPO / "datasets" / "vehicles" / "paper-omnitrack.toml")
    A = constraint_matrix(vehicle)
    settings = FilterSettings()
    x0, P0 = initial_state(settings)
    x0[IMU_YAW_OFFSET] = 0.5
    P0[IMU_YAW_OFFSET, IMU_YAW_OFFSET] = 1e-4
    q = noise_densities(settings)
    meas = measurements(steps)
    bounds = (settings.rotation_slip_min, settings.rotation_slip_max)
    makers = {
        "filterpy ExtendedKalmanFilter": lambda: FilterpyEkfCore(x0, P0, q, 0.05, bounds),
        "omnifuse numpy": lambda: EkfCore(x0, P0, q, 0.05, bounds, backend="numpy"),
        "omnifuse numba": lambda: EkfCore(x0, P0, q, 0.05, bounds, backend="numba"),
    }
    run_core(makers["omnifuse numba"](), meas[:50], A)  # compile / load the kernels outside the timing
    results: dict[str, dict[str, float]] = {}
    finals = {}
    for name, make in makers.items():
        best = math.inf
        for _ in range(repeat):
            elapsed, x, P = run_core(make(), meas, A)
            best = min(best, elapsed)
        finals[name] = (x, P)
        results[name] = {"us_per_measurement": best / len(meas) * 1e6}
    ref_x, ref_P = finals["filterpy ExtendedKalmanFilter"]
    for name, (x, P) in finals.items():
        results[name]["max_abs_diff_x"] = float(np.max(np.abs(x - ref_x)))
        results[name]["max_abs_diff_P"] = float(np.max(np.abs(P - ref_P)))
    # the whole pipeline: input checks, ordering window, adaptive noise, estimates
    inputs = generate(SyntheticSpec(vehicle, plan_long(2.0, seed=3), seed=3, rotation_slip_factor=0.4)).inputs()
    with read_log(sample_path) as log:
        sample_vehicle = log.vehicle()
        sample = [(role, msg) for role, msg in log.messages() if role in (ROLE_IMU, ROLE_JOINT_STATES)]
    pipeline_us, sample_us, final = {}, {}, {}
    for backend in ("numba", "numpy"):
        pipeline_us[backend], final[f"synthetic/{backend}"] = time_pipeline(vehicle, inputs, backend, repeat)
        sample_us[backend], final[f"sample/{backend}"] = time_pipeline(sample_vehicle, sample, backend, repeat)
    return {"measurements": len(meas), "filters": results, "pipeline_push_us_per_message": pipeline_us,
            "pipeline_messages": len(inputs), "sample": str(sample_path), "sample_push_us_per_message": sample_us,
            "sample_messages": len(sample), "final_states": final}


def run_child(src: Path, args: argparse.Namespace) -> dict[str, Any]:
    """:func:`measure` in a fresh process that imports omnifuse from ``src``."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, __file__, "--child", str(src), "--steps", str(args.steps), "--repeat", str(args.repeat),
           "--sample", str(args.sample)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"bench_filter: {src}: {proc.stderr.strip().splitlines()[-1] if proc.stderr else '?'}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _best(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The minimum of every timing over the rounds (the other fields from the first round)."""
    out = json.loads(json.dumps(runs[0]))
    for r in runs[1:]:
        for name, fig in r["filters"].items():
            out["filters"][name]["us_per_measurement"] = min(out["filters"][name]["us_per_measurement"],
                                                             fig["us_per_measurement"])
        for key in ("pipeline_push_us_per_message", "sample_push_us_per_message"):
            for backend, us in r[key].items():
                out[key][backend] = min(out[key][backend], us)
    base = out["filters"]["filterpy ExtendedKalmanFilter"]["us_per_measurement"]
    for fig in out["filters"].values():
        fig["speedup_vs_filterpy"] = base / fig["us_per_measurement"]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="measurements per run (default 20000)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per implementation, best taken (default 3)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="child processes per source tree, alternating with the baseline's (default 2)")
    parser.add_argument("--sample", type=Path, default=REPO / "datasets" / "samples" / "circle.mcap",
                        help="MuJoCo log whose IMU and joint_states are pushed (default: circle.mcap)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR",
                        help="another checkout's src directory, measured side by side (e.g. the code before a change)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        sys.path.insert(0, str(args.child))
        print(json.dumps(measure(args.steps, args.repeat, args.sample)))
        return 0
    trees = {"now": REPO / "src"}
    if args.baseline_src:
        if not (args.baseline_src / "omnifuse" / "estimator").is_dir():
            print(f"bench_filter: {args.baseline_src}: not an omnifuse src directory", file=sys.stderr)
            return 2
        trees["baseline"] = args.baseline_src
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in trees}
    for round_ in range(args.rounds):
        for name, src in trees.items():
            print(f"bench_filter: round {round_ + 1}/{args.rounds}: {name} ({src}) ...", file=sys.stderr, flush=True)
            runs[name].append(run_child(src, args))
    out = {name: _best(r) for name, r in runs.items()}
    if args.json:
        print(json.dumps(out))
        return 0
    report(out)
    return 0


def report(out: dict[str, dict[str, Any]]) -> None:
    """The tables: cores of the current sources, then per-message figures of every source tree."""
    now = out["now"]
    results = now["filters"]
    print(f"{'implementation':32s} {'us/measurement':>15s} {'speed-up':>9s} {'max |dx|':>10s} {'max |dP|':>10s}")
    for name, r in results.items():
        print(f"{name:32s} {r['us_per_measurement']:15.2f} {r['speedup_vs_filterpy']:8.2f}x "
              f"{r['max_abs_diff_x']:10.1e} {r['max_abs_diff_P']:10.1e}")
    print(f"({now['measurements']} measurements: predict + tracks 4-D / gyro 1-D / IMU yaw 1-D update)")
    trees = list(out)
    print()
    print(f"{'per message / measurement (us)':44s}" + "".join(f" {t:>9s}" for t in trees)
          + ("  now/baseline" if "baseline" in out else ""))
    rows = [(f"core: {name}", lambda o, n=name: o["filters"][n]["us_per_measurement"]) for name in results]
    sample = Path(now["sample"]).name
    for backend in ("numba", "numpy"):
        rows.append((f"Pipeline.push {backend}, synthetic ({now['pipeline_messages']} msgs)",
                     lambda o, b=backend: o["pipeline_push_us_per_message"][b]))
        rows.append((f"Pipeline.push {backend}, {sample} ({now['sample_messages']} msgs)",
                     lambda o, b=backend: o["sample_push_us_per_message"][b]))
    for label, get in rows:
        line = f"{label:44s}" + "".join(f" {get(out[t]):9.2f}" for t in trees)
        if "baseline" in out:
            line += f"  {get(out['now']) / get(out['baseline']):12.3f}"
        print(line)
    us = now["sample_push_us_per_message"]["numba"]
    print(f"(Pipeline.push numba on {sample}: {1e6 / us / 300:.0f}x real time at 300 messages/s)")
    if "baseline" in out:
        diff = max(float(np.max(np.abs(np.subtract(v, out["baseline"]["final_states"][k]))))
                   for k, v in now["final_states"].items())
        print(f"final pipeline states, now against baseline: max |difference| {diff:.1e}")


if __name__ == "__main__":
    sys.exit(main())
