"""Replay benchmark: decoding and end-to-end replay of a long log, side by side with mcap-ros2-support.

Builds a log of ``--minutes`` (default 60) of a 4-track vehicle driving a circle: IMU at 200 Hz and joint states at
100 Hz (1.08 million messages for an hour), then measures, each in a fresh process on one core:

- ``mcap-ros2 decode``: mcap's reader with mcap-ros2-support's decoder (the baseline),
- ``omnifuse decode``: ``omnifuse.io.mcap_reader.read_log(...).messages()`` (messages as omnifuse dataclasses),
- ``replay, no output``: ``omnifuse replay IN`` in-process (read and estimate: the pipeline's share),
- ``omnifuse replay``: ``omnifuse replay IN -o OUT`` in-process (read, Pipeline, write /omnifuse/odom and /tf),

as messages/s, multiples of real time and peak resident memory; and the same for a ``--memory-minutes`` log (default
10), to show that peak memory does not grow with the log's length. A replay of a 30 s log on each source tree comes
first, untimed, so that a compile of numba's kernels (after a change to them) lands in no measure. Each omnifuse
measure runs ``--repeat`` times (default 3, fresh processes, one after the other) and the table gives the best CPU
time (as ``timeit`` does: on a shared machine the noise only adds), with the spread of the runs beside it;
mcap-ros2's decode runs once (it is 15x slower and only the scale). The CPU time per message is then split into
decoding (``omnifuse decode``), estimation (``replay, no output`` minus decoding) and output (``omnifuse replay``
minus ``replay, no output``). With ``--baseline-src DIR`` (another checkout's ``src``, e.g. the code before a
change) the decode and the two replay measures also run on those sources, alternating with the current ones, and a
second table gives them and the same split per message, with their ratio.

    PYTHONPATH=src python tools/bench_replay.py                  # the full hour (about 2-3 minutes)
    PYTHONPATH=src python tools/bench_replay.py --minutes 2 --memory-minutes 1   # quick
    PYTHONPATH=src python tools/bench_replay.py --minutes 5 --memory-minutes 0 --baseline-src /tmp/old-main/src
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
VEHICLE = REPO / "datasets" / "vehicles" / "paper-omnitrack.toml"
IMU_HZ, JOINT_HZ = 200, 100


def build_log(path: Path, minutes: float) -> int:
    """A circle at 0.3 m/s with a slow turn; exact kinematics (the benchmark is about I/O, not accuracy)."""
    from omnifuse.geometry import quat_from_rpy
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.kinematics import inverse, track_speeds_to_motor_rates
    from omnifuse.messages import ZERO9, Imu, JointState
    from omnifuse.vehicle import load_vehicle

    vehicle = load_vehicle(VEHICLE)
    vx, vy, omega = 0.3, 0.05, 0.1
    rates = tuple(float(r) for r in track_speeds_to_motor_rates(inverse(vehicle, vx, vy, omega), vehicle))
    names = vehicle.track_names
    t0 = 1_700_000_000_000_000_000
    step = 1_000_000_000 // IMU_HZ
    steps = int(minutes * 60 * IMU_HZ)
    n = 0
    with LogWriter(path, vehicle=vehicle, metadata={"benchmark": {"minutes": str(minutes)}}) as log:
        for k in range(steps):
            stamp = t0 + k * step
            t = k / IMU_HZ
            yaw = omega * t
            log.write("/imu", Imu(stamp, "base_link", quat_from_rpy(0.0, 0.0, math.remainder(yaw + 0.3, math.tau)),
                                  (1e-4,) + (0.0,) * 8, (0.0, 0.0, omega), ZERO9, (0.0, 0.0, 9.81), ZERO9))
            n += 1
            if k % (IMU_HZ // JOINT_HZ) == 0:
                log.write("/joint_states", JointState(stamp, names, tuple(r * t for r in rates), rates))
                n += 1
    return n


# ----------------------------------------------------------------------------------- measurements (child process)
def measure_mcap_ros2(path: str) -> int:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    with open(path, "rb") as f:
        for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n += 1
    return n


def measure_omnifuse_decode(path: str) -> int:
    from omnifuse.io.mcap_reader import read_log

    return sum(1 for _ in read_log(path).messages())


def measure_replay_no_output(path: str) -> int:
    from omnifuse.cli import main

    code = main(["replay", path, "--quiet", "--json"])
    if code != 0:
        raise SystemExit(code)
    return -1


def measure_replay(path: str) -> int:
    from omnifuse.cli import main

    out = path + ".replayed.mcap"
    try:
        code = main(["replay", path, "-o", out, "--quiet", "--json"])
        if code != 0:
            raise SystemExit(code)
    finally:
        if os.path.exists(out):
            os.unlink(out)
    return -1


MEASURES = {"mcap-ros2 decode": measure_mcap_ros2, "omnifuse decode": measure_omnifuse_decode,
            "replay, no output": measure_replay_no_output, "omnifuse replay": measure_replay}


def child(name: str, path: str) -> None:
    import resource

    import omnifuse.estimator  # noqa: F401  (imports outside the timing, for every measure alike)

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})   # one core
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    cpu_start = time.process_time()
    stdout = sys.stdout
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 (replay prints its JSON summary)
    try:
        count = MEASURES[name](path)
    finally:
        sys.stdout.close()
        sys.stdout = stdout
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"count": count, "wall_s": wall, "cpu_s": cpu, "peak_rss_kb": peak,
                      "rss_after_imports_kb": rss_before}))


def run_child(name: str, path: Path, src: Path = REPO / "src") -> dict:
    """One measure in a fresh process that imports omnifuse from ``src``."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run([sys.executable, __file__, "--child", name, str(path)], capture_output=True, text=True,
                          env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{name} failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the main log (default 60)")
    parser.add_argument("--memory-minutes", type=float, default=10.0,
                        help="length of the shorter log for the memory comparison (default 10; 0 skips it)")
    parser.add_argument("--keep", metavar="DIR", help="keep the generated logs in DIR (reused when present)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR",
                        help="another checkout's src directory: its replay measured side by side")
    parser.add_argument("--rounds", type=int, default=2,
                        help="with --baseline-src: alternating runs per source tree, best taken (default 2)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs of each omnifuse measure for the first table, best CPU time taken (default 3)")
    parser.add_argument("--child", nargs=2, metavar=("MEASURE", "LOG"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
        return
    directory = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="omnifuse-bench-"))
    directory.mkdir(parents=True, exist_ok=True)
    lengths = [args.minutes] + ([args.memory_minutes] if args.memory_minutes > 0 else [])
    results: dict[float, dict[str, dict]] = {}
    warm_up(directory, [REPO / "src"] + ([args.baseline_src] if args.baseline_src else []))
    for minutes in lengths:
        path = directory / f"bench-{minutes:g}min.mcap"
        if not path.exists():
            print(f"building a {minutes:g}-minute log ({int(minutes * 60 * (IMU_HZ + JOINT_HZ)):,} messages) ...",
                  file=sys.stderr, flush=True)
            start = time.perf_counter()
            messages = build_log(path, minutes)
            print(f"  {messages:,} messages, {path.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - start:.1f} s",
                  file=sys.stderr, flush=True)
        results[minutes] = {}
        for name in MEASURES:
            runs = 1 if name == "mcap-ros2 decode" else max(1, args.repeat)
            got = []
            for k in range(runs):
                print(f"{minutes:g} min: {name} ({k + 1}/{runs}) ...", file=sys.stderr, flush=True)
                got.append(run_child(name, path))
            results[minutes][name] = best_of(got)
    side = side_by_side(directory / f"bench-{args.minutes:g}min.mcap", args) if args.baseline_src else None
    if not args.keep:
        for p in directory.glob("*.mcap"):
            p.unlink()
        directory.rmdir()
    report(results, lengths)
    if side:
        report_side_by_side(side, int(args.minutes * 60 * (IMU_HZ + JOINT_HZ)))


