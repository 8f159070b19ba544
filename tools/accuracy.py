"""Accuracy of the EKF beside three dead-reckoning baselines, computed in the same run, per dataset.

    PYTHONPATH=src python tools/accuracy.py                    # the seeded synthetic datasets
    PYTHONPATH=src python tools/accuracy.py run.mcap ...       # MCAP logs with /ground_truth/odom (omnifuse.io)
    PYTHONPATH=src python tools/accuracy.py --json             # one JSON object on stdout

Per dataset and method: final error [% of path length], ATE RMSE [m], yaw RMSE [deg]
(``omnifuse.metrics.trajectory_metrics``, no alignment: every trajectory starts at the odom origin).
Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.config import Config, load_config  # noqa: E402
from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.estimator import Pipeline  # noqa: E402
from omnifuse.estimator.baselines import BASELINES, dead_reckoning  # noqa: E402
from omnifuse.geometry import yaw_from_quat  # noqa: E402
from omnifuse.messages import ROLE_GROUND_TRUTH, Message  # noqa: E402
from omnifuse.metrics import Trajectory, trajectory_metrics  # noqa: E402
from omnifuse.synthetic import (  # noqa: E402
    Disturbance,
    Outage,
    SyntheticSpec,
    generate,
    plan_long,
    plan_translation,
    plan_turning,
)
from omnifuse.vehicle import Vehicle, load_vehicle  # noqa: E402

VEHICLES = REPO / "datasets" / "vehicles"


def _vehicle(name: str) -> Vehicle:
    return load_vehicle(VEHICLES / f"{name}.toml")


# name -> (vehicle file stem, spec builder): seeded, so every run prints the same table
SYNTHETIC: dict[str, tuple[str, Callable[[Vehicle], SyntheticSpec]]] = {
    "translation-45-135": ("paper-omnitrack", lambda v: SyntheticSpec(
        v, plan_translation(), seed=1, rotation_slip_factor=0.40)),
    "turning-45-135": ("paper-omnitrack", lambda v: SyntheticSpec(
        v, plan_turning(), seed=2, rotation_slip_factor=0.40, translation_slip_per_radps=0.05)),
    "magnetic-45-135": ("paper-omnitrack", lambda v: SyntheticSpec(
        v, plan_turning(), seed=3, rotation_slip_factor=0.40, translation_slip_per_radps=0.05,
        disturbances=(Disturbance(12.0, 6.0, 15.0), Disturbance(30.0, 4.0, -25.0)))),
    "turning-30-150": ("omnitrack-30-150", lambda v: SyntheticSpec(
        v, plan_turning(), seed=4, rotation_slip_factor=0.77, translation_slip_per_radps=0.03)),
    "long-outages-30-135": ("omnitrack-30-135", lambda v: SyntheticSpec(
        v, plan_long(3.0, seed=5), seed=5, rotation_slip_factor=0.6, translation_slip_per_radps=0.03,
        tilt_amplitude_deg=3.0, disturbances=(Disturbance(60.0, 8.0, 12.0),),
        outages=(Outage("imu", 40.0, 10.0), Outage("joint_states", 100.0, 2.0)))),
    "mounted-imu-wide": ("two-module-wide", lambda v: SyntheticSpec(
        v, plan_turning(), seed=6, rotation_slip_factor=0.45, translation_slip_per_radps=0.05,
        disturbances=(Disturbance(20.0, 5.0, 20.0),))),
    "twist-robot": ("twist-robot", lambda v: SyntheticSpec(
        v, plan_turning(), seed=7, wheel_odom_sigma_radps=0.05, disturbances=(Disturbance(15.0, 5.0, 15.0),))),
}


def trajectory_of_estimates(estimates: list) -> Trajectory:
    return Trajectory.from_lists([e.stamp_ns for e in estimates], [e.x for e in estimates],
                                 [e.y for e in estimates], [e.yaw for e in estimates])


def trajectory_of_odometry(msgs: list) -> Trajectory:
    return Trajectory.from_lists([m.stamp_ns for m in msgs], [m.position[0] for m in msgs],
                                 [m.position[1] for m in msgs], [yaw_from_quat(m.orientation) for m in msgs])


def evaluate(vehicle: Vehicle, messages: list[tuple[str, Message]], config: Config) -> dict[str, dict]:
    """Metrics of the EKF and of every baseline on one dataset (messages include the ground truth)."""
    truth = trajectory_of_odometry([m for r, m in messages if r == ROLE_GROUND_TRUTH])
    inputs = [(r, m) for r, m in messages if r != ROLE_GROUND_TRUTH]
    pipeline = Pipeline(vehicle, config)
    t0 = time.perf_counter()
    estimates = []
    for role, msg in inputs:
        estimates.extend(pipeline.push(role, msg))
    estimates.extend(pipeline.finish())
    us_per_msg = (time.perf_counter() - t0) / max(1, len(inputs)) * 1e6
    results = {"ekf": trajectory_metrics(trajectory_of_estimates(estimates), truth)}
    results["ekf"]["us_per_message"] = us_per_msg
    summary = pipeline.summary()
    results["ekf"]["gated_imu_yaw"] = summary["gated"]["imu_yaw"]
    results["ekf"]["rotation_slip_factor"] = summary["state"]["rotation_slip"]
    for name in BASELINES:
        results[name] = trajectory_metrics(dead_reckoning(vehicle, inputs, name), truth)
    return results


def _load_mcap(path: str, config: Config, vehicle_path: str | None) -> tuple[Vehicle, list[tuple[str, Message]]]:
    try:
        from omnifuse.io.mcap_reader import read_log
    except ImportError:
        raise OmnifuseError("reading MCAP needs omnifuse.io (the logs engineer's reader)") from None
    log = read_log(path, config.topics)
    vehicle = load_vehicle(vehicle_path) if vehicle_path else getattr(log, "vehicle", None)
    if vehicle is None:
        raise OmnifuseError(f"{path}: no vehicle.toml attachment; pass --vehicle")
    return vehicle, list(log)


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="*", help="MCAP logs with ground truth (default: the synthetic datasets)")
    parser.add_argument("--datasets", nargs="+", choices=sorted(SYNTHETIC), help="synthetic datasets to run")
    parser.add_argument("--vehicle", help="vehicle description for logs without a vehicle.toml attachment")
    parser.add_argument("--config", help="estimator config (TOML); default: built-in defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
        jobs: list[tuple[str, Callable[[], tuple[Vehicle, list]]]] = []
        for path in args.logs:
            jobs.append((Path(path).name, lambda p=path: _load_mcap(p, config, args.vehicle)))
        if not args.logs or args.datasets:
            for name in args.datasets or list(SYNTHETIC):
                stem, build = SYNTHETIC[name]

                def synth(stem: str = stem, build: Callable = build) -> tuple[Vehicle, list]:
                    vehicle = _vehicle(stem)
                    return vehicle, generate(build(vehicle)).messages

                jobs.append((name, synth))
        table: dict[str, dict] = {}
        for name, load in jobs:
            print(f"accuracy: {name} ...", file=sys.stderr, flush=True)
            vehicle, messages = load()
            table[name] = evaluate(vehicle, messages, config)
    except OmnifuseError as exc:
        print(f"accuracy: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"datasets": table}, default=float))
        return 0
    methods = ["ekf", *BASELINES]
    print(f"{'dataset':22s} {'method':18s} {'final err %':>11s} {'ATE m':>8s} {'yaw RMSE deg':>12s}")
    for name, res in table.items():
        for m in methods:
            r = res[m]
            print(f"{name:22s} {m:18s} {_fmt(r['final_error_percent'], '11.2f')} {_fmt(r['ate_rmse_m'], '8.3f')} "
                  f"{_fmt(r['yaw_rmse_deg'], '12.2f')}")
        wins = all(res["ekf"][k] < res[b][k] for b in BASELINES for k in ("ate_rmse_m", "yaw_rmse_deg"))
        verdict = "beats" if wins else "does NOT beat"
        ekf = res["ekf"]
        print(f"{'':22s} (path {ekf['path_length_m']:.1f} m, EKF {verdict} every baseline in ATE and yaw, "
              f"{ekf['gated_imu_yaw']} IMU yaw gated, k = {ekf['rotation_slip_factor']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
