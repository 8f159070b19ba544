"""The library call for replay (omnifuse.replay): the same result as the command line, and its core on
decoded messages replayed many times."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from omnifuse.config import Config
from omnifuse.errors import OmnifuseError
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.sinks import TrajectorySink
from omnifuse.replay import replay_log, replay_messages

from support import REPO, run_omnifuse

SAMPLE = REPO / "datasets" / "samples" / "circle.mcap"
VOLATILE = ("wall_time_s", "real_time_factor")


def _stable(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in VOLATILE and k not in ("output", "rrd")}
    out["pipeline"] = {k: v for k, v in summary["pipeline"].items() if k not in VOLATILE}
    return json.loads(json.dumps(out))


def test_replay_log_gives_the_command_lines_json_and_writes_the_same_file(tmp_path):
    result = replay_log(SAMPLE, output=tmp_path / "lib.mcap")
    proc = run_omnifuse("replay", SAMPLE, "-o", tmp_path / "cli.mcap", "--json", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert _stable(result.summary) == _stable(json.loads(proc.stdout))
    assert result.estimates == result.summary["estimates"] > 1000
    assert result.metrics is not None and result.metrics["ate_rmse_m"] < 0.1
    assert result.final_pose == result.summary["final_pose"] and result.loss["damaged"] is False

    def estimates(path):
        with open(path, "rb") as f:
            return [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages() if c.topic == "/omnifuse/odom"]

    assert estimates(tmp_path / "lib.mcap") == estimates(tmp_path / "cli.mcap")


def test_replay_messages_on_one_decoding_repeats_exactly_and_feeds_the_sinks():
    with read_log(SAMPLE) as log:
        vehicle = log.vehicle()
        messages = list(log.messages())
    sink = TrajectorySink()
    first = replay_messages(messages, vehicle, Config(), sinks=[sink])
    again = replay_messages(messages, vehicle, Config())
    assert first.final_pose == again.final_pose and first.metrics == again.metrics
    assert len(sink.estimate) == first.estimates
    # the same as replaying the file (which runs this short log on the numpy kernels, replay_messages on numba's
    # where installed: the same arithmetic to rounding)
    from_file = replay_log(SAMPLE).final_pose
    assert all(abs(first.final_pose[k] - from_file[k]) < 1e-9 for k in ("x", "y", "yaw"))


def test_smoothing_goes_through_the_same_call():
    result = replay_log(SAMPLE, smooth=True)
    assert result.metrics_filtered is not None and result.smoothed is not None
    assert len(result.smoothed.estimate) == result.estimates
    assert result.final_pose == result.smoothed.estimate.final_pose()


def test_a_log_without_estimates_is_one_error():
    with read_log(SAMPLE) as log:
        vehicle = log.vehicle()
        truth_only = [(r, m) for r, m in log.messages() if r == "ground_truth"][:50]
    with pytest.raises(OmnifuseError, match="truth-only: no estimate produced"):
        replay_messages(truth_only, vehicle, source="truth-only")


@pytest.mark.parametrize("line", ["estimate_rate_hz = 1e7", "time_jump_s = 1e300", "max_predict_step_s = 1e-12"])
def test_a_config_number_that_would_hang_the_replay_is_one_line(tmp_path, line):
    config = tmp_path / "c.toml"
    config.write_text(f"[filter]\n{line}\n")
    proc = run_omnifuse("replay", SAMPLE, "--config", config, timeout=60)
    key = line.split(" = ")[0]
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and proc.stdout == "" and len(lines) == 1, proc.stderr
    assert lines[0].startswith("omnifuse: error: ") and f"c.toml: [filter]: key '{key}' must be between" in lines[0]
