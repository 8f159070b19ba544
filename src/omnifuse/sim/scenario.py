"""Scenarios as data: a TOML file says what the simulated vehicle does, on what ground, with which sensors.

The schema (every table optional except the commands; unknown keys are errors naming the file and key)::

    name = "square"                        # default: the file's stem
    description = "free text"
    vehicle = "../vehicles/paper-omnitrack.toml"   # relative to this file
    duration_s = 40.0
    seed = 1                               # every random stream (sensors, random commands) derives from it

    [physics]                              # any PhysicalParams field (omnifuse.sim.params)
    friction = 1.0
    contact_patch_length_m = 0.4
    roller_model = "fixed"                 # or "hinged": free rollers on hinges (omnifuse.sim.hinged_model)
    roller_bearing_drag = 0.02             # hinged only: Coulomb bearing torque per roller [N m]
    com_offset_m = [0.0, 0.0]              # centre of mass moved by (x, y) in base_link [m]
    load_imbalance = 0.0                   # weight moved from the inner tracks onto the outer ones (-0.9..0.9)

    [control]
    ramp_s = 0.5                           # default ramp of each command (smoothstep from the previous twist)
    heading_hold = false                   # PID on the IMU's orientation (the paper's proposal)
    heading_kp = 4.0                       # [1/s]
    heading_ki = 2.0                       # [1/s^2]
    heading_kd = 0.0                       # [-]
    max_correction_radps = 1.0
    command_frame = "base_link"            # or "odom": (v_x, v_y) in odom, turned by the IMU's heading

    [[commands]]                           # twist (base_link, or odom), held until the next command
    at_s = 0.0
    twist = [0.2, 0.0, 0.0]                # v_x [m/s], v_y [m/s], omega [rad/s]
    ramp_s = 0.5                           # optional, this command's ramp

    [random_commands]                      # alternative (or addition after the last command)
    start_s = 1.0
    end_s = 300.0
    segment_s = [2.0, 8.0]
    max_speed_mps = 0.25
    max_omega_radps = 0.4

    [terrain]
    slope_deg = 0.0                        # the ground plane's inclination
    slope_heading_deg = 0.0                # uphill direction in odom (0 = the vehicle's initial +x)
    [[terrain.patches]]                    # rectangles in odom (the start pose) with their own friction
    x_m = [1.0, 2.0]
    y_m = [-1.0, 1.0]
    friction = 0.3

    [sensors.imu]                          # see ImuSettings
    [[sensors.imu.magnetic_disturbances]]
    start_s = 12.0
    duration_s = 4.0
    yaw_error_deg = 15.0
    [sensors.encoders]                     # see EncoderSettings
    [sensors.ground_truth]
    rate_hz = 100.0
    [[sensors.outages]]                    # a sensor goes silent (a loose cable, a driver restart)
    sensor = "encoders"                    # or "imu"
    start_s = 20.0
    duration_s = 1.5
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.sim.params import PhysicalParams, params_from_dict
from omnifuse.tomlfile import (
    Field,
    check_bounds,
    check_table,
    check_unknown,
    check_value,
    dataclass_fields,
    parse_toml,
    read_text_file,
    read_toml_file,
)
from omnifuse.vehicle import Vehicle, load_vehicle, vehicle_from_dict


@dataclass(frozen=True, slots=True)
class Command:
    """From ``at_s`` on, ramp (smoothstep over ``ramp_s``) to ``twist`` = (v_x, v_y, omega) and hold it."""

    at_s: float
    twist: tuple[float, float, float]
    ramp_s: float


@dataclass(frozen=True, slots=True)
class FrictionPatch:
    """A rectangle of the ground (odom frame) with its own friction coefficient (along the roller axes)."""

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    friction: float


@dataclass(frozen=True, slots=True)
class ControlSettings:
    ramp_s: float = 0.5
    heading_hold: bool = False
    heading_kp: float = 4.0
    heading_ki: float = 2.0
    heading_kd: float = 0.0
    max_correction_radps: float = 1.0
    command_frame: str = "base_link"       # or "odom": (v_x, v_y) in odom, turned by the IMU heading


@dataclass(frozen=True, slots=True)
class MagneticDisturbance:
    """A segment where the IMU's absolute yaw is off by ``yaw_error_deg`` (smooth onset over ``ramp_s``)."""

    start_s: float
    duration_s: float
    yaw_error_deg: float
    ramp_s: float = 0.5


