"""WGS-84 geodetic <-> ECEF <-> ENU against values known independently of the formulas' code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.geodesy import (
    WGS84_A,
    WGS84_B,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
)


@pytest.mark.parametrize(("lat", "lon", "alt", "ecef"), [
    (0.0, 0.0, 0.0, (WGS84_A, 0.0, 0.0)),
    (0.0, 90.0, 0.0, (0.0, WGS84_A, 0.0)),
    (0.0, 180.0, 100.0, (-(WGS84_A + 100.0), 0.0, 0.0)),
    (90.0, 0.0, 0.0, (0.0, 0.0, WGS84_B)),
    (-90.0, 0.0, 10.0, (0.0, 0.0, -(WGS84_B + 10.0))),
])
def test_ecef_of_axis_points(lat, lon, alt, ecef):
    assert geodetic_to_ecef(lat, lon, alt) == pytest.approx(ecef, abs=1e-6)


def test_semi_minor_axis_is_the_published_value():
    assert pytest.approx(6_356_752.314245, abs=1e-6) == WGS84_B  # NIMA TR8350.2


def test_small_offsets_follow_the_published_radii_of_curvature():
    # Meridian radius M and prime-vertical radius N: 6 335 439.327 m and 6 378 137 m at the equator,
    # 6 367 381.816 m and 6 388 838.290 m at 45 deg (NIMA TR8350.2 tables).
    for lat0, m, n in ((0.0, 6_335_439.327, 6_378_137.0), (45.0, 6_367_381.816, 6_388_838.290)):
        d = 1e-6
        north = geodetic_to_enu(lat0 + d, 10.0, 0.0, lat0, 10.0, 0.0)
        east = geodetic_to_enu(lat0, 10.0 + d, 0.0, lat0, 10.0, 0.0)
        assert north[1] == pytest.approx(m * math.radians(d), rel=1e-6)
        assert east[0] == pytest.approx(n * math.cos(math.radians(lat0)) * math.radians(d), rel=1e-6)
        assert abs(north[0]) < 1e-9 and abs(east[1]) < 1e-9


def test_up_is_up_and_the_origin_is_zero():
    assert geodetic_to_enu(49.0, 8.4, 150.0, 49.0, 8.4, 100.0) == pytest.approx((0.0, 0.0, 50.0), abs=1e-9)
    assert geodetic_to_enu(49.0, 8.4, 100.0, 49.0, 8.4, 100.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_a_kilometre_east_drops_below_the_tangent_plane():
    # Earth curvature: a point 1 km away along the surface is about d^2 / (2 R) = 7.8 cm below the plane.
    lat0, lon0 = 49.0, 8.4
    n = WGS84_A / math.sqrt(1 - 0.00669437999014 * math.sin(math.radians(lat0)) ** 2)
    dlon = math.degrees(1000.0 / (n * math.cos(math.radians(lat0))))
    e, _, u = geodetic_to_enu(lat0, lon0 + dlon, 0.0, lat0, lon0, 0.0)
    assert e == pytest.approx(1000.0, abs=0.01)
    assert u == pytest.approx(-1000.0**2 / (2 * n), rel=0.01)


def test_round_trips_to_below_a_millimetre():
    rng = np.random.default_rng(3)
    lat = rng.uniform(-89.0, 89.0, 200)
    lon = rng.uniform(-180.0, 180.0, 200)
    alt = rng.uniform(-400.0, 9000.0, 200)
    back = ecef_to_geodetic(geodetic_to_ecef(lat, lon, alt))
    assert np.max(np.abs(back[0] - lat)) < 1e-9 and np.max(np.abs(back[1] - lon)) < 1e-9
    assert np.max(np.abs(back[2] - alt)) < 1e-3
    enu = geodetic_to_enu(lat[:20], lon[:20], alt[:20], 48.1, 11.5, 520.0)
    lat2, _, alt2 = enu_to_geodetic(enu, 48.1, 11.5, 520.0)
    assert np.allclose(lat2, lat[:20], atol=1e-9) and np.allclose(alt2, alt[:20], atol=1e-3)
