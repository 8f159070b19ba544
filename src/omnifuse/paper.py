"""The paper's own two-track module solution, in the paper's frame (Fieden 2025, Section 2.1).

The paper's frame has x lateral (to the right), y along the tracks, z up; angles from +x. Its module L12 is
tracks 1 (left) and 2 (right) with roller angles delta_1 and delta_2. The one conversion to REP-103
(base_link: x forward along the tracks, y left) is :func:`paper_to_rep103`:

    x_rep = y_paper,   y_rep = -x_paper.

Units are whatever the caller uses consistently (the paper's tables use mm/s and mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from omnifuse.errors import SingularLayoutError


@dataclass(frozen=True, slots=True)
class ModuleVelocity:
    """Eqs. 7-10 and 12-13: slider rates b_dot, f_dot and the module point's velocity v_L = v_R."""

    b_dot: float
    f_dot: float
    v_x: float
    v_y: float

    @property
    def speed(self) -> float:
        """|v_R|, the paper's V_R^K."""
        return math.hypot(self.v_x, self.v_y)

    @property
    def gamma_deg(self) -> float:
        """gamma = atan2(v_Ry, v_Rx) (Eq. 9 / Eq. 13), in degrees."""
        return math.degrees(math.atan2(self.v_y, self.v_x))


@dataclass(frozen=True, slots=True)
class ModulePosition:
    """Eqs. 4-6 and 11: slider extensions b, f and the new position S_R of point R."""

    b: float
    f: float
    x: float
    y: float


def _solve(delta1_deg: float, delta2_deg: float, q1: float, q2: float) -> tuple[float, float]:
    """Solve ``b cos d2 = f cos d1`` and ``b sin d2 + q2 = f sin d1 + q1`` for (b, f).

    This is the projection of the vector chain (Eq. 4 / Eq. 5), and its time derivative (Eq. 7) for rates.
    The determinant is sin(d2 - d1): zero when the two rollers share a line (the singular configuration).
    """
    d1, d2 = math.radians(delta1_deg), math.radians(delta2_deg)
    det = math.sin(d2 - d1)
    if abs(det) < 1e-12:
        raise SingularLayoutError(
            f"module with delta1 = {delta1_deg:g} and delta2 = {delta2_deg:g} deg: both tracks' rollers roll "
            "along the same line, so the module's motion is not determined"
        )
    # [cos d2, -cos d1; sin d2, -sin d1] @ (b, f) = (0, q1 - q2), by Cramer's rule.
    rhs = q1 - q2
    b = math.cos(d1) * rhs / det
    f = math.cos(d2) * rhs / det
    return b, f


def module_velocity(delta1_deg: float, delta2_deg: float, q1_dot: float, q2_dot: float) -> ModuleVelocity:
    """Eqs. 7-9 (and 12-13 for point R): b_dot, f_dot and v_L from the track rates q1_dot, q2_dot.

    ``v_L = (b_dot cos d2, b_dot sin d2 + q2_dot) = (f_dot cos d1, f_dot sin d1 + q1_dot)`` (Eq. 8).
    """
    b_dot, f_dot = _solve(delta1_deg, delta2_deg, q1_dot, q2_dot)
    d2 = math.radians(delta2_deg)
    return ModuleVelocity(b_dot=b_dot, f_dot=f_dot, v_x=b_dot * math.cos(d2), v_y=b_dot * math.sin(d2) + q2_dot)


def module_position(delta1_deg: float, delta2_deg: float, q1: float, q2: float) -> ModulePosition:
    """Eq. 11: the position S_R of point R after track displacements q1 = q3 and q2 = q4 from (0, 0).

    ``S_R = (b cos d2, b sin d2 + q2) = (f cos d1, f sin d1 + q1)``, with the sliders' spacing taken equal to
    the track spacing d (the paper's assumption), so the geometry constants a and d cancel.
    """
    b, f = _solve(delta1_deg, delta2_deg, q1, q2)
    d2 = math.radians(delta2_deg)
    return ModulePosition(b=b, f=f, x=b * math.cos(d2), y=b * math.sin(d2) + q2)


def paper_to_rep103(x_paper: float, y_paper: float) -> tuple[float, float]:
    """The one conversion from the paper's frame (x right, y forward) to REP-103 (x forward, y left)."""
    return y_paper, -x_paper


def rep103_to_paper(x_rep: float, y_rep: float) -> tuple[float, float]:
    """Inverse of :func:`paper_to_rep103`."""
    return -y_rep, x_rep
