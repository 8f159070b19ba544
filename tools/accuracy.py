"""Accuracy of the EKF beside every dead-reckoning baseline, on every dataset, with one set of defaults.

    PYTHONPATH=src python tools/accuracy.py                    # everything (generates missing scenario logs)
    PYTHONPATH=src python tools/accuracy.py --only samples real    # the shipped samples and the Jackal log
    PYTHONPATH=src python tools/accuracy.py run.mcap ...       # MCAP logs with /ground_truth/odom
    PYTHONPATH=src python tools/accuracy.py --json             # one JSON object on stdout
    PYTHONPATH=src python tools/accuracy.py --plot paths.png   # and a picture of every dataset's paths

Datasets, in groups (``--only`` picks groups):

- ``synthetic``: the seeded kinematic datasets of :data:`SYNTHETIC` (``omnifuse.synthetic``);
- ``samples``: the shipped MuJoCo samples, ``datasets/samples/*.mcap``;
- ``tuning`` and ``heldout``: the accuracy scenarios of ``datasets/scenarios/accuracy/manifest.toml`` (when the
  file exists), each scenario at its ``tuning_seeds`` and its ``heldout_seeds``. Missing logs are generated into
  ``.cache/accuracy/`` (``omnifuse simulate SCENARIO --seed N -o LOG``, progress on stderr; ``--cache DIR``);
- ``real``: the Jackal log ``datasets/real/jackal-rl-test2.mcap``, whose reference is robot_localization's end
  point (3.58 m from the start, +-0.14 m; datasets/real/README.md).

Every dataset runs with the same estimator config (``--config``, default the built-in defaults: no per-dataset
settings). Per dataset and method: ATE RMSE [m], final error [% of path], yaw RMSE [deg] and the end point's
distance from the start [m] (``omnifuse.metrics``, no alignment: every trajectory starts at the odom origin).
The targets (issue 10) checked per dataset:

- ``ate`` and ``yaw``: the EKF's ATE and yaw RMSE no worse than the best baseline's;
- ``ate_half``: where the vehicle turns (the truth turns through 90 deg or more in all) or a sensor is disturbed
  (magnetic disturbances, outages, low-friction patches in the scenario), ATE at most half the best baseline's;
- ``end_point``: for a log whose reference is an end point only, the EKF's end within 0.3 m of it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.config import Config, load_config  # noqa: E402
from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.estimator import Pipeline  # noqa: E402
from omnifuse.estimator.baselines import BASELINES, dead_reckoning  # noqa: E402
from omnifuse.messages import ROLE_GROUND_TRUTH, Message  # noqa: E402
from omnifuse.metrics import Trajectory  # noqa: E402
from omnifuse.synthetic import (  # noqa: E402
    Disturbance,
    Outage,
    SyntheticSpec,
    generate,
    plan_long,
    plan_translation,
    plan_turning,
)
from omnifuse.truth import TruthRecorder, evaluate_against  # noqa: E402
from omnifuse.vehicle import Vehicle, load_vehicle  # noqa: E402

VEHICLES = REPO / "datasets" / "vehicles"
SAMPLES = REPO / "datasets" / "samples"
MANIFEST = REPO / "datasets" / "scenarios" / "accuracy" / "manifest.toml"
CACHE = REPO / ".cache" / "accuracy"
GROUPS = ("synthetic", "samples", "tuning", "heldout", "real")

TURN_DEG = 90.0
"""A dataset 'turns' when its truth's yaw changes by this much in all."""
HALF = 0.5
END_POINT_TOLERANCE_M = 0.3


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


@dataclass(frozen=True)
class RealLog:
    """A log recorded elsewhere: how to read it (vehicle, topic remaps) and the reference it comes with."""

    path: Path
    vehicle: Path
    topics: tuple[str, ...]                 # ROLE=TOPIC remaps, as `omnifuse replay --topic`
    end_distance_m: float                   # the reference's end point, distance from the start
    end_sigma_m: float
    source: str


REAL: dict[str, RealLog] = {
    "jackal-rl-test2": RealLog(REPO / "datasets" / "real" / "jackal-rl-test2.mcap", VEHICLES / "jackal.toml",
                               ("imu=/imu/data",), 3.58, 0.14,
                               "robot_localization test_ekf_localization_node_bag2 (datasets/real/README.md)"),
}