SIDE_BY_SIDE = ("omnifuse decode", "replay, no output", "omnifuse replay")
WARM_UP_MINUTES = 0.5  # 9 000 messages: enough for backend "auto" to take numba (replay.SHORT_LOG_MESSAGES)


def warm_up(directory: Path, trees: list[Path]) -> None:
    """One untimed replay of a short log on each source tree first: numba's cache of the kernels written where a
    tree's sources changed (a compile costs about 30 s CPU and 390 MB, which would otherwise land in a measure)."""
    path = directory / f"bench-{WARM_UP_MINUTES:g}min.mcap"
    if not path.exists():
        build_log(path, WARM_UP_MINUTES)
    for src in trees:
        print(f"warming up numba's cache of {src} ...", file=sys.stderr, flush=True)
        run_child("replay, no output", path, src)


def best_of(runs: list[dict]) -> dict:
    """The run with the least CPU time, with every run's CPU seconds (``cpu_runs``) and the largest peak memory
    of them (memory is not noise: it is reported at its worst)."""
    best = dict(min(runs, key=lambda r: r["cpu_s"]))
    best["cpu_runs"] = [r["cpu_s"] for r in runs]
    best["peak_rss_kb"] = max(r["peak_rss_kb"] for r in runs)
    return best


def split(cpu: dict[str, float]) -> dict[str, float]:
    """CPU seconds of decoding, estimation and output, from the decode and the two replay measures."""
    return {"decoding": cpu["omnifuse decode"], "estimation": cpu["replay, no output"] - cpu["omnifuse decode"],
            "output": cpu["omnifuse replay"] - cpu["replay, no output"]}


