"""The hinged-roller model in real MuJoCo runs: it builds, drives straight, rotates with its physical slip,
bearing drag makes the body creep in yaw, and the centre-of-mass and load options move what they should."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_testing import make_scenario, twist_commands

from omnifuse.errors import OmnifuseError
from omnifuse.sim.generator import simulate
from omnifuse.sim.model import build_mjcf, compile_vehicle
from omnifuse.sim.params import PhysicalParams, params_from_dict, params_to_dict
from omnifuse.vehicle import load_vehicle

from support import VEHICLES

PAPER = load_vehicle(VEHICLES / "paper-omnitrack.toml")


def _physics(**keys: object) -> str:
    def value(v: object) -> str:
        return f'"{v}"' if isinstance(v, str) else str(list(v) if isinstance(v, tuple) else v)
    return "[physics]\nroller_model = \"hinged\"\n" + "".join(f"{k} = {value(v)}\n" for k, v in keys.items())


def _steady(twist, duration_s=3.0, vehicle="paper-omnitrack.toml", **physics):
    record = simulate(make_scenario(_physics(**physics) + twist_commands((0.2, twist)), duration_s=duration_s,
                                    vehicle=vehicle))
    steady = record.times_s > 1.5
    return record, record.base_vel[steady, :2].mean(axis=0), float(record.base_rate[steady, 2].mean())


def _track_loads(params: PhysicalParams) -> np.ndarray:
    """Each track's share of the normal contact force after 1.5 s at rest."""
    import mujoco

    cv = compile_vehicle(PAPER, params)
    data = mujoco.MjData(cv.model)
    mujoco.mj_step(cv.model, data, nstep=1500)
    track_of = dict(zip(cv.roller_geoms.tolist(), cv.roller_track.tolist(), strict=True))
    loads = np.zeros(len(PAPER.tracks))
    force = np.zeros(6)
    for i in range(data.ncon):
        contact = data.contact[i]
        mujoco.mj_contactForce(cv.model, data, i, force)
        loads[track_of.get(contact.geom2, track_of.get(contact.geom1))] += force[0]
    return loads / loads.sum()


def test_hinged_mjcf_has_carriers_and_rollers_on_hinges():
    params = params_from_dict({"roller_model": "hinged"}, "<test>")
    xml = build_mjcf(PAPER, params)
    assert xml.count('type="slide"') == 4 and xml.count('type="hinge"') == 4 * 6
    assert xml.count('type="sphere"') == 24 and xml.count("<pair ") == 24
    assert 'frictionloss="0.02"' in xml and 'integrator="discrete"' in xml
    cv = compile_vehicle(PAPER, params)
    assert cv.model.nv == 6 + 4 + 24
    assert math.isclose(float(cv.model.body_subtreemass[1]), params.total_mass_kg, rel_tol=1e-9)
    # friction is isotropic on the rollers (the hinge does the rolling)
    np.testing.assert_allclose(cv.model.pair_friction[:, 0], cv.model.pair_friction[:, 1])


@pytest.mark.parametrize("twist", [(0.15, 0.0, 0.0), (0.0, 0.12, 0.0), (-0.08, 0.08, 0.0)])
def test_hinged_model_drives_straight(twist):
    """Within 0.5 % of the commanded velocity, yaw creep below 0.2 deg/m at the default bearing drag."""
    record, v, rate = _steady(twist)
    speed = math.hypot(twist[0], twist[1])
    assert np.linalg.norm(v - twist[:2]) < 0.005 * speed
    assert abs(math.degrees(rate) / speed) < 0.2
    assert record.min_contacts == 24                  # the endless track keeps every roller on the ground


def test_endless_track_recycles_rollers_without_a_jump():
    import mujoco

    params = params_from_dict({"roller_model": "hinged"}, "<test>")
    cv = compile_vehicle(PAPER, params)
    data = mujoco.MjData(cv.model)
    mujoco.mj_step(cv.model, data, nstep=500)
    cv.set_track_speeds(data, np.full(4, 0.15))
    heights = []
    for _ in range(400):                    # 2 s: about 4 pitches of 0.08 m per track
        mujoco.mj_step(cv.model, data, nstep=5)
        cv.after_step(data)
        heights.append(data.qpos[2])
    assert cv.drive.recycled >= 12
    assert np.all(np.abs(data.qpos[cv.drive.slide_qpos]) <= 0.5 * 0.08 + 0.001)
    assert np.ptp(heights[100:]) < 2e-4      # no hop when a roller is handed over


