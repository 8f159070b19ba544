"""The ``omnifuse`` command line: one thin module per command (``cmd_*.py``), found at start-up.

Each command module defines ``register(subparsers)``, which adds its parser and sets ``run=`` to a function
taking the parsed arguments and returning the exit code. Heavy imports (MuJoCo, Rerun, Dask) stay inside the
command functions, so ``omnifuse --help`` is fast and the core install runs without the extras. A command line
that names a command loads only that command's module (``omnifuse replay`` does not build nine other parsers),
and ``--version`` none; ``--help`` before the command, or a word that is no command, loads them all.

Start-up: OpenBLAS (numpy's BLAS) starts one thread per core at ``import numpy``, which costs a short run more
than it could ever save: every matrix here is 10 x 10 or smaller, below OpenBLAS's threading threshold, so one
thread computes exactly what several would. :func:`main` sets ``OPENBLAS_NUM_THREADS=1`` before the command's
modules import numpy, unless the environment already sets a thread count (``tools/bench_startup.py`` measures it).

Errors: an :class:`~omnifuse.errors.OmnifuseError` (bad input) prints one line ``omnifuse: error: ...`` and
exits 2; any other exception prints one line ``omnifuse: internal error: ...`` and exits 70
(``OMNIFUSE_DEBUG=1`` shows the traceback). Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from omnifuse import __version__
from omnifuse.errors import OmnifuseError
from omnifuse.text import printable

EXIT_USAGE = 2
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line, like every other omnifuse error, and lets an option with an
    optional value (``--align [none|start|se2]``) stand bare before a positional (``--align est.mcap``)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"omnifuse: error: {self.prog}: {printable(message)} (see --help)\n")

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        return super().parse_known_args(self._bare_values(sys.argv[1:] if args is None else list(args)), namespace)

    def _bare_values(self, args: list[str]) -> list[str]:
        """``--opt WORD`` -> ``--opt=CONST`` for an option of ``nargs="?"`` with choices when WORD is none of them
        nor a near miss of one: argparse would take the positional as the option's value and refuse it. A near miss
        that is no path (``--align strat``) stays, to be refused as an invalid choice rather than read as a file."""
        bare = {opt: a for a in self._actions if a.option_strings and a.nargs == "?" and a.choices is not None
                and a.const is not None for opt in a.option_strings}
        if not bare:
            return args
        out = list(args)
        for i, token in enumerate(args[:-1]):
            if token == "--":
                break
            action = bare.get(token)
            word = args[i + 1]
            if action is None or word.startswith("-") or word in action.choices:  # type: ignore[operator]
                continue
            import difflib  # only here: an option of optional value before a word

            path_like = os.path.exists(word) or any(c in word for c in "./\\")  # start.mcap is a file name
            choices = [str(c).lower() for c in action.choices]  # type: ignore[union-attr]
            if path_like or not difflib.get_close_matches(word.lower(), choices, n=1, cutoff=0.6):
                out[i] = f"{token}={action.const}"
        return out


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``omnifuse`` parser with the commands named (their modules ``cmd_<name>``), or all of them (None)."""
    parser = _Parser(
        prog="omnifuse",
        description="State estimation for omnidirectional tracked vehicles (Fieden 2025 kinematics + EKF).",
    )
    parser.add_argument("--version", action="version", version=f"omnifuse {__version__}")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    for name in all_commands() if commands is None else commands:
        importlib.import_module(f"{__name__}.cmd_{name}").register(subparsers)
    return parser


def all_commands() -> list[str]:
    """Every command's name, in order (a module ``cmd_<name>.py`` of this package each)."""
    import pkgutil

    package = sys.modules[__name__]
    return sorted(info.name[4:] for info in pkgutil.iter_modules(package.__path__) if info.name.startswith("cmd_"))


def commands_needed(args: Sequence[str]) -> list[str] | None:
    """The commands the parser needs for ``args``: the one they name, none for ``--version``, or all (None) for
    ``--help`` before the command or a first word that is no command (the error then lists them)."""
    import importlib.util

    for token in args:
        if token in ("-h", "--help") or token == "--":
            return None
        if token == "--version":
            return []
        if token.startswith("-"):
            continue
        if token.isidentifier() and importlib.util.find_spec(f"{__name__}.cmd_{token}") is not None:
            return [token]
        return None
    return None


_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _one_blas_thread() -> None:
    """OpenBLAS on one thread (see the module docstring), unless the environment sets any of its thread counts
    (OpenBLAS reads its own variable before OMP_NUM_THREADS, so setting it would override a user's choice). Done
    by :func:`main`, before the command's modules import numpy, so importing this package as a library leaves
    the process's environment alone."""
    if not any(name in os.environ for name in _THREAD_VARIABLES):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


def main(argv: Sequence[str] | None = None) -> int:
    _one_blas_thread()
    args_list = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(commands_needed(args_list))
    args = parser.parse_args(args_list)
    run = getattr(args, "run", None)
    if run is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(run(args) or 0)
    except OmnifuseError as exc:
        print(f"omnifuse: error: {printable(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("omnifuse: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return 0
    except Exception as exc:  # the last line of defence: never a traceback for a user
        if os.environ.get("OMNIFUSE_DEBUG"):
            raise
        print(f"omnifuse: internal error: {type(exc).__name__}: {printable(str(exc))} (OMNIFUSE_DEBUG=1 shows "
              "where)",
              file=sys.stderr)
        return EXIT_INTERNAL
