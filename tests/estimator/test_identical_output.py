"""The estimator's output is pinned: every shipped dataset and the synthetic runs of tools/estimate_digests.py
give the stored digests (identical to 1e-12, relative and absolute; counters exactly).

A restructuring must pass this unchanged; a deliberate change of behaviour regenerates the digests with
``PYTHONPATH=src python tools/estimate_digests.py`` and says why in its commit.
"""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest
from estimator_support import REPO

_spec = importlib.util.spec_from_file_location("estimate_digests", REPO / "tools" / "estimate_digests.py")
assert _spec is not None and _spec.loader is not None
digests = importlib.util.module_from_spec(_spec)
sys.modules["estimate_digests"] = digests  # dataclasses resolve their annotations through it
_spec.loader.exec_module(digests)

EXPECTED = json.loads(digests.DIGESTS.read_text())["runs"]
RUNS = digests.runs()


def test_every_stored_digest_has_a_run_and_every_shipped_dataset_is_covered():
    assert {r.name for r in RUNS} == set(EXPECTED)
    for path in (REPO / "datasets" / "samples").glob("*.mcap"):
        assert f"{path.stem}/numba" in EXPECTED and f"{path.stem}/numpy" in EXPECTED


@pytest.mark.parametrize("run", RUNS, ids=[r.name for r in RUNS])
def test_the_estimates_are_identical_to_the_stored_digest(run):
    if run.settings.get("backend") == "numba" and not digests.NUMBA_AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    actual = json.loads(json.dumps(digests.replay(run)))
    diffs = digests.differences(EXPECTED[run.name], actual, run.name)
    assert not diffs, "\n".join(diffs[:10])