@dataclass
class Dataset:
    """One row group of the table: how to load it and what its targets are."""

    name: str
    group: str
    load: Callable[[], tuple[Vehicle, list[tuple[str, Message]]]]
    disturbed: bool | None = None           # None: read from the log's scenario metadata once loaded
    end_distance_m: float | None = None     # an end-point reference instead of a ground truth
    notes: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- computation
def trajectory_of_estimates(estimates: list) -> Trajectory:
    return Trajectory.from_lists([e.stamp_ns for e in estimates], [e.x for e in estimates],
                                 [e.y for e in estimates], [e.yaw for e in estimates])


def trajectories(vehicle: Vehicle, messages: list[tuple[str, Message]], config: Config
                 ) -> tuple[TruthRecorder, dict[str, Trajectory], dict]:
    """The reference, the EKF's and every baseline's trajectory on one dataset, and the EKF's summary."""
    truth = TruthRecorder()
    for role, msg in messages:
        if role == ROLE_GROUND_TRUTH:
            truth.add(msg)  # type: ignore[arg-type]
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


def turned_deg(truth: Trajectory) -> float | None:
    """How far the truth's yaw turned in all [deg] (None without orientation)."""
    if len(truth) < 2 or not truth.has_yaw:
        return None
    yaw = truth.yaw[np.isfinite(truth.yaw)]
    return float(np.degrees(np.sum(np.abs(np.diff(np.unwrap(yaw))))))


def evaluate(vehicle: Vehicle, messages: list[tuple[str, Message]], config: Config,
             keep: dict[str, tuple[Trajectory | None, dict[str, Trajectory]]] | None = None, name: str = ""
             ) -> dict[str, dict]:
    """Metrics of the EKF and of every baseline on one dataset (messages include the reference, if any)."""
    recorder, methods, info = trajectories(vehicle, messages, config)
    reference = recorder.reference() if len(recorder) >= 2 else None
    if keep is not None:
        keep[name] = (reference.trajectory if reference is not None else None, methods)
    results: dict[str, dict] = {}
    for method, traj in methods.items():
        row: dict[str, Any] = evaluate_against(traj, reference) if reference is not None else {}
        row["end_distance_m"] = float(math.hypot(traj.x[-1], traj.y[-1])) if len(traj) else None
        results[method] = row
    ekf = results["ekf"]
    ekf["us_per_message"] = info["us_per_message"]
    ekf["gated_imu_yaw"] = info.get("gated", {}).get("imu_yaw")
    ekf["rotation_slip_factor"] = info.get("state", {}).get("rotation_slip")
    if reference is not None:
        ekf["turned_deg"] = turned_deg(reference.trajectory)
    return results


def best(results: dict[str, dict], key: str) -> tuple[float | None, str | None]:
    """The best (lowest) baseline value of ``key`` and the baseline that has it."""
    values = [(r[key], m) for m, r in results.items() if m != "ekf" and r.get(key) is not None]
    return min(values) if values else (None, None)


def targets(results: dict[str, dict], disturbed: bool, end_distance_m: float | None) -> dict[str, Any]:
    """The issue's targets for one dataset: each check's value, its limit and whether it passes."""
    ekf = results["ekf"]
    checks: dict[str, Any] = {}
    for key, label in (("ate_rmse_m", "ate"), ("yaw_rmse_deg", "yaw")):
        value, by = best(results, key)
        if value is not None and ekf.get(key) is not None:
            checks[label] = {"ekf": ekf[key], "best_baseline": value, "baseline": by,
                             "ratio": ekf[key] / value if value > 0 else math.inf, "pass": ekf[key] <= value}
    turned = ekf.get("turned_deg")
    turns = turned is not None and turned >= TURN_DEG
    if "ate" in checks and (turns or disturbed):
        checks["ate_half"] = {**checks["ate"], "pass": checks["ate"]["ratio"] <= HALF,
                              "why": ", ".join(w for w, on in (("turns", turns), ("disturbed", disturbed)) if on)}
    if end_distance_m is not None and ekf.get("end_distance_m") is not None:
        off = abs(ekf["end_distance_m"] - end_distance_m)
        baseline_off = {m: abs(r["end_distance_m"] - end_distance_m) for m, r in results.items()
                        if m != "ekf" and r.get("end_distance_m") is not None}
        checks["end_point"] = {"ekf": ekf["end_distance_m"], "reference": end_distance_m, "off_m": off,
                               "limit_m": END_POINT_TOLERANCE_M, "baselines_off_m": baseline_off,
                               "pass": off <= END_POINT_TOLERANCE_M}
    return {"checks": checks, "pass": all(c["pass"] for c in checks.values()) if checks else None}


