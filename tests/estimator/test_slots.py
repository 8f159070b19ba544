"""The shared slots (``counters.slots``): what the IMU's compiled step books there reads back as the plain objects
book it. A health state machine on a slot block (``health.report_slots``, compiled and plain, and
``Health.report`` through ``SlotSensorHealth``) against the plain one, to the bit; the counters' and the
estimates' views of the slots."""

from __future__ import annotations

import numpy as np
import pytest

from omnifuse.estimator.counters import (
    NSLOTS,
    S_GATED_IMU_YAW,
    S_HEALTH_GYRO,
    S_NIS_GYRO,
    SLOT_DIAGNOSTICS,
    SLOT_HEALTH,
    Counters,
)
from omnifuse.estimator.health import CHANGED, UNBOOKED, Health, report_slots
from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.estimator.validity import STATE_DIAGNOSTICS


def _reports(seed: int, n: int = 3000) -> list[tuple[int, bool]]:
    """Reports of one sensor: mostly forward in time, runs of rejections long enough to fault, a few stamps
    backwards (a restarted clock's) and repeated stamps."""
    rng = np.random.default_rng(seed)
    stamp, out, ok = 10**9, [], True
    for _ in range(n):
        r = rng.random()
        stamp += int(rng.integers(1, 50_000_000)) if r < 0.97 else (0 if r < 0.985 else -int(rng.integers(1, 10**9)))
        if rng.random() < 0.02:
            ok = not ok
        out.append((max(stamp, 0), ok))
    return out


def _run_plain(reports, faulted_s: float) -> tuple[dict, dict]:
    diag: dict[str, float] = {}
    health = Health(diag, faulted_s)
    for i, (stamp, ok) in enumerate(reports):
        health.report("gyro", stamp, ok)
        if i == len(reports) // 2:
            health.restart()
    return health.summary(), diag


@pytest.mark.parametrize("compiled", [False, True])
def test_the_slot_health_books_what_the_plain_one_books(compiled):
    if compiled and not NUMBA_AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    report = report_slots
    if compiled:
        from omnifuse.estimator.jit import njit

        report = njit(report_slots)
    for seed in range(3):
        reports = _reports(seed)
        plain_summary, plain_diag = _run_plain(reports, 2.0)
        slots = np.zeros(NSLOTS)
        ints = slots.view(np.int64)
        diag: dict[str, float] = {}
        health = Health(diag, 2.0, slots, SLOT_HEALTH)
        changes = 0
        for i, (stamp, ok) in enumerate(reports):
            # a slotted sensor: booked in the slots, its first report and changed states' diagnostics by Health;
            # every third report through Health.report itself (the unit's rare path)
            r = UNBOOKED if i % 3 == 0 else report(slots, ints, S_HEALTH_GYRO, stamp, ok)
            if r == UNBOOKED:
                health.report("gyro", stamp, ok)
            elif r == CHANGED:
                changes += 1
                health.state_changed("gyro")
            if i == len(reports) // 2:
                health.restart()
        assert changes > 5
        assert health.summary() == plain_summary and diag == plain_diag
        assert plain_summary["gyro"]["transitions"] > 10 and plain_summary["gyro"]["seconds"]["faulted"] > 0.0


def test_the_counters_read_their_slots():
    counters = Counters()
    counters.diagnostics["nis/gyro"] = 0.0  # a slotted key in its place (the IMU unit's constructor does this)
    counters.replaced("wheel_odom")
    counters.replaced("imu_gyro")
    counters.replaced("imu_gyro")
    counters.slots[counters_slot("imu_orientation")] += 3.0  # the kernel's count, its place booked after
    counters.replaced_first("imu_orientation")
    assert counters.covariance_replaced == {"wheel_odom": 1, "imu_gyro": 2, "imu_orientation": 3}
    assert list(counters.covariance_replaced) == ["wheel_odom", "imu_gyro", "imu_orientation"]
    assert counters.result("gyro", 4.5, True) and counters.slots[S_NIS_GYRO] == 4.5
    assert counters.diagnostics["nis/gyro"] == 0.0 and counters.diagnostics_now()["nis/gyro"] == 4.5
    assert not counters.result("imu_yaw", 99.0, False)  # gated: a slotted count
    counters.gate("tracks")
    assert counters.gated["imu_yaw"] == 1 and counters.gated["tracks"] == 1 and counters.slots[S_GATED_IMU_YAW] == 1
    now = counters.diagnostics_now()
    assert now["gated/imu_yaw"] == 1.0 and now["gated/tracks"] == 1.0 and "nis/imu_yaw" not in now
    assert list(counters.gated) == ["tracks", "gyro", "imu_yaw", "wheel_odom", "zero_velocity", "zero_rotation"]


