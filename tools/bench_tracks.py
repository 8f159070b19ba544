"""The joint-state message's cost alone: ``TracksUnit.apply`` and the estimate it completes, per message.

Reads a log's IMU and joint-state messages into memory, then hands them to a ``Pipeline`` one by one in stamp
order (``Pipeline._apply_all``, past the reorder queue) and sums, per joint-state message, the time of its
``apply`` and of its estimate's ``Emitter.emit`` (CPU time of the thread, each timed by a wrapper; the cost of
the two clock reads, measured, is taken off), and the CPU time of the whole ``_apply_all`` of every message
(wrappers included). Each figure is the best of ``--rounds`` fresh pipelines. With ``--baseline-src
DIR`` (another checkout's ``src``) the same runs in child processes on both trees, alternating, and the table
shows their ratio. Without a log, ``build_log`` of tools/bench_replay.py (turning at 0.1 rad/s: no
zero-rotation updates) of ``--minutes`` is measured; the samples' ``translate-x.mcap`` and the accuracy logs
``fixed-square-stops``, ``fixed-zigzag-nostop`` (``tools/accuracy.py``) show straight drives (a zero-rotation
update per message while driving, zero-velocity updates at the stops)::

    PYTHONPATH=src python tools/bench_tracks.py --baseline-src /tmp/old-main/src
    PYTHONPATH=src python tools/bench_tracks.py datasets/samples/translate-x.mcap --baseline-src /tmp/old-main/src
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def measure(path: str, rounds: int) -> dict[str, float]:
    """Best-of-``rounds`` CPU us: per joint-state message its apply and emit, per message the whole step."""
    from omnifuse.estimator import Pipeline
    from omnifuse.io.mcap_reader import read_log

    log = read_log(path)
    items = [(m.stamp_ns, r, m) for r, m in log.messages() if r in ("imu", "joint_states")]
    vehicle = log.vehicle()
    clock = time.thread_time_ns  # CPU time (the machine is shared: wall time would count other processes)
    reads = 100_000  # what a span's two clock reads cost, measured, is taken off each span
    t0 = clock()
    for _ in range(reads):
        clock() - clock()
    read_cost = (clock() - t0) / reads
    best = {"apply": float("inf"), "emit": float("inf"), "message": float("inf")}
    for _ in range(rounds):
        pipeline = Pipeline(vehicle)
        unit = pipeline.units["joint_states"]
        spent = {"apply": 0, "emit": 0}
        apply, emit = unit.apply, pipeline.emitter.emit

        def timed_apply(stamp, msg, apply=apply, spent=spent):
            t = clock()
            ok = apply(stamp, msg)
            spent["apply"] += clock() - t
            return ok

        def timed_emit(stamp, emit=emit, spent=spent):
            t = clock()
            est = emit(stamp)
            spent["emit"] += clock() - t
            return est

        apply_all = pipeline._apply_all
        for item in items[:200]:  # warm-up: kernels loaded, caches filled
            pipeline._out = []
            apply_all((item,))
        unit.apply = timed_apply
        pipeline.emitter.emit = timed_emit  # _apply_all looks it up per call
        rest = items[200:]
        n_joint = sum(1 for _, r, _ in rest if r == "joint_states")
        t0 = time.process_time_ns()
        for item in rest:
            pipeline._out = []
            apply_all((item,))
        total = time.process_time_ns() - t0
        best["apply"] = min(best["apply"], (spent["apply"] / n_joint - read_cost) / 1e3)
        best["emit"] = min(best["emit"], (spent["emit"] / n_joint - read_cost) / 1e3)
        best["message"] = min(best["message"], total / len(rest) / 1e3)
    return best


def child(src: Path, path: str, rounds: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, __file__, "--child", path, "--rounds", str(rounds)], env=env,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", help="an MCAP log (default: build_log of tools/bench_replay.py)")
    parser.add_argument("--minutes", type=float, default=2.0, help="the built log's length (default 2)")
    parser.add_argument("--rounds", type=int, default=3, help="fresh pipelines per process, best taken")
    parser.add_argument("--pairs", type=int, default=3, help="with --baseline-src: alternating processes per tree")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.log, args.rounds)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log
        if path is None:
            sys.path.insert(0, str(REPO / "tools"))
            import bench_replay

            path = str(Path(tmp) / "tracks.mcap")
            bench_replay.build_log(Path(path), args.minutes)
        trees = {"now": REPO / "src"}
        if args.baseline_src:
            trees["baseline"] = args.baseline_src
        best: dict[str, dict[str, float]] = {tree: {} for tree in trees}
        for _ in range(args.pairs if args.baseline_src else 1):
            for tree, src in trees.items():
                for key, value in child(src, path, args.rounds).items():
                    best[tree][key] = min(best[tree].get(key, value), value)
    print(f"joint-state path, {Path(args.log).name if args.log else f'build_log {args.minutes:g} min'} "
          "(CPU us, best of the rounds)")
    header = "| figure | now |" + (" baseline | now / baseline |" if args.baseline_src else "")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))
    names = {"apply": "TracksUnit.apply per joint-state message", "emit": "its estimate (Emitter.emit)",
             "message": "Pipeline._apply_all per message (all)"}
    for key, name in names.items():
        now = best["now"][key]
        row = f"| {name} | {now:.2f} |"
        if args.baseline_src:
            base = best["baseline"][key]
            row += f" {base:.2f} | {now / base:.3f} |"
        print(row)


if __name__ == "__main__":
    main()