@dataclass(frozen=True, slots=True)
class ImuSettings:
    """A MEMS IMU with its own orientation fusion (values typical of a BMI088/BNO-class part)."""

    rate_hz: float = 200.0
    gyro_noise_radps: float = 0.0025                     # white noise per sample (1 sigma)
    gyro_bias_radps: tuple[float, float, float] = (0.0015, -0.001, 0.002)   # initial bias
    gyro_bias_walk_radps_per_sqrt_s: float = 1e-4        # bias random walk
    accel_noise_mps2: float = 0.02
    accel_bias_mps2: tuple[float, float, float] = (0.03, -0.02, 0.05)
    orientation: bool = True                             # False: no absolute orientation (covariance[0] = -1)
    roll_pitch_noise_deg: float = 0.1
    yaw_noise_deg: float = 0.3
    yaw_offset_deg: float = 37.0                         # the IMU world frame's unknown yaw relative to odom
    yaw_drift_deg_per_min: float = 0.5                   # slow drift of the fused yaw
    magnetic_disturbances: tuple[MagneticDisturbance, ...] = ()
    latency_s: float = 0.002                             # transport delay (log time - stamp), mean
    jitter_s: float = 0.001                              # transport jitter (exponential, mean)


@dataclass(frozen=True, slots=True)
class EncoderSettings:
    """Incremental encoders on the track motors (before the gearbox), read together."""

    rate_hz: float = 100.0
    counts_per_rev: int = 4096                           # at the motor shaft
    velocity_noise_radps: float = 0.0                    # extra noise on the reported rate (besides counting)
    latency_s: float = 0.001
    jitter_s: float = 0.0005


@dataclass(frozen=True, slots=True)
class SensorSettings:
    imu: ImuSettings = field(default_factory=ImuSettings)
    encoders: EncoderSettings = field(default_factory=EncoderSettings)
    ground_truth_rate_hz: float = 100.0
    outages: tuple[Outage, ...] = ()


@dataclass(frozen=True, slots=True)
class Outage:
    """No messages from ``sensor`` ("imu" or "encoders") with stamps in [start_s, start_s + duration_s)."""

    sensor: str
    start_s: float
    duration_s: float


@dataclass(frozen=True, slots=True)
class Scenario:
    """A validated scenario. ``text`` is the TOML it came from (recorded in the log's metadata)."""

    name: str
    description: str
    vehicle: Vehicle
    vehicle_path: str
    duration_s: float
    seed: int
    physics: PhysicalParams
    control: ControlSettings
    commands: tuple[Command, ...]
    patches: tuple[FrictionPatch, ...]
    slope_deg: float
    slope_heading_deg: float
    sensors: SensorSettings
    source: str = "<memory>"
    text: str = ""


# A day of simulated time at most: longer runs would fill memory with samples.
_DURATION = Field(float, maximum=86_400.0)
_SEGMENT = Field(float, minimum=0.01)      # shorter random segments: millions of commands
_TOP = {"name", "description", "vehicle", "duration_s", "seed", "physics", "control", "commands",
        "random_commands", "terrain", "sensors"}


