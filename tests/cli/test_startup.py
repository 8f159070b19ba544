"""The command line's start-up: only the named command's module is loaded, ``--version`` loads none (nor numpy),
and OpenBLAS is held to one thread unless the environment says otherwise (each in a fresh interpreter)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from omnifuse.cli import all_commands, build_parser, commands_needed

SRC = Path(__file__).resolve().parents[2] / "src"

PROBE = """
import json, os, sys
from omnifuse.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps({"commands": sorted(m for m in sys.modules if m.startswith("omnifuse.cli.cmd_")),
                  "numpy": "numpy" in sys.modules, "openblas": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""


def probe(*args: str, env: dict[str, str] | None = None) -> dict:
    environ = {k: v for k, v in os.environ.items()
               if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    environ.update(env or {}, PYTHONPATH=str(SRC))
    done = subprocess.run([sys.executable, "-c", PROBE, *args], env=environ, capture_output=True, text=True,
                          timeout=60, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(("args", "expected"), [
    (["replay", "in.mcap", "-o", "out.mcap"], ["replay"]),
    (["log", "info", "x.mcap"], ["log"]),
    (["--version"], []),
    (["--help", "replay"], None),
    (["replay", "--help"], ["replay"]),
    (["-h"], None),
    (["replya", "x.mcap"], None),   # no command: the error lists them all
    (["no-such.thing"], None),
    ([], None),
])
def test_the_parser_is_built_with_the_commands_the_arguments_need(args, expected):
    assert commands_needed(args) == expected


def test_every_command_module_registers_the_command_of_its_name():
    parser = build_parser()
    choices = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices
    assert sorted(choices) == all_commands()
    assert "replay" in choices and len(choices) >= 5


def test_version_loads_no_command_module_nor_numpy():
    seen = probe("--version")
    assert seen["commands"] == [] and seen["numpy"] is False


def test_a_command_loads_its_own_module_only():
    seen = probe("kinematics", "--help")
    assert seen["commands"] == ["omnifuse.cli.cmd_kinematics"]
    seen = probe("--help")
    assert len(seen["commands"]) == len(all_commands())


def test_openblas_is_held_to_one_thread_unless_the_environment_says_otherwise():
    assert probe("--version")["openblas"] == "1"
    assert probe("--version", env={"OPENBLAS_NUM_THREADS": "3"})["openblas"] == "3"
    assert probe("--version", env={"OMP_NUM_THREADS": "2"})["openblas"] is None  # the user's choice stands
