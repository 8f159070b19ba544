"""Accuracy of the EKF beside three dead-reckoning baselines, computed in the same run, per dataset.

    PYTHONPATH=src python tools/accuracy.py                    # synthetic datasets + datasets/samples/*.mcap
    PYTHONPATH=src python tools/accuracy.py run.mcap ...       # MCAP logs with /ground_truth/odom (omnifuse.io)
    PYTHONPATH=src python tools/accuracy.py --json             # one JSON object on stdout
    PYTHONPATH=src python tools/accuracy.py --plot paths.png   # and a picture of every dataset's paths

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

import numpy as np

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
SAMPLES = REPO / "datasets" / "samples"  # the shipped MuJoCo sample logs (omnifuse simulate), when present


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


def trajectories(vehicle: Vehicle, messages: list[tuple[str, Message]], config: Config
                 ) -> tuple[Trajectory, dict[str, Trajectory], dict]:
    """Truth, the EKF's and every baseline's trajectory on one dataset, and the EKF's summary and speed."""
    truth = trajectory_of_odometry([m for r, m in messages if r == ROLE_GROUND_TRUTH])
    inputs = [(r, m) for r, m in messages if r != ROLE_GROUND_TRUTH]
    pipeline = Pipeline(vehicle, config)
    t0 = time.perf_counter()
    estimates = []
    for role, msg in inputs:
        estimates.extend(pipeline.push(role, msg))
    estimates.extend(pipeline.finish())
    info = {"us_per_message": (time.perf_counter() - t0) / max(1, len(inputs)) * 1e6, **pipeline.summary()}
    methods = {"ekf": trajectory_of_estimates(estimates)}
    for name in BASELINES:
        methods[name] = dead_reckoning(vehicle, inputs, name)
    return truth, methods, info


def evaluate(vehicle: Vehicle, messages: list[tuple[str, Message]], config: Config,
             keep: dict[str, tuple[Trajectory, dict[str, Trajectory]]] | None = None, name: str = ""
             ) -> dict[str, dict]:
    """Metrics of the EKF and of every baseline on one dataset (messages include the ground truth)."""
    truth, methods, info = trajectories(vehicle, messages, config)
    if keep is not None:
        keep[name] = (truth, methods)
    results = {m: trajectory_metrics(traj, truth) for m, traj in methods.items()}
    results["ekf"]["us_per_message"] = info["us_per_message"]
    results["ekf"]["gated_imu_yaw"] = info["gated"]["imu_yaw"]
    results["ekf"]["rotation_slip_factor"] = info["state"]["rotation_slip"]
    return results


def plot(kept: dict[str, tuple[Trajectory, dict[str, Trajectory]]], path: str) -> None:
    """One panel per dataset: the true path, the EKF's and the baselines' (matplotlib, the viz extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(kept)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    styles = {"ekf": ("tab:red", "-", 1.8), "encoders": ("tab:gray", ":", 1.0),
              "encoders+imu_yaw": ("tab:blue", "--", 1.0), "encoders+gyro": ("tab:green", "-.", 1.0)}
    for ax, (name, (truth, methods)) in zip(axes.ravel(), kept.items(), strict=False):
        ax.plot(truth.x, truth.y, color="black", lw=2.5, alpha=0.35, label="truth")
        for method, traj in methods.items():
            color, style, width = styles[method]
            ax.plot(traj.x, traj.y, color=color, ls=style, lw=width, label=method)
        span = max(np.ptp(truth.x), np.ptp(truth.y), 0.5) * 0.8
        cx, cy = (truth.x.max() + truth.x.min()) / 2, (truth.y.max() + truth.y.min()) / 2
        ax.set_xlim(cx - span, cx + span)
        ax.set_ylim(cy - span, cy + span)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x [m] (odom)", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _load_mcap(path: str, config: Config, vehicle_path: str | None) -> tuple[Vehicle, list[tuple[str, Message]]]:
    """A log's messages by role (omnifuse.io's reader, recovering damaged files) and its vehicle."""
    from omnifuse.io.mcap_reader import read_log

    log = read_log(path, config.topics)
    vehicle = log.vehicle(vehicle_path)
    messages = list(log.messages())
    loss = log.loss.warning(log.path)
    if loss:
        print(f"accuracy: warning: {loss}", file=sys.stderr)
    if not any(r == ROLE_GROUND_TRUTH for r, _ in messages):
        raise OmnifuseError(f"{path}: no ground truth on {config.topics.ground_truth}: nothing to compare with")
    return vehicle, messages


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="*", help="MCAP logs with ground truth (default: datasets/samples/*.mcap "
                        "and the synthetic datasets)")
    parser.add_argument("--datasets", nargs="+", choices=sorted(SYNTHETIC), help="synthetic datasets to run")
    parser.add_argument("--vehicle", help="vehicle description for logs without a vehicle.toml attachment")
    parser.add_argument("--config", help="estimator config (TOML); default: built-in defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--plot", metavar="OUT.png", help="also draw every dataset's paths (needs matplotlib)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
        jobs: list[tuple[str, Callable[[], tuple[Vehicle, list]]]] = []
        logs = list(args.logs) or ([] if args.datasets else sorted(str(p) for p in SAMPLES.glob("*.mcap")))
        for path in logs:
            jobs.append((Path(path).name, lambda p=path: _load_mcap(p, config, args.vehicle)))
        if not args.logs or args.datasets:
            for name in args.datasets or list(SYNTHETIC):
                stem, build = SYNTHETIC[name]

                def synth(stem: str = stem, build: Callable = build) -> tuple[Vehicle, list]:
                    vehicle = _vehicle(stem)
                    return vehicle, generate(build(vehicle)).messages

                jobs.append((name, synth))
        table: dict[str, dict] = {}
        kept: dict[str, tuple[Trajectory, dict[str, Trajectory]]] = {}
        for name, load in jobs:
            print(f"accuracy: {name} ...", file=sys.stderr, flush=True)
            vehicle, messages = load()
            table[name] = evaluate(vehicle, messages, config, kept, name)
    except OmnifuseError as exc:
        print(f"accuracy: error: {exc}", file=sys.stderr)
        return 2
    if args.plot:
        plot(kept, args.plot)
        print(f"accuracy: wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps({"datasets": table}, default=float))
        return 0
    methods = ["ekf", *BASELINES]
    print(f"{'dataset':22s} {'method':18s} {'final err %':>11s} {'ATE m':>8s} {'yaw RMSE deg':>12s}")
    verdicts = []
    for name, res in table.items():
        for m in methods:
            r = res[m]
            print(f"{name:22s} {m:18s} {_fmt(r['final_error_percent'], '11.3f')} {_fmt(r['ate_rmse_m'], '8.4f')} "
                  f"{_fmt(r['yaw_rmse_deg'], '12.3f')}")
        ekf = res["ekf"]
        losses = [f"{k} vs {b}" for b in BASELINES for k in ("final_error_percent", "ate_rmse_m", "yaw_rmse_deg")
                  if ekf[k] is not None and res[b][k] is not None and not ekf[k] < res[b][k]]
        verdict = "EKF beats every baseline" if not losses else "EKF does NOT beat: " + ", ".join(losses)
        verdicts.append(not losses)
        print(f"{'':22s} (path {ekf['path_length_m']:.1f} m, {ekf['gated_imu_yaw']} IMU yaw gated, "
              f"k = {ekf['rotation_slip_factor']:.2f}; {verdict})")
    print(f"EKF best on {sum(verdicts)} of {len(verdicts)} datasets in final error, ATE and yaw RMSE")
    return 0


if __name__ == "__main__":
    sys.exit(main())
