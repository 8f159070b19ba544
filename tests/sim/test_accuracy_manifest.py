"""The accuracy suite's manifest: every scenario loads with every seed, both physics models are in it, seeds
are split into tuning and held out; the generation tool writes the logs and skips complete ones."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from sim_testing import SCENARIOS, read_log

from omnifuse.errors import OmnifuseError
from omnifuse.sim.manifest import HELDOUT, TUNING, load_manifest, log_name
from omnifuse.sim.scenario import load_scenario

from support import REPO, VEHICLES, cli_env

MANIFEST = SCENARIOS / "accuracy" / "manifest.toml"


def test_manifest_lists_every_accuracy_scenario_and_each_loads():
    datasets = load_manifest(MANIFEST)          # loads every scenario with every seed
    listed = {d.scenario.name for d in datasets}
    assert listed == {p.name for p in (SCENARIOS / "accuracy").glob("*.toml")} - {"manifest.toml"}
    models = set()
    for d in datasets:
        assert d.tuning_seeds and d.heldout_seeds
        assert not set(d.tuning_seeds) & set(d.heldout_seeds)
        scenario = load_scenario(d.scenario)
        assert 60.0 <= scenario.duration_s <= 180.0
        models.add(scenario.physics.roller_model)
        assert [split for _, split in d.runs()].count(HELDOUT) == len(d.heldout_seeds)
    assert models == {"fixed", "hinged"}
    assert log_name(datasets[0], 101) == f"{datasets[0].scenario.stem}__seed101.mcap"
    assert TUNING != HELDOUT


@pytest.mark.parametrize(("text", "message"), [
    ('[[dataset]]\nscenario = "a.toml"\ntuning_seeds = [1]\nheldout_seeds = [1]\n', "both tuning and held out"),
    ('[[dataset]]\nscenario = "a.toml"\nseeds = [1]\n', "unknown key(s) seeds"),
    ('[[dataset]]\nscenario = "a.toml"\ntuning_seeds = ["x"]\n', "'tuning_seeds' must be a list"),
    ('title = "x"\n', "unknown key(s) title"),
    ('[[dataset]]\nscenario = "missing.toml"\ntuning_seeds = [1]\n', "missing.toml: no such scenario file"),
])
def test_bad_manifests_name_file_and_key(tmp_path, text, message):
    (tmp_path / "a.toml").write_text(f'vehicle = "{VEHICLES / "paper-omnitrack.toml"}"\nduration_s = 1.0\n'
                                     "[[commands]]\nat_s = 0.0\ntwist = [0.1, 0.0, 0.0]\n")
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(OmnifuseError, match=r"m\.toml") as err:
        load_manifest(path)
    assert message in str(err.value)


def test_make_accuracy_logs_writes_each_seed_and_skips_complete_outputs(tmp_path):
    (tmp_path / "short.toml").write_text(
        f'vehicle = "{VEHICLES / "paper-omnitrack.toml"}"\nduration_s = 1.0\n[physics]\nroller_model = "hinged"\n'
        "[[commands]]\nat_s = 0.2\ntwist = [0.1, 0.0, 0.0]\n")
    (tmp_path / "m.toml").write_text('[[dataset]]\nscenario = "short.toml"\ntuning_seeds = [3]\n'
                                     "heldout_seeds = [104]\n")
    command = [sys.executable, str(REPO / "tools" / "make_accuracy_logs.py"), "--manifest", str(tmp_path / "m.toml"),
               "--out", str(tmp_path / "out"), "--workers", "1"]
    first = subprocess.run(command, capture_output=True, text=True, env=cli_env(), timeout=120)
    assert first.returncode == 0, first.stderr
    assert "[2/2] short__seed104 ok" in first.stderr
    runs = json.loads((tmp_path / "out" / "manifest.json").read_text())["runs"]
    assert [(r["name"], r["split"]) for r in runs] == [("short__seed3", "tuning"), ("short__seed104", "heldout")]
    log = read_log(tmp_path / "out" / "short__seed104.mcap")
    assert log["metadata"]["physics"]["roller_model"] == "hinged"
    assert "hinged-roller" in log["metadata"]["omnifuse"]["generator"]
    again = subprocess.run(command, capture_output=True, text=True, env=cli_env(), timeout=120)
    assert again.returncode == 0 and "2 complete already" in again.stderr
    bad = subprocess.run([*command[:-2], "--only", "nope"], capture_output=True, text=True, env=cli_env(),
                         timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no scenario named nope" in bad.stderr
