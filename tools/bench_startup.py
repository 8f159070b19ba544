"""Start-up benchmark: wall and CPU time of short ``omnifuse`` commands (fresh processes) beside ``python -c pass``.

Measures, best of ``--rounds`` (each round runs every command once, in turn, so that a busy moment hits all alike):

- ``python -c pass``: the interpreter alone (the floor every command pays),
- ``omnifuse --version``: the command line's own start-up (argparse, the command modules),
- ``omnifuse replay LOG``: a replay of a generated ``--seconds`` log (default 10: IMU 200 Hz, joint states 100 Hz,
  ``tools/bench_replay.py``'s ``build_log``) on the default path (``backend = "auto"``: a short log runs on numpy),
- the same with ``OMNIFUSE_NUMBA=0`` (numba hidden: the core install) and with ``--numba`` the replay with
  ``[filter] backend = "numba"`` forced (numba's start-up: loading the cached kernels).

``omnifuse`` runs as its console script does (``omnifuse.cli.main``) with ``PYTHONPATH`` set to the sources
measured. Python's bytecode cache is warm, as after a user's first run: every child writes and reads its ``.pyc``
files under one temporary ``PYTHONPYCACHEPREFIX`` (so a read-only baseline tree is cached too), whatever
``PYTHONDONTWRITEBYTECODE`` says; ``--no-bytecode`` measures without (every module compiled from source at every
start, which costs ``omnifuse replay`` about 80 ms more).

With ``--baseline-src DIR`` (another checkout's ``src``, e.g. the code before a change) every omnifuse command
also runs on those sources, alternating with the current ones, and the table gives both and their ratio.
``--imports`` adds the import time of the replay's modules alone (``import omnifuse.cli, omnifuse.replay``, and
numpy alone), measured the same way.

    PYTHONPATH=src python tools/bench_startup.py --baseline-src /tmp/old-main/src
    PYTHONPATH=src python tools/bench_startup.py --rounds 15 --numba --imports
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = "import sys; from omnifuse.cli import main; sys.exit(main())"  # what the console script runs


def build(path: Path, seconds: float, config: Path) -> int:
    """The bench log (``tools/bench_replay.py``'s) of ``seconds``, and a config forcing the numba backend."""
    sys.path.insert(0, str(REPO / "tools"))
    from bench_replay import build_log

    config.write_text('[filter]\nbackend = "numba"\n')
    return build_log(path, seconds / 60.0)


def timed(argv: list[str], src: Path | None, env_extra: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one run of ``argv`` (its output discarded; it must succeed)."""
    env = dict(os.environ, **env_extra)
    env.pop("PYTHONPATH", None)
    if "PYTHONPYCACHEPREFIX" in env_extra:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.decode()[-500:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def commands(log: Path, config: Path, args: argparse.Namespace) -> list[tuple[str, list[str], dict[str, str], bool]]:
    """(name, argv, extra environment, runs omnifuse's sources) of every measure."""
    py = sys.executable
    rows = [("python -c pass", [py, "-c", "pass"], {}, False),
            ("omnifuse --version", [py, "-c", CLI, "--version"], {}, True),
            (f"omnifuse replay ({args.seconds:g} s log)", [py, "-c", CLI, "replay", str(log), "--quiet"], {}, True),
            ("  the same, OMNIFUSE_NUMBA=0", [py, "-c", CLI, "replay", str(log), "--quiet"],
             {"OMNIFUSE_NUMBA": "0"}, True)]
    if args.numba:
        rows.append(("  backend = numba forced", [py, "-c", CLI, "replay", str(log), "--quiet", "--config",
                                                  str(config)], {}, True))
    if args.imports:
        rows += [("import numpy", [py, "-c", "import numpy"], {}, False),
                 ("import omnifuse.cli, .replay", [py, "-c", "import omnifuse.cli, omnifuse.replay"], {}, True)]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the replayed log (default 10)")
    parser.add_argument("--rounds", type=int, default=9, help="runs of every command, best taken (default 9)")
    parser.add_argument("--baseline-src", type=Path, metavar="DIR", help="another checkout's src, measured alike")
    parser.add_argument("--numba", action="store_true", help="also the replay with the numba backend forced")
    parser.add_argument("--imports", action="store_true", help="also the import time of numpy and the replay")
    parser.add_argument("--no-bytecode", action="store_true",
                        help="no .pyc cache (PYTHONDONTWRITEBYTECODE=1): every module compiled at every start")
    args = parser.parse_args()
    trees: dict[str, Path] = {"now": REPO / "src"}
    if args.baseline_src is not None:
        trees["baseline"] = args.baseline_src.resolve()
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        log, config = Path(tmp) / "bench.mcap", Path(tmp) / "numba.toml"
        messages = build(log, args.seconds, config)
        rows = commands(log, config, args)
        pyc = str(Path(tmp) / "pyc")
        cache = {"PYTHONDONTWRITEBYTECODE": "1"} if args.no_bytecode else {"PYTHONPYCACHEPREFIX": pyc}
        rows = [(name, argv, {**extra, **cache}, ours) for name, argv, extra, ours in rows]
        for _name, argv, extra, _ in rows:  # a warm-up round: .pyc files and numba's cache written, disk cache warm
            for src in trees.values():
                timed(argv, src, extra)
        best: dict[tuple[str, str], tuple[float, float]] = {}
        for _ in range(args.rounds):
            for name, argv, extra, ours in rows:
                for tree, src in trees.items():
                    if not ours and tree != "now":
                        continue
                    wall, cpu = timed(argv, src, extra)
                    old = best.get((name, tree), (float("inf"), float("inf")))
                    best[(name, tree)] = (min(old[0], wall), min(old[1], cpu))
    print(f"start-up: a {args.seconds:g} s log ({messages:,} messages), best of {args.rounds} rounds; wall and CPU "
          f"[s] of each command in a fresh process; {'no' if args.no_bytecode else 'a warm'} bytecode cache")
    head = f"| {'command':<30} | {'wall':>6} | {'CPU':>6} |"
    if "baseline" in trees:
        head += f" {'base wall':>9} | {'base CPU':>8} | {'wall now/base':>13} |"
    print(head)
    print("|" + "|".join("-" * (len(cell)) for cell in head.split("|")[1:-1]) + "|")
    for name, _, _, ours in rows:
        wall, cpu = best[(name, "now")]
        line = f"| {name:<30} | {wall:6.3f} | {cpu:6.3f} |"
        if "baseline" in trees:
            if ours:
                bw, bc = best[(name, "baseline")]
                line += f" {bw:9.3f} | {bc:8.3f} | {wall / bw:13.2f} |"
            else:
                line += f" {'':>9} | {'':>8} | {'':>13} |"
        print(line)


if __name__ == "__main__":
    main()