def side_by_side(path: Path, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """CPU seconds of the decode and replay measures, current sources and ``--baseline-src`` alternating, best of
    rounds."""
    trees = {"now": REPO / "src", "baseline": args.baseline_src}
    best: dict[str, dict[str, float]] = {name: dict.fromkeys(trees, math.inf) for name in SIDE_BY_SIDE}
    for round_ in range(args.rounds):
        for name in SIDE_BY_SIDE:
            for tree, src in trees.items():
                print(f"side by side {round_ + 1}/{args.rounds}: {name}, {tree} ...", file=sys.stderr, flush=True)
                best[name][tree] = min(best[name][tree], run_child(name, path, src)["cpu_s"])
    return best


def report_side_by_side(best: dict[str, dict[str, float]], messages: int) -> None:
    print(f"\nside by side with the baseline sources ({messages:,} messages; CPU us per message, best of the "
          "alternating rounds)\n")
    print(f"| {'measure':<18} | {'now':>8} | {'baseline':>8} | {'now / baseline':>14} |")
    print(f"|{'-' * 20}|{'-' * 10}|{'-' * 10}|{'-' * 16}|")
    parts = {tree: split({name: row[tree] for name, row in best.items()}) for tree in ("now", "baseline")}
    rows = [*best.items(), *((f"  {part}", {tree: parts[tree][part] for tree in parts}) for part in parts["now"])]
    for name, row in rows:
        now, base = row["now"] / messages * 1e6, row["baseline"] / messages * 1e6
        print(f"| {name:<18} | {now:8.2f} | {base:8.2f} | {now / base if base > 0 else math.nan:14.3f} |")
    print("\n(decoding: omnifuse decode; estimation: replay without output minus decoding; output: replay with -o "
          "minus replay without output)")


def report(results: dict[float, dict[str, dict]], lengths: list[float]) -> None:
    main_len = lengths[0]
    messages = int(main_len * 60 * (IMU_HZ + JOINT_HZ))
    rows = results[main_len]
    base = rows["mcap-ros2 decode"]["cpu_s"]
    decode = rows["omnifuse decode"]["cpu_s"]
    repeats = max(len(row.get("cpu_runs", [0])) for row in rows.values())
    print(f"\nreplay benchmark: {main_len:g}-minute log, {messages:,} messages (IMU {IMU_HZ} Hz, joint states "
          f"{JOINT_HZ} Hz), one core; rates from CPU time (the machine is shared: wall time shown too), the best of "
          f"{repeats} runs of each omnifuse measure\n")
    header = (f"| {'measure':<18} | {'CPU s':>6} | {'runs, CPU s':>17} | {'wall s':>6} | {'messages/s':>10} | "
              f"{'x real time':>11} | {'vs mcap-ros2':>12} | {'vs omnifuse decode':>18} | {'peak RSS MB':>11} |")
    for minutes in lengths[1:]:
        header += f" {'peak RSS MB (' + format(minutes, 'g') + ' min)':>22} |"
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    for name, row in rows.items():
        cpu = row["cpu_s"]
        spread = "-".join(f"{c:.2f}" for c in (min(row.get("cpu_runs", [cpu])), max(row.get("cpu_runs", [cpu]))))
        line = (f"| {name:<18} | {cpu:6.2f} | {spread:>17} | {row['wall_s']:6.2f} | {messages / cpu:10,.0f} | "
                f"{main_len * 60 / cpu:11,.0f} | {base / cpu:11.2f}x | {cpu / decode:17.2f}x | "
                f"{row['peak_rss_kb'] / 1024:11.1f} |")
        for minutes in lengths[1:]:
            line += f" {results[minutes][name]['peak_rss_kb'] / 1024:22.1f} |"
        print(line)
    print("\n'vs mcap-ros2': speed-up over mcap-ros2-support's decoding; 'vs omnifuse decode': time relative to "
          "omnifuse's own decoding (issue 12's target: <= 3x with -o); real time = log duration / CPU time "
          "(targets: >= 300x with -o, >= 500x without output).")
    pairs = list(zip(rows["omnifuse replay"].get("cpu_runs", []), rows["omnifuse decode"].get("cpu_runs", []),
                     strict=False))
    if len(pairs) > 1:  # the same ratio run by run (the k-th replay over the k-th decode): how far the noise moves it
        ratios = [r / d for r, d in pairs]
        print(f"\n'omnifuse replay' over 'omnifuse decode' run by run: {min(ratios):.2f}x-{max(ratios):.2f}x "
              f"({len(ratios)} pairs)")
    parts = split({name: row["cpu_s"] for name, row in rows.items()})
    print("\nCPU us per message: " + ", ".join(f"{part} {cpu / messages * 1e6:.2f}" for part, cpu in parts.items())
          + " (estimation: replay without output minus decoding; output: replay with -o minus replay without)")


if __name__ == "__main__":
    main()
