"""The ground: a plane (flat or a constant slope) with friction patches, in MuJoCo terms.

A slope is gravity tilted in MuJoCo's world (which stays the ground plane's frame); :func:`to_gravity_frame`
turns recorded positions and orientations back into the gravity-aligned frame the outputs use.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from omnifuse.geometry import quat_to_matrix
from omnifuse.sim.scenario import Scenario
from omnifuse.sim.sensors import quat_multiply_array

PATCH_UPDATE_S = 0.02      # friction patches are looked up at 50 Hz (rollers move ~4 mm between looks)
GRAVITY_MPS2 = 9.81        # MuJoCo's default gravity


def slope_rotation(scenario: Scenario) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The ground plane's orientation in the gravity-aligned frame (quaternion x y z w, matrix), None if flat.

    The plane rises by ``slope_deg`` along ``slope_heading_deg``: it is turned about the horizontal axis
    (-sin h, cos h, 0) by -slope, which lifts the uphill direction (cos h, sin h, 0) by the slope.
    """
    if scenario.slope_deg == 0.0:
        return None, None
    h, angle = math.radians(scenario.slope_heading_deg), -math.radians(scenario.slope_deg)
    axis = np.array([-math.sin(h), math.cos(h), 0.0])
    q = (*(axis * math.sin(angle / 2)).tolist(), math.cos(angle / 2))
    return np.array(q), quat_to_matrix(q)


def to_gravity_frame(pos: np.ndarray | None, quat: np.ndarray, q_slope: np.ndarray | None,
                      r_slope: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray]:
    """Positions (n, 3) and orientations (n, 4) from MuJoCo's world (the ground plane) to the gravity frame."""
    if q_slope is None or r_slope is None:
        return pos, quat
    rotated = quat_multiply_array(np.broadcast_to(q_slope, quat.shape), quat)
    return (None if pos is None else pos @ r_slope.T), rotated


def patch_updater(scenario: Scenario, origin: tuple[float, float, float, float],
                   r_slope: np.ndarray | None, isotropic: bool = False) -> Callable[..., None]:
    """Set each roller's floor-pair friction from the patch it stands on (patches in odom = the start pose).

    The fixed-roller model's friction acts along the roller axis only (the first tangent); ``isotropic``
    (hinged rollers) sets both tangents.
    """
    columns = slice(0, 2) if isotropic else slice(0, 1)
    base = scenario.physics.friction
    x0, y0, _, yaw0 = origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    bounds = np.array([[*pt.x_m, *pt.y_m] for pt in scenario.patches])
    mus = np.array([pt.friction for pt in scenario.patches])

    def update(roller_pos: np.ndarray, pair_friction: np.ndarray, pair_ids: np.ndarray) -> None:
        if r_slope is not None:
            roller_pos = roller_pos @ r_slope.T
        dx, dy = roller_pos[:, 0] - x0, roller_pos[:, 1] - y0
        ox, oy = c * dx + s * dy, -s * dx + c * dy
        inside = ((ox[:, None] >= bounds[:, 0]) & (ox[:, None] <= bounds[:, 1])
                  & (oy[:, None] >= bounds[:, 2]) & (oy[:, None] <= bounds[:, 3]))
        mu = np.where(inside.any(axis=1), mus[np.argmax(inside, axis=1)], base)
        pair_friction[pair_ids, columns] = mu[:, None]

    return update
