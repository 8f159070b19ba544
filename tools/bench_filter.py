"""Microseconds per measurement: omnifuse's EKF core (numba and numpy) beside a plain filterpy
ExtendedKalmanFilter of the same model, in one run, on the same measurements, with the results compared.

    PYTHONPATH=src python tools/bench_filter.py [--steps 20000] [--repeat 3] [--json]

A "measurement" is one predict to its stamp plus its update (tracks: 4-D, gyro: 1-D, IMU yaw: 1-D), in the
order a synthetic run of the paper's vehicle delivers them (joint_states 50 Hz, IMU 100 Hz with gyro and
orientation). Also times the whole ``Pipeline.push`` (input checks, ordering, adaptive noise, an estimate
per joint_states message) per message. CPU time (time.process_time), best of ``--repeat`` runs, one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.config import Config  # noqa: E402
from omnifuse.estimator import Pipeline  # noqa: E402
from omnifuse.estimator.ekf import EkfCore  # noqa: E402
from omnifuse.estimator.models import gyro_jacobian, yaw_jacobian  # noqa: E402
from omnifuse.estimator.reference import FilterpyEkfCore  # noqa: E402
from omnifuse.estimator.settings import FilterSettings  # noqa: E402
from omnifuse.estimator.state import IMU_YAW_OFFSET, initial_state, noise_densities  # noqa: E402
from omnifuse.kinematics import constraint_matrix  # noqa: E402
from omnifuse.synthetic import SyntheticSpec, generate, plan_long  # noqa: E402
from omnifuse.vehicle import load_vehicle  # noqa: E402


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


def run_core(core: object, meas: list, A: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="measurements per run (default 20000)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per implementation, best taken (default 3)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = parser.parse_args(argv)
    vehicle = load_vehicle(REPO / "datasets" / "vehicles" / "paper-omnitrack.toml")
    A = constraint_matrix(vehicle)
    settings = FilterSettings()
    x0, P0 = initial_state(settings)
    x0[IMU_YAW_OFFSET] = 0.5
    P0[IMU_YAW_OFFSET, IMU_YAW_OFFSET] = 1e-4
    q = noise_densities(settings)
    meas = measurements(args.steps)
    bounds = (settings.rotation_slip_min, settings.rotation_slip_max)
    makers = {
        "filterpy ExtendedKalmanFilter": lambda: FilterpyEkfCore(x0, P0, q, 0.05, bounds),
        "omnifuse numpy": lambda: EkfCore(x0, P0, q, 0.05, bounds, backend="numpy"),
        "omnifuse numba": lambda: EkfCore(x0, P0, q, 0.05, bounds, backend="numba"),
    }
    print("bench_filter: compiling / warming up ...", file=sys.stderr, flush=True)
    run_core(makers["omnifuse numba"](), meas[:50], A)
    results: dict[str, dict[str, float]] = {}
    finals = {}
    for name, make in makers.items():
        best = math.inf
        for _ in range(args.repeat):
            elapsed, x, P = run_core(make(), meas, A)
            best = min(best, elapsed)
        finals[name] = (x, P)
        results[name] = {"us_per_measurement": best / len(meas) * 1e6}
        print(f"bench_filter: {name}: {results[name]['us_per_measurement']:.2f} us", file=sys.stderr, flush=True)
    ref_x, ref_P = finals["filterpy ExtendedKalmanFilter"]
    base = results["filterpy ExtendedKalmanFilter"]["us_per_measurement"]
    for name, (x, P) in finals.items():
        results[name]["max_abs_diff_x"] = float(np.max(np.abs(x - ref_x)))
        results[name]["max_abs_diff_P"] = float(np.max(np.abs(P - ref_P)))
        results[name]["speedup_vs_filterpy"] = base / results[name]["us_per_measurement"]

    # the whole pipeline: input checks, ordering window, adaptive noise, estimates
    run = generate(SyntheticSpec(vehicle, plan_long(2.0, seed=3), seed=3, rotation_slip_factor=0.4))
    inputs = run.inputs()
    pipeline_us = {}
    for backend in ("numba", "numpy"):
        best = math.inf
        for _ in range(args.repeat):
            pipeline = Pipeline(vehicle, Config(filter=FilterSettings(backend=backend)))
            t0 = time.process_time()
            for role, msg in inputs:
                pipeline.push(role, msg)
            pipeline.finish()
            best = min(best, time.process_time() - t0)
        pipeline_us[backend] = best / len(inputs) * 1e6
    out = {"measurements": len(meas), "filters": results,
           "pipeline_push_us_per_message": pipeline_us, "pipeline_messages": len(inputs)}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'implementation':32s} {'us/measurement':>15s} {'speed-up':>9s} {'max |dx|':>10s} {'max |dP|':>10s}")
    for name, r in results.items():
        print(f"{name:32s} {r['us_per_measurement']:15.2f} {r['speedup_vs_filterpy']:8.2f}x "
              f"{r['max_abs_diff_x']:10.1e} {r['max_abs_diff_P']:10.1e}")
    print(f"({len(meas)} measurements: predict + tracks 4-D / gyro 1-D / IMU yaw 1-D update; best of {args.repeat})")
    for backend, us in pipeline_us.items():
        print(f"Pipeline.push, {backend:5s}: {us:.1f} us/message over {len(inputs)} messages "
              f"({1e6 / us / 300:.0f}x real time at 300 messages/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
