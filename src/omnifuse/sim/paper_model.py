"""The paper's ADAMS multibody model (Fieden 2025, Section 2.2) as an MJCF string generated from parameters.

Built in the paper's frame (x lateral to the right, y along the tracks, z up), so that point R's displacement
reads directly as the paper's (R_x, R_y). The model:

- body k: a free box of ``body_mass_kg`` (86 of the paper's 100 kg), point R at its origin;
- four beams (the tracks g1..g4), each on a slide joint along the track, driven by a prescribed displacement
  q_n(t) through a stiff position actuator plus a velocity feed-forward actuator (the paper's "translational
  motion kinematic forcing", a linear function of time);
- two free rollers per beam on hinges (capsules), their axes perpendicular to the free-rolling line
  u(delta_n) = (cos delta_n, sin delta_n) (docs/contract.md's delta convention: delta is the free-rolling line measured
  in the paper frame from the lateral axis);
- only the rollers touch the ground: 6 (body) + 4 (slides) + 8 (hinges) = 18 degrees of freedom, the paper's
  "mobility of 18, of which 4 displacements q1..q4 are controlled".

The slide joint's axis is -y, so its position is the paper's q_n: the displacement of body k relative to the
beam along +y (the body moves forward when q_n grows, paper Eq. 4). The geometry the paper omits (Figure 13's
dimensions) comes from the project's paper vehicle (``datasets/vehicles/paper-omnitrack.toml``): track centre
lines at x = -0.225, -0.075, 0.075, 0.225 m.

Contact settings default to the ones measured to reproduce Table 5 (FACTS.md): dt 1 ms, pyramidal cone,
impratio 1, solref 0.02 1, solimp 0.9 0.95 0.001, friction 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from omnifuse.errors import OmnifuseError

# Track centre lines in the paper frame (x to the right), left to right: tracks 1 (L12 left) .. 4 (P34 right).
# The same numbers as datasets/vehicles/paper-omnitrack.toml (lateral_offset_m = -x_paper).
PAPER_TRACK_X_M: tuple[float, float, float, float] = (-0.225, -0.075, 0.075, 0.225)


@dataclass(frozen=True, slots=True)
class PaperModelParams:
    """Physical and numerical parameters of the beam model. Lengths in m, masses in kg, time in s."""

    total_mass_kg: float = 100.0
    """The whole model (paper: 100 kg; Table 6 varies it). Body k gets what the beams and rollers leave."""
    beam_mass_kg: float = 3.0
    roller_mass_kg: float = 0.25
    """4 beams x 3 kg + 8 rollers x 0.25 kg = 14 kg, so body k is 86 of 100 kg (Section 2.2)."""
    track_x_m: tuple[float, ...] = PAPER_TRACK_X_M
    roller_radius_m: float = 0.030
    roller_half_length_m: float = 0.040
    """Half the length of the capsule's cylinder, along the roller axis."""
    roller_spacing_m: float = 0.40
    """Distance along the track between a beam's two rollers."""
    beam_drop_m: float = 0.10
    """How far below body k's origin the beams (and the roller axes) sit."""
    body_half_size_m: tuple[float, float, float] = (0.30, 0.30, 0.05)
    timestep_s: float = 0.001
    friction: float = 1.0
    cone: str = "pyramidal"
    impratio: float = 1.0
    solref: tuple[float, float] = (0.02, 1.0)
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    drive: str = "actuator"
    """How q_n(t) is prescribed: ``"actuator"`` (a stiff position actuator plus a velocity feed-forward, the
    default) or ``"equality"`` (a joint equality constraint whose target moves, the nearest MuJoCo analogue of
    ADAMS's motion constraint; MuJoCo's constraints are soft, with ``drive_timeconst_s``)."""
    slide_kp: float = 1.0e6
    """Position gain [N/m] of the actuator prescribing q_n."""
    slide_kv: float = 1.0e3
    """Velocity gain [N s/m] of the feed-forward actuator (its ctrl is q_dot_n)."""
    speed_ramp_s: float = 0.0
    """Time over which the track speed rises from 0 to q_dot_n at the start of the motion. 0 (the paper's linear
    excitation) steps the speed; a ramp is not the paper's experiment but shows how much of e is start-up slip."""
    drive_timeconst_s: float = 0.002
    """solref time constant of the equality drive (MuJoCo raises it to at least 2 timesteps)."""
    integrator: str = "implicitfast"
    """Implicit in velocity (the actuators' damping); the position gain stays explicit, so the drive's own
    stability bounds the step: kp 1e6 N/m on a 3 kg beam diverges at 5 ms."""

    @property
    def body_mass_kg(self) -> float:
        """Body k's mass: the total minus four beams and eight rollers."""
        return self.total_mass_kg - 4 * self.beam_mass_kg - 8 * self.roller_mass_kg


def roller_axis(delta_deg: float) -> tuple[float, float, float]:
    """The roller's (hinge) axis in the paper frame: perpendicular to the free-rolling line u(delta)."""
    d = math.radians(delta_deg)
    return (-math.sin(d), math.cos(d), 0.0)


