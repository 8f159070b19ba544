"""References from Odometry and NavSatFix messages: validity, ENU, noise, position-only truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.errors import OmnifuseError
from omnifuse.geodesy import enu_to_geodetic
from omnifuse.messages import ZERO36, NavSatFix, NavSatStatus, Odometry
from omnifuse.metrics import Trajectory
from omnifuse.truth import TruthRecorder, evaluate_against

ORIGIN = (47.37, 8.54, 400.0)


def fix(stamp: int, east: float, north: float, status: int = 0, sigma: float = 0.5, cov_type: int = 2) -> NavSatFix:
    lat, lon, alt = enu_to_geodetic(np.array([east, north, 0.0]), *ORIGIN)
    var = sigma**2
    return NavSatFix(stamp, "gps", NavSatStatus(status, 1), float(lat), float(lon), float(alt),
                     (var, 0, 0, 0, var, 0, 0, 0, var), cov_type)


def odom(stamp: int, x: float, y: float, yaw: float | None) -> Odometry:
    cov = list(ZERO36)
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) if yaw is not None else (0.0, 0.0, 0.0, 1.0)
    if yaw is None:
        cov[21] = -1.0
    return Odometry(stamp, "odom", "base_link", (x, y, 0.0), q, tuple(cov), (0.0,) * 3, (0.0,) * 3, ZERO36)


def test_fixes_become_east_north_from_the_first_valid_one():
    rec = TruthRecorder()
    rec.add(fix(0, 5.0, 5.0, status=-1))
    rec.add(fix(1, 10.0, 20.0))
    rec.add(fix(2, 13.0, 24.0, sigma=1.0))
    rec.add(NavSatFix(3, "gps", NavSatStatus(0, 1), math.nan, 8.5, 0.0, (0.0,) * 9, 0))
    rec.add(NavSatFix(4, "gps", NavSatStatus(0, 1), 95.0, 8.5, 0.0, (0.0,) * 9, 0))
    rec.add(fix(5, 10.0, 30.0, cov_type=0))
    rec.add(NavSatFix(6, "gps", NavSatStatus(0, 1), 0.0, 0.0, 0.0, (1.0,) * 9, 2))
    ref = rec.reference()
    assert ref.position_only and ref.kind == "navsatfix" and len(ref.trajectory) == 3
    assert ref.skipped == {"no_fix": 1, "not_finite": 1, "out_of_range": 1, "zero": 1, "covariance_unknown": 1}
    assert ref.trajectory.x == pytest.approx([0.0, 3.0, 0.0], abs=1e-4)  # another tangent plane
    assert ref.trajectory.y == pytest.approx([0.0, 4.0, 10.0], abs=1e-4)
    # sqrt(var_e + var_n) of the fixes whose covariance is known: 0.71 and 1.41 m, median 1.06.
    assert ref.sigma_m == pytest.approx((0.5 * math.sqrt(2) + math.sqrt(2)) / 2)
    assert ref.default_alignment == "start"
    assert not np.isfinite(ref.trajectory.yaw).any()


def test_no_valid_fix_is_a_clear_error():
    rec = TruthRecorder()
    rec.add(fix(0, 0.0, 0.0, status=-1))
    with pytest.raises(OmnifuseError, match="no valid fix"):
        rec.reference()


def test_odometry_without_orientation_gives_no_yaw_metrics_instead_of_identity_errors():
    with_yaw, without = TruthRecorder(), TruthRecorder()
    for k in range(50):
        with_yaw.add(odom(k * 10**8, 0.1 * k, 0.0, 0.5))
        without.add(odom(k * 10**8, 0.1 * k, 0.0, None))
    est = Trajectory(np.arange(50) * 10**8, 0.1 * np.arange(50), np.zeros(50), np.full(50, 0.5))
    assert evaluate_against(est, with_yaw.reference())["yaw_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    blind = without.reference()
    assert blind.position_only and blind.default_alignment == "none"
    metrics = evaluate_against(est, blind)
    assert metrics["yaw_rmse_deg"] is None and metrics["ate_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert metrics["alignment"] == "none" and metrics["reference_type"] == "odometry"


def test_mixing_odometry_and_fixes_on_one_reference_is_refused():
    rec = TruthRecorder()
    rec.add(odom(0, 0.0, 0.0, 0.0))
    with pytest.raises(OmnifuseError, match="mixes"):
        rec.add(fix(1, 0.0, 0.0))


def test_an_unknown_alignment_is_refused():
    rec = TruthRecorder()
    for k in range(3):
        rec.add(odom(k, float(k), 0.0, 0.0))
    est = Trajectory(np.arange(3), np.arange(3.0), np.zeros(3), np.zeros(3))
    with pytest.raises(OmnifuseError, match="alignment"):
        evaluate_against(est, rec.reference(), "sim3")
