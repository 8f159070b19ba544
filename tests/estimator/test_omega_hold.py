"""Arbitration rule 10: the omega walk's hold (sensors/omega_walk.py: tracks_hold, take_hold, hold_stale, onset)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from omnifuse.estimator.counters import NSLOTS, S_OMEGA_HOLD, S_OMEGA_WALK, S_TRACKS_LAST
from omnifuse.estimator.sensors.omega_walk import (
    HOLD_FACTOR,
    HOLD_FRESH_NS,
    W_DENSITY2,
    W_GATE,
    W_HELD,
    W_HOLD2,
    W_LEVEL,
    W_ONSETS,
    _value,
    evidence,
    hold_stale,
    in_use,
    onset,
    take_hold,
    tracks_hold,
    walk_array,
)
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import DIM_X, OMEGA, initial_state, noise_densities

REPO = Path(__file__).resolve().parents[2]
MS = 1_000_000
SIGMA2 = 1e-6  # the zero-rotation update's omega variance [(rad/s)^2]


def _walk(level: float = 6.0) -> np.ndarray:
    """A walk measured ``level`` steps above its floor (0.05 rad/s^2/sqrt(Hz))."""
    w = walk_array(0.05**2, 4.0, 1.0, 64.0)
    w[W_LEVEL] = level
    w[W_DENSITY2] = _value(w, level)
    return w


def _held(slots: np.ndarray, w: np.ndarray, stamp: int = 1000 * MS) -> float:
    """Two consecutive held joint-state messages 20 ms apart, then a gyro reading 5 ms later takes the hold."""
    tracks_hold(slots, stamp - 20 * MS, True, SIGMA2)
    tracks_hold(slots, stamp, True, SIGMA2)
    take_hold(w, slots, stamp + 5 * MS)
    return HOLD_FACTOR * SIGMA2 / 0.02


def test_a_hold_needs_two_consecutive_held_messages():
    slots = np.zeros(NSLOTS)
    tracks_hold(slots, 1000 * MS, True, SIGMA2)
    assert slots[S_OMEGA_HOLD] == -1.0  # the first one: no interval bounded yet
    tracks_hold(slots, 1020 * MS, True, SIGMA2)
    assert slots[S_OMEGA_HOLD] == pytest.approx(HOLD_FACTOR * SIGMA2 / 0.02, rel=1e-12)
    tracks_hold(slots, 1040 * MS, False, 0.0)  # a message that did not hold (a rate sweeping through zero)
    assert slots[S_OMEGA_HOLD] == -1.0
    tracks_hold(slots, 1060 * MS, True, SIGMA2)  # held, but the one before did not
    assert slots[S_OMEGA_HOLD] == -1.0
    tracks_hold(slots, 1080 * MS, True, SIGMA2)
    assert slots[S_OMEGA_HOLD] > 0.0
    assert slots.view(np.int64)[S_TRACKS_LAST] == 1080 * MS


@pytest.mark.parametrize("dt_ns", [0, -5 * MS, HOLD_FRESH_NS + 1])
def test_no_hold_across_equal_or_backward_stamps_or_a_gap(dt_ns):
    slots = np.zeros(NSLOTS)
    tracks_hold(slots, 1000 * MS, True, SIGMA2)
    tracks_hold(slots, 1000 * MS + dt_ns, True, SIGMA2)
    assert slots[S_OMEGA_HOLD] == -1.0


def test_the_hold_is_taken_once_and_bounds_the_density_in_use():
    slots, w = np.zeros(NSLOTS), _walk()
    hold = _held(slots, w)
    assert w[W_HOLD2] == hold and slots[S_OMEGA_HOLD] == 0.0  # taken: nothing new until the next message
    assert in_use(w) == hold < w[W_DENSITY2]
    x, _ = initial_state(FilterSettings())
    P = np.eye(DIM_X) * 1e-6
    q = noise_densities(FilterSettings())
    evidence(x, P, q, w, 0.005, 1.025, 0.0, 0.0025**2)
    assert q[OMEGA] == hold
    take_hold(w, slots, 1030 * MS)  # nothing new: the hold stays
    assert w[W_HOLD2] == hold


@pytest.mark.parametrize("reading_ns", [1000 * MS + HOLD_FRESH_NS + 1, 999 * MS])
def test_take_hold_lapses_a_stale_hold_or_one_from_a_later_stamp(reading_ns):
    slots, w = np.zeros(NSLOTS), _walk()
    _held(slots, w)
    take_hold(w, slots, 1000 * MS + HOLD_FRESH_NS)  # exactly 100 ms: still fresh
    assert w[W_HOLD2] > 0.0
    take_hold(w, slots, reading_ns)
    assert w[W_HOLD2] == 0.0 and in_use(w) == w[W_DENSITY2]


@pytest.mark.parametrize("at_rest_or_gated", [True, False])
def test_a_message_that_does_not_hold_clears_the_hold(at_rest_or_gated):
    # at rest (tracks_kernel: tracks_hold(..., False, 0.0)) and a gated or not applied zero-rotation update
    # (held = ok and gyro_fresh and applied) both ask for no hold: -1, taken by the next reading
    slots, w = np.zeros(NSLOTS), _walk()
    _held(slots, w)
    tracks_hold(slots, 1020 * MS, False, 0.0 if at_rest_or_gated else SIGMA2)
    assert slots[S_OMEGA_HOLD] == -1.0
    take_hold(w, slots, 1025 * MS)
    assert w[W_HOLD2] == 0.0 and slots[S_OMEGA_HOLD] == 0.0


def test_a_held_onset_takes_no_hold():
    slots, w = np.zeros(NSLOTS), _walk()
    w[W_HELD] = 1.0  # an onset the next reading has not decided
    tracks_hold(slots, 980 * MS, True, SIGMA2)
    tracks_hold(slots, 1000 * MS, True, SIGMA2)
    take_hold(w, slots, 1005 * MS)
    assert w[W_HOLD2] == 0.0 and slots[S_OMEGA_HOLD] == 0.0  # consumed, not taken


def test_hold_stale_lapses_the_hold_before_a_prediction_after_a_gap():
    # fix of rule 10: a gap of silence, then a gyro reading first: the hold lapses before the prediction
    slots, w = np.zeros(NSLOTS), _walk()
    hold = _held(slots, w)
    q = np.zeros(DIM_X)
    q[OMEGA] = hold  # what evidence() set
    hold_stale(w, slots, q, 1000 * MS + HOLD_FRESH_NS)  # 100 ms after the message: fresh
    assert q[OMEGA] == hold and w[W_HOLD2] == hold
    hold_stale(w, slots, q, 1000 * MS + HOLD_FRESH_NS + 1)
    assert q[OMEGA] == w[W_DENSITY2] > 10 * hold and w[W_HOLD2] == 0.0
    assert slots[S_OMEGA_WALK] == math.sqrt(w[W_DENSITY2])
    # a restarted clock (a stamp before the message) lapses it too; q[OMEGA] that is not the hold (the other
    # units' prior, Shared.omega_prior) stays
    slots, w = np.zeros(NSLOTS), _walk()
    _held(slots, w)
    q[OMEGA] = 0.3
    hold_stale(w, slots, q, 900 * MS)
    assert q[OMEGA] == 0.3 and w[W_HOLD2] == 0.0


def test_an_onset_during_a_hold_lifts_it_and_never_lowers_the_measured_level():
    w = _walk(6.0)
    w[W_GATE] = 9.0
    w[W_HOLD2] = 2e-4
    density = w[W_DENSITY2]
    S = 7e-6
    assert onset(w, math.sqrt(12 * S), S, 0.005) > 0.0  # beyond the hold, within the measured density
    assert w[W_LEVEL] == 6.0 and w[W_DENSITY2] == density and w[W_HOLD2] == 0.0 and w[W_ONSETS] == 1.0
    assert in_use(w) == density
    w = _walk(2.0)
    w[W_GATE] = 9.0
    w[W_HOLD2] = 2e-4
    onset(w, math.sqrt(2e3 * S), S, 0.005)  # beyond the measured density: raised above it
    assert w[W_LEVEL] > 2.0 and in_use(w) >= (2e3 * S / 9.0 - S) / 0.005 > _value(w, 2.0)


class _Sink:
    def __init__(self) -> None:
        self.input_roles: set[str] = set()

    def on_input(self, role, msg) -> None:
        pass

    def on_estimate(self, estimate) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_gap_then_a_gyro_reading_is_predicted_with_the_unheld_density(tmp_path):
    """End to end (Pipeline.push, the RTS recording's densities): on translate-x the hold is in use; 300 ms of
    silence from every sensor, then a gyro reading first: the gap is predicted with the measured density (P's
    omega variance grows by it), and the compiled paths (no recording; the run loop replaying the log written
    as MCAP) give the same estimate bit for bit."""
    from omnifuse import runner
    from omnifuse.config import Config
    from omnifuse.estimator import Pipeline
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES

    log = read_log(REPO / "datasets" / "samples" / "translate-x.mcap", Config().topics)
    messages = list(log.messages())
    t0 = messages[0][1].stamp_ns
    start, stop = t0 + 3000 * MS, t0 + 3300 * MS
    first_imu = next(i for i, (r, m) in enumerate(messages) if r == ROLE_IMU and m.stamp_ns > stop)
    # the gap: nothing from either sensor, and the gyro's reading after it comes before any joint-state message
    kept = [(r, m) for r, m in messages[:first_imu] if not start < m.stamp_ns <= stop]
    kept += [rm for rm in messages[first_imu:] if rm[1].stamp_ns < t0 + 3500 * MS]
    finals = []
    for record in (True, False):
        pipeline = Pipeline(log.vehicle(), Config(filter=FilterSettings()), record=record)
        held_at_gap = 0.0
        for r, m in kept:
            if m.stamp_ns > stop and not held_at_gap:
                held_at_gap = float(pipeline.imu._w[W_HOLD2])  # the state before the gap was released
                density = float(pipeline.imu._w[W_DENSITY2])
            pipeline.push(r, m)
        pipeline.finish()
        finals.append((pipeline.core.x.copy(), pipeline.core.P.copy()))
        if record:
            assert 0.0 < held_at_gap < density / 4  # the hold was in use when the sensors fell silent
            rec = pipeline._recording
            stamps = np.array(rec.stamps)
            i = int(np.nonzero(stamps <= start)[0][-1])  # the step across the gap
            assert stamps[i + 1] > stop
            q_gap = rec.qs[rec.q_of_step[i]][OMEGA]
            assert q_gap == density
            # the omega variance grew over the gap by the measured density (the RTS smoother predicts the same)
            dt = (stamps[i + 1] - stamps[i]) * 1e-9
            assert dt > 0.3 and q_gap * dt > 10 * held_at_gap * dt
    path = tmp_path / "gap.mcap"
    with LogWriter(path, vehicle=log.vehicle()) as out:
        for j, (r, m) in enumerate(kept):
            topic = {ROLE_IMU: "/imu", ROLE_JOINT_STATES: "/joint_states"}.get(r, "/ground_truth/odom")
            out.write(topic, m, m.stamp_ns + j)
    with read_log(path) as replay:
        pipeline = Pipeline(replay.vehicle())
        runner.run(replay.messages(), pipeline, [_Sink()])
    assert pipeline._run_loop and pipeline._run_loop.walked > len(kept) // 3
    finals.append((pipeline.core.x.copy(), pipeline.core.P.copy()))
    (x0, P0), (x1, P1), (x2, P2) = finals
    assert np.array_equal(x0, x1) and np.array_equal(P0, P1)
    assert np.array_equal(x0, x2) and np.array_equal(P0, P2)
    # on an estimate grid (100 Hz) the gap is predicted in steps to each estimate's stamp: each with the density
    pipeline = Pipeline(log.vehicle(), Config(filter=FilterSettings(estimate_rate_hz=100.0)), record=True)
    for r, m in kept:
        pipeline.push(r, m)
    pipeline.finish()
    rec = pipeline._recording
    stamps = np.array(rec.stamps)
    across = [i for i in range(len(stamps) - 1) if stamps[i] >= start and stamps[i + 1] <= stop + 10 * MS]
    assert len(across) >= 25
    assert {float(rec.qs[rec.q_of_step[i]][OMEGA]) for i in across} == {density}
