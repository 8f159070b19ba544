"""Bad stamps in a real log (issue 13, reproductions 2 and 3): rejected and counted, never integrated.

Each test rewrites the stamps of some messages of ``datasets/samples/circle.mcap`` with omnifuse's own writer
(log times, hence the order in which replay reads them, unchanged), replays the copy with ``omnifuse replay
--json`` (the command line's main in this process; the untouched sample in a real process, as a user runs it), and
compares with the replay of the untouched sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import random
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from omnifuse.config import Topics
from omnifuse.io import cdr
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.messages import INPUT_ROLES, ROLE_IMU, ROLE_JOINT_STATES, Message

from support import REPO, run_main, run_omnifuse

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"
YEAR_NS = 365 * 86400 * 10**9


def rewrite(dst: Path, change: Callable[[str, int, Message], Message]) -> Path:
    """Copy the sample to ``dst`` with ``change(role, index within the role, msg)`` applied to every message.

    Read with mcap's own reader, in log-time order; each message keeps its log time, so replay reads the copy in
    the order it reads the sample (the arrival order), whatever its new stamp."""
    topics = Topics()
    role_of = {getattr(topics, role): role for role in INPUT_ROLES}
    seen: dict[str, int] = {}
    with read_log(CIRCLE) as log:
        vehicle = log.vehicle()
    with CIRCLE.open("rb") as f, LogWriter(dst, vehicle=vehicle) as writer:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            role = role_of[channel.topic]
            index = seen.get(role, 0)
            seen[role] = index + 1
            msg = change(role, index, cdr.decode(schema.name, message.data))
            writer.write(channel.topic, msg, log_time_ns=message.log_time)
    return dst


def replay(path: Path, run: Callable[..., subprocess.CompletedProcess[str]] = run_main) -> tuple[int, dict, str]:
    """``omnifuse replay PATH --json``: in this process (the same main), or as ``run`` runs it."""
    proc = run("replay", path, "--json", "--quiet")
    return proc.returncode, json.loads(proc.stdout) if proc.stdout.strip() else {}, proc.stderr


def shifted(msg: Message, by_ns: int) -> Message:
    return dataclasses.replace(msg, stamp_ns=msg.stamp_ns + by_ns)


@pytest.fixture(scope="module")
def clean() -> dict:
    digest = hashlib.sha256(CIRCLE.read_bytes()).hexdigest()
    code, result, err = replay(CIRCLE, run_omnifuse)  # the sample through a real process, as a user runs it
    assert code == 0, err
    assert hashlib.sha256(CIRCLE.read_bytes()).hexdigest() == digest  # the input is never touched
    return result


def assert_close_to(result: dict, clean: dict, tol_m: float = 0.03) -> None:
    pose, ref = result["final_pose"], clean["final_pose"]
    assert math.hypot(pose["x"] - ref["x"], pose["y"] - ref["y"]) < tol_m
    assert result["metrics"]["ate_rmse_m"] < clean["metrics"]["ate_rmse_m"] + tol_m


def test_two_joint_states_a_year_ahead_are_rejected(tmp_path, clean):
    path = rewrite(tmp_path / "year.mcap",
                   lambda r, i, m: shifted(m, YEAR_NS) if r == ROLE_JOINT_STATES and i in (1000, 1001) else m)
    code, result, err = replay(path)
    assert code == 0, err
    assert_close_to(result, clean)
    assert result["pipeline"]["time"]["future_stamps"] == 2
    assert result["pipeline"]["time"]["clock_set_forward"] == 0


def test_one_joint_state_a_year_ahead_in_the_middle_is_rejected(tmp_path, clean):
    path = rewrite(tmp_path / "one.mcap",
                   lambda r, i, m: shifted(m, YEAR_NS) if r == ROLE_JOINT_STATES and i == 2000 else m)
    code, result, err = replay(path)
    assert code == 0, err
    assert_close_to(result, clean)
    assert result["metrics"]["final_error_m"] < 0.1 and result["pipeline"]["time"]["future_stamps"] == 1


def test_one_percent_of_joint_states_five_seconds_ahead_are_rejected(tmp_path, clean):
    rng = random.Random(13)
    picked = set(rng.sample(range(4001), 40))
    path = rewrite(tmp_path / "five.mcap",
                   lambda r, i, m: shifted(m, 5 * 10**9) if r == ROLE_JOINT_STATES and i in picked else m)
    code, result, err = replay(path)
    assert code == 0, err
    assert_close_to(result, clean)
    assert result["pipeline"]["time"]["future_stamps"] == 40


def test_the_first_message_stamped_a_year_off_does_not_set_the_clock(tmp_path, clean):
    path = rewrite(tmp_path / "first.mcap",
                   lambda r, i, m: shifted(m, -YEAR_NS) if r == ROLE_IMU and i == 0 else m)
    code, result, err = replay(path)
    assert code == 0, err
    assert_close_to(result, clean)
    assert result["pipeline"]["time"]["backward_jumps"] == 0


@pytest.mark.parametrize("offset_s", [7 * 3600.0, -52 * 365 * 86400.0])  # hours ahead; boot time vs wall time
def test_sensors_on_different_clocks_are_one_clear_error(tmp_path, offset_s):
    path = rewrite(tmp_path / "clocks.mcap",
                   lambda r, i, m: shifted(m, round(offset_s * 1e9)) if r == ROLE_JOINT_STATES else m)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    code, result, err = replay(path)
    assert code == 2 and result == {}
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omnifuse: error: ") and "different clocks" in lines[0]
    assert "joint_states stamps are" in lines[0] and "Traceback" not in err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest


def test_every_stream_restarting_its_clock_together_still_replays(tmp_path, clean):
    """A log whose clock was set back an hour half-way: time restarts (TIME_RESET), nothing is rejected."""
    half = 1_767_225_620_000_000_000

    def restart(role: str, index: int, msg: Message) -> Message:
        return shifted(msg, -3600 * 10**9) if msg.stamp_ns >= half else msg

    path = rewrite(tmp_path / "restart.mcap", restart)
    code, result, err = replay(path)
    assert code == 0, err
    time = result["pipeline"]["time"]
    assert time["backward_jumps"] == 1 and time["future_stamps"] == 0 and time["other_clock"] == 0
    assert math.isfinite(result["final_pose"]["x"]) and math.isfinite(result["final_pose"]["y"])
