"""Fuzzing the log readers and every command that reads a log: random bytes written into real logs, cuts at random
offsets, damaged record lengths, whole files of noise.

Every case ends in a result or one clear error (OmnifuseError in process; exit 0, 2 or 3 with an
``omnifuse: error:`` line from the command line), never another exception, "internal error" or a traceback; and
the input file is byte-identical afterwards. hypothesis picks the damage; the examples are bounded so that the
whole suite stays well under 30 s."""

from __future__ import annotations

import contextlib
import struct
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from logs_testdata import write_motion_log

from omnifuse.cli import main
from omnifuse.errors import OmnifuseError
from omnifuse.io.cdr import CdrError
from omnifuse.io.log_info import log_info
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.recover import recover
from omnifuse.messages import INPUT_ROLES, ROLE_ESTIMATE


def fuzz(examples: int) -> settings:
    """Reproducible runs (derandomize), no per-example deadline (a replay takes a while), bounded examples."""
    return settings(deadline=None, derandomize=True, database=None, max_examples=examples,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, object]:
    base = tmp_path_factory.mktemp("fuzz")
    log = write_motion_log(base / "in.mcap", duration_s=1.5, chunk_size=4096)
    est = base / "est.mcap"
    assert main(["replay", str(log), "-o", str(est), "--with-input", "--quiet"]) == 0
    with read_log(log) as reader:
        chunks = [c.chunk_start_offset for c in reader.index.chunk_indexes]
    return {"log": log.read_bytes(), "est": est.read_bytes(), "chunks": chunks}


@st.composite
def damage(draw, which: str = "log"):
    """(which file, a list of edits): byte overwrites at random offsets, a cut, a chunk length set to anything."""
    kind = draw(st.sampled_from(["bytes", "cut", "length", "bytes+cut", "noise"]))
    edits: list[tuple[str, float, bytes]] = []
    if kind in ("bytes", "bytes+cut"):
        for _ in range(draw(st.integers(1, 4))):
            edits.append(("put", draw(st.floats(0, 1)), draw(st.binary(min_size=1, max_size=24))))
    if kind == "length":
        edits.append(("length", draw(st.floats(0, 1)), struct.pack("<Q", draw(st.integers(0, 2**64 - 1)))))
    if kind in ("cut", "bytes+cut"):
        edits.append(("cut", draw(st.floats(0, 1)), b""))
    if kind == "noise":
        edits.append(("noise", 0.0, draw(st.binary(min_size=0, max_size=4096))))
    return which, edits


def _apply(data: bytes, edits, chunks: list[int]) -> bytes:
    buf = bytearray(data)
    for op, where, payload in edits:
        if op == "put":
            at = int(where * (len(buf) - 1))
            buf[at:at + len(payload)] = payload
        elif op == "length":
            at = chunks[int(where * (len(chunks) - 1))] + 1
            buf[at:at + 8] = payload
        elif op == "cut":
            del buf[int(where * len(buf)):]
        elif op == "noise":
            buf = bytearray(payload)
    return bytes(buf)


def _write(folder: Path, data: bytes) -> Path:
    path = folder / "damaged.mcap"
    path.write_bytes(data)
    return path


@fuzz(120)
@given(case=damage())
def test_readers_give_a_result_or_one_clear_error(logs, case):
    _, edits = case
    data = _apply(logs["log"], edits, logs["chunks"])
    with tempfile.TemporaryDirectory() as folder:
        path = _write(Path(folder), data)
        for action in (lambda: log_info(path), lambda: recover(path, Path(folder) / "out.mcap", force=True),
                       lambda: _read_everything(path)):
            with contextlib.suppress(OmnifuseError):
                action()
        assert path.read_bytes() == data


def _read_everything(path: Path) -> None:
    with read_log(path, roles=(*INPUT_ROLES, ROLE_ESTIMATE)) as log:
        try:
            for _ in log.messages():
                pass
        except CdrError:
            raise AssertionError("an undecodable message must be counted, not raised") from None
        assert log.loss.messages_lost_estimate >= 0


COMMANDS = {
    "info": lambda p, out: ["log", "info", str(p)],
    "info-json": lambda p, out: ["log", "info", str(p), "--json"],
    "recover": lambda p, out: ["log", "recover", str(p), str(out / "rec.mcap"), "--force"],
    "replay": lambda p, out: ["replay", str(p), "--quiet", "-o", str(out / "r.mcap"), "--force"],
    "evaluate": lambda p, out: ["evaluate", str(p)],
}


@fuzz(25)
@given(case=damage(), command=st.sampled_from(sorted(COMMANDS)), on_estimate=st.booleans())
def test_every_command_ends_with_a_result_or_one_clear_line(logs, capfd, case, command, on_estimate):
    _, edits = case
    source = logs["est"] if on_estimate or command == "evaluate" else logs["log"]
    data = _apply(source, edits, logs["chunks"] if source is logs["log"] else [8])
    with tempfile.TemporaryDirectory() as folder:
        path = _write(Path(folder), data)
        capfd.readouterr()
        code = main(COMMANDS[command](path, Path(folder)))
        out, err = capfd.readouterr()
        assert code in (0, 2, 3), (command, code, err)
        assert "internal error" not in err and "Traceback" not in err, err
        if code == 2:
            assert err.strip().splitlines()[-1].startswith("omnifuse: error: "), err
        else:
            assert out.strip(), (command, err)
        assert path.read_bytes() == data
