"""Vehicle descriptions: every shipped file loads, every kind of mistake is one clear error naming file/track/key."""

from __future__ import annotations

import pytest

from omnifuse.errors import OmnifuseError
from omnifuse.vehicle import load_vehicle, parse_vehicle, vehicle_to_toml

from support import VEHICLES

GOOD_TRACK = """
[[tracks]]
name = "{name}"
lateral_offset_m = {y}
roller_delta_deg = {delta}
gear_ratio = 10.0
drive_wheel_radius_m = 0.05
direction = 1
"""


def two_tracks(**override: str) -> str:
    first = GOOD_TRACK.format(name="left", y=0.2, delta=45.0)
    second = GOOD_TRACK.format(name="right", y=-0.2, delta=135.0)
    for key, value in override.items():
        second = "\n".join(
            f"{key} = {value}" if line.startswith(f"{key} =") else line for line in second.splitlines()
        )
    return 'name = "t"\n' + first + second


@pytest.mark.parametrize("path", sorted(VEHICLES.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_vehicles_load_and_round_trip(path):
    vehicle = load_vehicle(path)
    assert len(vehicle.tracks) != 1
    again = parse_vehicle(vehicle_to_toml(vehicle), source="round-trip")
    assert again == vehicle


def test_paper_vehicle_matches_the_paper_layout():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    assert [t.roller_delta_deg for t in vehicle.tracks] == [45.0, 135.0, 45.0, 135.0]
    assert vehicle.track_names == ("track_1", "track_2", "track_3", "track_4")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (two_tracks() + "colour = 1\n", "unknown key(s) colour"),
        (two_tracks(gear_ratio='"ten"'), "track 2 ('right'): key 'gear_ratio' must be a number"),
        (two_tracks(lateral_offset_m="nan"), "track 2 ('right'): key 'lateral_offset_m' must be finite"),
        (two_tracks(roller_delta_deg="inf"), "key 'roller_delta_deg' must be finite"),
        (two_tracks(direction="2"), "key 'direction' must be +1 or -1"),
        (two_tracks(direction="0.5"), "key 'direction' must be a whole number"),
        (two_tracks(drive_wheel_radius_m="0.0"), "key 'drive_wheel_radius_m' must be positive"),
        (two_tracks().replace("gear_ratio = 10.0\n", "", 1), "track 1 ('left'): missing key(s) gear_ratio"),
        (two_tracks().replace("direction = 1", "direction = 1\nspeed = 3", 1), "('left'): unknown key(s) speed"),
        ('name = "one"\n' + GOOD_TRACK.format(name="a", y=0.0, delta=45.0), "a single track"),
        (two_tracks().replace('"right"', '"left"'), "track name(s) left used more than once"),
        (two_tracks() + "[imu]\nframe_id = 3\n", "[imu]: key 'frame_id' must be a non-empty string"),
        (two_tracks() + "[imu]\nrotation_rpy_deg = [1, 2]\n", "'rotation_rpy_deg' must be a list of 3 numbers"),
        (two_tracks() + "[imu]\nmount = 1\n", "[imu]: unknown key(s) mount"),
        ("imu = 5\n" + two_tracks(), "[imu] must be a table"),
        ("name = [\n", "not valid TOML"),
        ('name = 5\n', "key 'name' must be a string"),
        ("", "empty vehicle description"),
        ("\n# only a comment\n\n", "empty vehicle description"),
    ],
)
def test_bad_descriptions_give_one_clear_error(text, expected):
    with pytest.raises(OmnifuseError) as info:
        parse_vehicle(text, source="bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml")
    assert expected in message
    assert "\n" not in message


def test_no_tracks_is_a_twist_source_robot():
    vehicle = parse_vehicle('name = "diffdrive"\n', source="d.toml")
    assert vehicle.is_twist_source


def test_missing_file_is_an_error(tmp_path):
    with pytest.raises(OmnifuseError, match="no such vehicle description"):
        load_vehicle(tmp_path / "nope.toml")


def test_a_directory_is_named_as_one_not_by_its_errno(tmp_path):
    with pytest.raises(OmnifuseError) as info:
        load_vehicle(tmp_path)
    assert str(info.value) == f"{tmp_path}: a directory, not a vehicle description"
