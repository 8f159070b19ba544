"""replay's "auto" backend: numpy for a short log (numba's start-up would dominate), numba for a long one."""

from __future__ import annotations

import pytest

from omnifuse import replay
from omnifuse.config import Config
from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.replay import SHORT_LOG_MESSAGES, backend_for_length, replay_log

from support import REPO


def test_a_short_log_replays_on_numpy_and_the_estimate_is_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    log = REPO / "datasets" / "samples" / "translate-x.mcap"   # 12,003 messages
    monkeypatch.setattr(replay, "SHORT_LOG_MESSAGES", 12_004)  # short for this test (the rule's own test below)
    auto = replay_log(log)
    assert auto.summary["pipeline"]["filter"]["backend"] == "numpy"
    if NUMBA_AVAILABLE:
        from dataclasses import replace

        config = Config()
        numba = replay_log(log, config=replace(config, filter=replace(config.filter, backend="numba")))
        assert numba.summary["pipeline"]["filter"]["backend"] == "numba"
        for key in ("x", "y", "yaw"):
            assert abs(auto.final_pose[key] - numba.final_pose[key]) < 1e-9


def test_only_auto_and_only_short_logs_are_resolved() -> None:
    config = Config()
    assert backend_for_length(config, SHORT_LOG_MESSAGES - 1).filter.backend == "numpy"
    assert backend_for_length(config, SHORT_LOG_MESSAGES).filter.backend == "auto"
    assert backend_for_length(config, None).filter.backend == "auto"
    from dataclasses import replace

    numba = replace(config, filter=replace(config.filter, backend="numba"))
    assert backend_for_length(numba, 10).filter.backend == "numba"
