"""The IMU message's kernel (estimator/imu_kernel.py): its pieces against the code they stand for, compiled and
plain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.estimator import ekf
from omnifuse.estimator import imu_kernel as k
from omnifuse.estimator.jit import NUMBA_AVAILABLE, njit
from omnifuse.estimator.state import DIM_X, GYRO_BIAS, IMU_YAW_OFFSET, OMEGA, SLIP, YAW
from omnifuse.geometry import quat_conjugate, quat_from_rpy, quat_multiply, yaw_from_quat

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not NUMBA_AVAILABLE,
                                                                    reason="numba not installed (the fast extra)"))]


# a function with a loop form (jit.jitable_as) runs that form inside compiled code: compile a call of it there,
# as the kernels call it (tests/estimator/test_process_noise.py does the same)
_CALLS = {
    "update_pair": lambda x, P, a, b, z, var, gate, wrap, p: k.update_pair(x, P, a, b, z, var, gate, wrap, p),
    "slope_add": lambda ring, f, c, t, y, window_s, var_min: k.slope_add(ring, f, c, t, y, window_s, var_min),
    "arbitrate": lambda x, P, yaw, raw_var, stamp, t, ring, f, c, p, out: k.arbitrate(x, P, yaw, raw_var, stamp, t,
                                                                                      ring, f, c, p, out),
}


def _compiled(fn, backend):
    return njit(_CALLS.get(fn.__name__, fn)) if backend == "numba" else fn


def _params(window_s: float = 5.0) -> np.ndarray:
    p = np.zeros(k.NP_)
    p[k.P_WINDOW] = window_s
    p[k.P_VAR_MIN] = 0.25 * window_s**2 / 12.0
    p[k.P_SLIP_MIN], p[k.P_SLIP_MAX] = 0.2, 1.5
    p[k.P_ROW_Z + 2] = 1.0
    p[k.P_Q_IB + 3] = 1.0
    return p


def _random_state(g: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = g.normal(0.0, 0.5, DIM_X)
    x[SLIP] = 1.0
    A = g.normal(0.0, 0.03, (DIM_X, DIM_X))
    return x, A @ A.T + 1e-6 * np.eye(DIM_X)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_base_yaw_is_the_decoders_to_the_bit(backend):
    base_yaw = _compiled(k.base_yaw, backend)
    g = np.random.default_rng(3)
    p = _params()
    for _ in range(200):
        q_bi = quat_from_rpy(*g.uniform(-math.pi, math.pi, 3))
        p[k.P_Q_IB:k.P_Q_IB + 4] = quat_conjugate(q_bi)
        q = tuple(float(c) for c in g.normal(size=4) * 1.0)
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        expected = yaw_from_quat(quat_multiply(tuple(c / norm for c in q), quat_conjugate(q_bi)))
        assert base_yaw(*q, norm, p) == expected


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("wrap", [False, True])
def test_the_pair_update_is_the_general_update_and_clamp_to_the_bit(backend, wrap):
    update_pair = _compiled(k.update_pair, backend)
    general = ekf.kernels(backend).update_linear
    g = np.random.default_rng(5)
    p = _params()
    a, b = (YAW, IMU_YAW_OFFSET) if wrap else (OMEGA, GYRO_BIAS)
    H = np.zeros((1, DIM_X))
    H[0, a] = H[0, b] = 1.0
    for gate in (0.0, 4.0):
        for _ in range(50):
            x, P = _random_state(g)
            z, var = float(g.normal(0.0, 1.0)), float(g.uniform(1e-4, 1e-2))
            x2, P2 = x.copy(), P.copy()
            nis, ok = update_pair(x, P, a, b, z, var, gate, wrap, p)
            nis2, ok2 = general(x2, P2, np.array([z]), H, np.array([[var]]), gate, wrap, np.zeros(1))
            if ok2:
                x2[SLIP] = min(max(x2[SLIP], p[k.P_SLIP_MIN]), p[k.P_SLIP_MAX])
            assert (nis, ok) == (nis2, ok2)
            assert np.array_equal(x, x2) and np.array_equal(P, P2)


def _direct_slope(samples: list[tuple[float, float]], window_s: float) -> float | None:
    t_end = samples[-1][0]
    kept = np.array([s for s in samples if s[0] >= t_end - window_s])
    if len(kept) <= 10 or np.var(kept[:, 0]) <= 0.25 * window_s**2 / 12.0:
        return None
    return float(np.polyfit(kept[:, 0], kept[:, 1], 1)[0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_ring_window_gives_the_least_squares_slope_over_its_window(backend):
    slope_add = _compiled(k.slope_add, backend)
    window_s = 2.0
    ring, f, c = np.zeros((1024, 2)), np.zeros(k.NF), np.zeros(k.NC, dtype=np.int64)
    g = np.random.default_rng(7)
    samples: list[tuple[float, float]] = []
    t = 1000.0
    for i in range(3000):  # 100 Hz with jitter, past a re-basing of the sums (600 s) and through a restart
        t = 100.0 if i == 2000 else t + float(g.uniform(0.005, 0.015)) + (650.0 if i == 1000 else 0.0)
        if i in (1000, 2000):
            samples = []  # a gap re-bases the sums (the window is then empty); going back clears it
        y = 0.01 * t + float(g.normal(0.0, 1e-3))
        samples.append((t, y))
        slope, valid = slope_add(ring, f, c, t, y, window_s, 0.25 * window_s**2 / 12.0)
        expected = _direct_slope(samples, window_s)
        assert bool(valid) == (expected is not None), i
        if expected is not None:
            assert slope == pytest.approx(expected, rel=1e-6, abs=1e-9), i
        assert c[k.C_COUNT] == sum(1 for s in samples if s[0] >= t - window_s)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_level_offset_held_for_the_realign_time_asks_for_a_re_anchoring_each_time(backend):
    arbitrate = _compiled(k.arbitrate, backend)
    p = _params()
    p[k.P_GATE_YAW] = 9.0
    p[k.P_MAX_RATE] = math.radians(0.5)
    ring, f, c, out = np.zeros((4096, 2)), np.zeros(k.NF), np.zeros(k.NC, dtype=np.int64), np.zeros(k.NO)
    c[k.C_REALIGN_NS] = 1_000_000_000
    x, P = np.zeros(DIM_X), np.eye(DIM_X) * 1e-6
    codes = []
    for i in range(300):  # 100 Hz, a steady 0.3 rad offset: consistent, off in level
        stamp = 5_000_000_000 + i * 10_000_000
        code, var = arbitrate(x, P, 0.3, 1e-4, stamp, stamp * 1e-9, ring, f, c, p, out)
        codes.append(code)
        assert var == 1e-4 and out[k.O_CONSISTENT] == 1.0
    realigns = [i for i, code in enumerate(codes) if code & k.REALIGN]
    assert realigns == [101, 203]  # more than 1 s after the first held-back yaw; the clock starts again after it
    assert all(code & k.OUTCOME == k.LEVEL_OFF for code in codes)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_fused_yaw_counts_one_sample_per_correlation_time(backend):
    arbitrate = _compiled(k.arbitrate, backend)
    p = _params()
    p[k.P_CORRELATION] = 0.5
    ring, f, c, out = np.zeros((256, 2)), np.zeros(k.NF), np.zeros(k.NC, dtype=np.int64), np.zeros(k.NO)
    x, P = np.zeros(DIM_X), np.eye(DIM_X) * 1e-2
    stamps = [1_000_000_000, 1_010_000_000, 1_510_000_000, 3_010_000_000]
    variances = [arbitrate(x, P, 0.0, 1e-4, s, s * 1e-9, ring, f, c, p, out) for s in stamps]
    assert [code for code, _ in variances] == [k.FUSED] * 4
    assert [v for _, v in variances] == pytest.approx([1e-4, 1e-4 * 50.0, 1e-4, 1e-4])


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_step_and_the_plain_one_agree():
    """Both forms of the step, with the omega walk measured (a rate step at reading 200: an onset) and the bias
    walk's rests: the same codes and arrays."""
    from omnifuse.estimator.sensors.omega_walk import W_DENSITY2, W_ONSETS, walk_array

    g = np.random.default_rng(11)
    runs = []
    for backend in ("numpy", "numba"):
        step = k.imu_step_for(backend)
        x, P = _random_state(np.random.default_rng(1))
        x[IMU_YAW_OFFSET] = 0.0
        p = _params()
        p[k.P_GATE_GYRO], p[k.P_GATE_YAW], p[k.P_MAX_RATE], p[k.P_WALK] = 25.0, 9.0, 0.01, 1.0
        p[k.P_OMEGA_WALK] = 1.0
        ring, f, c, out = np.zeros((2048, 2)), np.zeros(k.NF), np.zeros(k.NC, dtype=np.int64), np.zeros(k.NO)
        w = walk_array(0.05**2, 10.0**2, 0.5, 25.0)
        q = np.full(DIM_X, 1e-6)
        codes = []
        for i in range(400):
            o = quat_from_rpy(0.0, 0.0, float(x[YAW]) + 0.01 * float(g.normal()))
            rate = (0.1 if i < 200 else 0.6) + 0.01 * float(g.normal())
            codes.append(step(x, P, q, ring, f, c, p, w, out, 0.0, 0.0, rate, 1e-4, *o, 1.0, 1e-3,
                              10**9 + i * 5_000_000, i % 100 < 50, i % 2 == 0))
        runs.append((codes, x.copy(), P.copy(), f.copy(), out.copy(), w.copy(), q.copy()))
        g = np.random.default_rng(11)
    (codes_a, *arrays_a), (codes_b, *arrays_b) = runs
    assert codes_a == codes_b and any(code & k.REST_ENDED for code in codes_a)
    assert codes_a[200] & k.OMEGA_CHANGED and arrays_a[4][W_ONSETS] >= 1  # the step raised the density at once
    assert arrays_a[5][OMEGA] == arrays_a[4][W_DENSITY2]  # q[OMEGA] is the density in use
    for a, b in zip(arrays_a, arrays_b, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_built_integer_fields_are_measurements_not_a_crash(backend, paper):
    """Integers where floats belong (a hand-built message; one beyond int64) take the common path as floats:
    the same counts and estimates on both backends, nothing raised."""
    import dataclasses

    from estimator_support import run_pipeline

    from omnifuse.messages import ROLE_IMU
    from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

    data = generate(SyntheticSpec(paper, plan_turning(), seed=62, gyro_bias_radps=0.005))
    messages = []
    imu = 0
    for role, msg in data.inputs()[:3000]:
        if role == ROLE_IMU:
            imu += 1
            if imu == 900:
                msg = dataclasses.replace(msg, angular_velocity=(0, 0, 10**30))
            elif imu % 300 == 0:
                msg = dataclasses.replace(msg, angular_velocity=tuple(round(c) for c in msg.angular_velocity),
                                          orientation=(0, 0, 0, 1))
        messages.append((role, msg))
    estimates, pipeline = run_pipeline(paper, messages, backend=backend)
    floats, reference = run_pipeline(paper, [(r, dataclasses.replace(m, angular_velocity=tuple(
        float(c) for c in m.angular_velocity), orientation=tuple(float(c) for c in m.orientation)))
        if r == ROLE_IMU else (r, m) for r, m in messages], backend=backend)
    summary = pipeline.summary()
    assert summary["gated"]["gyro"] >= 1  # 1e30 rad/s: a measurement, gated
    assert summary["received"] == reference.summary()["received"]
    assert summary["gated"] == reference.summary()["gated"]
    assert [(e.stamp_ns, e.x, e.y, e.yaw) for e in estimates] == [(e.stamp_ns, e.x, e.y, e.yaw) for e in floats]


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")
def test_the_compiled_entry_point_is_the_dispatchers_kernel_and_refuses_what_it_refuses():
    """``imu_apply_for("numba")`` (the compilation's entry point, past the dispatcher's typing) gives the
    dispatcher's results to the bit, and refuses a stamp beyond int64 (OverflowError) or a non-number (TypeError)
    before running: x, P, the work array and the slots untouched (``ImuUnit.apply`` catches both)."""
    from omnifuse.estimator.counters import NSLOTS
    from omnifuse.estimator.sensors import omega_walk

    entry = k.imu_apply_for("numba")
    dispatcher = k._compiled(k.imu_apply, "numba")
    assert entry is not dispatcher
    g = np.random.default_rng(5)
    x, P = _random_state(g)
    work = np.zeros(k.W_RING + 2 * 64)
    work[k.W_P:k.W_P + k.NP_] = _params()
    work[k.W_P + k.P_MAX_STEP] = 0.05
    work[k.W_P + k.P_JUDGE_FIRST] = work[k.W_P + k.P_OMEGA_WALK] = 1.0
    work[k.W_W:k.W_W + omega_walk.NW] = omega_walk.walk_array(1e-4, 1.0, 2.0, 9.0)
    q = np.full(DIM_X, 1e-6)
    slots = np.zeros(NSLOTS)
    stamp = 1_700_000_000_000_000_000
    states = []
    for fn in (entry, dispatcher):
        xs, Ps, qs, ws, ss = x.copy(), P.copy(), q.copy(), work.copy(), slots.copy()
        codes = []
        for i in range(50):
            yaw = 0.01 * i
            qz, qw = math.sin(yaw / 2), math.cos(yaw / 2)
            codes.append(fn(xs, Ps, qs, ws, 0.005, 0.0, 0.0, 0.02, 1e-5, 0.0, 0.0, qz, qw, 1e-4,
                            stamp + i * 5_000_000, False, ss))
        for bad in ((2**64, 1e-4), (stamp, None)) if fn is entry else ():
            before = [a.copy() for a in (xs, Ps, ws, ss)]
            with pytest.raises((OverflowError, TypeError)):
                fn(xs, Ps, qs, ws, 0.005, 0.0, 0.0, 0.02, 1e-5, 0.0, 0.0, 0.0, 1.0, bad[1], bad[0], False, ss)
            assert all(np.array_equal(a, b) for a, b in zip(before, (xs, Ps, ws, ss), strict=True))
        states.append((codes, xs.view(np.int64).copy(), Ps.view(np.int64).copy(), ws.view(np.int64).copy(),
                       ss.view(np.int64).copy()))
    assert states[0][0] == states[1][0]
    assert all(np.array_equal(a, b) for a, b in zip(states[0][1:], states[1][1:], strict=True))
    # arrays the entry point would take unchecked: a strided view or another dtype gets the dispatcher
    assert k.imu_apply_for("numba", x, P, q, work, slots) is entry
    assert k.imu_apply_for("numba", np.zeros(2 * DIM_X)[::2], P, q, work, slots) is dispatcher
    assert k.imu_apply_for("numba", x, P, q, work, slots.astype(np.float32)) is dispatcher