def _vec(values: Sequence[float]) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _check(params: PaperModelParams, deltas_deg: Sequence[float]) -> None:
    if len(deltas_deg) != len(params.track_x_m):
        raise OmnifuseError(f"paper model: {len(deltas_deg)} roller angles given for {len(params.track_x_m)} tracks")
    if params.body_mass_kg <= 0:
        raise OmnifuseError(
            f"paper model: total_mass_kg = {params.total_mass_kg:g} leaves no mass for body k "
            f"(beams and rollers weigh {params.total_mass_kg - params.body_mass_kg:g} kg)"
        )
    if params.cone not in ("pyramidal", "elliptic"):
        raise OmnifuseError(f"paper model: cone must be 'pyramidal' or 'elliptic', got {params.cone!r}")
    if params.drive not in ("actuator", "equality"):
        raise OmnifuseError(f"paper model: drive must be 'actuator' or 'equality', got {params.drive!r}")
    if params.speed_ramp_s < 0:
        raise OmnifuseError(f"paper model: speed_ramp_s must be >= 0, got {params.speed_ramp_s:g}")
    if params.timestep_s <= 0:
        raise OmnifuseError(f"paper model: timestep_s must be positive, got {params.timestep_s:g}")


def slide_joint_name(track: int) -> str:
    """Name of track ``track``'s slide joint (1-based, as the paper numbers the tracks)."""
    return f"q{track}"


def paper_model_xml(deltas_deg: Sequence[float], params: PaperModelParams | None = None) -> str:
    """MJCF of the beam model with roller angles ``deltas_deg`` (delta_1..delta_4, degrees, paper convention).

    With ``drive="actuator"``, actuators come in pairs per track n (1-based): ``pos{n}`` (ctrl = q_n [m]) and
    ``vel{n}`` (ctrl = q_dot_n [m/s]); their sum ``kp (q_ref - q) + kv (q_dot_ref - q_dot)`` prescribes the
    displacement. With ``drive="equality"``, equality ``drive{n}`` holds q_n at its ``eq_data[0]``.
    """
    p = params or PaperModelParams()
    _check(p, deltas_deg)
    r, half, drop = p.roller_radius_m, p.roller_half_length_m, p.beam_drop_m
    body_z = r + drop  # roller centres start exactly at z = r: touching the ground
    beams = []
    for n, (x, delta) in enumerate(zip(p.track_x_m, deltas_deg, strict=True), start=1):
        axis = roller_axis(delta)
        tip = tuple(half * a for a in axis)
        rollers = []
        for k, y in enumerate((p.roller_spacing_m / 2, -p.roller_spacing_m / 2), start=1):
            rollers.append(
                f'        <body name="roller{n}{k}" pos="0 {y:.9g} 0">\n'
                f'          <joint name="hinge{n}{k}" type="hinge" axis="{_vec(axis)}"/>\n'
                f'          <geom class="roller" fromto="{_vec(tip)} {_vec(-t for t in tip)}"/>\n'
                f"        </body>"
            )
        beams.append(
            f'      <body name="beam{n}" pos="{x:.9g} 0 {-drop:.9g}">\n'
            f'        <joint name="{slide_joint_name(n)}" type="slide" axis="0 -1 0"/>\n'
            f'        <geom class="frame" type="box" size="0.02 {p.roller_spacing_m / 2:.9g} 0.01" '
            f'mass="{p.beam_mass_kg:.9g}"/>\n' + "\n".join(rollers) + "\n      </body>"
        )
    drives = []
    for n in range(1, len(p.track_x_m) + 1):
        joint = slide_joint_name(n)
        if p.drive == "actuator":
            drives.append(f'    <position name="pos{n}" joint="{joint}" kp="{p.slide_kp:.9g}"/>')
            drives.append(f'    <velocity name="vel{n}" joint="{joint}" kv="{p.slide_kv:.9g}"/>')
        else:  # q_n = eq_data[0], moved every step
            drives.append(
                f'    <joint name="drive{n}" joint1="{joint}" polycoef="0 0 0 0 0" '
                f'solref="{p.drive_timeconst_s:.9g} 1"/>'
            )
    drive_tag = "actuator" if p.drive == "actuator" else "equality"
    return f"""<mujoco model="fieden2025-beam-model">
  <compiler angle="radian"/>
  <option timestep="{p.timestep_s:.9g}" cone="{p.cone}" impratio="{p.impratio:.9g}" integrator="{p.integrator}"/>
  <default>
    <default class="frame">
      <geom contype="0" conaffinity="0" rgba="0.6 0.6 0.7 1"/>
    </default>
    <default class="roller">
      <geom type="capsule" size="{r:.9g}" mass="{p.roller_mass_kg:.9g}" contype="1" conaffinity="0" condim="3"
            friction="{p.friction:.9g} 0 0" solref="{_vec(p.solref)}" solimp="{_vec(p.solimp)}"
            rgba="0.2 0.2 0.2 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="5 5 0.1" contype="1" conaffinity="1" condim="3"
          friction="{p.friction:.9g} 0 0" solref="{_vec(p.solref)}" solimp="{_vec(p.solimp)}"/>
    <body name="body_k" pos="0 0 {body_z:.9g}">
      <freejoint name="body_k"/>
      <geom class="frame" type="box" size="{_vec(p.body_half_size_m)}" mass="{p.body_mass_kg:.9g}"/>
      <site name="R" pos="0 0 0"/>
{chr(10).join(beams)}
    </body>
  </worldbody>
  <{drive_tag}>
{chr(10).join(drives)}
  </{drive_tag}>
</mujoco>
"""
