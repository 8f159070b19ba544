"""Benchmark of replaying many logs at once: ``omnifuse replay LOG... --out-dir DIR`` with 1 and 2 workers.

Builds ``--logs`` (default 20) small logs of ``--seconds`` (default 10) each (the circle of
tools/bench_replay.py: IMU at 200 Hz, joint states at 100 Hz), replays one first to warm numba's cache, then
replays all of them with ``--workers 1`` and with ``--workers 2`` (each run a fresh command into an empty
directory) and prints both wall times side by side with the speed-up. Not a test: the figure depends on the
machine and on what else runs on it (on a shared 2-core machine, expect less than 2x).

    PYTHONPATH=src python tools/bench_replay_many.py
    PYTHONPATH=src python tools/bench_replay_many.py --logs 8 --seconds 5    # quick
    PYTHONPATH=src python tools/bench_replay_many.py --dask                  # also on a Dask LocalCluster
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_replay import REPO, build_log


def replay(logs: list[Path], out_dir: Path, workers: int, scheduler: str | None = None) -> tuple[float, float, dict]:
    """Wall time and CPU time (the command and its worker processes) of one ``replay --out-dir`` run."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), os.environ.get("PYTHONPATH", "")])}
    cpu0 = _children_cpu()
    start = time.perf_counter()
    where = ["--scheduler", scheduler] if scheduler else ["--workers", str(workers)]
    command = [sys.executable, "-m", "omnifuse", "replay", *map(str, logs), "--out-dir", str(out_dir), *where,
               "--json", "--quiet"]
    proc = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"replay {' '.join(where)} failed: {proc.stderr.strip()}")
    return wall, _children_cpu() - cpu0, json.loads(proc.stdout)


def _dask(logs: list[Path], out_dir: Path) -> float:
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      protocol="tcp", host="127.0.0.1") as cluster:
        replay(logs[:2], out_dir / "warm", 0, cluster.scheduler_address)
        wall, _cpu, summary = replay(logs, out_dir / "run", 0, cluster.scheduler_address)
    assert summary["counts"]["ok"] == len(logs)
    return wall


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--logs", type=int, default=20, help="how many logs (default 20)")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each log [s] (default 10)")
    parser.add_argument("--dask", action="store_true",
                        help="also on a Dask LocalCluster of 2 worker processes (CPU time: the command's only)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="omnifuse-bench-many-") as tmp:
        tmp_path = Path(tmp)
        first = tmp_path / "log-00.mcap"
        messages = build_log(first, args.seconds / 60.0)
        logs = [first]
        for i in range(1, args.logs):
            logs.append(tmp_path / f"log-{i:02d}.mcap")
            logs[-1].write_bytes(first.read_bytes())
        replay(logs[:1], tmp_path / "warm", 1)
        load = os.getloadavg()[0]
        w1, c1, s1 = replay(logs, tmp_path / "one", 1)
        w2, c2, s2 = replay(logs, tmp_path / "two", 2)
        dask = _dask(logs, tmp_path / "dask") if args.dask else None
    assert s1["counts"]["ok"] == s2["counts"]["ok"] == args.logs
    print(f"{args.logs} logs of {args.seconds:g} s ({messages} messages each), {os.cpu_count()} CPUs")
    print(f"{'':<26} {'1 worker':>10} {'2 workers':>10}")
    print(f"{'wall time of the command':<26} {w1:9.2f}s {w2:9.2f}s")
    print(f"{'CPU time (all processes)':<26} {c1:9.2f}s {c2:9.2f}s")
    print(f"{'logs per second (wall)':<26} {args.logs / w1:10.2f} {args.logs / w2:10.2f}")
    print(f"load average before the runs: {load:.1f} (a loaded machine cannot give 2 workers 2 cores)")
    print(f"speed-up with 2 workers: {w1 / w2:.2f}x")
    if dask is not None:
        print(f"Dask LocalCluster, 2 worker processes: {dask:.2f} s wall ({w1 / dask:.2f}x one local worker; "
              "the cluster was started and warmed by one log before)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
