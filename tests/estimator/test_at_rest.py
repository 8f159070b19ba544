"""The at-rest unit's evidence bookkeeping (sensors/at_rest.py, sensors/yaw_evidence.py): which gyro readings
count, against which reference, and what survives a gap or a restarted clock."""

from __future__ import annotations

import math

import pytest
from estimator_support import VEHICLES

from omnifuse.config import Config
from omnifuse.estimator import Pipeline
from omnifuse.estimator.sensors.at_rest import AtRestUnit
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS
from omnifuse.estimator.sensors.yaw_evidence import YawRateEvidence
from omnifuse.estimator.settings import FilterSettings
from omnifuse.estimator.state import GYRO_BIAS
from omnifuse.vehicle import load_vehicle

S = 1_000_000_000
MS = 1_000_000


def _unit(**settings: object) -> AtRestUnit:
    paper = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    return Pipeline(paper, Config(filter=FilterSettings(**settings))).at_rest  # type: ignore[arg-type]


def _gyro(unit: AtRestUnit, stamp: int, rate: float) -> None:
    unit.shared.gyro.stamp_ns = stamp
    unit.shared.gyro.rate = rate


@pytest.mark.parametrize("settings", [{"kind": "ekf", "backend": "numpy"}, {"kind": "ukf"},
                                      {"kind": "filterpy-ekf"}])
def test_b_rest_ages_at_the_cores_bias_walk_not_the_configured_one(settings):
    unit = _unit(**settings)
    unit.bias_at_rest, unit._rest_var, unit._rest_ns = 0.0, 0.0, 0
    unit.core.q[GYRO_BIAS] = 1e-6  # as the gyro unit sets it from the walk it measures between rests
    assert math.isclose(unit.reference(10 * S)[1], 1e-6 * 10, rel_tol=1e-9)


def test_b_rest_keeps_its_age_across_a_backward_time_jump():
    unit = _unit()
    unit.core.q[GYRO_BIAS] = 1e-6
    unit.bias_at_rest, unit._rest_var, unit._rest_ns = 0.0, 0.0, 100 * S
    assert math.isclose(unit.reference(200 * S)[1], 1e-6 * 100, rel_tol=1e-9)
    unit.restart()  # the clock jumps back to 5 s: b_rest is still 100 s old, not 0
    assert math.isclose(unit.reference(5 * S)[1], 1e-6 * 100, rel_tol=1e-9)
    assert math.isclose(unit.reference(15 * S)[1], 1e-6 * 110, rel_tol=1e-9)


def test_the_gyros_noise_is_measured_at_rest_only():
    unit = _unit()
    configured = unit.shared.settings.gyro_sigma_radps**2
    for i in range(400):  # driving straight with a fast yaw jitter of +-0.01 rad/s: the body's, not the gyro's
        _gyro(unit, i * 10 * MS, 0.01 * (-1) ** i)
        unit.tracks_moving(i * 10 * MS, 0.0)
    assert unit.gyro_var == configured
    assert unit.evidence.moments()[1] > 0.5 * 0.01**2  # the jitter is evidence against the tracks instead
    for i in range(400, 800):  # at rest the same gyro is its own noise: 0.5 * 0.02^2
        _gyro(unit, i * 10 * MS, 0.01 * (-1) ** i)
        unit.tracks_still(i * 10 * MS)
    assert math.isclose(unit.gyro_var, 0.5 * 0.02**2, rel_tol=0.05)


def test_rest_samples_stay_out_of_the_creep_window():
    unit = _unit()
    unit.bias_at_rest = 0.0
    for i in range(500):  # a creep of 0.002 rad/s against b_rest
        _gyro(unit, i * 10 * MS, 0.002)
        unit.tracks_moving(i * 10 * MS, 0.0)
    before = (unit.evidence.weight, unit.evidence.moments()[0])
    assert math.isclose(before[1], 0.002, rel_tol=1e-6)
    unit.core.x[GYRO_BIAS] = 0.002  # at rest the live bias is the gyro's reading: d = 0 by construction
    for i in range(500, 1000):
        _gyro(unit, i * 10 * MS, 0.002)
        unit.tracks_still(i * 10 * MS)
    assert (unit.evidence.weight, unit.evidence.moments()[0]) == before


def test_a_gyro_reading_counts_once_at_its_own_stamp():
    unit = _unit()
    unit.bias_at_rest = 0.0
    _gyro(unit, 0, 0.003)
    for i in range(5):  # tracks at 100 Hz, the gyro at 20 Hz: the same reading five times
        unit.tracks_moving(i * 10 * MS, 0.0)
    assert unit.evidence.weight == 0.0  # one reading: no interval yet
    _gyro(unit, 50 * MS, 0.003)
    unit.tracks_moving(50 * MS, 0.0)
    unit.tracks_moving(60 * MS, 0.0)
    assert math.isclose(unit.evidence.weight, 1.0 - math.exp(-0.05 / 10.0), rel_tol=1e-9)


def test_a_gap_starts_a_new_stretch_instead_of_filling_the_window():
    ev = YawRateEvidence(10.0, 10.0)
    ev.add(0, 0.0, GYRO_FRESH_NS)
    ev.add(20 * S, 0.01, GYRO_FRESH_NS)  # one sample after 2 tau would otherwise be the whole window
    assert ev.weight == 0.0 and not ev.ready
    ev.add(20 * S + 10 * MS, 0.01, GYRO_FRESH_NS)
    assert 0.0 < ev.weight < 0.01
