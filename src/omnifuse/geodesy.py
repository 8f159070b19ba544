"""WGS-84 geodesy (pure math): geodetic <-> ECEF, and a local East-North-Up tangent plane.

A GPS reference (``sensor_msgs/NavSatFix``) is turned into planar positions by expressing every fix in the ENU
frame tangent to the ellipsoid at one origin fix (omnifuse takes the first valid one). The formulas are the
standard ones (e.g. Hofmann-Wellenhof et al., *GNSS*, 2008, sect. 10.2; the inverse by Bowring's iteration):

    N(phi) = a / sqrt(1 - e^2 sin^2 phi)
    X = (N + h) cos phi cos lambda,  Y = (N + h) cos phi sin lambda,  Z = (N (1 - e^2) + h) sin phi
    [e n u]^T = R(phi0, lambda0) ([X Y Z]^T - [X0 Y0 Z0]^T),
    R = [[-sin l0, cos l0, 0], [-sin p0 cos l0, -sin p0 sin l0, cos p0], [cos p0 cos l0, cos p0 sin l0, sin p0]]

Angles in degrees at the interface (as NavSatFix carries them), metres elsewhere. Every function takes scalars or
numpy arrays.
"""

from __future__ import annotations

import numpy as np

WGS84_A = 6_378_137.0
"""Semi-major axis [m]."""
WGS84_F = 1.0 / 298.257223563
"""Flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""
WGS84_B = WGS84_A * (1.0 - WGS84_F)
"""Semi-minor axis [m]."""


def geodetic_to_ecef(lat_deg: np.ndarray | float, lon_deg: np.ndarray | float,
                     alt_m: np.ndarray | float) -> np.ndarray:
    """Earth-centred, Earth-fixed coordinates [m], shape ``(..., 3)``, of WGS-84 latitude, longitude, height."""
    phi, lam = np.radians(lat_deg), np.radians(lon_deg)
    h = np.asarray(alt_m, dtype=float)
    sin_phi = np.sin(phi)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_phi**2)
    return np.stack([(n + h) * np.cos(phi) * np.cos(lam), (n + h) * np.cos(phi) * np.sin(lam),
                     (n * (1.0 - WGS84_E2) + h) * sin_phi], axis=-1)


def ecef_to_geodetic(ecef: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, longitude [deg] and height [m] of ECEF points ``(..., 3)`` (Bowring; sub-millimetre on Earth)."""
    x, y, z = np.moveaxis(np.asarray(ecef, dtype=float), -1, 0)
    lam = np.arctan2(y, x)
    p = np.hypot(x, y)
    ep2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2
    beta = np.arctan2(z * WGS84_A, p * WGS84_B)
    for _ in range(3):
        phi = np.arctan2(z + ep2 * WGS84_B * np.sin(beta) ** 3, p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(phi), np.cos(phi))
    sin_phi = np.sin(phi)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sin_phi**2)
    # Height from the better-conditioned of the two projections (p near 0 at the poles).
    h = np.where(np.abs(np.cos(phi)) > 1e-3, p / np.cos(phi) - n, z / sin_phi - n * (1.0 - WGS84_E2))
    return np.degrees(phi), np.degrees(lam), h


def enu_rotation(lat0_deg: float, lon0_deg: float) -> np.ndarray:
    """The 3x3 rotation from ECEF axes to the East-North-Up axes at (lat0, lon0)."""
    p, lam = np.radians(lat0_deg), np.radians(lon0_deg)
    sp, cp, sl, cl = np.sin(p), np.cos(p), np.sin(lam), np.cos(lam)
    return np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])


def geodetic_to_enu(lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, alt_m: np.ndarray | float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """East, north, up [m], shape ``(..., 3)``, of geodetic points in the tangent plane at (lat0, lon0, alt0)."""
    delta = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    return delta @ enu_rotation(lat0_deg, lon0_deg).T


def enu_to_geodetic(enu: np.ndarray, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of :func:`geodetic_to_enu`: latitude, longitude [deg], height [m] of ENU points ``(..., 3)``."""
    ecef = np.asarray(enu, dtype=float) @ enu_rotation(lat0_deg, lon0_deg) + geodetic_to_ecef(lat0_deg, lon0_deg,
                                                                                                alt0_m)
    return ecef_to_geodetic(ecef)
