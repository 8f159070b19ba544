"""Is an estimate fit to leave the filter? Finite pose and twist, positive definite pose and twist covariances.

Sylvester's criterion on each symmetric 3x3 block (every leading minor > 0), after a finite test (NaN and inf
propagate through a sum). Pure and numba-compilable: the fast path runs :func:`estimate_problem` compiled on
x and P; the other backends run :func:`estimate_problem_of_lists` on Python floats.
"""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.counters import NS_DIAGNOSTICS
from omnifuse.estimator.jit import jitable
from omnifuse.estimator.state import GYRO_BIAS, IMU_YAW_DRIFT, IMU_YAW_OFFSET, SLIP, YAW

OK, NOT_FINITE, POSE_NOT_PD, TWIST_NOT_PD = range(4)
REASONS = ("", "not_finite", "pose_covariance_not_positive_definite", "twist_covariance_not_positive_definite")
"""``summary()["estimates_withheld"]`` keys, by :func:`estimate_problem` code."""


@jitable
def positive_definite_3x3(a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float,
                          i: float) -> bool:
    """The symmetric 3x3 [[a, b, c], [d, e, f], [g, h, i]] is finite and positive definite."""
    if not math.isfinite(a + b + c + d + e + f + g + h + i):
        return False
    return a > 0.0 and a * e - b * d > 0.0 and a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) > 0.0


@jitable
def estimate_problem(x: np.ndarray, P: np.ndarray) -> int:
    """:data:`OK`, or what is wrong with the estimate (x[0:6], P[0:3, 0:3], P[3:6, 3:6]) of state x, P."""
    if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5]):
        return NOT_FINITE
    for k in range(2):
        o = 3 * k
        if not positive_definite_3x3(P[o, o], P[o, o + 1], P[o, o + 2], P[o + 1, o], P[o + 1, o + 1],
                                     P[o + 1, o + 2], P[o + 2, o], P[o + 2, o + 1], P[o + 2, o + 2]):
            return POSE_NOT_PD + k
    return OK


def estimate_problem_of_lists(values: list[float], pose_covariance: list[float], twist_covariance: list[float]
                              ) -> int:
    """:func:`estimate_problem` of Python floats: pose and twist ``values`` (6), both covariances row-major."""
    if not math.isfinite(values[0] + values[1] + values[2] + values[3] + values[4] + values[5]):
        return NOT_FINITE
    if not positive_definite_3x3(*pose_covariance):
        return POSE_NOT_PD
    if not positive_definite_3x3(*twist_covariance):
        return TWIST_NOT_PD
    return OK


ESTIMATE_VALUES = 31 + NS_DIAGNOSTICS
"""Length of :func:`estimate_values`' ``out``: x[0:6], the pose block (9, row-major), the twist block (9), the
:data:`STATE_DIAGNOSTICS` (7), then the slotted diagnostics (``counters.SLOT_DIAGNOSTICS``)."""
STATE_DIAGNOSTICS = ("slip/rotation_factor", "slip/rotation_factor_sigma", "gyro_bias", "gyro_bias_sigma",
                     "sigma/yaw_deg", "imu_yaw_offset_deg", "imu_yaw_drift_deg_per_min")
"""The diagnostics every estimate reads off the state, in the order of :func:`estimate_values`' ``out[24:]``."""


@jitable
def _sigma(var: float) -> float:
    """sqrt(max(var, 0.0)) as Python evaluates it (a NaN stays NaN, -0.0 stays -0.0)."""
    return math.sqrt(0.0 if var < 0.0 else var)


@jitable
def estimate_values(x: np.ndarray, P: np.ndarray, out: np.ndarray, slots: np.ndarray) -> int:
    """:func:`estimate_problem` of x, P, and everything an estimate holds into ``out`` (:data:`ESTIMATE_VALUES`
    floats): x[0:6], P[0:3, 0:3] and P[3:6, 3:6] row-major, the :data:`STATE_DIAGNOSTICS` (k and its sigma,
    b_g and its sigma, the yaw's sigma [deg], psi [deg], d_psi [deg/min]), then a copy of the slotted
    diagnostics (``slots[:counters.NS_DIAGNOSTICS]``, the estimate's snapshot of them). One compiled call per
    estimate."""
    for i in range(6):
        out[i] = x[i]
    for r in range(3):
        for c in range(3):
            out[6 + 3 * r + c] = P[r, c]
            out[15 + 3 * r + c] = P[3 + r, 3 + c]
    out[24] = x[SLIP]
    out[25] = _sigma(P[SLIP, SLIP])
    out[26] = x[GYRO_BIAS]
    out[27] = _sigma(P[GYRO_BIAS, GYRO_BIAS])
    out[28] = math.degrees(_sigma(P[YAW, YAW]))
    out[29] = math.degrees(x[IMU_YAW_OFFSET])
    out[30] = math.degrees(x[IMU_YAW_DRIFT]) * 60.0
    for i in range(NS_DIAGNOSTICS):
        out[31 + i] = slots[i]
    return estimate_problem(x, P)