def load_scenario(path: str | Path, *, seed: int | None = None,
                  overrides: dict[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario file; ``seed`` replaces its seed, ``overrides`` dotted keys (sweeps)."""
    text = read_text_file(path, "scenario file")
    return load_scenario_text(text, str(path), seed=seed, overrides=overrides)


def load_scenario_text(text: str, source: str, *, seed: int | None = None,
                       overrides: dict[str, Any] | None = None) -> Scenario:
    doc = parse_toml(text, source)
    vehicle_overrides = {}
    for key, value in (overrides or {}).items():
        if key.startswith("vehicle."):
            vehicle_overrides[key[len("vehicle."):]] = value
        else:
            _set_dotted(doc, key, value, source)
    if seed is not None:
        doc["seed"] = seed
    return scenario_from_dict(doc, source, text, vehicle_overrides)


def _set_dotted(doc: dict[str, Any], key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    node = doc
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise OmnifuseError(f"{source}: cannot override '{key}': '{part}' is not a table")
        node = child
    node[parts[-1]] = value


def scenario_from_dict(doc: dict[str, Any], source: str, text: str = "",
                       vehicle_overrides: dict[str, Any] | None = None) -> Scenario:
    _no_unknown(doc, _TOP, source, "")
    name = _get(doc, "name", str, source, "", Path(source).stem)
    description = _get(doc, "description", str, source, "", "")
    duration = _get(doc, "duration_s", float, source, "", None)
    if duration is None or duration <= 0:
        raise OmnifuseError(f"{source}: key 'duration_s' is required and must be positive")
    check_bounds(duration, _DURATION, source, "duration_s")
    seed = _get(doc, "seed", int, source, "", 0)
    vehicle_ref = _get(doc, "vehicle", str, source, "", None)
    if vehicle_ref is None:
        raise OmnifuseError(f"{source}: key 'vehicle' is required (a vehicle description, relative to this file)")
    vehicle, vehicle_path = _vehicle(vehicle_ref, source, vehicle_overrides or {})
    if vehicle.is_twist_source:
        raise OmnifuseError(f"{source}: vehicle {vehicle_path} has no [[tracks]]: the simulator models omni-tracks")
    physics = params_from_dict(_table(doc, "physics", source), f"{source}: [physics]")
    control = _dataclass_from(ControlSettings, _table(doc, "control", source), source, "control")
    if control.command_frame not in ("base_link", "odom"):
        raise OmnifuseError(f"{source}: key 'control.command_frame' must be \"base_link\" or \"odom\", "
                            f"got {control.command_frame!r}")
    commands = _commands(doc, source, control.ramp_s)
    if "random_commands" in doc:
        start = commands[-1].at_s + commands[-1].ramp_s if commands else 0.0
        commands = commands + _random_commands(_table(doc, "random_commands", source), source, seed,
                                               start, duration, control.ramp_s)
    if not commands:
        raise OmnifuseError(f"{source}: no [[commands]] and no [random_commands]: the vehicle would not move")
    terrain = _table(doc, "terrain", source)
    _no_unknown(terrain, {"patches", "slope_deg", "slope_heading_deg"}, source, "terrain")
    patches = tuple(_patch(p, i, source) for i, p in enumerate(_array(terrain, "patches", source, "terrain")))
    slope = _get(terrain, "slope_deg", float, source, "terrain", 0.0)
    slope_heading = _get(terrain, "slope_heading_deg", float, source, "terrain", 0.0)
    if not -45.0 < slope < 45.0:
        raise OmnifuseError(f"{source}: key 'terrain.slope_deg' must be between -45 and 45 deg, got {slope:g}")
    sensors = _sensors(_table(doc, "sensors", source), source)
    scenario = Scenario(name=name, description=description, vehicle=vehicle, vehicle_path=vehicle_path,
                        duration_s=duration, seed=seed, physics=physics, control=control, commands=commands,
                        patches=patches, slope_deg=slope, slope_heading_deg=slope_heading, sensors=sensors,
                        source=source, text=text)
    check_sample_rates(scenario)
    for key, on in (("control.heading_hold", control.heading_hold),
                    ("control.command_frame", control.command_frame == "odom")):
        if on and not sensors.imu.orientation:
            raise OmnifuseError(f"{source}: key '{key}' needs the IMU's orientation, but "
                                "'sensors.imu.orientation' is false")
    return scenario


def check_sample_rates(scenario: Scenario) -> None:
    """Every sensor period must be a whole number of simulation steps (so stamps are exact step times)."""
    dt = scenario.physics.timestep_s
    rates = {"sensors.imu.rate_hz": scenario.sensors.imu.rate_hz,
             "sensors.encoders.rate_hz": scenario.sensors.encoders.rate_hz,
             "sensors.ground_truth.rate_hz": scenario.sensors.ground_truth_rate_hz}
    for key, rate in rates.items():
        steps = 1.0 / (rate * dt)
        if rate <= 0 or abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise OmnifuseError(
                f"{scenario.source}: key '{key}' = {rate:g} Hz is not a whole number of {dt * 1e3:g} ms steps "
                "(choose a rate whose period divides into physics.timestep_s)"
            )


# ------------------------------------------------------------------------------------------------ helpers
def _key(table: str, key: str) -> str:
    return f"{table}.{key}" if table else key


def _no_unknown(raw: dict[str, Any], allowed: set[str], source: str, table: str) -> None:
    where = f"[{table}]" if table else "top level"
    check_unknown(raw, allowed, source, label=lambda k: _key(table, k), suffix=f" in {where}", show_allowed=True)


def _table(raw: dict[str, Any], key: str, source: str, table: str = "") -> dict[str, Any]:
    value = raw.get(key, {})
    if not isinstance(value, dict):
        raise OmnifuseError(f"{source}: '{_key(table, key)}' must be a table")
    return value


def _array(raw: dict[str, Any], key: str, source: str, table: str) -> list[dict[str, Any]]:
    value = raw.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise OmnifuseError(f"{source}: '{_key(table, key)}' must be an array of tables ([[{_key(table, key)}]])")
    return value


def _get(raw: dict[str, Any], key: str, kind: Any, source: str, table: str, default: Any) -> Any:
    if key not in raw:
        return default
    return check_value(raw[key], Field(kind), source, _key(table, key))


# Sensor rates are bounded: a sample per simulation step at most (the step is at least 10 us, see params).
_MAX_RATE = Field(float, minimum=0.0, maximum=100_000.0, positive=True)
_SETTINGS_BOUNDS: dict[type, dict[str, Field]] = {
    ImuSettings: {"rate_hz": _MAX_RATE},
    EncoderSettings: {"rate_hz": _MAX_RATE, "counts_per_rev": Field(int, minimum=1, maximum=2**31)},
}


def _specs(cls: type) -> dict[str, Field]:
    """A settings table's keys: typed like the defaults, numbers >= 0 except signed ones (bias, offset, drift)."""
    specs = dataclass_fields(cls, _SETTINGS_BOUNDS.get(cls), minimum=0.0)
    return {key: (replace(spec, minimum=None) if any(w in key for w in ("bias", "offset", "drift")) else spec)
            for key, spec in specs.items()}


def _dataclass_from(cls: type, raw: dict[str, Any], source: str, table: str, skip: set[str] = frozenset()) -> Any:
    """Fill a settings dataclass from a table: known keys only, checked by :func:`_specs`."""
    specs = {k: v for k, v in _specs(cls).items() if k not in skip}
    _no_unknown(raw, set(specs) | set(skip), source, table)
    return replace(cls(), **check_table(raw, specs, source, label=lambda k: _key(table, k)))


def _vehicle(ref: str, source: str, overrides: dict[str, Any]) -> tuple[Vehicle, str]:
    path = Path(os.path.normpath(Path(source).parent / ref))   # an absolute ref stays as it is
    if not overrides:
        try:
            return load_vehicle(path), str(path)
        except OmnifuseError as exc:
            raise OmnifuseError(f"{source}: vehicle: {exc}") from None
    # Sweeps vary the vehicle: 'vehicle.roller_delta_deg' = one value per track (or one for all).
    try:
        doc = read_toml_file(path, "vehicle description")
    except OmnifuseError as exc:
        raise OmnifuseError(f"{source}: vehicle: {exc}") from None
    tracks = doc.get("tracks", [])
    for key, value in overrides.items():
        per_track = value if isinstance(value, list) else [value] * len(tracks)
        if len(per_track) != len(tracks):
            raise OmnifuseError(f"{source}: override 'vehicle.{key}' needs {len(tracks)} values, got {value!r}")
        for track, v in zip(tracks, per_track, strict=True):
            track[key] = v
    return vehicle_from_dict(doc, f"{path} (with overrides)"), str(path)


def _commands(doc: dict[str, Any], source: str, default_ramp: float) -> tuple[Command, ...]:
    out = []
    for i, raw in enumerate(_array(doc, "commands", source, "")):
        table = f"commands[{i + 1}]"
        _no_unknown(raw, {"at_s", "twist", "ramp_s"}, source, table)
        at = _get(raw, "at_s", float, source, table, None)
        twist = _get(raw, "twist", ("vec", 3), source, table, None)
        if at is None or twist is None:
            raise OmnifuseError(f"{source}: [[commands]] {i + 1} needs 'at_s' and 'twist' = [v_x, v_y, omega]")
        ramp = _get(raw, "ramp_s", float, source, table, default_ramp)
        if at < 0 or ramp < 0:
            raise OmnifuseError(f"{source}: [[commands]] {i + 1}: 'at_s' and 'ramp_s' must not be negative")
        if out and at < out[-1].at_s:
            raise OmnifuseError(f"{source}: [[commands]] {i + 1}: at_s = {at:g} comes before the previous command")
        out.append(Command(at_s=at, twist=twist, ramp_s=ramp))
    return tuple(out)


def _random_commands(raw: dict[str, Any], source: str, seed: int, start: float, duration: float,
                     ramp: float) -> tuple[Command, ...]:
    """A seeded random walk of twists: a new (v_x, v_y, omega) every segment, ending at rest."""
    table = "random_commands"
    _no_unknown(raw, {"start_s", "end_s", "segment_s", "max_speed_mps", "max_omega_radps", "ramp_s"}, source, table)
    start = _get(raw, "start_s", float, source, table, start)
    end = min(_get(raw, "end_s", float, source, table, duration - 2.0), duration)
    seg = _get(raw, "segment_s", ("vec", 2), source, table, (2.0, 8.0))
    vmax = _get(raw, "max_speed_mps", float, source, table, 0.2)
    wmax = _get(raw, "max_omega_radps", float, source, table, 0.3)
    ramp = _get(raw, "ramp_s", float, source, table, ramp)
    if not 0 < seg[0] <= seg[1]:
        raise OmnifuseError(f"{source}: key 'random_commands.segment_s' must be [min, max] with 0 < min <= max")
    check_bounds(seg[0], _SEGMENT, source, "random_commands.segment_s")
    rng = np.random.default_rng([seed, 0x5CE7])
    out = []
    t = start
    while t < end:
        heading = rng.uniform(-math.pi, math.pi)
        speed = vmax * math.sqrt(rng.uniform(0.0, 1.0))
        omega = wmax * rng.uniform(-1.0, 1.0) * (rng.uniform() < 0.6)
        out.append(Command(t, (speed * math.cos(heading), speed * math.sin(heading), omega), ramp))
        t += rng.uniform(seg[0], seg[1])
    out.append(Command(max(end, start), (0.0, 0.0, 0.0), ramp))
    return tuple(out)


def _patch(raw: dict[str, Any], index: int, source: str) -> FrictionPatch:
    table = f"terrain.patches[{index + 1}]"
    _no_unknown(raw, {"x_m", "y_m", "friction"}, source, table)
    x = _get(raw, "x_m", ("vec", 2), source, table, None)
    y = _get(raw, "y_m", ("vec", 2), source, table, None)
    mu = _get(raw, "friction", float, source, table, None)
    if x is None or y is None or mu is None:
        raise OmnifuseError(f"{source}: [[terrain.patches]] {index + 1} needs x_m = [min, max], y_m, friction")
    if x[0] >= x[1] or y[0] >= y[1] or mu <= 0:
        raise OmnifuseError(f"{source}: [[terrain.patches]] {index + 1}: need min < max and friction > 0")
    return FrictionPatch(x_m=x, y_m=y, friction=mu)


def _sensors(raw: dict[str, Any], source: str) -> SensorSettings:
    _no_unknown(raw, {"imu", "encoders", "ground_truth", "outages"}, source, "sensors")
    imu_raw = _table(raw, "imu", source, "sensors")
    imu = _dataclass_from(ImuSettings, imu_raw, source, "sensors.imu", skip={"magnetic_disturbances"})
    disturbances = []
    for i, d in enumerate(_array(imu_raw, "magnetic_disturbances", source, "sensors.imu")):
        table = f"sensors.imu.magnetic_disturbances[{i + 1}]"
        _no_unknown(d, {"start_s", "duration_s", "yaw_error_deg", "ramp_s"}, source, table)
        vals = {k: _get(d, k, float, source, table, None) for k in ("start_s", "duration_s", "yaw_error_deg")}
        if any(v is None for v in vals.values()):
            raise OmnifuseError(f"{source}: [[{table[:-4]}]] {i + 1} needs start_s, duration_s, yaw_error_deg")
        disturbances.append(MagneticDisturbance(**vals, ramp_s=_get(d, "ramp_s", float, source, table, 0.5)))
    imu = replace(imu, magnetic_disturbances=tuple(disturbances))
    encoders = _dataclass_from(EncoderSettings, _table(raw, "encoders", source, "sensors"), source,
                               "sensors.encoders")
    gt = _table(raw, "ground_truth", source, "sensors")
    _no_unknown(gt, {"rate_hz"}, source, "sensors.ground_truth")
    gt_rate = check_table(gt, {"rate_hz": _MAX_RATE}, source, label=lambda k: "sensors.ground_truth." + k).get(
        "rate_hz", 100.0)
    outages = []
    for i, o in enumerate(_array(raw, "outages", source, "sensors")):
        table = f"sensors.outages[{i + 1}]"
        _no_unknown(o, {"sensor", "start_s", "duration_s"}, source, table)
        sensor = _get(o, "sensor", str, source, table, None)
        start, duration = (_get(o, k, float, source, table, None) for k in ("start_s", "duration_s"))
        if sensor not in ("imu", "encoders") or start is None or duration is None or duration <= 0:
            raise OmnifuseError(f"{source}: [[sensors.outages]] {i + 1} needs sensor = \"imu\" or \"encoders\", "
                                "start_s and a positive duration_s")
        outages.append(Outage(sensor=sensor, start_s=start, duration_s=duration))
    return SensorSettings(imu=imu, encoders=encoders, ground_truth_rate_hz=gt_rate, outages=tuple(outages))

