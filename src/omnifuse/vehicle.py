"""Vehicle descriptions (TOML): loading, validation and writing.

The schema is fixed by ``docs/contract.md``::

    name = "paper-omnitrack"
    [[tracks]]                  # any number >= 2; none = a robot whose twist comes from /wheel/odom
    name = "track_1"            # joint name in sensor_msgs/JointState
    lateral_offset_m = 0.30     # y_n in base_link, left positive
    roller_delta_deg = 45.0     # the paper's delta: free-rolling line, from the paper's lateral axis
    gear_ratio = 1.0            # motor speed / drive-wheel speed (paper i_MB, Eq. 1)
    drive_wheel_radius_m = 0.05 # paper r_KN (Eq. 2)
    direction = 1               # +1 or -1
    [imu]                       # optional
    frame_id = "imu_link"
    rotation_rpy_deg = [0.0, 0.0, 0.0]

Every error names the file, the track (by index and name) and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.text import is_printable, printable
from omnifuse.tomlfile import VEC, Field, check_table, check_unknown, check_value, parse_toml, read_text_file

_TOP_KEYS = ("imu", "name", "tracks")
# Lengths within 100 m and gear ratios within 1e4: beyond them a description is a typo, and the kinematics'
# products would lose their precision.
_TRACK_FIELDS = {
    "name": Field(str, nonempty=True),
    "lateral_offset_m": Field(float, minimum=-100.0, maximum=100.0),
    "roller_delta_deg": Field(float, minimum=-360.0, maximum=360.0),
    "gear_ratio": Field(float, maximum=1e4, positive=True),
    "drive_wheel_radius_m": Field(float, maximum=100.0, positive=True),
    "direction": Field(int),
}
_IMU_KEYS = ("frame_id", "rotation_rpy_deg")
_FRAME_ID = Field(str, nonempty=True)
_RPY = Field((VEC, 3), minimum=-360.0, maximum=360.0)


@dataclass(frozen=True, slots=True)
class Track:
    """One omni-track running system b_n (paper Fig. 6)."""

    name: str
    lateral_offset_m: float
    roller_delta_deg: float
    gear_ratio: float
    drive_wheel_radius_m: float
    direction: int

    @property
    def tan_delta(self) -> float:
        """tan(delta_n): how much lateral body speed the rollers turn into track speed."""
        return math.tan(math.radians(self.roller_delta_deg))


@dataclass(frozen=True, slots=True)
class ImuMount:
    """Where the IMU sits: its frame_id and its orientation in base_link (roll, pitch, yaw, fixed axes)."""

    frame_id: str = "base_link"
    rotation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Vehicle:
    """A vehicle: its tracks (possibly none) and its IMU mounting (None = IMU axes are base_link's)."""

    name: str
    tracks: tuple[Track, ...]
    imu: ImuMount | None = None
    source: str = field(default="<memory>", compare=False)

    @property
    def track_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tracks)

    @property
    def is_twist_source(self) -> bool:
        """True for a robot with no tracks, whose velocity comes from a twist topic (``/wheel/odom``)."""
        return not self.tracks


def load_vehicle(path: str | Path) -> Vehicle:
    """Read and validate a vehicle description file."""
    return parse_vehicle(read_text_file(path, "vehicle description"), source=str(path))


def parse_vehicle(text: str, source: str = "<string>") -> Vehicle:
    """Parse and validate the TOML text of a vehicle description; ``source`` names it in errors."""
    return vehicle_from_dict(parse_toml(text, source), source)


def vehicle_from_dict(doc: dict[str, Any], source: str = "<dict>") -> Vehicle:
    """Validate a parsed description (a dict as tomllib returns it)."""
    if not doc:  # an empty or blank file, or the wrong file: not silently a twist robot
        raise OmnifuseError(f"{source}: empty vehicle description: give two or more [[tracks]], or at least a "
                            "name for a robot whose twist comes from /wheel/odom")
    check_unknown(doc, _TOP_KEYS, source, suffix=f" (allowed: {', '.join(('name', 'tracks', 'imu'))})")
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise OmnifuseError(f"{source}: key 'name' must be a string, got {type(name).__name__}")
    check_name(name, source, "name")
    raw_tracks = doc.get("tracks", [])
    if not isinstance(raw_tracks, list) or not all(isinstance(t, dict) for t in raw_tracks):
        raise OmnifuseError(f"{source}: 'tracks' must be an array of tables ([[tracks]])")
    if len(raw_tracks) == 1:
        raise OmnifuseError(
            f"{source}: a single track cannot determine the body velocity; give two or more [[tracks]], "
            "or none for a robot whose twist comes from /wheel/odom"
        )
    tracks = tuple(_parse_track(i, t, source) for i, t in enumerate(raw_tracks))
    names = [t.name for t in tracks]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise OmnifuseError(f"{source}: track name(s) {', '.join(dupes)} used more than once")
    imu = _parse_imu(doc["imu"], source) if "imu" in doc else None
    return Vehicle(name=name, tracks=tracks, imu=imu, source=source)


