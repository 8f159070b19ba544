"""Every estimate that leaves the pipeline is finite with positive definite covariances; others are withheld
and counted (summary()["estimates_withheld"])."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.estimator.validity import (
    NOT_FINITE,
    OK,
    POSE_NOT_PD,
    TWIST_NOT_PD,
    estimate_problem,
    estimate_problem_of_lists,
    positive_definite_3x3,
)
from omnifuse.messages import ROLE_WHEEL_ODOM
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning


def _state(P_pose: np.ndarray, P_twist: np.ndarray, x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    P = np.eye(10) * 1e-3
    P[:3, :3] = P_pose
    P[3:6, 3:6] = P_twist
    return (np.zeros(10) if x is None else x), P


SPD = np.array([[2.0, 0.5, 0.1], [0.5, 1.0, 0.2], [0.1, 0.2, 0.5]])
INDEFINITE = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # eigenvalues 3, -1, 1
SINGULAR = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(("case", "expected"), [
    (_state(SPD, SPD), OK),
    (_state(INDEFINITE, SPD), POSE_NOT_PD),
    (_state(SPD, SINGULAR), TWIST_NOT_PD),
    (_state(SPD, -SPD), TWIST_NOT_PD),
    (_state(SPD * np.inf, SPD), POSE_NOT_PD),
    (_state(SPD, SPD, np.array([0.0, math.nan, *[0.0] * 8])), NOT_FINITE),
    (_state(SPD, SPD, np.array([0.0, 0.0, 0.0, math.inf, *[0.0] * 6])), NOT_FINITE),
])
def test_the_estimate_check_finds_what_is_wrong_compiled_or_not(case, expected):
    x, P = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # inf * 0 in the hostile cases
        assert estimate_problem(x, P) == expected
        assert estimate_problem_of_lists(x[:6].tolist(), P[:3, :3].ravel().tolist(),
                                         P[3:6, 3:6].ravel().tolist()) == expected
    if NUMBA_AVAILABLE:
        from omnifuse.estimator.ekf import kernels

        assert kernels("numba").estimate_problem(x, P) == expected
    # Sylvester's criterion agrees with a Cholesky factorisation on finite matrices
    for m in (P[:3, :3], P[3:6, 3:6]):
        if np.isfinite(m).all():
            try:
                np.linalg.cholesky(m)
                spd = True
            except np.linalg.LinAlgError:
                spd = False
            assert positive_definite_3x3(*m.ravel().tolist()) == spd


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_hostile_twist_that_blows_the_filter_up_gives_no_unusable_estimate(vehicle, run, backend):
    if backend == "numba" and not NUMBA_AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    robot = vehicle("twist-robot")
    inputs = generate(SyntheticSpec(robot, plan_turning()[:4], seed=3)).inputs()
    at = next(k for k, (r, _) in enumerate(inputs) if r == ROLE_WHEEL_ODOM and k > len(inputs) // 2)
    hostile = dataclasses.replace(inputs[at][1], linear=(1e300, 0.0, 0.0))  # finite, so it passes the input check
    stream = [*inputs[:at], (ROLE_WHEEL_ODOM, hostile), *inputs[at + 1:]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in the numpy kernels: the point of the test
        estimates, pipeline = run(robot, stream, backend=backend, estimate_rate_hz=20.0)
        clean, _ = run(robot, inputs, backend=backend, estimate_rate_hz=20.0)
    withheld = pipeline.summary()["estimates_withheld"]
    assert sum(withheld.values()) > 50 and set(withheld) <= {
        "not_finite", "pose_covariance_not_positive_definite", "twist_covariance_not_positive_definite"}
    assert pipeline.summary()["estimates"] == len(estimates) < len(clean)
    for e in estimates:
        assert math.isfinite(e.x + e.y + e.yaw) and np.isfinite(e.twist).all()
        np.linalg.cholesky(e.pose_covariance)
        np.linalg.cholesky(e.twist_covariance)
    before = [e for e in estimates if e.stamp_ns < hostile.stamp_ns]
    assert before and all(a.x == b.x and a.stamp_ns == b.stamp_ns for a, b in zip(before, clean, strict=False))
    assert run(robot, inputs, backend=backend)[1].summary()["estimates_withheld"] == {}


@pytest.mark.parametrize("hostile", [False, True])
def test_the_compiled_emission_gives_the_uncompiled_estimate_to_the_bit(paper, hostile):
    if not NUMBA_AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.settings import FilterSettings

    pipeline = Pipeline(paper, Config(filter=FilterSettings(backend="numba")))
    rng = np.random.default_rng(5)
    core, emitter = pipeline.core, pipeline.emitter
    core.x[:] = rng.normal(size=10)
    M = rng.normal(size=(10, 10))
    core.P[:, :] = M @ M.T + np.eye(10)
    core.P[7, 7] = -0.0  # sqrt(max(-0.0, 0.0)) keeps its sign in Python: so must the kernel
    if hostile:
        core.P[4, 4] = -1.0
    a = emitter.emit(7)
    da = dict(emitter.diagnostics)
    b = emitter._emit_uncompiled(7)
    assert da == emitter.diagnostics and math.copysign(1.0, da["slip/rotation_factor_sigma"]) == -1.0
    if hostile:
        assert a is None and b is None and emitter.withheld == {"twist_covariance_not_positive_definite": 2}
        return
    assert a is not None and b is not None and a.diagnostics == b.diagnostics
    assert (a.stamp_ns, a.x, a.y, a.yaw) == (b.stamp_ns, b.x, b.y, b.yaw) == (7, *core.x[:3].tolist())
    for name in ("twist", "pose_covariance", "twist_covariance"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.pose_covariance.shape == a.twist_covariance.shape == (3, 3)
    core.P[0, 0] += 1.0  # an estimate is a copy: it does not move with the filter
    assert a.pose_covariance[0, 0] == b.pose_covariance[0, 0] == core.P[0, 0] - 1.0
    assert a.to_odometry() == b.to_odometry()
    assert a.lists() == b.lists() == (b.twist.tolist(), b.pose_covariance.ravel().tolist(),
                                      b.twist_covariance.ravel().tolist())
    a.twist = np.zeros(3)  # a field set by hand wins over the array it was built from
    assert a.lists()[0] == [0.0, 0.0, 0.0] and a.lists()[1:] == b.lists()[1:]
