"""Digests of the estimator's output on every shipped dataset and a set of seeded synthetic runs.

    PYTHONPATH=src python tools/estimate_digests.py            # writes tests/estimator/data/estimate_digests.json
    PYTHONPATH=src python tools/estimate_digests.py --check    # compares the current code against that file

A digest of a run holds the estimate count, the pipeline's ``summary()`` (counters, final state), every k-th
estimate (stamp, x, y, yaw, twist, pose and twist covariance diagonals) at full precision, the diagnostics of
a few of them, the sums of |value| of every column over all estimates and the final covariance's diagonal.
``tests/estimator/test_identical_output.py`` replays the same runs and requires identical output (1e-12,
relative and absolute; counters exactly), so that a restructuring of the estimator is proven to change nothing.

The runs cover the default config on the numba and numpy backends (the MuJoCo samples
``datasets/samples/*.mcap`` read through ``omnifuse.io``, the paper vehicle, the twist robot, a two-module
vehicle with a rotated IMU), the UKF and filterpy-EKF cores on a short run, ``record=True`` with
``smoothed()``, ``estimate_rate_hz > 0``, and hostile streams (reordered, duplicated, late, bad values,
malformed messages, a backward time jump).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import random
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO / "src") not in sys.path:
    sys.path.insert(0, str(REPO / "src"))

from omnifuse.config import Config  # noqa: E402
from omnifuse.estimator import Estimate, Pipeline  # noqa: E402
from omnifuse.estimator.jit import NUMBA_AVAILABLE  # noqa: E402,F401  (the test skips numba runs without it)
from omnifuse.estimator.settings import FilterSettings  # noqa: E402
from omnifuse.geometry import quat_from_rpy, quat_multiply, yaw_quat  # noqa: E402
from omnifuse.messages import (  # noqa: E402
    ROLE_GROUND_TRUTH,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_TF_STATIC,
    JointState,
    Message,
    TFMessage,
    TransformStamped,
)
from omnifuse.synthetic import Disturbance, Outage, Segment, SyntheticSpec, generate, plan_long, plan_turning  # noqa: E402
from omnifuse.vehicle import Vehicle, load_vehicle  # noqa: E402

DIGESTS = REPO / "tests" / "estimator" / "data" / "estimate_digests.json"
SAMPLES = REPO / "datasets" / "samples"
VEHICLES = REPO / "datasets" / "vehicles"
SAMPLED = 30  # estimates kept per run (evenly spaced, plus the last)
DIAGNOSED = 4  # of which this many also keep their diagnostics
REL = ABS = 1e-12

Messages = list[tuple[str, Message]]


@dataclass(frozen=True)
class Run:
    """One replay: a vehicle, its messages (built lazily), filter settings, and whether it records/smooths."""

    name: str
    load: Callable[[], tuple[Vehicle, Messages]]
    settings: dict[str, Any] = field(default_factory=dict)
    smooth: bool = False


def _vehicle(stem: str) -> Vehicle:
    return load_vehicle(VEHICLES / f"{stem}.toml")


def _sample(path: Path) -> Callable[[], tuple[Vehicle, Messages]]:
    def load() -> tuple[Vehicle, Messages]:
        from omnifuse.io.mcap_reader import read_log

        with read_log(path) as log:
            vehicle = log.vehicle()
            messages = [(r, m) for r, m in log.messages() if r != ROLE_GROUND_TRUTH]
        return vehicle, messages
    return load


def _synthetic(stem: str, **spec: Any) -> Callable[[], tuple[Vehicle, Messages]]:
    def load() -> tuple[Vehicle, Messages]:
        vehicle = _vehicle(stem)
        rest = dict(spec)
        plan = rest.pop("plan", None)
        return vehicle, generate(SyntheticSpec(vehicle, plan or plan_turning(), **rest)).inputs()
    return load


def _hostile() -> tuple[Vehicle, Messages]:
    """Reordered and duplicated within the window, late, bad values, malformed, then a backward time jump."""
    vehicle = _vehicle("paper-omnitrack")
    inputs = generate(SyntheticSpec(vehicle, plan_turning()[:6], seed=41, rotation_slip_factor=0.5)).inputs()
    rng = random.Random(5)
    stream = list(inputs[:3000])
    for i in range(0, len(stream) - 6, 7):  # local shuffles, well inside the 50 ms window
        j = i + rng.randrange(1, 5)
        stream[i], stream[j] = stream[j], stream[i]
    for k in range(2900, 100, -97):  # duplicates, right after their originals
        stream.insert(k + 1, stream[k])
    joint = next(m for r, m in inputs if r == ROLE_JOINT_STATES)
    imu = next(m for r, m in inputs if r == ROLE_IMU)
    nan = float("nan")
    bad: Messages = [
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=(nan, 0.0, 0.0, 0.0))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=(1.0, 2.0))),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, velocity=("a", "b", "c", "d"))),  # type: ignore[arg-type]
        (ROLE_IMU, dataclasses.replace(imu, orientation=(0.0, 0.0, 0.0, 0.0))),
        (ROLE_IMU, dataclasses.replace(imu, orientation=(0.0, 0.0, 0.5, 0.5), angular_velocity=(0.0, nan, 0.0))),
        (ROLE_IMU, dataclasses.replace(imu, orientation_covariance=(0.0,) * 9,
                                       angular_velocity_covariance=(-1.0,) * 9)),
        (ROLE_JOINT_STATES, dataclasses.replace(joint, stamp_ns=-5)),
    ]
    for k, (role, msg) in enumerate(bad):
        at = 300 + 200 * k
        if msg.stamp_ns >= 0:
            msg = dataclasses.replace(msg, stamp_ns=stream[at][1].stamp_ns + 1000)  # type: ignore[call-arg]
        stream.insert(at, (role, msg))
    stream.insert(2500, inputs[1000])  # too late
    stream.insert(50, (ROLE_JOINT_STATES, "not a message"))  # type: ignore[arg-type]
    second = inputs[3000:6000]
    shift = second[0][1].stamp_ns - inputs[0][1].stamp_ns
    stream += [(r, dataclasses.replace(m, stamp_ns=m.stamp_ns - shift)) for r, m in second]  # type: ignore[call-arg]
    return vehicle, stream


def _tf_static_mount() -> tuple[Vehicle, Messages]:
    """The rotated IMU of two-module-wide, its mounting given by /tf_static instead of the vehicle."""
    wide = _vehicle("two-module-wide")
    data = generate(SyntheticSpec(wide, plan_turning()[:5], seed=14, rotation_slip_factor=0.45))
    tf = TFMessage((TransformStamped(0, "base_link", "imu_link", (0.1, 0.0, 0.2),
                                     quat_from_rpy(math.pi, 0.0, math.pi / 2)),))
    return dataclasses.replace(wide, imu=None), [(ROLE_TF_STATIC, tf), *data.inputs()]


def _drifting_exact() -> tuple[Vehicle, Messages]:
    """Exact tracks in pure translation (the held yaw) with the IMU yaw drifting 3 deg/min, then a push."""
    paper = _vehicle("paper-omnitrack")
    data = generate(SyntheticSpec(paper, (Segment(2.0), Segment(8.0, 0.3, 0.0), Segment(4.0),
                                          Segment(8.0, 0.0, 0.3), Segment(2.0)), seed=31, track_speed_sigma_mps=0.0))
    t0 = data.inputs()[0][1].stamp_ns
    out: Messages = []
    for role, msg in data.inputs():
        if role == ROLE_IMU:
            t = (msg.stamp_ns - t0) * 1e-9
            drift = math.radians(3.0 / 60.0) * t
            push = math.radians(30.0) * min(max(t - 15.0, 0.0), 1.0)
            rate = math.radians(30.0) if 15.0 <= t < 16.0 else 0.0
            w = msg.angular_velocity
            msg = dataclasses.replace(msg, orientation=quat_multiply(yaw_quat(drift + push), msg.orientation),
                                      angular_velocity=(w[0], w[1], w[2] + rate))
        out.append((role, msg))
    return paper, out


def _pushed_at_rest() -> tuple[Vehicle, Messages]:
    """Still tracks while the IMU says the body turns (carried, pushed): the at-rest update is gated."""
    paper = _vehicle("paper-omnitrack")
    pushed = generate(SyntheticSpec(paper, (Segment(2.0), Segment(8.0, 0.0, 0.0, 0.3), Segment(2.0)), seed=20))
    still = generate(SyntheticSpec(paper, (Segment(2.0), Segment(8.0), Segment(2.0)), seed=20))
    mixed = [(r, m) for r, m in pushed.inputs() if r == ROLE_IMU] + \
        [(r, m) for r, m in still.inputs() if r == ROLE_JOINT_STATES]
    return paper, sorted(mixed, key=lambda rm: rm[1].stamp_ns)


def _two_track_module() -> tuple[Vehicle, Messages]:
    paper = _vehicle("paper-omnitrack")
    module = dataclasses.replace(paper, name="module-L12", tracks=paper.tracks[:2])
    return module, generate(SyntheticSpec(module, plan_turning()[:6], seed=22)).inputs()


def _positions_only() -> tuple[Vehicle, Messages]:
    paper = _vehicle("paper-omnitrack")
    inputs = generate(SyntheticSpec(paper, plan_turning()[:5], seed=19, rotation_slip_factor=0.4)).inputs()
    return paper, [(r, JointState(m.stamp_ns, m.name, m.position, ())) if r == ROLE_JOINT_STATES else (r, m)
                   for r, m in inputs]


MAGNETIC = dict(plan=None, seed=3, rotation_slip_factor=0.40, translation_slip_per_radps=0.05,
                disturbances=(Disturbance(12.0, 6.0, 15.0), Disturbance(30.0, 4.0, -25.0)))


def runs() -> list[Run]:
    """Every run, in a fixed order."""
    out: list[Run] = []
    for path in sorted(SAMPLES.glob("*.mcap")):
        for backend in ("numba", "numpy"):
            out.append(Run(f"{path.stem}/{backend}", _sample(path), {"backend": backend}))
    for backend in ("numba", "numpy"):
        out.append(Run(f"paper-magnetic/{backend}", _synthetic("paper-omnitrack", **MAGNETIC), {"backend": backend}))
        out.append(Run(f"twist-robot/{backend}", _synthetic(
            "twist-robot", seed=7, wheel_odom_sigma_radps=0.05, disturbances=(Disturbance(15.0, 5.0, 15.0),)),
            {"backend": backend}))
        out.append(Run(f"mounted-imu-wide/{backend}", _synthetic(
            "two-module-wide", seed=6, rotation_slip_factor=0.45, translation_slip_per_radps=0.05,
            disturbances=(Disturbance(20.0, 5.0, 20.0),)), {"backend": backend}))
    short = dict(plan=plan_turning()[:4], seed=9, rotation_slip_factor=0.5, disturbances=(Disturbance(6.0, 2.0, 20.0),))
    out += [
        Run("short-turning/ukf", _synthetic("paper-omnitrack", **short), {"kind": "ukf"}),
        Run("short-turning/filterpy-ekf", _synthetic("paper-omnitrack", **short), {"kind": "filterpy-ekf"}),
        Run("short-turning/numba", _synthetic("paper-omnitrack", **short), {"backend": "numba"}),
        Run("paper-magnetic/smoothed", _synthetic("paper-omnitrack", **MAGNETIC), {}, smooth=True),
        Run("hostile/numba", _hostile, {"backend": "numba"}),
        Run("hostile/smoothed", _hostile, {}, smooth=True),
        Run("long-outages-30-135/rate-20hz", _synthetic(
            "omnitrack-30-135", plan=plan_long(1.0, seed=5), seed=5, rotation_slip_factor=0.6,
            translation_slip_per_radps=0.03, tilt_amplitude_deg=3.0, disturbances=(Disturbance(30.0, 8.0, 12.0),),
            outages=(Outage("imu", 20.0, 10.0), Outage("joint_states", 40.0, 2.0))), {"estimate_rate_hz": 20.0}),
        Run("wide-tf-static/numba", _tf_static_mount, {}),
        Run("drifting-exact/numba", _drifting_exact, {}),
        Run("pushed-at-rest/numba", _pushed_at_rest, {}),
        Run("two-track-module/numba", _two_track_module, {}),
        Run("positions-only/numba", _positions_only, {}),
        Run("twist-robot/gates-config-noise", _synthetic(
            "twist-robot", plan=plan_turning()[:6], seed=8, disturbances=(Disturbance(10.0, 5.0, 25.0),)),
            {"wheel_odom_gate_mahalanobis": 1.0, "use_message_covariance": False}),
        Run("paper-no-orientation/tracks-gate", _synthetic(
            "paper-omnitrack", plan=plan_turning()[:6], seed=10, imu_orientation=False, rotation_slip_factor=0.4,
            translation_slip_per_radps=0.08), {"tracks_gate_mahalanobis": 1.0}),
        Run("paper-realign/numba", _synthetic(
            "paper-omnitrack", plan=(Segment(2.0), Segment(40.0, 0.2, 0.0, 0.2)), seed=18,
            disturbances=(Disturbance(0.0, 3.0, 20.0),)), {"imu_yaw_realign_s": 15.0}),
    ]
    return out


def _row(e: Estimate) -> list[float]:
    return [float(e.stamp_ns), e.x, e.y, e.yaw, *(float(v) for v in e.twist),
            *(float(v) for v in e.pose_covariance.diagonal()), *(float(v) for v in e.twist_covariance.diagonal())]


def digest_estimates(estimates: list[Estimate]) -> dict[str, Any]:
    """Count, every k-th estimate (and the last), diagnostics of a few, and column sums of |value|."""
    n = len(estimates)
    every = max(1, n // SAMPLED)
    picked = list(range(0, n, every))
    if n and picked[-1] != n - 1:
        picked.append(n - 1)
    diag_every = max(1, len(picked) // DIAGNOSED)
    rows = [_row(e) for e in estimates]
    sums = [math.fsum(abs(r[c]) for r in rows) for c in range(len(rows[0]))] if rows else []
    return {"count": n, "every": every, "samples": [rows[i] for i in picked],
            "diagnostics": {str(i): dict(estimates[i].diagnostics) for i in picked[::diag_every]},
            "sums": sums}


def replay(run: Run) -> dict[str, Any]:
    """Replay ``run`` with the current code; its digest."""
    vehicle, messages = run.load()
    pipeline = Pipeline(vehicle, Config(filter=FilterSettings(**run.settings)), record=run.smooth)
    estimates: list[Estimate] = []
    for role, msg in messages:
        estimates.extend(pipeline.push(role, msg))
    estimates.extend(pipeline.finish())
    out = {"settings": run.settings, **digest_estimates(estimates), "summary": pipeline.summary(),
           "final_covariance_diagonal": pipeline.covariance.diagonal().tolist()}
    if run.smooth:
        out["smoothed"] = digest_estimates(pipeline.smoothed())
    return out


def differences(expected: Any, actual: Any, where: str = "") -> list[str]:
    """Where ``actual`` differs from ``expected``: ints, bools and strings exactly, floats to 1e-12 (relative and
    absolute); keys that ``actual`` has beyond ``expected`` are allowed (new counters)."""
    if isinstance(expected, dict):
        if not isinstance(actual, dict):
            return [f"{where}: expected a table, got {actual!r}"]
        out = []
        for key, value in expected.items():
            if key not in actual:
                out.append(f"{where}/{key}: missing")
            else:
                out += differences(value, actual[key], f"{where}/{key}")
        return out
    if isinstance(expected, list):
        if not isinstance(actual, list | tuple) or len(actual) != len(expected):
            return [f"{where}: expected {len(expected)} entries, got {actual!r:.80}"]
        out = []
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            out += differences(e, a, f"{where}[{i}]")
            if len(out) > 20:
                break
        return out
    if isinstance(expected, float) and not isinstance(actual, bool) and isinstance(actual, int | float):
        if math.isclose(expected, actual, rel_tol=REL, abs_tol=ABS) or (math.isnan(expected) and math.isnan(actual)):
            return []
        return [f"{where}: expected {expected!r}, got {actual!r}"]
    if type(expected) is not type(actual) or expected != actual:
        return [f"{where}: expected {expected!r}, got {actual!r}"]
    return []


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="compare against the stored digests instead")
    parser.add_argument("--only", nargs="+", help="names of runs to replay (with --check)")
    args = parser.parse_args(argv)
    selected = [r for r in runs() if not args.only or r.name in args.only]
    if args.check:
        expected = json.loads(DIGESTS.read_text())["runs"]
        failed = 0
        for run in selected:
            diffs = differences(expected[run.name], json.loads(json.dumps(replay(run))), run.name)
            failed += bool(diffs)
            print(f"{run.name}: {'identical' if not diffs else 'DIFFERS'}")
            for d in diffs[:10]:
                print(f"  {d}")
        return 1 if failed else 0
    digests = {}
    for run in selected:
        print(f"estimate_digests: {run.name} ...", file=sys.stderr, flush=True)
        digests[run.name] = replay(run)
    DIGESTS.parent.mkdir(parents=True, exist_ok=True)
    DIGESTS.write_text(json.dumps({"about": "tools/estimate_digests.py: digests of the estimator's output",
                                   "runs": digests}, separators=(",", ":")) + "\n")
    print(f"estimate_digests: {len(digests)} runs -> {DIGESTS} ({DIGESTS.stat().st_size / 1e3:.0f} kB)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
