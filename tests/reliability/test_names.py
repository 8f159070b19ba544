"""Issue 13, reproductions 8 and 9: names with control characters are refused where a vehicle is read or written,
and every name from an untrusted file is printed escaped (no terminal escape sequence reaches the terminal)."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace

import pytest
from logs_testdata import paper_vehicle, write_motion_log
from mcap.writer import Writer

from omnifuse.errors import OmnifuseError
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.text import printable
from omnifuse.vehicle import parse_vehicle, vehicle_to_toml

from support import VEHICLES, run_omnifuse

ESC_TITLE = "\x1b]0;pwned\x07"
ERASE = "\x1b[2K\r"


@pytest.mark.parametrize("bad", ["a\nb", "tab\there", ESC_TITLE, "bidi\u202eoverride", "nul\x00", "del\x7f"])
def test_control_characters_in_names_are_refused_naming_the_key(bad):
    text = (VEHICLES / "paper-omnitrack.toml").read_text()
    escaped = json.dumps(bad)   # a TOML basic string is a JSON string for these characters
    with pytest.raises(OmnifuseError, match=r"key 'name' contains control characters"):
        parse_vehicle(text.replace('name = "paper-omnitrack"', f"name = {escaped}"), "v.toml")
    with pytest.raises(OmnifuseError, match=r"track 1 .*key 'name' contains control characters"):
        parse_vehicle(text.replace('name = "track_1"', f"name = {escaped}", 1), "v.toml")
    with pytest.raises(OmnifuseError, match="contains control characters") as info:
        vehicle_to_toml(replace(paper_vehicle(), name=bad))   # a Vehicle built in code: refused where written
    assert "\x1b" not in str(info.value) and "\n" not in str(info.value)


def test_printable_names_round_trip_through_the_attachment():
    for name in ['quote"and\\backslash', "ünïcödé ✓", "spaces and = signs", "[brackets]"]:
        vehicle = replace(paper_vehicle(), name=name)
        text = vehicle_to_toml(vehicle)
        assert tomllib.loads(text)["name"] == name
        assert parse_vehicle(text).name == name


def test_a_log_whose_vehicle_attachment_has_a_control_character_is_one_clear_error(tmp_path):
    log = write_motion_log(tmp_path / "log.mcap", duration_s=1.0, with_vehicle=False)
    bad_toml = vehicle_to_toml(paper_vehicle()).replace('name = "track_2"', 'name = "track_2\\u001b[2K"')
    evil = tmp_path / "evil.mcap"
    with LogWriter(evil) as writer:
        writer.add_attachment("vehicle.toml", "application/toml", bad_toml.encode())
    for path in (evil,):
        proc = run_omnifuse("replay", str(path))
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert "\x1b" not in proc.stderr and "key 'name' contains control characters" in proc.stderr
    assert log.exists()


def _evil_log(path):
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2" + ERASE, library="x")
        schema = writer.register_schema(f"sensor_msgs/msg/Imu{ESC_TITLE}", "ros2msg", b"")
        channel = writer.register_channel(f"/evil{ESC_TITLE}", "cdr", schema, {"k\x1b[1m": "v\x1b[0m"})
        other = writer.register_channel("/joint_states", "cdr" + ERASE, schema)
        for t in range(3):
            writer.add_message(channel, t, b"\x00\x01\x00\x00", t)
            writer.add_message(other, t, b"\x00\x01\x00\x00", t)
        writer.add_attachment(0, 0, f"vehicle.toml{ERASE}fake output", "text/x\x1b[8m", b"x")
        writer.add_metadata(f"meta{ESC_TITLE}", {f"key{ERASE}": "value\x1b[31m red\nnext line"})
        writer.finish()
    return path


def test_names_from_an_untrusted_log_are_printed_escaped(tmp_path):
    evil = _evil_log(tmp_path / "evil.mcap")
    before = evil.read_bytes()
    info = run_omnifuse("log", "info", str(evil))
    assert info.returncode == 0, info.stderr
    for stream in (info.stdout, info.stderr):
        assert "\x1b" not in stream and "\x07" not in stream and "\r" not in stream
    assert printable(f"/evil{ESC_TITLE}") in info.stdout    # shown, recognisably: /evil\x1b]0;pwned\x07
    as_json = run_omnifuse("log", "info", str(evil), "--json")
    assert json.loads(as_json.stdout)["channels"][0]["topic"] == f"/evil{ESC_TITLE}"   # JSON keeps it exactly
    for case in (("replay", str(evil), "--vehicle", str(VEHICLES / "paper-omnitrack.toml")),
                 ("replay", str(evil), "--vehicle", str(VEHICLES / "paper-omnitrack.toml"), "--topic",
                  "joint_states=/nothing"),
                 ("evaluate", str(evil)), ("log", "recover", str(evil), str(tmp_path / "out.mcap"))):
        proc = run_omnifuse(*case)
        assert "Traceback" not in proc.stderr
        for stream in (proc.stdout, proc.stderr):
            assert "\x1b" not in stream and "\x07" not in stream and "\r" not in stream, (case, stream)
    assert evil.read_bytes() == before
