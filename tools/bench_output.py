"""Output benchmark: what ``omnifuse replay -o`` spends writing the estimates (/omnifuse/odom and /tf into MCAP).

Replays a bench log (:func:`bench_replay.build_log`: IMU 200 Hz, joint states 100 Hz, one estimate per joint-state
message, i.e. per 3 input messages) once to keep its estimates, then, each in a fresh process on one core, times
``McapSink(LogWriter(...)).on_estimate`` of every one of them and ``close`` (CPU time, best of ``--repeat``), and
the part of it no packing can save: zstd at the writer's level and its CRC-32 of the same chunks (the calls the writer
makes, on the chunks of the file written; the baseline's column uses the current writer's CRC-32 too when its
own sources have none). With ``--baseline-src DIR`` (another checkout's ``src``) the same runs on
those sources, alternating with the current ones; the files' SHA-256 are printed to show they are the same.
Sources whose sinks take blocks (``McapSink.on_estimates``: the run loop's estimates as arrays) are timed twice:
fed blocks of :data:`BLOCK` estimates, as a replay hands them (``blocks``), and estimate by estimate
(``objects``).

``--codecs`` times the chunk compressions MCAP readers know on the same chunks (zstd levels 1 to 3, lz4 as
``mcap`` writes it) and sums their sizes; ``--codecs-of FILE...`` does it on the chunks of MCAP files (replay
outputs) and exits.

``--callgrind`` counts instructions instead (valgrind's callgrind, which does not mind a busy machine: the same
count every run): per estimate, the sink's run minus the same process without the sink (importing, loading and
building the estimates), once per source tree; of it, zstd's (the functions of the zstandard extension).

    PYTHONPATH=src python tools/bench_output.py --baseline-src /tmp/old-main/src
    PYTHONPATH=src python tools/bench_output.py --minutes 2 --rounds 1        # quick
    PYTHONPATH=src python tools/bench_output.py --callgrind --baseline-src /tmp/old-main/src   # about a minute
    PYTHONPATH=src python tools/bench_output.py --codecs-of out.mcap    # compression time and size per codec
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
INPUTS_PER_ESTIMATE = 3  # bench_replay's log: 200 + 100 messages/s, one estimate per joint state
BLOCK = 150  # estimates per block fed to on_estimates: a compiled walk's on the 20-minute bench log (120k in 804)


def collect(log: Path, out: Path) -> int:
    """Replay ``log`` and save its estimates' stamps, poses and value arrays to ``out`` (npz)."""
    import numpy as np

    from omnifuse.replay import replay_log

    class Keep:
        input_roles: frozenset[str] = frozenset()

        def __init__(self) -> None:
            self.estimates: list = []

        def on_input(self, role: str, msg: object) -> None:
            pass

        def on_estimate(self, estimate: object) -> None:
            self.estimates.append(estimate)

        def close(self) -> None:
            pass

    keep = Keep()
    replay_log(log, sinks=[keep])
    es = keep.estimates
    np.savez(out, stamps=np.array([e.stamp_ns for e in es], dtype=np.int64),
             pose=np.array([(e.x, e.y, e.yaw) for e in es]), values=np.stack([e._values for e in es]))
    return len(es)


def chunks_of(path: str | Path) -> list[bytes]:
    """The uncompressed chunks of an MCAP file (zstd, lz4 or none)."""
    import lz4.frame
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    chunks = []
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                if record.compression == "zstd":
                    chunks.append(zstandard.ZstdDecompressor().decompress(
                        record.data, max_output_size=record.uncompressed_size))
                elif record.compression == "lz4":
                    chunks.append(lz4.frame.decompress(record.data))
                else:
                    chunks.append(bytes(record.data))
    return chunks


def codec_costs(chunks: list[bytes], repeat: int) -> dict[str, tuple[float, int]]:
    """Per codec: (CPU s to compress ``chunks``, best of ``repeat``; their compressed bytes). lz4 as mcap's
    writer calls it (``lz4.frame.compress`` with its defaults)."""
    import lz4.frame
    import zstandard

    calls = {f"zstd {level}": zstandard.ZstdCompressor(level=level).compress for level in (1, 2, 3)}
    calls["lz4"] = lz4.frame.compress
    out = {}
    for name, call in calls.items():
        best = float("inf")
        for _ in range(repeat):
            start = time.process_time()
            for chunk in chunks:
                call(chunk)
            best = min(best, time.process_time() - start)
        out[name] = (best, sum(len(call(chunk)) for chunk in chunks))
    return out


def print_codecs(costs: dict[str, tuple[float, int]], per: int, unit: str) -> None:
    ref_s, ref_b = costs["zstd 3"]
    print(f"| codec  | CPU us per {unit} | bytes | time / zstd 3 | size / zstd 3 |")
    print("|--------|------:|------:|------:|------:|")
    for name, (cpu, size) in costs.items():
        print(f"| {name:<6} | {cpu / per * 1e6:.2f} | {size:,} | {cpu / ref_s:.3f} | {size / ref_b:.3f} |")