def counters_slot(sensor: str) -> int:
    from omnifuse.estimator.counters import SLOT_REPLACED

    return SLOT_REPLACED[sensor]


def test_an_estimates_diagnostics_are_its_snapshot_of_the_slots(paper):
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

    pipeline = Pipeline(paper, Config())
    emit, now = pipeline.emitter.emit, []

    def emit_and_look(stamp: int):
        est = emit(stamp)
        now.append((est, pipeline.counters.diagnostics_now()))  # the shared dict with the slots, at that moment
        return est

    pipeline.emitter.emit = emit_and_look
    estimates = []
    for role, msg in generate(SyntheticSpec(paper, plan_turning()[:2], seed=3)).inputs():
        estimates.extend(pipeline.push(role, msg))
    assert len(estimates) > 50 and len(now) >= len(estimates)
    looked = [(est, d) for est, d in now if est is not None]
    assert looked[-20][0].diagnostics["nis/gyro"] != looked[-1][0].diagnostics["nis/gyro"]  # each its own
    for est, d in looked:  # the state's diagnostics are the estimate's own (test_emission), the rest the slots'
        assert list(est.diagnostics) == list(d)
        assert {k: v for k, v in est.diagnostics.items() if k not in STATE_DIAGNOSTICS} == {
            k: v for k, v in d.items() if k not in STATE_DIAGNOSTICS}
    b = estimates[-1]
    assert all(name in b.diagnostics for name in SLOT_DIAGNOSTICS if name != "gated/imu_yaw")
    b.diagnostics = {"x": 1.0}  # assignment replaces them (the slots are not put in again)
    assert b.diagnostics == {"x": 1.0}


def test_a_setter_keeps_the_estimates_diagnostics(paper):
    """A twist or covariance set on a pipeline's estimate drops its values array; its diagnostics (held in that
    array until first read) are put into its dict first, the same as if they had been read before."""
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

    def run():
        pipeline, out = Pipeline(paper, Config()), []
        for role, msg in generate(SyntheticSpec(paper, plan_turning()[:2], seed=3)).inputs():
            out.extend(pipeline.push(role, msg))
        return out

    read_first, set_first = run()[-3:], run()[-3:]
    for a, b in zip(read_first, set_first, strict=True):
        expected = dict(a.diagnostics)
        b.twist = np.zeros(3)
        b.pose_covariance = np.eye(3)
        assert b.diagnostics == expected and list(b.diagnostics) == list(expected)
        assert "nis/gyro" in b.diagnostics and "gyro_bias" in b.diagnostics
        assert repr(b).startswith("Estimate(")


def test_estimates_share_one_copy_of_the_dict_until_it_is_written(paper):
    """The compiled core's units keep their per-message diagnostics in the slots: the estimates share one copy of
    the dict (made again only after a write: a gate, a health state, the twist source's every message), and each
    estimate's own diagnostics are a copy of it with its slots put in, independent of the others'."""
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.synthetic import SyntheticSpec, generate, plan_translation

    def run(**spec):
        pipeline, out = Pipeline(paper, Config()), []
        for role, msg in generate(SyntheticSpec(paper, plan_translation()[:3], seed=5, **spec)).inputs():
            out.extend(pipeline.push(role, msg))
        return pipeline, out

    pipeline, estimates = run()
    assert len(estimates) > 500 and pipeline.summary()["zero_rotation_updates"] > 50
    snapshots = {id(e._diagnostics) for e in estimates}  # before any is read
    assert len(snapshots) < len(estimates) / 20
    a, b = estimates[-2], estimates[-1]
    assert a._diagnostics is b._diagnostics
    assert a.diagnostics["innovation/" + paper.track_names[0]] != b.diagnostics["innovation/" + paper.track_names[0]]
    a.diagnostics["zero_velocity"] = 7.0
    assert b.diagnostics["zero_velocity"] == 0.0 and a.diagnostics is not b.diagnostics
    _, with_twist = run(wheel_odom=True)  # a unit that writes the dict on every message: a copy per estimate
    assert len({id(e._diagnostics) for e in with_twist}) > len(with_twist) / 2
