"""Where a replay's CPU time goes, per message: the reader, the compiled walk, the Python around it, the rest.

Runs ``omnifuse replay LOG --quiet`` (``-o``: with an output file) in a fresh process per run, with
``time.process_time`` wrapped around

- the reader's lists (each step of ``MessageStream.batches()``: the MCAP walk, decompression, the bulk decoder's
  columns),
- ``RunLoop.run`` (the compiled run loop: the reordering window's numpy and bookkeeping, ``RunLoop._take``) and,
  inside it, each call of the compiled walk (``runloop._walk``: the units' kernels, the estimates' values),
- the runner's loop (``runner._run_batches``) and the whole run with the sinks' closing (``runner.run``),

and prints, per message of the log: ``reading``, ``walk``, ``window`` (``RunLoop.run`` minus the walk), ``rest of
the loop`` (the loop minus those: the per-message path, estimate delivery, the output sink's packing and chunks,
``finish``), ``closing`` (the sinks' close: the last chunk, the summary) and their sum. Start-up (imports, numba's
cached kernels) is outside all of them. Best of ``--repeat`` runs, part by part (the noise of a shared machine only
adds). With ``--baseline-src DIR`` (another checkout's ``src``) the same on those sources, alternating run by run,
in a second column with the ratio.

    PYTHONPATH=src python tools/replay_split.py LOG [-o] [--repeat 5] [--baseline-src /tmp/old-main/src]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PARTS = ("reading", "walk", "window", "rest of the loop", "closing")


def child(log: str, output: bool) -> None:
    """One replay with the timers (see the module docstring); prints the CPU seconds of each as JSON."""
    from omnifuse import runner
    from omnifuse.cli import main
    from omnifuse.estimator import runloop
    from omnifuse.io import mcap_reader

    cpu = dict.fromkeys(("reading", "walk", "run loop", "loop", "run"), 0.0)
    messages = [0]

    def timed(name, fn):
        def call(*args, **kwargs):
            start = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                cpu[name] += time.process_time() - start
        return call

    batches = mcap_reader.MessageStream.batches

    def timed_batches(self):
        it = iter(batches(self))
        while True:
            start = time.process_time()
            try:
                batch = next(it)
            except StopIteration:
                cpu["reading"] += time.process_time() - start
                return
            cpu["reading"] += time.process_time() - start
            messages[0] += len(batch)
            yield batch

    init = runloop.RunLoop.__init__

    def timed_init(self, pipeline):
        init(self, pipeline)
        self.walk = timed("walk", self.walk)

    mcap_reader.MessageStream.batches = timed_batches
    runloop.RunLoop.__init__ = timed_init
    runloop.RunLoop.run = timed("run loop", runloop.RunLoop.run)
    runner._run_batches = timed("loop", runner._run_batches)
    runner.run = timed("run", runner.run)
    with tempfile.TemporaryDirectory(prefix="omnifuse-split-") as tmp:
        args = ["replay", log, "--quiet"] + (["-o", str(Path(tmp) / "out.mcap")] if output else [])
        stdout, sys.stdout = sys.stdout, open(os.devnull, "w")  # noqa: SIM115 (the replay's own lines)
        try:
            code = main(args)
        finally:
            sys.stdout.close()
            sys.stdout = stdout
    if code != 0:
        raise SystemExit(code)
    parts = {"reading": cpu["reading"], "walk": cpu["walk"], "window": cpu["run loop"] - cpu["walk"],
             "rest of the loop": cpu["loop"] - cpu["reading"] - cpu["run loop"], "closing": cpu["run"] - cpu["loop"]}
    print(json.dumps({"messages": messages[0], **parts}))


def run_child(log: Path, output: bool, src: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run([sys.executable, __file__, "--child", str(log)] + (["-o"] if output else []),
                          capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
        raise SystemExit(f"replay_split: the replay on {src} failed: {last}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="an MCAP log omnifuse replays (e.g. tools/bench_replay.py --keep's)")
    parser.add_argument("-o", "--output", action="store_true", help="replay with an output file (-o)")
    parser.add_argument("--repeat", type=int, default=5, help="runs per source tree, best taken part by part")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR", help="another checkout's src, alternating")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(str(args.log), args.output)
        return
    if not args.log.is_file():
        raise SystemExit(f"replay_split: {args.log}: no such file")
    trees = {"now": REPO / "src"} | ({"baseline": args.baseline_src} if args.baseline_src else {})
    best: dict[str, dict[str, float]] = {tree: dict.fromkeys(PARTS, math.inf) for tree in trees}
    count = 0
    for k in range(max(1, args.repeat)):
        for tree, src in trees.items():
            print(f"run {k + 1}/{args.repeat}: {tree} ...", file=sys.stderr, flush=True)
            got = run_child(args.log, args.output, src)
            count = got["messages"]
            for part in PARTS:
                best[tree][part] = min(best[tree][part], got[part])
    print(f"\n{args.log.name}: {count:,} messages, `omnifuse replay --quiet{' -o OUT' if args.output else ''}`; "
          f"CPU us per message, best of {args.repeat} runs part by part\n")
    head = f"| {'part':<16} |" + "".join(f" {tree:>8} |" for tree in trees) + (" now / baseline |" if
                                                                             len(trees) > 1 else "")
    print(head)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|")
    for part in (*PARTS, "sum"):
        values = {tree: (sum(best[tree].values()) if part == "sum" else best[tree][part]) / max(count, 1) * 1e6
                  for tree in trees}
        line = f"| {part:<16} |" + "".join(f" {values[tree]:8.2f} |" for tree in trees)
        if len(trees) > 1:
            base = values["baseline"]
            line += f" {values['now'] / base if base > 0 else math.nan:14.3f} |"
        print(line)


if __name__ == "__main__":
    main()
