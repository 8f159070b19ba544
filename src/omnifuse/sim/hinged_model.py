"""The hinged-roller model: each track is a carrier that really moves, with free rollers on passive hinges.

The second physics model of :mod:`omnifuse.sim` (``[physics] roller_model = "hinged"``), the mechanism of the
paper's ADAMS model (Fieden 2025, Section 2.2) made continuous:

- each track's contact patch is a **carrier** body on a slide joint along base_link x, carrying
  ``rollers_per_patch`` roller bodies at a pitch ``p = contact_patch_length_m / (rollers_per_patch - 1)``;
  a track speed s_n moves the carrier at ``-s_n`` (the ground links move backwards when the vehicle drives
  forwards, paper Eq. 4);
- each **roller** is a body on a passive hinge along its axis ``a_n = (cos delta_n, sin delta_n, 0)``, with
  its own mass and inertia, **isotropic** Coulomb friction on the floor (the rolling is the hinge, not an
  anisotropic-friction trick) and **bearing drag**: a Coulomb torque (MuJoCo ``frictionloss``) and a viscous
  one (``damping``) about the hinge;
- rollers are spheres (one contact point: no torsional scrub) or capsules (two contact points along the
  axis: they scrub when the body yaws), ``roller_shape``.

The drive is a stiff viscous coupling (joint damping ``B`` on the slide, integrated implicitly by MuJoCo's
Euler integrator, plus a generalized force ``B * v_target``): the carrier follows the commanded speed within
``load / B`` (about 1e-4 m/s at a full track's friction force), i.e. a speed-controlled motor.

A track has no end here: when a carrier has moved half a pitch from its home position it is moved back by
one pitch and every roller takes over the spin of its neighbour, so the rollers stand exactly where their
neighbours stood, with their neighbours' spin. That is a discrete track on a flat rigid patch: a roller leaves
at one end as another arrives at the other (the patch's centroid saw-tooths by up to half a pitch, as on a real
track). The carriers' small mass (the rollers') jumps by one pitch with it: the vehicle's centre of mass moves
by less than 0.1 mm.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from omnifuse.sim.params import PhysicalParams
from omnifuse.vehicle import Vehicle

DRIVE_DAMPING_NSPM = 2.0e6      # slide damping [N s/m]: carrier speed error = track force / this
HINGED_INTEGRATOR = "discrete"   # constraint forces computed against M + h*D (the stiff drive dampers)
CARRIER_MASS_KG = 0.01           # the frame that holds a patch's rollers (the rollers carry their own mass)


def carrier_name(track_index: int) -> str:
    return f"carrier_{track_index}"


def slide_name(track_index: int) -> str:
    return f"track_slide_{track_index}"


def hinge_name(track_index: int, roller_index: int) -> str:
    return f"roller_hinge_{track_index}_{roller_index}"


def roller_pitch(params: PhysicalParams) -> float:
    return params.contact_patch_length_m / (params.rollers_per_patch - 1)


def roller_name(track_index: int, roller_index: int) -> str:
    return f"roller_{track_index}_{roller_index}"


def hinged_body_xml(vehicle: Vehicle, params: PhysicalParams, xs: np.ndarray, z_tracks: list[float],
                    fmt: Callable[[object], str]) -> tuple[list[str], list[str]]:
    """MJCF lines of the carriers (children of base_link) and the roller-floor contact pairs."""
    p = params
    bodies: list[str] = []
    pairs: list[str] = []
    mu = p.friction
    friction = [mu, mu, 1e-5, 1e-5, 1e-5]      # isotropic sliding friction; the hinge does the rolling
    if p.roller_shape == "sphere":
        size = fmt(p.roller_radius_m)
        inertia = 0.4 * p.roller_mass_kg * p.roller_radius_m ** 2
    else:
        size = fmt([p.roller_radius_m, p.roller_length_m / 2])
        inertia = 0.5 * p.roller_mass_kg * p.roller_radius_m ** 2
    for i, track in enumerate(vehicle.tracks):
        d = math.radians(track.roller_delta_deg)
        axis = (math.cos(d), math.sin(d), 0.0)
        bodies.append(f'<body name="{carrier_name(i)}" pos="{fmt([0, track.lateral_offset_m, z_tracks[i]])}">')
        bodies.append(f'  <joint name="{slide_name(i)}" type="slide" axis="1 0 0" damping="{fmt(DRIVE_DAMPING_NSPM)}"'
                      ' limited="false"/>')
        bodies.append(f'  <inertial pos="0 0 0" mass="{fmt(CARRIER_MASS_KG)}" diaginertia="1e-5 1e-5 1e-5"/>')
        for j, x in enumerate(xs):
            name = roller_name(i, j)
            bodies.append(f'  <body name="{name}" pos="{fmt([x, 0, 0])}" zaxis="{fmt(axis)}">')
            bodies.append(f'    <joint name="{hinge_name(i, j)}" type="hinge" axis="0 0 1"'
                          f' damping="{fmt(p.roller_bearing_damping)}" frictionloss="{fmt(p.roller_bearing_drag)}"/>')
            # a solid roller's inertia (the same about every axis: only the hinge axis's matters)
            bodies.append(f'    <inertial pos="0 0 0" mass="{fmt(p.roller_mass_kg)}"'
                          f' diaginertia="{fmt([inertia, inertia, inertia])}"/>')
            bodies.append(f'    <geom name="{name}" type="{p.roller_shape}" size="{size}" rgba="0.8 0.5 0.1 1"/>')
            bodies.append("  </body>")
            pairs.append(
                f'<pair geom1="floor" geom2="{name}" condim="3" friction="{fmt(friction)}"'
                f' solref="{fmt(p.solref)}" solimp="{fmt(p.solimp)}"/>'
            )
        bodies.append("</body>")
    return bodies, pairs


class HingedDrive:
    """Run-time handles of the hinged model: track speeds to the carriers' drives, and the endless track."""

    def __init__(self, model: object, vehicle: Vehicle, params: PhysicalParams) -> None:
        import mujoco

        n_tracks, n_rollers = len(vehicle.tracks), params.rollers_per_patch
        jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, slide_name(i)) for i in range(n_tracks)]
        self.slide_qpos = np.array([model.jnt_qposadr[j] for j in jid])
        self.slide_dof = np.array([model.jnt_dofadr[j] for j in jid])
        hinges = [[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, hinge_name(i, j)) for j in range(n_rollers)]
                  for i in range(n_tracks)]
        self.hinge_dof = np.array([[model.jnt_dofadr[j] for j in row] for row in hinges])   # (tracks, rollers)
        self.damping = np.asarray(model.dof_damping[self.slide_dof]).copy()
        self.pitch = roller_pitch(params)
        self.recycled = 0
        # MuJoCo scales a contact's softness by its bodies' inverse weights (body_invweight0); a 50 g roller on
        # a hinge would make its contacts about 20x softer than the chassis's (a 2 cm sink at rest). Giving the
        # rollers the chassis's weights makes the contact as stiff as the fixed model's (same solref, solimp).
        roller_bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, roller_name(i, j))
                         for i in range(n_tracks) for j in range(n_rollers)]
        base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base_link")
        model.body_invweight0[roller_bodies] = model.body_invweight0[base]

    def set_speeds(self, data: object, speeds: np.ndarray) -> None:
        """Drive each carrier at -s_n (with the implicit damping B, the force B * v_target holds it there)."""
        data.qfrc_applied[self.slide_dof] = -self.damping * speeds

    def recycle(self, data: object) -> None:
        """Move a carrier that left its home by more than half a pitch back by one pitch (see the module doc)."""
        offset = data.qpos[self.slide_qpos]
        half = 0.5 * self.pitch
        if np.all(np.abs(offset) <= half):
            return
        for i in np.nonzero(np.abs(offset) > half)[0]:
            dofs = self.hinge_dof[i]
            spin = data.qvel[dofs].copy()
            if offset[i] < 0:     # moved backwards: roller j now stands where roller j + 1 stood
                data.qpos[self.slide_qpos[i]] += self.pitch
                data.qvel[dofs[:-1]] = spin[1:]
            else:
                data.qpos[self.slide_qpos[i]] -= self.pitch
                data.qvel[dofs[1:]] = spin[:-1]
            self.recycled += 1