# ------------------------------------------------------------------------------------------------ datasets
def scenario_disturbed(metadata: dict[str, dict[str, str]]) -> bool:
    """Whether a simulated log's scenario disturbs a sensor (from its ``scenario`` metadata record)."""
    text = metadata.get("scenario", {}).get("toml")
    if not text:
        return False
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    sensors = doc.get("sensors", {})
    return bool(sensors.get("imu", {}).get("magnetic_disturbances") or sensors.get("outages")
                or doc.get("terrain", {}).get("patches"))


def load_mcap(path: str | Path, config: Config, vehicle_path: str | Path | None = None,
              topics: tuple[str, ...] = (), need_truth: bool = True, notes: dict | None = None
              ) -> tuple[Vehicle, list[tuple[str, Message]]]:
    """A log's messages by role (omnifuse.io's reader, recovering damaged files) and its vehicle."""
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides

    log = read_log(path, apply_topic_overrides(config.topics, topics))
    vehicle = log.vehicle(vehicle_path)
    messages = list(log.messages())
    if notes is not None:
        notes["disturbed"] = scenario_disturbed(log.metadata)
    loss = log.loss.warning(log.path)
    if loss:
        print(f"accuracy: warning: {loss}", file=sys.stderr)
    if need_truth and not any(r == ROLE_GROUND_TRUTH for r, _ in messages):
        raise OmnifuseError(f"{path}: no ground truth on {config.topics.ground_truth}: nothing to compare with")
    return vehicle, messages


