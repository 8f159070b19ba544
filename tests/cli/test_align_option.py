"""``--align`` of evaluate and replay: the documented forms (``--align none|start|se2``, a bare ``--align`` for se2)
wherever they stand, also a bare ``--align`` right before the log (``evaluate --align est.mcap`` was a usage
error: argparse took the log for the option's value)."""

from __future__ import annotations

import json
import shutil

import pytest

from support import REPO, run_omnifuse

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"


@pytest.fixture(scope="module")
def est(tmp_path_factory):
    out = tmp_path_factory.mktemp("align") / "est.mcap"
    proc = run_omnifuse("replay", str(CIRCLE), "-o", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize(("args", "alignment"), [
    (["--align", "EST"], "se2"),
    (["EST", "--align"], "se2"),
    (["--align", "--json", "EST"], "se2"),
    (["--align", "--", "EST"], "se2"),
    (["--align", "start", "EST"], "start"),
    (["EST", "--align", "none"], "none"),
    (["--align=se2", "EST"], "se2"),
    (["EST"], "none"),
])
def test_evaluate_takes_every_form(est, args, alignment):
    proc = run_omnifuse("evaluate", "--json", *[str(est) if a == "EST" else a for a in args])
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["metrics"]["alignment"] == alignment


def test_a_log_named_like_a_choice_is_still_the_log(est, tmp_path):
    named = tmp_path / "start.mcap"
    shutil.copy(est, named)
    proc = run_omnifuse("evaluate", "--align", named.name, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["metrics"]["alignment"] == "se2"


@pytest.mark.parametrize("typo", ["strat", "se3", "SE2"])
def test_a_mistyped_value_is_one_usage_error_naming_the_choices(est, typo):
    proc = run_omnifuse("evaluate", "--align", typo, str(est))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"invalid choice: '{typo}'" in lines[0] and "'none', 'start', 'se2'" in lines[0]


def test_replay_takes_a_bare_align_before_the_log(est, tmp_path):
    proc = run_omnifuse("replay", "--align", str(CIRCLE), "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["metrics"]["alignment"] == "se2"
