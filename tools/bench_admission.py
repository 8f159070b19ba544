"""The per-message path from the decoded message to the sensor unit, alone: admission, time ordering, dispatch.

Builds the log of tools/bench_replay.py (IMU 200 Hz + joint states 100 Hz), decodes it once into memory, then runs
its messages through :func:`omnifuse.runner.run` into a :class:`~omnifuse.estimator.Pipeline` whose sensor units
are replaced by a no-op that accepts every measurement and whose emitter emits nothing: what remains is the
runner's loop, ``Pipeline.push`` (counts, type and stamp checks), the reordering window (``ReorderQueue.push``) and
``Pipeline._apply_all``, one message at a time (live's way, and any source without lists). Then the same with the
messages in the lists the log's reader hands out (``read_log(...).messages().batches()``, replay's way: the runner
takes in-order runs through ``Pipeline.push_run``), and ``Pipeline.push_run`` alone on those lists (on sources
without it: ``Pipeline.push`` per message). Also measured: ``ReorderQueue.push`` alone on the same stamps, and
decoding (``read_log(...).messages()``). A measuring aid only (the no-op units change nothing in the code measured); CPU
time per message, best of the rounds, each in a fresh process, with ``--baseline-src`` alternating with another
checkout's sources.

    PYTHONPATH=src python tools/bench_admission.py --minutes 10 --rounds 3 --baseline-src /tmp/old-main/src
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MEASURES = ("decoding", "admission", "ordering", "batches", "push_run")


def child(path: str) -> None:
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.ordering import ReorderQueue
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.runner import run

    out = {}
    start = time.process_time()
    n = sum(1 for _ in read_log(path).messages())
    out["decoding"] = time.process_time() - start
    log = read_log(path)
    vehicle = log.vehicle()
    stream = log.messages()
    lists = list(stream.batches()) if hasattr(stream, "batches") else [list(stream)]
    messages = [m for batch in lists for m in batch]
    log.close()

    class Batches:
        """The log's messages as its reader hands them out in lists (a replay's source)."""

        def __iter__(self):
            return iter(messages)

        def batches(self):
            return iter(lists)
    gc.freeze()  # the decoded log stays: keep it out of the collector's way in both measures

    class Accept:
        def apply(self, stamp: int, msg: object) -> bool:
            return True

    def accepting() -> Pipeline:
        pipeline = Pipeline(vehicle)
        for role in pipeline.units:
            pipeline.units[role] = Accept()
        pipeline.emitter.emit = lambda stamp: None
        return pipeline

    for name, source in (("admission", lambda: iter(messages)), ("batches", Batches)):
        pipeline = accepting()
        made = source()
        start = time.process_time()
        summary = run(made, pipeline, [])
        out[name] = time.process_time() - start
        applied = summary["pipeline"]["applied"]
        if sum(applied.values()) != n:
            raise SystemExit(f"not every message applied: {applied}")
    pipeline = accepting()
    push_run = getattr(pipeline, "push_run", None)
    start = time.process_time()
    if push_run is not None:
        for batch in lists:
            push_run(batch, 0, len(batch))
    else:
        push = pipeline.push
        for role, msg in messages:
            push(role, msg)
    out["push_run"] = time.process_time() - start
    stamped = [(msg.stamp_ns, role, msg) for role, msg in messages]
    queue = ReorderQueue(round(pipeline.settings.reorder_window_s * 1e9), round(pipeline.settings.time_jump_s * 1e9),
                         tuple(pipeline.units))
    push = queue.push
    start = time.process_time()
    for stamp, role, msg in stamped:
        push(stamp, role, msg)
    out["ordering"] = time.process_time() - start
    print(json.dumps({"messages": n, **out}))


def run_child(path: Path, src: Path) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", str(path)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(src)}, check=False)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr.strip().splitlines()[-1] if proc.stderr else f"child failed ({proc.returncode})")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the log (default 10)")
    parser.add_argument("--rounds", type=int, default=3, help="runs per source tree, best taken (default 3)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR", help="another checkout's src, alternating")
    parser.add_argument("--child", metavar="LOG", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child)
        return
    sys.path.insert(0, str(REPO / "tools"))
    import bench_replay

    trees = {"now": REPO / "src"} | ({"baseline": args.baseline_src} if args.baseline_src else {})
    best = {tree: dict.fromkeys(MEASURES, math.inf) for tree in trees}
    with tempfile.TemporaryDirectory(prefix="omnifuse-admission-") as directory:
        path = Path(directory) / "bench.mcap"
        messages = bench_replay.build_log(path, args.minutes)
        for round_ in range(args.rounds):
            for tree, src in trees.items():
                print(f"round {round_ + 1}/{args.rounds}: {tree} ...", file=sys.stderr, flush=True)
                result = run_child(path, src)
                for name in MEASURES:
                    best[tree][name] = min(best[tree][name], result[name])
    print(f"\n{messages:,} messages (IMU 200 Hz, joint states 100 Hz); CPU us per message, best of {args.rounds}\n")
    both = len(trees) > 1
    print(f"| {'measure':<40} | {'now':>8} |" + (f" {'baseline':>8} | {'now / baseline':>14} |" if both else ""))
    print(f"|{'-' * 42}|{'-' * 10}|" + (f"{'-' * 10}|{'-' * 16}|" if both else ""))
    labels = {"decoding": "decoding (read_log().messages())", "admission": "runner + Pipeline.push, no-op units",
              "ordering": "  of it: ReorderQueue.push alone",
              "batches": "runner, the log's lists, no-op units", "push_run": "  of it: Pipeline.push_run alone"}
    for name in MEASURES:
        now = best["now"][name] / messages * 1e6
        row = f"| {labels[name]:<40} | {now:8.3f} |"
        if "baseline" in best:
            base = best["baseline"][name] / messages * 1e6
            row += f" {base:8.3f} | {now / base:14.3f} |"
        print(row)


if __name__ == "__main__":
    main()