MAX_NAME_LENGTH = 256


def check_name(value: str, where: str, key: str) -> str:
    """``value`` when it is a usable name (vehicle, track/joint, frame): at most MAX_NAME_LENGTH characters, no
    control, format or line-separator characters (they would break the TOML attachment, ROS tools and terminals);
    else one error naming the key and showing the value escaped."""
    if len(value) > MAX_NAME_LENGTH or not is_printable(value):
        why = f"longer than {MAX_NAME_LENGTH} characters" if len(value) > MAX_NAME_LENGTH else \
            "contains control characters"
        raise OmnifuseError(f"{where}: key '{key}' {why}: '{printable(value[:80])}'")
    return value


def _where(source: str, index: int, raw: dict[str, Any]) -> str:
    label = raw.get("name") if isinstance(raw.get("name"), str) else None
    return f"{source}: track {index + 1}" + (f" ('{printable(label)}')" if label else "")


def _parse_track(index: int, raw: dict[str, Any], source: str) -> Track:
    where = _where(source, index, raw)
    check_unknown(raw, _TRACK_FIELDS, where)
    missing = [k for k in _TRACK_FIELDS if k not in raw]
    if missing:
        raise OmnifuseError(f"{where}: missing key(s) {', '.join(missing)}")
    values = check_table(raw, _TRACK_FIELDS, where, split_words=True)
    values["name"] = check_name(values["name"], where, "name")
    if values["direction"] not in (1, -1):
        raise OmnifuseError(f"{where}: key 'direction' must be +1 or -1, got {values['direction']}")
    return Track(**values)


def _parse_imu(raw: Any, source: str) -> ImuMount:
    where = f"{source}: [imu]"
    if not isinstance(raw, dict):
        raise OmnifuseError(f"{where} must be a table")
    check_unknown(raw, _IMU_KEYS, where, show_allowed=True)
    frame_id = check_name(check_value(raw.get("frame_id", "imu_link"), _FRAME_ID, where, "frame_id"), where, "frame_id")
    angles = check_value(raw.get("rotation_rpy_deg", [0.0, 0.0, 0.0]), _RPY, where, "rotation_rpy_deg",
                         split_words=True)
    return ImuMount(frame_id=frame_id, rotation_rpy_deg=angles)


def vehicle_to_toml(vehicle: Vehicle) -> str:
    """Write a description back as TOML (e.g. for a log's ``vehicle.toml`` attachment); parse_vehicle inverts it.

    The names are checked again here (a Vehicle can be built in code): what is written always parses back."""
    where = f"vehicle '{printable(vehicle.name)}'"
    check_name(vehicle.name, where, "name")
    for t in vehicle.tracks:
        check_name(t.name, where, "tracks.name")
    if vehicle.imu is not None:
        check_name(vehicle.imu.frame_id, where, "imu.frame_id")
    lines = [f"name = {_toml_str(vehicle.name)}", ""]
    for t in vehicle.tracks:
        lines += [
            "[[tracks]]",
            f"name = {_toml_str(t.name)}",
            f"lateral_offset_m = {t.lateral_offset_m!r}",
            f"roller_delta_deg = {t.roller_delta_deg!r}",
            f"gear_ratio = {t.gear_ratio!r}",
            f"drive_wheel_radius_m = {t.drive_wheel_radius_m!r}",
            f"direction = {t.direction}",
            "",
        ]
    if vehicle.imu is not None:
        rpy = ", ".join(repr(float(a)) for a in vehicle.imu.rotation_rpy_deg)
        lines += ["[imu]", f"frame_id = {_toml_str(vehicle.imu.frame_id)}", f"rotation_rpy_deg = [{rpy}]", ""]
    return "\n".join(lines)


def _toml_str(value: str) -> str:
    escaped = value.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'