def child(data: str, repeat: int, counted: str = "", feed: str = "objects", codecs: bool = False) -> None:
    """Time the sink on the saved estimates (fresh ones each repeat: their arrays are read lazily). ``counted``
    (under callgrind): ``"sink"`` only the sink's run, ``"reference"`` the same process without the sink's
    calls."""
    import zlib

    import numpy as np
    import zstandard

    from omnifuse.estimator import Estimate
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.io.sinks import McapSink

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})   # one core
    saved = np.load(data)
    stamps, pose, values = saved["stamps"].tolist(), saved["pose"].tolist(), saved["values"]
    out = data + ".out.mcap"
    best = float("inf")
    for _ in range(repeat):
        if feed == "blocks":  # as the runner hands a walk's estimates (omnifuse.estimator.emission.EstimateBlock)
            from omnifuse.estimator.emission import EstimateBlock

            rows = values.copy()
            rows[:, :3] = pose
            times = saved["stamps"]
            estimates = [EstimateBlock(times[at:at + BLOCK], rows[at:at + BLOCK], {})
                         for at in range(0, len(times), BLOCK)]
        else:
            estimates = [Estimate.of_values(s, x, y, yaw, v.copy(), {})
                         for s, (x, y, yaw), v in zip(stamps, pose, values, strict=True)]
        start = time.process_time()
        sink = McapSink(LogWriter(out))
        take = sink.on_estimates if feed == "blocks" else sink.on_estimate
        for estimate in () if counted == "reference" else estimates:
            take(estimate)
        sink.close()
        best = min(best, time.process_time() - start)
    if counted:
        os.unlink(out)
        return
    written = Path(out).read_bytes()
    chunks = chunks_of(out)
    os.unlink(out)
    from omnifuse.io import mcap_writer

    floors = {}
    level = getattr(mcap_writer, "ZSTD_LEVEL", 3)  # the writer's (mcap's default before it had one)
    for name, call in (("zstd_s", zstandard.ZstdCompressor(level=level).compress),
                       ("crc_s", getattr(mcap_writer, "crc32", zlib.crc32))):  # the writer's CRC-32
        floors[name] = float("inf")
        for _ in range(3 * repeat):
            start = time.process_time()
            for chunk in chunks:
                call(chunk)
            floors[name] = min(floors[name], time.process_time() - start)
    if codecs:
        floors["codecs"] = codec_costs(chunks, 3 * repeat)
    print(json.dumps({"estimates": len(stamps), "cpu_s": best, **floors, "bytes": len(written),
                      "sha256": hashlib.sha256(written).hexdigest()}))