def manifest_logs(manifest: Path, cache: Path) -> list[tuple[str, str, Path, Path, int]]:
    """(name, group, scenario file, log path, seed) for every scenario and seed of the accuracy manifest."""
    try:
        doc = tomllib.loads(manifest.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise OmnifuseError(f"{manifest}: cannot read: {exc}") from None
    out = []
    for entry in doc.get("dataset", []):
        scenario = manifest.parent / entry["scenario"]
        for group, key in (("tuning", "tuning_seeds"), ("heldout", "heldout_seeds")):
            for seed in entry.get(key, []):
                name = f"{scenario.stem}__seed{seed}"
                out.append((name, group, scenario, cache / f"{name}.mcap", int(seed)))
    return out


def generate_log(scenario: Path, seed: int, path: Path) -> None:
    """``omnifuse simulate SCENARIO --seed N -o LOG`` (into a temporary name first: no half-written logs)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial.mcap")
    print(f"accuracy: generating {path.name} (omnifuse simulate {scenario.name} --seed {seed}) ...",
          file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.run([sys.executable, "-m", "omnifuse", "simulate", str(scenario), "--seed", str(seed),
                           "-o", str(partial)], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        partial.unlink(missing_ok=True)
        last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        raise OmnifuseError(f"simulating {scenario.name} --seed {seed} failed: {last}")
    partial.replace(path)
    print(f"accuracy: generated {path.name} in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)


def datasets(args: argparse.Namespace, config: Config) -> list[Dataset]:
    """Every dataset the arguments select, in table order."""
    out: list[Dataset] = []
    if args.logs:
        for path in args.logs:
            notes: dict[str, Any] = {}
            out.append(Dataset(Path(path).name, "logs", lambda p=path, n=notes: load_mcap(p, config, args.vehicle,
                                                                                         notes=n), notes=notes))
        return out
    groups = set(args.only or GROUPS)
    if "synthetic" in groups:
        for name in args.datasets or list(SYNTHETIC):
            stem, build = SYNTHETIC[name]

            def synth(stem: str = stem, build: Callable = build) -> tuple[Vehicle, list]:
                vehicle = _vehicle(stem)
                return vehicle, generate(build(vehicle)).messages

            spec = build(_vehicle(stem))
            spec_disturbed = bool(spec.disturbances or spec.outages)
            out.append(Dataset(name, "synthetic", synth, disturbed=spec_disturbed))
    if "samples" in groups:
        for path in sorted(SAMPLES.glob("*.mcap")):
            notes = {}
            out.append(Dataset(path.stem, "samples", lambda p=path, n=notes: load_mcap(p, config, notes=n),
                               notes=notes))
    manifest = Path(args.manifest)
    if groups & {"tuning", "heldout"} and manifest.is_file():
        for name, group, scenario, log, seed in manifest_logs(manifest, Path(args.cache)):
            if group not in groups:
                continue
            notes = {}

            def scenario_log(scenario: Path = scenario, log: Path = log, seed: int = seed, n: dict = notes
                             ) -> tuple[Vehicle, list]:
                if not log.is_file():
                    generate_log(scenario, seed, log)
                return load_mcap(log, config, notes=n)

            out.append(Dataset(name, group, scenario_log, notes=notes))
    if "real" in groups:
        for name, real in REAL.items():
            if real.path.is_file():
                out.append(Dataset(name, "real", lambda r=real: load_mcap(r.path, config, r.vehicle, r.topics,
                                                                          need_truth=False),
                                   disturbed=False, end_distance_m=real.end_distance_m,
                                   notes={"reference": real.source, "reference_sigma_m": real.end_sigma_m}))
    return out


# ---------------------------------------------------------------------------------------------------- output
STYLES = {"ekf": ("tab:red", "-", 1.8), "encoders": ("tab:gray", ":", 1.0),
          "encoders+imu_yaw": ("tab:blue", "--", 1.0), "encoders+gyro": ("tab:green", "-.", 1.0),
          "encoders+gyro_standstill": ("tab:olive", "-", 1.0), "encoders+gyro+imu_cf": ("tab:purple", "--", 1.0)}


def plot(kept: dict[str, tuple[Trajectory | None, dict[str, Trajectory]]], path: str) -> None:
    """One panel per dataset: the reference path, the EKF's and the baselines' (matplotlib, the viz extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omnifuse.plots import save_figure

    n = len(kept)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, (name, (truth, methods)) in zip(axes.ravel(), kept.items(), strict=False):
        if truth is not None:
            ax.plot(truth.x, truth.y, color="black", lw=2.5, alpha=0.35, label="truth")
        for method, traj in methods.items():
            color, style, width = STYLES.get(method, ("tab:cyan", "-", 1.0))
            ax.plot(traj.x, traj.y, color=color, ls=style, lw=width, label=method)
        if truth is None:  # no path to frame: every method's, and the reference's end distance as a circle
            xs = np.concatenate([t.x for t in methods.values()])
            ys = np.concatenate([t.y for t in methods.values()])
            real = REAL.get(name)
            if real is not None:
                ring = np.linspace(0.0, 2 * np.pi, 200)
                ax.plot(real.end_distance_m * np.cos(ring), real.end_distance_m * np.sin(ring), color="black",
                        lw=1.0, ls=":", label=f"reference end: {real.end_distance_m} m from the start")
            margin = 0.55
        else:
            xs, ys, margin = truth.x, truth.y, 0.8
        span = max(np.ptp(xs), np.ptp(ys), 0.5) * margin
        cx, cy = (xs.max() + xs.min()) / 2, (ys.max() + ys.min()) / 2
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
    save_figure(fig, path)


def _fmt(v: float | None, spec: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-".rjust(int(spec.split(".")[0] or 0))
    return format(v, spec)


def verdict_text(result: dict[str, Any]) -> str:
    checks = result["targets"]["checks"]
    if not checks:
        return "no reference: no targets"
    parts = []
    for label, c in checks.items():
        mark = "ok" if c["pass"] else "FAIL"
        if label == "end_point":
            parts.append(f"end point {c['ekf']:.2f} m vs {c['reference']:.2f} m (off {c['off_m']:.2f}, limit "
                         f"{c['limit_m']}) {mark}")
        else:
            limit = " (limit 0.5)" if label == "ate_half" else ""
            why = f" [{c['why']}]" if "why" in c else ""
            parts.append(f"{label} {c['ratio']:.2f}x {c['baseline']}{limit}{why} {mark}")
    return "; ".join(parts)


def print_table(table: dict[str, dict[str, Any]]) -> None:
    methods = ["ekf", *BASELINES]
    print(f"{'dataset':34s} {'method':26s} {'ATE m':>8s} {'final %':>8s} {'yaw deg':>8s} {'end m':>7s}")
    for name, res in table.items():
        for m in methods:
            r = res["methods"][m]
            print(f"{name:34s} {m:26s} {_fmt(r.get('ate_rmse_m'), '8.4f')} {_fmt(r.get('final_error_percent'), '8.2f')}"
                  f" {_fmt(r.get('yaw_rmse_deg'), '8.3f')} {_fmt(r.get('end_distance_m'), '7.2f')}")
        print(f"{'':34s} -> {verdict_text(res)}")
    print()
    print("targets: ATE and yaw RMSE no worse than the best baseline; ATE <= 0.5x it where the vehicle turns or a "
          "sensor is disturbed; an end-point reference within 0.3 m")
    for group in ("logs", *GROUPS):
        rows = {n: r for n, r in table.items() if r["group"] == group}
        if not rows:
            continue
        judged = {n: r for n, r in rows.items() if r["targets"]["pass"] is not None}
        passed = [n for n, r in judged.items() if r["targets"]["pass"]]
        failed = [n for n in judged if n not in passed]
        print(f"  {group:9s}: {len(passed)} of {len(judged)} pass" + (f"; fail: {', '.join(failed)}" if failed
                                                                      else ""))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="*", help="MCAP logs with ground truth (instead of the dataset groups)")
    parser.add_argument("--only", nargs="+", choices=GROUPS, help="dataset groups to run (default: all)")
    parser.add_argument("--datasets", nargs="+", choices=sorted(SYNTHETIC), help="synthetic datasets to run")
    parser.add_argument("--match", metavar="TEXT", help="only the datasets whose name contains TEXT")
    parser.add_argument("--cache", default=str(CACHE), help="where generated scenario logs go (default: "
                        ".cache/accuracy)")
    parser.add_argument("--manifest", default=str(MANIFEST), help="the accuracy scenarios (default: "
                        "datasets/scenarios/accuracy/manifest.toml)")
    parser.add_argument("--vehicle", help="vehicle description for logs without a vehicle.toml attachment")
    parser.add_argument("--config", help="estimator config (TOML) for every dataset; default: built-in defaults")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--plot", metavar="OUT.png", help="also draw every dataset's paths (needs matplotlib)")
    args = parser.parse_args(argv)
    table: dict[str, dict[str, Any]] = {}
    kept: dict[str, tuple[Trajectory | None, dict[str, Trajectory]]] = {}
    failed: dict[str, str] = {}
    try:
        config = load_config(args.config)
        selected = [d for d in datasets(args, config) if not args.match or args.match in d.name]
    except OmnifuseError as exc:
        print(f"accuracy: error: {exc}", file=sys.stderr)
        return 2
    for k, ds in enumerate(selected, 1):
        print(f"accuracy: [{k}/{len(selected)}] {ds.group}: {ds.name} ...", file=sys.stderr, flush=True)
        try:  # one dataset that cannot be read or generated does not lose the others
            vehicle, messages = ds.load()
            results = evaluate(vehicle, messages, config, kept, ds.name)
        except OmnifuseError as exc:
            print(f"accuracy: error: {exc}", file=sys.stderr)
            failed[ds.name] = str(exc)
            continue
        disturbed = ds.disturbed if ds.disturbed is not None else bool(ds.notes.get("disturbed"))
        table[ds.name] = {"group": ds.group, "disturbed": disturbed, "methods": results,
                          "targets": targets(results, disturbed, ds.end_distance_m),
                          **{k: v for k, v in ds.notes.items() if k != "disturbed"}}
    if args.plot:
        plot(kept, args.plot)
        print(f"accuracy: wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps({"config": config.source, "datasets": table, "failed": failed}, default=float))
    elif table:
        print_table(table)
    if failed:
        print(f"accuracy: {len(failed)} of {len(selected)} dataset(s) could not be evaluated: "
              f"{', '.join(failed)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