def test_hinged_rotation_slip_is_physical_and_uneven_load_slows_it():
    """Rotation in place reaches a fraction of the command: measured 0.40 (45/135) and 0.72 (30/150); with
    the outer tracks carrying 70 % of the weight (load_imbalance 0.4) 0.05."""
    _, _, rate = _steady((0.0, 0.0, 0.3), duration_s=3.0)
    assert 0.3 < rate / 0.3 < 0.5
    _, _, rate_30 = _steady((0.0, 0.0, 0.3), duration_s=3.0, vehicle="omnitrack-30-150.toml")
    assert 0.6 < rate_30 / 0.3 < 0.85
    _, _, uneven = _steady((0.0, 0.0, 0.3), duration_s=3.0, load_imbalance=0.4)
    assert uneven < 0.5 * rate


def test_bearing_drag_makes_the_body_yaw_in_sideways_travel():
    _, v0, free = _steady((0.0, 0.15, 0.0), roller_bearing_drag=0.0)
    _, v1, dragged = _steady((0.0, 0.15, 0.0), roller_bearing_drag=0.08)
    assert abs(math.degrees(free) / 0.15) < 0.02
    assert math.degrees(dragged) / 0.15 < -0.15       # measured -0.24 deg/m
    assert v1[1] < v0[1]                             # and the drag costs a little speed


@pytest.mark.parametrize("model", ["fixed", "hinged"])
def test_com_offset_moves_the_centre_of_mass_and_the_loads(model):
    import mujoco

    params = PhysicalParams(roller_model=model, com_offset_m=(0.05, 0.03))
    cv = compile_vehicle(PAPER, params)
    data = mujoco.MjData(cv.model)
    mujoco.mj_forward(cv.model, data)
    np.testing.assert_allclose(data.subtree_com[1][:2] - data.xpos[1][:2], [0.05, 0.03], atol=1e-9)
    loads = _track_loads(params)
    assert loads[0] + loads[1] > 0.55                # the left module (y > 0) carries more


@pytest.mark.parametrize("model", ["fixed", "hinged"])
def test_load_imbalance_moves_weight_onto_the_outer_tracks(model):
    even = _track_loads(PhysicalParams(roller_model=model))
    np.testing.assert_allclose(even, 0.25, atol=0.005)
    loads = _track_loads(PhysicalParams(roller_model=model, load_imbalance=0.5))
    assert abs(loads[0] + loads[3] - 0.75) < 0.02


@pytest.mark.parametrize(("raw", "message"), [
    ({"roller_bearing_drag": 0.1}, "roller_bearing_drag need roller_model = \"hinged\""),
    ({"roller_model": "magnetic"}, "'roller_model' must be one of fixed, hinged"),
    ({"roller_model": "hinged", "roller_shape": "cube"}, "'roller_shape' must be one of sphere, capsule"),
    ({"load_imbalance": 1.5}, "between -0.9 and 0.9"),
    ({"com_offset_m": [0.1]}, "'com_offset_m' must be a list of 2 numbers"),
    ({"roller_model": "hinged", "roller_bearing_drag": -0.1}, "must not be negative"),
])
def test_physics_keys_are_validated(raw, message):
    with pytest.raises(OmnifuseError, match=r"x\.toml: \[physics\]") as err:
        params_from_dict(raw, "x.toml: [physics]")
    assert message in str(err.value)


def test_capsule_rollers_default_to_the_elliptic_cone_and_metadata_keeps_fixed_logs_unchanged():
    capsule = params_from_dict({"roller_model": "hinged", "roller_shape": "capsule"}, "<test>")
    assert capsule.cone == "elliptic"
    assert params_from_dict({"roller_model": "hinged", "roller_shape": "capsule", "cone": "pyramidal"},
                            "<test>").cone == "pyramidal"
    assert "roller_model" not in params_to_dict(PhysicalParams())
    assert params_to_dict(PhysicalParams(com_offset_m=(0.1, 0.0)))["com_offset_m"] == [0.1, 0.0]
    assert params_to_dict(capsule)["roller_bearing_drag"] == 0.02


def test_friction_patches_set_both_tangents_of_the_hinged_rollers():
    from omnifuse.sim.terrain import patch_updater

    scenario = make_scenario(_physics() + twist_commands((0.2, (0.1, 0.0, 0.0)))
                             + "[[terrain.patches]]\nx_m = [-1.0, 0.1]\ny_m = [-1.0, 1.0]\nfriction = 0.2\n")
    cv = compile_vehicle(scenario.vehicle, scenario.physics)
    import mujoco

    data = mujoco.MjData(cv.model)
    mujoco.mj_forward(cv.model, data)
    update = patch_updater(scenario, (0.0, 0.0, 0.0, 0.0), None, cv.isotropic_friction)
    update(data.geom_xpos[cv.roller_geoms], cv.model.pair_friction, cv.pair_ids)
    on_patch = data.geom_xpos[cv.roller_geoms][:, 0] <= 0.1
    friction = cv.model.pair_friction[cv.pair_ids]
    np.testing.assert_allclose(friction[on_patch, :2], 0.2)
    np.testing.assert_allclose(friction[~on_patch, :2], 1.0)
    assert on_patch.sum() == 16                       # 4 of the 6 rollers of each track stand at x <= 0.1
