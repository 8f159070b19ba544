"""The compiled per-message paths give what the generic ones give, to the bit: the tracks' one-call message
(:mod:`omnifuse.estimator.tracks_kernel`: the prediction, the step, the bookings and the estimate's values handed
to the emitter) against the unit's generic path through ``core.predict``, the core's ``tracks_step``, its own
bookings and the emitter's own call, on layouts with and without residual degrees of freedom and rotation, with
rests, straight driving (zero-rotation updates), gated updates, non-finite, reordered, integer and positions-only
messages, the estimate grid and a recorded (smoothed) run; the IMU's one-call step (``imu_kernel.imu_apply``: the
prediction, the omega walk, the gyro and the arbitrated yaw) against the unit's generic path through
``core.predict`` and the core's updates, with disturbances, rests, a re-anchoring, gated rates and messages without
covariances."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import YAW
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

pytestmark = pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")


def _estimates(vehicle, inputs, generic: bool, unit: str = "joint_states", backend: str = "numba",
               record: bool = False, walks: list | None = None, **settings):
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.settings import FilterSettings

    pipeline = Pipeline(vehicle, Config(filter=FilterSettings(backend=backend, **settings)), record=record)
    if generic and unit == "joint_states":
        pipeline.units["joint_states"]._compiled = None
    elif generic:
        pipeline.imu._step = None  # every message through _apply_generic
    out = []
    for role, msg in inputs:
        out.extend(pipeline.push(role, msg))
        if walks is not None and role == "joint_states":  # the yaw's walk after it, and the gated updates so far
            walks.append((float(pipeline.core.q[YAW]), pipeline.shared.counters.gated["zero_rotation"]))
    out.extend(pipeline.finish())
    if record:
        out.extend(pipeline.smoothed())
    return out, pipeline.summary()


def _tracks_inputs(vehicle, huge: bool = False):
    """A turning plan (rests, straight driving, spins) whose joint states also come non-finite, reordered, as
    integers, positions only, and with a jump that the gate rejects (``huge``: also an int beyond 64 bits among
    the floats, which numba's call does not take)."""
    from omnifuse.messages import ROLE_JOINT_STATES

    data = generate(SyntheticSpec(vehicle, plan_turning()[:5], seed=7, rotation_slip_factor=0.6))
    names = vehicle.track_names  # one tuple object, as a decoder hands it (the unit's path without a name lookup)
    inputs, k = [], 0
    for role, msg in data.inputs():
        if role == ROLE_JOINT_STATES:
            k += 1
            msg = dataclasses.replace(msg, name=names)
            if huge and k % 59 == 0:
                msg = dataclasses.replace(msg, velocity=(msg.velocity[0], 2**64, *msg.velocity[2:]))
            elif k % 53 == 0:  # not finite: rejected before anything is predicted
                msg = dataclasses.replace(msg, velocity=(np.nan, *msg.velocity[1:]))
            elif k % 41 == 0:  # the joints in another order (and a list): the decoder reorders them
                msg = dataclasses.replace(msg, name=list(msg.name[::-1]), velocity=msg.velocity[::-1])
            elif k % 37 == 0:  # integers (a hand-built message): converted, as the decoder's array converts them
                msg = dataclasses.replace(msg, velocity=tuple(round(v) for v in msg.velocity))
            elif k % 31 == 0:  # far off the state: gated
                msg = dataclasses.replace(msg, velocity=tuple(40.0 * v + 300.0 for v in msg.velocity))
            elif 300 <= k < 340:  # positions only: rates from the change of the motor angles
                msg = dataclasses.replace(msg, velocity=())
        inputs.append((role, msg))
    return inputs


@pytest.mark.parametrize("tracks", [4, 3, 2])  # residual dof 1 / 0 (sees rotation) / 0 (cannot see rotation)
@pytest.mark.parametrize("settings", [{"tracks_gate_mahalanobis": 3.0}, {"estimate_rate_hz": 20.0}, {"record": True}])
def test_the_compiled_tracks_step_books_what_the_generic_one_books(paper, tracks, settings):
    vehicle = dataclasses.replace(paper, tracks=paper.tracks[:tracks])
    inputs = _tracks_inputs(vehicle, huge="tracks_gate_mahalanobis" in settings)
    fast, fast_summary = _estimates(vehicle, inputs, False, **settings)
    slow, slow_summary = _estimates(vehicle, inputs, True, **settings)
    _same(fast, slow, fast_summary, slow_summary)
    assert fast_summary["zero_velocity_updates"] > 0 and fast_summary["applied"]["joint_states"] > 100
    assert fast_summary["rejected"]["joint_states"]["not_finite"] > 5
    assert fast_summary["gated"]["tracks"] > 5 or "tracks_gate_mahalanobis" not in settings
    if tracks > 2:  # a layout that sees rotation: straight driving makes zero-rotation updates
        assert fast_summary["zero_rotation_updates"] > 50


def _straight_inputs(vehicle):
    """Straight driving (the zero-rotation update inside the tracks' compiled step, with the at-rest state in the
    slots): rests (the gyro's noise), long straight legs that fill the evidence's window, slow turns below and
    above the zero-rotation threshold (onsets), gyro outages (a stale gyro, gaps in the window), pushes the gyro
    sees while the tracks run straight, a creep (k != 1 on a slow turn) and a backward time jump (a restarted
    clock: b_rest re-anchored, the windows restart)."""
    from omnifuse.messages import ROLE_IMU
    from omnifuse.synthetic import Outage, Segment

    v = 0.3
    plan = (Segment(2.0), Segment(9.0, v, 0.0), Segment(1.5, v, 0.0, 0.004), Segment(2.0, v, 0.0, 0.3),
            Segment(6.0, 0.0, v), Segment(1.0), Segment(7.0, v * 0.7, v * 0.7), Segment(2.0),
            Segment(8.0, -v, 0.0), Segment(1.0))
    data = generate(SyntheticSpec(vehicle, plan, seed=11, rotation_slip_factor=0.8, gyro_bias_radps=0.004,
                                  track_speed_sigma_mps=0.001,
                                  outages=(Outage(ROLE_IMU, 5.0, 0.5), Outage(ROLE_IMU, 20.0, 0.3))))
    names = vehicle.track_names
    inputs, jump_at = [], None
    for role, msg in data.inputs():
        stamp = msg.stamp_ns
        # pushes while the tracks drive straight (the first before the window has filled)
        if role == ROLE_IMU and (2.5e9 < stamp - 1e9 < 2.7e9 or 8.0e9 < stamp - 1e9 < 8.4e9):
            msg = dataclasses.replace(msg, angular_velocity=(0.0, 0.0, 0.1))
        if stamp - 1e9 > 30.0e9:  # the clock jumps back 25 s (a restarted recorder)
            jump_at = jump_at or len(inputs)
            msg = dataclasses.replace(msg, stamp_ns=stamp - 25_000_000_000)
        if hasattr(msg, "name"):
            msg = dataclasses.replace(msg, name=names)
        inputs.append((role, msg))
    assert jump_at is not None
    return inputs


@pytest.mark.parametrize("settings", [{}, {"zero_rotation_gate_mahalanobis": 1.0, "yaw_evidence_tau_s": 2.0},
                                      {"estimate_rate_hz": 20.0, "yaw_evidence_correlation_s": 0.0}])
def test_the_compiled_zero_rotation_update_books_what_the_generic_one_books(paper, settings):
    """The zero-rotation update and the evidence's bookkeeping inside the tracks' compiled step
    (``at_rest.zero_rotation_slots``) against the at-rest unit's generic methods, to the bit."""
    inputs = _straight_inputs(paper)
    fast_walks: list = []
    slow_walks: list = []
    fast, fast_summary = _estimates(paper, inputs, False, walks=fast_walks, **settings)
    slow, slow_summary = _estimates(paper, inputs, True, walks=slow_walks, **settings)
    _same(fast, slow, fast_summary, slow_summary)
    # Arbitration rule 9: the yaw's walk is off after an applied zero-rotation update, on after a gated one (the
    # pushes the gyro sees while the tracks drive straight), the same on both paths
    assert fast_walks == slow_walks
    walk2 = FilterSettings().yaw_noise_rad_rthz**2
    gated = [q for (q, n), (_, before) in zip(fast_walks[1:], fast_walks, strict=False) if n > before]
    assert len(gated) > 5 and set(gated) == {walk2}
    assert sum(q == 0.0 for q, _ in fast_walks) > 500
    assert fast_summary["zero_rotation_updates"] > 500 and fast_summary["zero_velocity_updates"] > 50
    assert fast_summary["gated"]["zero_rotation"] > 5  # the pushes the gyro sees (and the tight gate)
    creeps = {e.diagnostics["slip/yaw_creep_radps"] for e in fast}
    sigmas = {e.diagnostics["slip/zero_rotation_sigma_radps"] for e in fast}
    assert len(creeps) > 100 and len(sigmas) > 100  # the window filled: sigma from the evidence, not a constant


def test_a_layout_of_more_tracks_than_the_slots_hold_books_into_the_dict(paper, monkeypatch):
    """Beyond ``counters.MAX_SLOTTED_TRACKS`` tracks the compiled step leaves the tracks' diagnostics to the dict
    (the at-rest unit's stay slotted): the same estimates and diagnostics as the generic path, a copy of the dict
    per estimate."""
    from omnifuse.estimator.sensors import tracks

    monkeypatch.setattr(tracks, "MAX_SLOTTED_TRACKS", 2)
    inputs = _straight_inputs(paper)
    fast, fast_summary = _estimates(paper, inputs, False)
    slow, slow_summary = _estimates(paper, inputs, True)
    _same(fast, slow, fast_summary, slow_summary)
    assert fast_summary["zero_rotation_updates"] > 500
    assert len({id(e._diagnostics) for e in fast}) > len(fast) / 2


def test_the_tracks_comparison_sees_a_one_ulp_change(paper, monkeypatch):
    """The comparison above is to the bit, and the emitted estimates are the values the compiled step hands the
    emitter: those values one ulp off (x) fail it."""
    inputs = _tracks_inputs(paper)
    slow, slow_summary = _estimates(paper, inputs, True, tracks_gate_mahalanobis=3.0)
    from omnifuse.estimator import tracks_kernel

    compiled = tracks_kernel.compiled_tracks_apply(len(paper.tracks))
    handed = []

    def off_by_one_ulp(x, P, q, rates, work, values, *rest):
        code = compiled(x, P, q, rates, work, values, *rest)
        if code & tracks_kernel.VALUES:
            values[0] = np.nextafter(values[0], np.inf)
            handed.append(code)
        return code

    monkeypatch.setattr(tracks_kernel, "compiled_tracks_apply", lambda n: off_by_one_ulp)
    fast, fast_summary = _estimates(paper, inputs, False, tracks_gate_mahalanobis=3.0)
    assert len(handed) > 100
    with pytest.raises(AssertionError):
        _same(fast, slow, fast_summary, slow_summary)


def _same(fast, slow, fast_summary, slow_summary):
    assert fast_summary == slow_summary and len(fast) == len(slow) > 100
    for a, b in zip(fast, slow, strict=True):
        assert (a.stamp_ns, a.x, a.y, a.yaw) == (b.stamp_ns, b.x, b.y, b.yaw)
        assert a.diagnostics == b.diagnostics and list(a.diagnostics) == list(b.diagnostics)
        assert np.array_equal(a.pose_covariance, b.pose_covariance)
        assert np.array_equal(a.twist, b.twist) and np.array_equal(a.twist_covariance, b.twist_covariance)


def _imu_inputs(paper):
    from omnifuse.messages import ROLE_IMU
    from omnifuse.synthetic import Disturbance

    plan = plan_turning()[:5]
    data = generate(SyntheticSpec(paper, plan, seed=23, gyro_bias_radps=0.008, rotation_slip_factor=0.7,
                                  disturbances=(Disturbance(4.0, 3.0, 20.0), Disturbance(9.0, 12.0, 40.0))))
    inputs, imu = [], 0
    for role, msg in data.inputs():
        if role == ROLE_IMU:
            imu += 1
            if imu % 97 == 0:  # no usable covariances: the configured noise (counted as replaced)
                msg = dataclasses.replace(msg, angular_velocity_covariance=(0.0,) * 9,
                                          orientation_covariance=(0.0,) * 9)
            elif imu % 89 == 0:  # a rate far beyond the gyro's gate: gated, and the omega walk's onset
                msg = dataclasses.replace(msg, angular_velocity=(0.0, 0.0, 5.0))
        inputs.append((role, msg))
    return inputs


@pytest.mark.parametrize("backend", ["numba", "numpy"])  # numpy: imu_apply uncompiled
@pytest.mark.parametrize("settings", [{}, {"imu_yaw_realign_s": 2.0, "use_message_covariance": False,
                                      "yaw_accel_noise_from_gyro": False}])
def test_the_compiled_imu_step_books_what_the_generic_one_books(paper, settings, backend):
    inputs = _imu_inputs(paper)
    fast, fast_summary = _estimates(paper, inputs, False, "imu", backend, **settings)
    slow, slow_summary = _estimates(paper, inputs, True, "imu", backend, **settings)
    _same(fast, slow, fast_summary, slow_summary)
    assert fast_summary["gated"]["imu_yaw"] > 10 and fast_summary["zero_velocity_updates"] > 0
    if settings:  # without the omega walk's onset the far rates are gated
        assert fast_summary["imu"]["yaw_realigned"] > 0 and fast_summary["gated"]["gyro"] > 5


def test_the_imu_comparison_sees_a_one_ulp_change(paper, monkeypatch):
    """The comparison above is to the bit: the compiled step's results one ulp off (the gyro's variance) fail it."""
    inputs = _imu_inputs(paper)
    slow, slow_summary = _estimates(paper, inputs, True, "imu")
    from omnifuse.estimator import imu_kernel

    compiled = imu_kernel.imu_apply_for("numba")

    def off_by_one_ulp(x, P, q, work, dt, wx, wy, wz, rate_var, *rest):
        return compiled(x, P, q, work, dt, wx, wy, wz, np.nextafter(rate_var, 1.0), *rest)

    monkeypatch.setattr(imu_kernel, "imu_apply_for", lambda backend, *arrays: off_by_one_ulp)
    fast, fast_summary = _estimates(paper, inputs, False, "imu")
    with pytest.raises(AssertionError):
        _same(fast, slow, fast_summary, slow_summary)


def test_values_handed_over_for_another_stamp_are_not_emitted(paper):
    """The emitter takes handed-over values only for the stamp they were computed at."""
    from omnifuse.estimator import Pipeline
    from omnifuse.estimator.validity import ESTIMATE_VALUES, OK

    pipeline = Pipeline(paper)
    for role, msg in _tracks_inputs(paper)[:50]:
        pipeline.push(role, msg)
    fresh = pipeline.emitter.emit(10)
    pipeline.emitter.prepared(np.full(ESTIMATE_VALUES, 7.0), OK, 10)
    assert pipeline.emitter.emit(10).x == 7.0  # the handed-over values, at their stamp
    pipeline.emitter.prepared(np.full(ESTIMATE_VALUES, 7.0), OK, 10)
    later = pipeline.emitter.emit(11)
    assert (later.x, later.y, later.yaw) == (fresh.x, fresh.y, fresh.yaw)
    assert np.array_equal(later.pose_covariance, fresh.pose_covariance)
    assert pipeline.emitter.emit(10).x == fresh.x  # and only once
