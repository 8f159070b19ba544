"""Every command prints its warnings in one form, the documented ``omnifuse: warning: ...`` (docs/contract.md)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from support import REPO, run_omnifuse

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"
WARNING = re.compile(r"^[\w .-]*: warning: ")


@pytest.fixture(scope="module")
def cut_log(tmp_path_factory) -> Path:
    """The circle sample cut at 40% of its bytes: readable, with a loss every reading command warns about."""
    data = CIRCLE.read_bytes()
    path = tmp_path_factory.mktemp("warnings") / "cut.mcap"
    path.write_bytes(data[: len(data) * 2 // 5])
    return path


def _warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if WARNING.match(line)]


@pytest.mark.parametrize("command", [
    ("send", "LOG", "--to", "udp://127.0.0.1:9", "--rate", "0", "--max-rate", "1000000"),
    ("view", "LOG", "--rrd", "TMP/cut.rrd"),
    ("log", "info", "LOG"),
    ("replay", "LOG", "--quiet"),
])
def test_a_damaged_log_is_one_warning_in_the_common_form(command, cut_log, tmp_path):
    args = [str(cut_log) if a == "LOG" else a.replace("TMP", str(tmp_path)) for a in command]
    proc = run_omnifuse(*args, timeout=300)
    assert "Traceback" not in proc.stderr, proc.stderr
    warnings = _warnings(proc.stderr)
    assert any("damaged log" in w for w in warnings), proc.stderr
    assert all(w.startswith("omnifuse: warning: ") for w in warnings), warnings


def test_no_module_prints_a_warning_in_another_form():
    """The package's sources: a warning line is written through ``omnifuse.cli.output.warn`` or starts with the
    common prefix (replay's own helper); a command-named prefix (``omnifuse live: warning:``) is the defect."""
    offenders = []
    for path in sorted((REPO / "src" / "omnifuse").rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"""["'{}][\w }{.-]*: warning: """, line) and "omnifuse: warning: " not in line:
                offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert offenders == []
