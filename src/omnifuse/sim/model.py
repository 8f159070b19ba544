"""The MJCF of the continuous-track model, generated from a :class:`~omnifuse.vehicle.Vehicle` and
:class:`~omnifuse.sim.params.PhysicalParams` (never a hand-kept XML file), and its compiled handles.

Each track's contact patch is a row of ``rollers_per_patch`` capsule rollers fixed under the body at the
track's lateral offset y_n. A roller's axis is ``a_n = (cos delta_n, sin delta_n, 0)`` in base_link: the
paper's free-rolling line (angle delta_n from its lateral axis, x_paper = -y_rep) is ``u_n = (-sin delta_n,
cos delta_n)``, perpendicular to it. Free rolling is anisotropic friction on an explicit ``<pair>`` per
roller and the floor: ``friction`` along tangent 1 (the capsule axis, for a capsule on a plane) and
``rolling_friction`` (about 0) along the free-rolling line.

The moving track is a surface velocity (``geom_surfacevel``, MuJoCo >= 3.11): a track speed s_n moves the
ground-contacting links at ``-s_n`` along x relative to the body, so each roller's surface moves at
``R_geom^T (-s_n, 0, 0)`` in its own frame (the sign comes from the compiled model's geom frames). No slip along
a_n at a roller x_r along the track means the body point's velocity plus the surface's has no a_n component:

    (v_x - omega * y_n - s_n) cos(delta_n) + (v_y + omega * x_r) sin(delta_n) = 0
    s_n = v_x - omega * y_n + tan(delta_n) * (v_y + omega * x_r)

whose mean over a patch symmetric in x_r is the contract's constraint (docs/contract.md). Translation is exact;
yawing asks the rollers at x_r != 0 for different speeds, so they scrub along their axes (the physical
yaw-rate shortfall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.geometry import quat_from_rpy, quat_to_matrix
from omnifuse.sim.hinged_model import CARRIER_MASS_KG, HINGED_INTEGRATOR, HingedDrive, hinged_body_xml, roller_name
from omnifuse.sim.params import PhysicalParams
from omnifuse.vehicle import Vehicle

BASE_SITE = "base_link"
IMU_SITE = "imu"
FLOOR = "floor"
_MIN_FRICTION = 1e-5  # MuJoCo clamps friction coefficients to mjMINMU
# track height change per unit of load_imbalance, calibrated at the default contact (solref 0.05 2) so that the
# outer tracks carry (1 + load_imbalance) / 2 of the weight; a sphere roller (one contact) sinks further
LOAD_SHIFT_PER_UNIT_M = {"capsule": 1.9e-4, "sphere": 2.75e-4}


def roller_positions_x(params: PhysicalParams) -> np.ndarray:
    """Roller centres along the track [m], symmetric about the body centre."""
    n = params.rollers_per_patch
    return np.linspace(-params.contact_patch_length_m / 2, params.contact_patch_length_m / 2, n)


def _fmt(values: object) -> str:
    if isinstance(values, int | float):
        return f"{float(values):.9g}"
    return " ".join(f"{float(v):.9g}" for v in values)  # type: ignore[union-attr]


def _wxyz(q_xyzw: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    return (q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2])


def roller_height(params: PhysicalParams) -> float:
    """z of the roller axes in base_link (below the body box)."""
    return -(params.body_height_m / 2 + params.roller_radius_m)


def start_height(params: PhysicalParams) -> float:
    """Initial z of base_link: rollers just touching the floor (the soft contact then sinks to equilibrium)."""
    return -roller_height(params) + params.roller_radius_m


def track_heights(vehicle: Vehicle, params: PhysicalParams) -> list[float]:
    """z of each track's roller axes in base_link: ``load_imbalance`` lowers the outer tracks, raises the inner.

    Four parallel tracks under a rigid frame are over-constrained: how the weight is shared between them depends
    on how far each sits below the frame. The outer tracks (largest |y_n|) are lowered and the inner ones raised
    by ``load_imbalance * LOAD_SHIFT_PER_UNIT_M``, calibrated on the default contact so that the outer pair
    carries about (1 + load_imbalance) / 2 of the weight (docs/sim.md gives the measured shares; a softer or
    stiffer contact changes the shares, not the heights).
    """
    z_r = roller_height(params)
    if params.load_imbalance == 0.0:
        return [z_r] * len(vehicle.tracks)
    reach = [abs(t.lateral_offset_m) for t in vehicle.tracks]
    middle = 0.5 * (max(reach) + min(reach))
    shape = params.roller_shape if params.roller_model == "hinged" else "capsule"
    h = params.load_imbalance * LOAD_SHIFT_PER_UNIT_M[shape]
    return [z_r - h if r > middle else z_r + h for r in reach]


def build_mjcf(vehicle: Vehicle, params: PhysicalParams) -> str:
    """The MJCF text of ``vehicle`` with ``params`` (free body, rollers of ``roller_model``, floor pairs, sensors)."""
    p = params
    z_tracks = track_heights(vehicle, p)
    xs = roller_positions_x(p)
    half_len = p.roller_length_m / 2
    imu_rpy = vehicle.imu.rotation_rpy_deg if vehicle.imu else (0.0, 0.0, 0.0)
    imu_quat = _wxyz(quat_from_rpy(*(math.radians(a) for a in imu_rpy)))
    n_rollers = len(vehicle.tracks) * len(xs)
    hinged = p.roller_model == "hinged"
    # the fixed model's rollers are massless placeholders (1 g); the hinged ones weigh roller_mass_kg, and the
    # carriers CARRIER_MASS_KG: both come out of the body's mass, so the vehicle weighs total_mass_kg either way
    roller_mass = p.roller_mass_kg if hinged else 1e-3
    moving = n_rollers * roller_mass + (len(vehicle.tracks) * CARRIER_MASS_KG if hinged else 0.0)
    chassis_mass = p.body_mass_kg - moving
    if chassis_mass <= 0.1 * p.body_mass_kg:
        raise OmnifuseError(f"[physics]: the rollers ({n_rollers} x {roller_mass:g} kg) leave too little of "
                            f"body_mass_kg = {p.body_mass_kg:g} for the chassis")
    # com_offset_m: the chassis box (most of the mass) moves so that the whole vehicle's centre of mass moves
    # by exactly the offset; its contact is off, so only the mass distribution changes
    total = p.body_mass_kg + len(vehicle.tracks) * p.track_mass_kg
    chassis_pos = [c * total / chassis_mass for c in p.com_offset_m] + [0.0]
    geoms: list[str] = [
        f'<geom name="chassis" type="box" size="{_fmt([p.body_length_m / 2, p.body_width_m / 2, p.body_height_m / 2])}"'
        f' pos="{_fmt(chassis_pos)}" mass="{_fmt(chassis_mass)}" rgba="0.3 0.35 0.4 1"/>'
    ]
    pairs: list[str] = []
    friction = [p.friction, max(p.rolling_friction, _MIN_FRICTION), _MIN_FRICTION, _MIN_FRICTION, _MIN_FRICTION]
    for i, track in enumerate(vehicle.tracks):
        y = track.lateral_offset_m
        z_r = z_tracks[i]
        track_size = [p.contact_patch_length_m / 2 + p.roller_radius_m, p.track_width_m / 2, p.roller_radius_m * 0.8]
        geoms.append(
            f'<geom name="track_{i}" type="box" pos="{_fmt([0, y, z_r])}" size="{_fmt(track_size)}"'
            f' mass="{_fmt(p.track_mass_kg)}" rgba="0.15 0.15 0.15 0.6" group="1"/>'
        )
        if hinged:
            continue
        d = math.radians(track.roller_delta_deg)
        axis = (math.cos(d), math.sin(d), 0.0)
        for j, x in enumerate(xs):
            name = roller_name(i, j)
            geoms.append(
                f'<geom name="{name}" type="capsule" pos="{_fmt([x, y, z_r])}" zaxis="{_fmt(axis)}"'
                f' size="{_fmt([p.roller_radius_m, half_len])}" mass="{_fmt(roller_mass)}" rgba="0.8 0.5 0.1 1"/>'
            )
            pairs.append(
                f'<pair geom1="{FLOOR}" geom2="{name}" condim="3" friction="{_fmt(friction)}"'
                f' solref="{_fmt(p.solref)}" solimp="{_fmt(p.solimp)}"/>'
            )
    if hinged:
        bodies, pairs = hinged_body_xml(vehicle, p, xs, z_tracks, _fmt)
        geoms.extend(bodies)
    # the hinged drives are stiff joint dampers: "discrete" solves the contacts in the same damped metric as the
    # update (with Euler the solver would see a free 0.3 kg carrier and the vehicle jumps off the ground)
    integrator = HINGED_INTEGRATOR if hinged else "Euler"
    # 34 degrees of freedom in chains of three bodies: sparse Jacobians step about 25 % faster than dense ones
    jacobian = ' jacobian="sparse"' if hinged else ""
    imu_site = f'<site name="{IMU_SITE}" pos="{_fmt(p.imu_position_m)}" quat="{_fmt(imu_quat)}" size="0.01"/>'
    return "\n".join([
        f'<mujoco model="{_xml_escape(vehicle.name)}">',
        f'  <option timestep="{_fmt(p.timestep_s)}" cone="{p.cone}" impratio="{_fmt(p.impratio)}"'
        f' integrator="{integrator}"{jacobian}/>',
        '  <default><geom contype="0" conaffinity="0"/></default>',
        "  <worldbody>",
        f'    <geom name="{FLOOR}" type="plane" size="0 0 1" rgba="0.7 0.7 0.7 1"/>',
        f'    <body name="{BASE_SITE}" pos="{_fmt([0, 0, start_height(p)])}">',
        "      <freejoint/>",
        *(f"      {g}" for g in geoms),
        f'      <site name="{BASE_SITE}" size="0.01"/>',
        f"      {imu_site}",
        "    </body>",
        "  </worldbody>",
        "  <contact>",
        *(f"    {c}" for c in pairs),
        "  </contact>",
        "  <sensor>",
        f'    <framepos name="base_pos" objtype="site" objname="{BASE_SITE}"/>',
        f'    <framequat name="base_quat" objtype="site" objname="{BASE_SITE}"/>',
        f'    <velocimeter name="base_vel" site="{BASE_SITE}"/>',
        f'    <gyro name="base_gyro" site="{BASE_SITE}"/>',
        f'    <gyro name="imu_gyro" site="{IMU_SITE}"/>',
        f'    <accelerometer name="imu_accel" site="{IMU_SITE}"/>',
        f'    <framequat name="imu_quat" objtype="site" objname="{IMU_SITE}"/>',
        "  </sensor>",
        "</mujoco>",
    ]) + "\n"


def _xml_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;").replace(">", "&gt;")


@dataclass
class CompiledVehicle:
    """A compiled model with the indices the generator needs.

    ``roller_geoms[k]`` is a geom id, ``roller_track[k]`` its track index and ``pair_ids[k]`` its floor pair.
    ``link_velocity_in_geom[k]`` is the unit track-link velocity (direction of -x of base_link, the links'
    motion per unit track speed) expressed in that roller's geom frame, read from the compiled model, so a
    track speed s_n gives ``geom_surfacevel[k, :3] = s_n * link_velocity_in_geom[k]`` with the right sign
    whatever MuJoCo did with the capsule's frame. The hinged model (``drive`` set) moves carriers instead;
    its ``link_velocity_in_geom`` is zero (no surface velocities).
    """

    model: object
    roller_geoms: np.ndarray
    roller_track: np.ndarray
    pair_ids: np.ndarray
    link_velocity_in_geom: np.ndarray
    sensor_slices: dict[str, slice]
    mjcf: str
    drive: HingedDrive | None = None

    @property
    def isotropic_friction(self) -> bool:
        """True when the roller contacts' friction is the same along both tangents (the hinged model)."""
        return self.drive is not None

    def set_track_speeds(self, data: object, speeds: np.ndarray) -> None:
        """Make the tracks run at ``speeds`` [m/s] (surface velocities, or the hinged carriers' drives)."""
        if self.drive is not None:
            self.drive.set_speeds(data, speeds)
        else:
            velocity = speeds[self.roller_track, None] * self.link_velocity_in_geom
            self.model.geom_surfacevel[self.roller_geoms, :3] = velocity

    def after_step(self, data: object) -> None:
        """Bookkeeping between steps (the hinged model's endless tracks)."""
        if self.drive is not None:
            self.drive.recycle(data)


