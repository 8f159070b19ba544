"""Split the EKF's position error into what its body velocity and what its yaw cost, against the encoders'.

    PYTHONPATH=src python tools/translation_split.py LOG.mcap ...     # logs with /ground_truth/odom

Per log, ATE RMSE [cm] (no alignment, as tools/accuracy.py) of:

- ``ekf``: the EKF's own positions;
- ``ekf_v+ekf_yaw``: its body velocity (v_x, v_y) integrated with its own yaw (differs from ``ekf`` by what the
  updates did to the position through P's cross terms);
- ``ekf_v+true_yaw``: its body velocity integrated with the truth's yaw (its translation alone);
- ``fk+ekf_yaw`` and ``fk+true_yaw``: the tracks' least-squares forward kinematics (``kinematics.forward``, what
  every baseline integrates) with the EKF's yaw and with the truth's.

Where ``ekf_v+true_yaw`` exceeds ``fk+true_yaw`` the EKF's velocity is worse than the kinematics it is built on.

``fk+true_yaw`` is also a bound: it is what any yaw arbitration reaches with the tracks' translation, the truth's
yaw being the best yaw there is. With ``--baselines ACC.json`` (``tools/accuracy.py --json``'s output for the same
logs) a second table sets it beside the best dead-reckoning baseline's ATE and half of it (issue 10's target
where the vehicle turns): where the bound exceeds that half, no better yaw can meet the target, only a sensor that
sees the translation slip.

    PYTHONPATH=src python tools/translation_split.py LOG.mcap ... --baselines acc.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tools"))

from accuracy import load_mcap  # noqa: E402

from omnifuse.config import Config  # noqa: E402
from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.estimator import Pipeline  # noqa: E402
from omnifuse.estimator.inputs import JointDecoder  # noqa: E402
from omnifuse.kinematics import forward  # noqa: E402
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_JOINT_STATES  # noqa: E402
from omnifuse.metrics import Trajectory  # noqa: E402
from omnifuse.truth import TruthRecorder, evaluate_against  # noqa: E402


def integrate(stamps: np.ndarray, velocity: np.ndarray, yaw: np.ndarray) -> Trajectory:
    """Dead reckoning of body velocities (n, 2) with yaws (n,), as the baselines do (the previous yaw)."""
    x = y = 0.0
    xs, ys = [0.0], [0.0]
    for i in range(1, len(stamps)):
        dt = (stamps[i] - stamps[i - 1]) * 1e-9
        c, s = math.cos(yaw[i - 1]), math.sin(yaw[i - 1])
        x += dt * (c * velocity[i, 0] - s * velocity[i, 1])
        y += dt * (s * velocity[i, 0] + c * velocity[i, 1])
        xs.append(x)
        ys.append(y)
    return Trajectory.from_lists(stamps.tolist(), xs, ys, yaw.tolist())


def split(path: str, config: Config) -> dict[str, float]:
    """The five ATE figures [m] of one log (module docstring)."""
    vehicle, messages = load_mcap(path, config)
    if not vehicle.tracks:
        raise OmnifuseError(f"{path}: the vehicle has no tracks: no forward kinematics to compare with")
    recorder = TruthRecorder()
    inputs = []
    for role, msg in messages:
        if role == ROLE_GROUND_TRUTH:
            recorder.add(msg)  # type: ignore[arg-type]
        else:
            inputs.append((role, msg))
    reference = recorder.reference()
    pipeline = Pipeline(vehicle, config)
    estimates = []
    for role, msg in inputs:
        estimates.extend(pipeline.push(role, msg))
    estimates.extend(pipeline.finish())
    stamps = np.array([e.stamp_ns for e in estimates], dtype=np.int64)
    twist = np.array([e.twist for e in estimates])
    yaw = np.array([e.yaw for e in estimates])
    joints = JointDecoder(vehicle)
    fk_t, fk_v = [], []
    for role, msg in sorted(inputs, key=lambda rm: rm[1].stamp_ns):
        if role == ROLE_JOINT_STATES:
            speeds, _ = joints.track_speeds(msg)  # type: ignore[arg-type]
            if speeds is not None:
                fk_t.append(msg.stamp_ns)
                fk_v.append(forward(vehicle, speeds).twist[:2])
    t = stamps.astype(float)
    fk = np.column_stack([np.interp(t, np.array(fk_t, dtype=float), np.array(fk_v)[:, i]) for i in range(2)])
    truth = reference.trajectory
    if not truth.has_yaw:
        raise OmnifuseError(f"{path}: the ground truth has no orientation: no true yaw to integrate with")
    true_yaw = np.interp(t, truth.stamps_ns.astype(float), np.unwrap(np.asarray(truth.yaw)))

    def ate(traj: Trajectory) -> float:
        return float(evaluate_against(traj, reference)["ate_rmse_m"])

    return {"ekf": ate(Trajectory.from_lists(stamps.tolist(), [e.x for e in estimates], [e.y for e in estimates],
                                             yaw.tolist())),
            "ekf_v+ekf_yaw": ate(integrate(stamps, twist[:, :2], yaw)),
            "ekf_v+true_yaw": ate(integrate(stamps, twist[:, :2], true_yaw)),
            "fk+ekf_yaw": ate(integrate(stamps, fk, yaw)),
            "fk+true_yaw": ate(integrate(stamps, fk, true_yaw))}


def best_baselines(report: dict[str, Any]) -> dict[str, tuple[str, float]]:
    """Per dataset of a ``tools/accuracy.py --json`` report: the baseline with the lowest ATE and that ATE [m]
    (the EKF is not a baseline)."""
    best = {}
    for name, entry in report.get("datasets", {}).items():
        methods = {m: r["ate_rmse_m"] for m, r in entry.get("methods", {}).items()
                   if m != "ekf" and isinstance(r, dict) and r.get("ate_rmse_m") is not None}
        if methods:
            method = min(methods, key=methods.__getitem__)
            best[Path(name).stem] = (method, float(methods[method]))
    return best


def bound_table(rows: dict[str, dict[str, float]], best: dict[str, tuple[str, float]]) -> list[str]:
    """Markdown lines: per log the best baseline, half its ATE, the EKF's, the bound ``fk+true_yaw`` and the
    bound over the baseline (above 0.5: the half target is out of reach of any yaw), then a count."""
    lines = ["| log | best baseline | its ATE [cm] | half | EKF | FK + true yaw | bound / best |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    above = counted = 0
    for name, row in rows.items():
        if name not in best:
            continue
        method, base = best[name]
        ratio = row["fk+true_yaw"] / base if base > 0 else math.inf
        counted += 1
        above += ratio > 0.5
        lines.append(f"| {name} | {method} | {base * 100:.2f} | {base * 50:.2f} | {row['ekf'] * 100:.2f} | "
                     f"{row['fk+true_yaw'] * 100:.2f} | {ratio:.2f} |")
    lines.append(f"\n{above} of {counted} logs: the kinematics with the true yaw exceed half the best baseline's ATE")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("logs", nargs="+", help="MCAP logs with a ground truth")
    parser.add_argument("--baselines", metavar="ACC.json", action="append", default=[],
                        help="tools/accuracy.py --json report(s) of the same logs: add the bound table")
    args = parser.parse_args(argv)
    try:
        best: dict[str, tuple[str, float]] = {}
        for report in args.baselines:
            try:
                best.update(best_baselines(json.loads(Path(report).read_text())))
            except (OSError, ValueError, AttributeError, TypeError, KeyError) as exc:
                raise OmnifuseError(f"{report}: not a tools/accuracy.py --json report ({exc})") from None
        rows = {}
        for path in args.logs:
            row = split(path, Config())
            rows[Path(path).stem] = row
            print(f"{Path(path).stem:40s} " + "  ".join(f"{k} {v * 100:.2f}" for k, v in row.items()), flush=True)
    except OmnifuseError as exc:
        print(f"translation_split: error: {exc}", file=sys.stderr)
        return 1
    if args.baselines:
        print()
        print("\n".join(bound_table(rows, best)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
