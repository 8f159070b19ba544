"""The continuous model on the paper's 9 cases (for comparison with the beam model of omnifuse.sim.paper)."""

from __future__ import annotations

from omnifuse.sim import continuous_paper_cases


def test_continuous_model_on_the_paper_cases_is_within_a_few_percent():
    rows = continuous_paper_cases()   # the paper's contact settings
    assert [r["id"] for r in rows] == list(range(1, 10))
    for r in rows:
        assert r["e_percent"] < 2.5, r
        # the body lags the kinematics (start-up slip), it does not go elsewhere: same direction within 1 deg
        cross = r["RxS"] * r["RyK"] - r["RyS"] * r["RxK"]
        assert abs(cross) / (r["RxK"] ** 2 + r["RyK"] ** 2) < 0.017
    assert 0.5 < sum(r["e_percent"] for r in rows) / 9 < 2.0