def run_child(data: Path, src: Path, repeat: int, feed: str = "objects", codecs: bool = False) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run([sys.executable, __file__, "--child", str(data), "--repeat", str(repeat), "--feed", feed,
                           *(["--codecs"] if codecs else [])],
                          capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"output benchmark failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else ''}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def callgrind_costs(text: str) -> tuple[int, int]:
    """(instructions in all, of them in the zstandard extension) of a callgrind output file's text: the self
    costs (a cost line right after a ``calls=`` line is the call's inclusive cost, left out), by object
    (``ob=``; an object is named in full at its first mention, by ``ob=`` or ``cob=``)."""
    total = zstd = 0
    ob = ""
    names: dict[str, str] = {}
    after_calls = False
    for line in text.splitlines():
        if line.startswith(("ob=", "cob=")):
            key, _, name = line.partition("=")[2].partition(" ")
            if name:
                names[key] = name
            if line.startswith("ob="):
                ob = names.get(key, key)
        elif line.startswith("calls="):
            after_calls = True
        elif line[:1].isdigit() or line[:1] in "+-*":
            if after_calls:
                after_calls = False
                continue
            parts = line.split()
            if len(parts) >= 2:
                total += int(parts[1])
                if "zstandard" in ob:
                    zstd += int(parts[1])
    return total, zstd


def callgrind_child(data: Path, src: Path, counted: str, feed: str = "objects") -> tuple[int, int]:
    """(instructions in all, of them in the zstandard extension) of one child run under callgrind."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    with tempfile.TemporaryDirectory(prefix="omnifuse-callgrind-") as tmp:
        out = Path(tmp) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, __file__, "--child",
               str(data), "--repeat", "1", "--counted", counted, "--feed", feed]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        if proc.returncode != 0:
            raise SystemExit(f"callgrind run failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else ''}")
        return callgrind_costs(out.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=5.0, help="length of the bench log (default 5)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR", help="another checkout's src, side by side")
    parser.add_argument("--rounds", type=int, default=3, help="alternating processes per source tree (default 3)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per process, best taken (default 3)")
    parser.add_argument("--callgrind", action="store_true",
                        help="count instructions under valgrind's callgrind instead of timing (one run per tree)")
    parser.add_argument("--child", metavar="NPZ", help=argparse.SUPPRESS)
    parser.add_argument("--codecs", action="store_true",
                        help="also time zstd levels 1-3 and lz4 on the output's chunks, and their sizes")
    parser.add_argument("--codecs-of", nargs="+", type=Path, metavar="FILE",
                        help="time the codecs on these MCAP files' chunks (replay outputs) and exit")
    parser.add_argument("--counted", choices=("sink", "reference"), default="", help=argparse.SUPPRESS)
    parser.add_argument("--feed", choices=("objects", "blocks"), default="objects", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.repeat, args.counted, args.feed, args.codecs)
        return
    if args.codecs_of:
        for path in args.codecs_of:
            chunks = chunks_of(path)
            size = sum(len(c) for c in chunks)
            print(f"\n{path}: {len(chunks)} chunks, {size:,} bytes uncompressed")
            print_codecs(codec_costs(chunks, 3 * args.repeat), size >> 20 or 1, "MiB")
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_replay

    trees = {"now": REPO / "src"} | ({"baseline": args.baseline_src} if args.baseline_src else {})
    feeds = {name: ("blocks", "objects") if (src / "omnifuse" / "estimator" / "emission.py").read_text().count(
        "class EstimateBlock") else ("objects",) for name, src in trees.items()}
    with tempfile.TemporaryDirectory(prefix="omnifuse-bench-output-") as tmp:
        log, data = Path(tmp) / "bench.mcap", Path(tmp) / "estimates.npz"
        bench_replay.build_log(log, args.minutes)
        n = collect(log, data)
        print(f"{args.minutes:g}-minute bench log: {n:,} estimates", file=sys.stderr)
        if args.callgrind:
            counts = {}
            for name, src in trees.items():
                for feed in feeds[name]:
                    key = name if feed == "objects" else f"{name} ({feed})"
                    with_sink = callgrind_child(data, src, "sink", feed)
                    without = callgrind_child(data, src, "reference", feed)
                    counts[key] = ((with_sink[0] - without[0]) / n, (with_sink[1] - without[1]) / n)
            print("instructions per estimate (callgrind: the sink's run minus the same process without it)")
            print("| source             | per estimate | of it: zstandard |")
            print("|--------------------|-------------:|-----------------:|")
            for name, (per, zstd) in counts.items():
                print(f"| {name:<18} | {per:12,.0f} | {zstd:16,.0f} |")
            if "baseline" in counts:
                for name in [k for k in counts if k.startswith("now")]:  # beside the baseline's same feed if it has it
                    now, base = counts[name], counts.get(name.replace("now", "baseline"), counts["baseline"])
                    print(f"\n{name} / baseline: {now[0] / base[0]:.3f}; without zstandard's: "
                          f"{(now[0] - now[1]) / (base[0] - base[1]):.3f}")
            return
        best: dict[str, dict] = {}
        for _ in range(args.rounds):
            for name, src in trees.items():
                for feed in feeds[name]:
                    key = name if feed == "objects" else f"{name} ({feed})"
                    got = run_child(data, src, args.repeat, feed, args.codecs and key == "now")
                    if key not in best or got["cpu_s"] < best[key]["cpu_s"]:
                        best[key] = got
    print("CPU us per estimate (one estimate per 3 input messages); of it zstd at the writer's level and its CRC-32 of "
          "the same chunks")
    print("| source             | per estimate | per input message | of it: zstd | CRC-32 | file SHA-256     |")
    print("|--------------------|-------------:|------------------:|------------:|-------:|------------------|")
    for name, got in best.items():
        per, n = got["cpu_s"] / got["estimates"] * 1e6, got["estimates"]
        print(f"| {name:<18} | {per:12.2f} | {per / INPUTS_PER_ESTIMATE:17.2f} | {got['zstd_s'] / n * 1e6:11.2f} | "
              f"{got['crc_s'] / n * 1e6:6.2f} | {got['sha256'][:16]} |")
    if "baseline" in best:
        for name in [k for k in best if k.startswith("now")]:  # beside the baseline's same feed if it has it
            base_name = name.replace("now", "baseline") if name.replace("now", "baseline") in best else "baseline"
            ratio = best[name]["cpu_s"] / best[base_name]["cpu_s"]
            same = "the same file" if best[name]["sha256"] == best[base_name]["sha256"] else "DIFFERENT FILES"
            print(f"\n{name} / {base_name}: {ratio:.2f} ({same})")
    if "codecs" in best.get("now", {}):
        print("\nthe output's chunks compressed by each codec (best of 3 x --repeat):")
        print_codecs({k: tuple(v) for k, v in best["now"]["codecs"].items()}, best["now"]["estimates"], "estimate")


if __name__ == "__main__":
    main()
