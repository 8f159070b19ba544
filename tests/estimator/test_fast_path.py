"""The compiled per-message paths give what the generic ones give, to the bit: the tracks' one-call step
(:mod:`omnifuse.estimator.tracks_kernel`) against the core's ``tracks_step`` and the unit's own bookings, on
layouts with and without residual degrees of freedom and rotation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

pytestmark = pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")


def _estimates(vehicle, inputs, generic: bool):
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.settings import FilterSettings

    pipeline = Pipeline(vehicle, Config(filter=FilterSettings(backend="numba")))
    if generic:
        pipeline.units["joint_states"]._compiled = None
    out = []
    for role, msg in inputs:
        out.extend(pipeline.push(role, msg))
    out.extend(pipeline.finish())
    return out, pipeline.summary()


@pytest.mark.parametrize("tracks", [4, 3, 2])  # residual dof 1 / 0 (sees rotation) / 0 (cannot see rotation)
def test_the_compiled_tracks_step_books_what_the_generic_one_books(paper, tracks):
    vehicle = dataclasses.replace(paper, tracks=paper.tracks[:tracks])
    inputs = generate(SyntheticSpec(vehicle, plan_turning()[:4], seed=7, rotation_slip_factor=0.6)).inputs()
    fast, fast_summary = _estimates(vehicle, inputs, generic=False)
    slow, slow_summary = _estimates(vehicle, inputs, generic=True)
    assert fast_summary == slow_summary and len(fast) == len(slow) > 100
    assert fast_summary["zero_velocity_updates"] > 0 and fast_summary["applied"]["joint_states"] > 100
    for a, b in zip(fast, slow, strict=True):
        assert (a.stamp_ns, a.x, a.y, a.yaw) == (b.stamp_ns, b.x, b.y, b.yaw)
        assert a.diagnostics == b.diagnostics and list(a.diagnostics) == list(b.diagnostics)
        assert np.array_equal(a.pose_covariance, b.pose_covariance)
        assert np.array_equal(a.twist, b.twist) and np.array_equal(a.twist_covariance, b.twist_covariance)
