"""The IMU message's and the estimate's per-message costs in the pipeline, side by side with another checkout.

On a ``build_log`` log of ``--minutes`` (tools/bench_replay.py: IMU 200 Hz, joint states 100 Hz), its messages
decoded once into memory, each tree in a fresh process (alternating, best of the rounds), CPU us:

- ``push``: ``Pipeline.push`` of every message, per message (the estimation share without decoding);
- ``ImuUnit.apply``: per IMU message, timed by a wrapper (thread CPU time, less the clock's own cost) during the
  same run (the compiled call included);
- ``apply, Python only``: per IMU message on the run's final state, the kernel and the pipeline's clock
  replaced by stubs (what ``apply`` costs around its compiled call);
- ``compiled call``: per IMU message that takes the kernel (``imu_kernel.imu_apply`` through ``ImuUnit._step``:
  the prediction, the updates, the bookings and passing its arguments), timed by a wrapper in a third run (the
  wrapper's own call, about 0.1 us, included on both sides);
- ``Emitter.emit``: per estimate, on the run's final state (timeit).

    PYTHONPATH=src python tools/bench_imu.py --baseline-src /tmp/old-main/src
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MEASURES = ("push", "ImuUnit.apply", "apply, Python only", "compiled call", "Emitter.emit")


def child(log: Path) -> dict[str, float]:
    """The measures for the sources on sys.path (run in a fresh process)."""
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.sensors import imu as imu_module
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU

    data = read_log(log)
    messages = [(role, msg) for role, msg in data.messages() if role != ROLE_GROUND_TRUTH]
    imu = [msg for role, msg in messages if role == ROLE_IMU]
    vehicle = data.vehicle()
    warm = Pipeline(vehicle, Config())  # the kernels compiled or loaded (on their first calls) before timing
    for role, msg in messages[:3000]:
        warm.push(role, msg)
    plain = imu_module.ImuUnit.apply
    spent = [0]
    clock = time.thread_time_ns  # CPU time: a wall clock would count the other jobs of a shared machine

    def timed(self, stamp, msg):
        t = clock()
        used = plain(self, stamp, msg)
        spent[0] += clock() - t
        return used

    out: dict[str, float] = {}
    for wrapped in (False, True):
        imu_module.ImuUnit.apply = timed if wrapped else plain
        pipeline = Pipeline(vehicle, Config())
        t = time.process_time()
        for role, msg in messages:
            pipeline.push(role, msg)
        seconds = time.process_time() - t
        if not wrapped:
            out["push"] = seconds / len(messages) * 1e6
    imu_module.ImuUnit.apply = plain
    overhead = 0
    for _ in range(100_000):  # what the wrapper's clock reads add to an interval
        t = clock()
        overhead += clock() - t
    overhead /= 100_000
    out["ImuUnit.apply"] = (spent[0] / len(imu) - overhead) / 1e3
    kernel_run = Pipeline(vehicle, Config())
    step = kernel_run.imu._step
    calls = [0, 0]

    def timed_step(*args):
        t = clock()
        code = step(*args)
        calls[0] += clock() - t
        calls[1] += 1
        return code

    kernel_run.imu._step = timed_step
    for role, msg in messages:
        kernel_run.push(role, msg)
    out["compiled call"] = (calls[0] / max(calls[1], 1) - overhead) / 1e3
    unit = pipeline.imu
    unit._step = lambda *args: 0  # the common outcome's code, nothing computed
    unit._advance_dt = lambda stamp: 0.0
    apply = unit.apply
    t = time.process_time()
    for msg in imu:
        apply(msg.stamp_ns, msg)
    out["apply, Python only"] = (time.process_time() - t) / len(imu) * 1e6
    emit = pipeline.emitter.emit
    stamp = imu[-1].stamp_ns
    out["Emitter.emit"] = min(timeit.repeat(lambda: emit(stamp), number=20_000, repeat=3)) / 20_000 * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=2.0, help="the log's length (default 2)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR", help="another checkout's src, side by side")
    parser.add_argument("--rounds", type=int, default=3, help="alternating runs per tree, best taken (default 3)")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    sys.path.insert(0, str(REPO / "tools"))
    import bench_replay

    trees = {"now": REPO / "src"} | ({"baseline": args.baseline_src} if args.baseline_src else {})
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        bench_replay.build_log(log, args.minutes)
        best: dict[str, dict[str, float]] = {}
        for _ in range(args.rounds):
            for name, src in trees.items():
                env = dict(os.environ, PYTHONPATH=str(src))
                proc = subprocess.run([sys.executable, __file__, "--child", str(log)], capture_output=True,
                                      text=True, env=env, check=True)
                got = json.loads(proc.stdout.strip().splitlines()[-1])
                best[name] = {k: min(v, best.get(name, {}).get(k, v)) for k, v in got.items()}
    print(f"CPU us ({args.minutes:g}-minute log, best of {args.rounds}; push per message, apply per IMU message, "
          "emit per estimate)")
    print("| measure | " + " | ".join(trees) + (" | now / baseline |" if len(trees) > 1 else " |"))
    print("| --- |" + " --- |" * (len(trees) + (len(trees) > 1)))
    for m in MEASURES:
        row = [f"{best[name][m]:.3f}" for name in trees]
        if len(trees) > 1:
            row.append(f"{best['now'][m] / best['baseline'][m]:.3f}")
        print(f"| {m} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