def compile_vehicle(vehicle: Vehicle, params: PhysicalParams) -> CompiledVehicle:
    """Build the MJCF and compile it with MuJoCo (imported here: the core install runs without it)."""
    import mujoco

    xml = build_mjcf(vehicle, params)
    model = mujoco.MjModel.from_xml_string(xml)
    model.flg_surfacevel = 1
    ids, tracks, pairs, dirs = [], [], [], []
    n_per = params.rollers_per_patch
    for i in range(len(vehicle.tracks)):
        for j in range(n_per):
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, roller_name(i, j))
            ids.append(gid)
            tracks.append(i)
            q = model.geom_quat[gid]  # w, x, y, z relative to the body
            r_geom_in_body = quat_to_matrix((q[1], q[2], q[3], q[0]))
            dirs.append(r_geom_in_body.T @ np.array([-1.0, 0.0, 0.0]) if params.roller_model == "fixed"
                        else np.zeros(3))
    roller_geoms = np.array(ids)
    for k in range(model.npair):
        pairs.append(int(np.nonzero(roller_geoms == model.pair_geom2[k])[0][0]))
    pair_ids = np.empty(len(ids), dtype=int)
    pair_ids[np.array(pairs)] = np.arange(model.npair)
    slices = {}
    for s in range(model.nsensor):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, s)
        adr, dim = int(model.sensor_adr[s]), int(model.sensor_dim[s])
        slices[name] = slice(adr, adr + dim)
    return CompiledVehicle(model=model, roller_geoms=roller_geoms, roller_track=np.array(tracks), pair_ids=pair_ids,
                           link_velocity_in_geom=np.array(dirs), sensor_slices=slices, mjcf=xml,
                           drive=HingedDrive(model, vehicle, params) if params.roller_model == "hinged" else None)
