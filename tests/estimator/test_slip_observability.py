"""tools/slip_observability.py: the accelerometer's view of the tracks' slip while turning (issue 10).

On a synthetic arc with an exact accelerometer the tool must find the slip signal the generator put in
(omega x delta_v = s omega^2 |v| for a translation loss of s per rad/s) and an accelerometer error near 0;
without slip, no signal.
"""

from __future__ import annotations

import sys

import pytest
from estimator_support import REPO

from omnifuse.config import Topics
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.synthetic import Segment, SyntheticSpec, generate

sys.path.insert(0, str(REPO / "tools"))
import slip_observability

ARC = (Segment(20.0, v_x=0.3, omega=0.5), Segment(3.0))


def _table(vehicle, tmp_path, slip: float) -> dict[float, dict[str, float]]:
    veh = vehicle("omnitrack-30-150")
    data = generate(SyntheticSpec(veh, ARC, seed=11, accel_sigma_mps2=0.0, track_speed_sigma_mps=1e-6,
                                  translation_slip_per_radps=slip))
    path = tmp_path / f"arc-{slip}.mcap"
    topics = Topics()
    with LogWriter(path, vehicle=veh) as writer:
        for role, msg in data.messages:
            writer.write(getattr(topics, role), msg)
    _, table = slip_observability.tracked(str(path), 0.1)
    return table


def test_finds_the_slip_signal_of_an_exact_accelerometer(vehicle, tmp_path):
    table = _table(vehicle, tmp_path, 0.05)
    row = table[5.0]
    assert row["windows"] >= 2
    assert row["wxdv"] == pytest.approx(0.05 * 0.5**2 * 0.3, rel=0.1)  # s omega^2 |v| (the command ramps in over 0.2 s)
    assert row["|dv|"] == pytest.approx(0.05 * 0.5 * 0.3, rel=0.1)
    assert row["accel"] < 0.1 * row["wxdv"]  # the accelerometer is exact: only the differentiation is left
    assert row["snr"] > 3.0


def test_no_slip_no_signal(vehicle, tmp_path):
    row = _table(vehicle, tmp_path, 0.0)[5.0]
    assert row["wxdv"] < 1e-4 and row["|dv|"] < 1e-3
