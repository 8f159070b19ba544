"""Tuning's speed: one trial of ``omnifuse tune`` against one ``omnifuse replay`` of the same log, same run.

For each log (default: a 60 s MuJoCo circle made here with ``omnifuse simulate``, and the Jackal log when it is
present), best of ``--repeat`` after one warm-up, in this process:

- ``replay``: ``omnifuse replay LOG --quiet --json`` through the CLI's own entry point (read, decode, estimate,
  metrics against the truth where there is one),
- ``decode``: :func:`omnifuse.tune.logs.decode_log` (what ``tune`` pays once per log and process),
- ``trial``: :func:`omnifuse.tune.study.evaluate` of the start config on the decoded log (a fresh Pipeline over
  the messages, NIS bookkeeping, the objective): what every trial costs.

    PYTHONPATH=src python tools/bench_tune.py
    PYTHONPATH=src python tools/bench_tune.py LOG.mcap --vehicle V.toml --topic imu=/imu/data
"""

from __future__ import annotations

import argparse
import contextlib
import io
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
JACKAL = (REPO / "datasets" / "real" / "jackal-rl-test2.mcap",)
SCENARIO = """description = "bench_tune: a 60 s circle"
vehicle = "{vehicle}"
duration_s = 60.0
seed = 3
[[commands]]
at_s = 1.0
twist = [0.15, 0.0, 0.25]
[[commands]]
at_s = 57.0
twist = [0.0, 0.0, 0.0]
"""


def best(fn, repeat: int) -> float:
    fn()  # warm-up: numba's compiled kernels, caches
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench(log: Path, vehicle: str | None, topics: list[str], repeat: int) -> dict:
    from omnifuse.cli import main
    from omnifuse.config import load_config
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.tune.logs import LogSource, decode_log, load_logs
    from omnifuse.tune.study import EvalTask, evaluate

    replay_args = ["replay", str(log), "--quiet", "--json"] + (["--vehicle", vehicle] if vehicle else [])
    replay_args += [x for t in topics for x in ("--topic", t)]

    def replay() -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(replay_args) == 0

    config = load_config(None)
    config = type(config)(topics=apply_topic_overrides(config.topics, topics), filter=config.filter)
    source = LogSource((str(log),), config.topics, vehicle)
    decoded = load_logs(source, warn=False)[0]
    objective = "ate" if decoded.truth is not None else "nis"
    task = EvalTask(source, config, objective)
    return {"log": log.name, "duration_s": decoded.duration_s, "messages": len(decoded.messages),
            "replay_s": best(replay, repeat), "decode_s": best(lambda: decode_log(str(log), config.topics, vehicle),
                                                                repeat),
            "trial_s": best(lambda: evaluate(task, {}, (0,)), repeat), "objective": objective}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("logs", nargs="*", type=Path)
    parser.add_argument("--vehicle")
    parser.add_argument("--topic", action="append", default=[])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.logs:
            runs = [(log, args.vehicle, args.topic) for log in args.logs]
        else:
            scenario = Path(tmp) / "circle-60s.toml"
            scenario.write_text(SCENARIO.format(vehicle=(REPO / "datasets/vehicles/paper-omnitrack.toml").as_posix()))
            out = Path(tmp) / "circle-60s.mcap"
            subprocess.run([sys.executable, "-m", "omnifuse", "simulate", str(scenario), "-o", str(out)], check=True,
                           capture_output=True)
            runs = [(out, None, [])]
            jackal = next((p for p in JACKAL if p.is_file()), None)
            if jackal:
                runs.append((jackal, str(REPO / "datasets/vehicles/twist-robot.toml"), ["imu=/imu/data"]))
        rows = [bench(log, vehicle, topics, args.repeat) for log, vehicle, topics in runs]
    print(f"best of {args.repeat}, one process; trial = a fresh Pipeline over the decoded messages + objective")
    print(f"{'log':<24} {'log s':>6} {'msgs':>6} {'replay s':>9} {'decode s':>9} {'trial s':>8} {'trial/replay':>12}")
    for r in rows:
        print(f"{r['log']:<24} {r['duration_s']:6.1f} {r['messages']:6d} {r['replay_s']:9.3f} {r['decode_s']:9.3f} "
              f"{r['trial_s']:8.3f} {r['trial_s'] / r['replay_s']:12.2f}  ({r['objective']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
