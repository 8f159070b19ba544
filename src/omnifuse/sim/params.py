"""Physical parameters of the simulated vehicle (MuJoCo: the continuous-track and the hinged-roller model).

Defaults describe the paper's vehicle (Fieden 2025, Section 2.2): 100 kg in total, of which 86 kg is the body,
about 0.6 m x 0.6 m, 30 mm free rollers, rubber on concrete (friction about 1). A scenario's ``[physics]`` table
overrides any field by name; unknown names are errors.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.tomlfile import VEC, Field, check_table, check_unknown, dataclass_fields


@dataclass(frozen=True, slots=True)
class PhysicalParams:
    """Masses [kg], dimensions [m], contact and solver settings of the continuous-track model."""

    body_mass_kg: float = 86.0               # body k (paper: 86 of 100 kg)
    track_mass_kg: float = 3.5               # each track (4 x 3.5 + 86 = 100 kg)
    body_length_m: float = 0.6               # along x (the tracks)
    body_width_m: float = 0.6                # along y
    body_height_m: float = 0.15
    track_width_m: float = 0.1               # visual only
    roller_radius_m: float = 0.03            # the paper's rollers
    roller_length_m: float = 0.04            # cylindrical part of a capsule roller, along its axis
    rollers_per_patch: int = 6               # ground rollers under each track's contact patch
    contact_patch_length_m: float = 0.4      # first to last roller centre, along the track
    friction: float = 1.0                    # along the roller axis (rubber on concrete)
    rolling_friction: float = 0.0            # along the free-rolling line (0 = ideal free rollers)
    solref: tuple[float, float] = (0.05, 2.0)    # soft, overdamped: less hopping while rollers scrub
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    timestep_s: float = 0.001               # 1 ms: sensor periods are whole steps
    cone: str = "pyramidal"
    impratio: float = 1.0
    motor_time_constant_s: float = 0.02      # first-order lag of each track drive behind its command
    imu_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)   # IMU site in base_link
    settle_s: float = 1.0                    # unrecorded settling on the ground before t = 0
    # the roller model: "fixed" (rollers fixed to the body, anisotropic friction, surface-velocity tracks) or
    # "hinged" (omnifuse.sim.hinged_model: moving carriers, free rollers on hinges with bearing drag)
    roller_model: str = "fixed"
    roller_shape: str = "sphere"             # hinged: "sphere" (one contact point) or "capsule" (two: scrubs)
    roller_mass_kg: float = 0.05             # hinged: each roller
    roller_bearing_drag: float = 0.02        # hinged: Coulomb torque of each roller's bearing [N m]
    roller_bearing_damping: float = 0.0      # hinged: viscous torque of each roller's bearing [N m s/rad]
    com_offset_m: tuple[float, float] = (0.0, 0.0)   # the vehicle's centre of mass moved by (x, y) in base_link
    load_imbalance: float = 0.0              # weight moved from the inner tracks onto the outer ones (-0.9..0.9)

    @property
    def total_mass_kg(self) -> float:
        """Body plus tracks for the paper's four tracks (the model adds ``track_mass_kg`` per track)."""
        return self.body_mass_kg + 4 * self.track_mass_kg


# Every number is finite and at least 0 (the tuples: only finite); these are positive, or bounded because a
# smaller step or a longer settling would make a run hang.
_POSITIVE = ("body_mass_kg", "body_length_m", "body_width_m", "body_height_m", "track_width_m", "roller_radius_m",
             "roller_length_m", "contact_patch_length_m", "friction", "impratio", "roller_mass_kg")
HINGED_ONLY = ("roller_shape", "roller_mass_kg", "roller_bearing_drag", "roller_bearing_damping")
MAX_NUMBER = 1e4
FIELDS: dict[str, Field] = dataclass_fields(PhysicalParams, {
    **{key: Field(float, minimum=0.0, maximum=MAX_NUMBER, positive=True) for key in _POSITIVE},
    "timestep_s": Field(float, minimum=1e-5, maximum=0.01, positive=True),
    "settle_s": Field(float, minimum=0.0, maximum=60.0),
    "rollers_per_patch": Field(int, minimum=2, maximum=50),
    "cone": Field(str, choices=("pyramidal", "elliptic")),
    "roller_model": Field(str, choices=("fixed", "hinged")),
    "roller_shape": Field(str, choices=("sphere", "capsule")),
    # a fraction of the weight moved from the inner tracks onto the outer ones
    "load_imbalance": Field(float, minimum=-0.9, maximum=0.9),
    "solref": Field((VEC, 2)), "solimp": Field((VEC, 3)), "imu_position_m": Field((VEC, 3)),
    "com_offset_m": Field((VEC, 2), minimum=-MAX_NUMBER, maximum=MAX_NUMBER),
}, minimum=0.0, maximum=MAX_NUMBER)


def params_from_dict(raw: dict[str, Any], where: str, base: PhysicalParams | None = None) -> PhysicalParams:
    """Override ``base`` (default :class:`PhysicalParams`) with the keys of a ``[physics]`` table.

    ``where`` names the file and table in errors (e.g. ``"circle.toml: [physics]"``).
    """
    check_unknown(raw, FIELDS, where, show_allowed=True)
    values = check_table(raw, FIELDS, where)
    if values.get("roller_shape") == "capsule" and "cone" not in values:
        # two contact points per roller on a pyramidal cone share the load unevenly between the tracks at rest
        # (20/29/32/19 % instead of 25 % each); the elliptic cone shares it evenly
        values["cone"] = "elliptic"
    result = replace(base or PhysicalParams(), **values)
    if result.roller_model != "hinged":
        misplaced = [k for k in HINGED_ONLY if k in raw]
        if misplaced:
            raise OmnifuseError(f"{where}: key(s) {', '.join(misplaced)} need roller_model = \"hinged\" "
                                f"(the \"{result.roller_model}\" model has no roller bodies)")
    return result


OPTIONAL_KEYS = ("roller_model", "roller_shape", "roller_mass_kg", "roller_bearing_drag", "roller_bearing_damping",
                 "com_offset_m", "load_imbalance")


def params_to_dict(params: PhysicalParams) -> dict[str, Any]:
    """The parameters as plain TOML-able values (for log metadata).

    The keys of the hinged model and the load options appear only when they are used (a hinged model, or a
    value other than the default), so the metadata of a fixed-model log is what it was before they existed.
    """
    default = PhysicalParams()
    hinged = params.roller_model == "hinged"
    out = {}
    for f in fields(params):
        value = getattr(params, f.name)
        if f.name in OPTIONAL_KEYS and not hinged and value == getattr(default, f.name):
            continue
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out
