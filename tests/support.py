"""Test support importable from every test module (``from support import run_omnifuse, REPO``)."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VEHICLES = REPO / "datasets" / "vehicles"

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


def cli_env() -> dict[str, str]:
    """The environment for running ``python -m omnifuse`` from this checkout, installed or not."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("RERUN_ANALYTICS", "0")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def run_omnifuse(*args: str, timeout: float = 120, cwd: Path | None = None,
                 input: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run the command line in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "omnifuse", *map(str, args)], capture_output=True, text=True,
        timeout=timeout, env=cli_env(), cwd=cwd or REPO, input=input,
    )


def run_main(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the command line in this process (``omnifuse.cli.main``), its stdout and stderr captured: the same
    code, exit code and output as :func:`run_omnifuse` without an interpreter's start-up (~0.3 s a run), for
    tests about what a command does rather than about the process (each command keeps real subprocess runs).
    The environment is left as it was (``main`` sets OpenBLAS's thread count for its process)."""
    from omnifuse.cli import main

    argv = [str(a) for a in args]
    environ = dict(os.environ)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's usage errors and --help
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if isinstance(exc.code, str):
                print(exc.code, file=sys.stderr)
        finally:
            os.environ.clear()
            os.environ.update(environ)
    _unbind_log_handlers(out, err)
    return subprocess.CompletedProcess(["omnifuse", *argv], code, out.getvalue(), err.getvalue())


def _unbind_log_handlers(*captured: io.StringIO) -> None:
    """Point the logging handlers made during a :func:`run_main` (a library's default stderr handler, e.g.
    Optuna's) back at the real stderr: they took the captured stream, which nothing reads afterwards."""
    import logging

    loggers = [logging.getLogger(), *(x for x in logging.Logger.manager.loggerDict.values()
                                      if isinstance(x, logging.Logger))]
    for logger in loggers:
        for handler in logger.handlers:
            if isinstance(handler, logging.StreamHandler) and handler.stream in captured:
                handler.setStream(sys.stderr)
