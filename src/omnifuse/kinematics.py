"""Omni-track kinematics in base_link (REP-103), for any number of tracks and with rotation.

Fieden (2025) solves one two-track module in translation (Eqs. 7-13, see :mod:`omnifuse.paper`). Its velocity
equations say, per track, that the body moves relative to track n's ground-contacting links only along the
rollers' free-rolling line. Written per track in REP-103 and extended to a yawing body (contact patch
symmetric along the track, so the mean lateral slip of the patch is the body's), the no-slip constraint is

    s_n = v_x - omega * y_n + tan(delta_n) * v_y                                     (docs/contract.md)

with s_n the track speed (paper q_dot_n, from the encoder by Eqs. 1-2), y_n the track's lateral offset and
delta_n the paper's roller angle. Stacked over the tracks this is ``s = A @ twist`` with rows
``A_n = [1, tan(delta_n), -y_n]`` and twist = (v_x, v_y, omega).

Everything here is pure: numbers in, numbers out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from omnifuse.errors import SingularLayoutError
from omnifuse.vehicle import Track, Vehicle

# |tan(delta)| above this (delta within ~0.06 deg of 90) is treated as the singular layout the paper describes.
_MAX_TAN = 1000.0
_RANK_TOL = 1e-9


def motor_rate_to_track_speed(motor_rate: float, track: Track) -> float:
    """Track speed s_n [m/s] from motor rate omega_M [rad/s]: paper Eq. 2 (with Eq. 1's i_MB) and the sign.

    ``s_n = direction_n * omega_M / i_MB * r_KN``.
    """
    return track.direction * motor_rate / track.gear_ratio * track.drive_wheel_radius_m


def track_speed_to_motor_rate(track_speed: float, track: Track) -> float:
    """Motor rate omega_M [rad/s] that drives track speed s_n [m/s]: Eq. 2 inverted."""
    return track.direction * track_speed * track.gear_ratio / track.drive_wheel_radius_m


def motor_rates_to_track_speeds(motor_rates: Sequence[float], vehicle: Vehicle) -> np.ndarray:
    """Eq. 2 for every track of ``vehicle`` (rates in the vehicle's track order)."""
    return np.array([motor_rate_to_track_speed(r, t) for r, t in zip(motor_rates, vehicle.tracks, strict=True)])


def track_speeds_to_motor_rates(track_speeds: Sequence[float], vehicle: Vehicle) -> np.ndarray:
    """Eq. 2 inverted for every track of ``vehicle``."""
    return np.array([track_speed_to_motor_rate(s, t) for s, t in zip(track_speeds, vehicle.tracks, strict=True)])


def constraint_matrix(vehicle: Vehicle) -> np.ndarray:
    """The N x 3 matrix A with ``track_speeds = A @ (v_x, v_y, omega)``.

    Raises SingularLayoutError when no track pair determines (v_x, v_y) (see :func:`observability`).
    """
    observability(vehicle)
    return _raw_matrix(vehicle)


def _raw_matrix(vehicle: Vehicle) -> np.ndarray:
    return np.array([[1.0, t.tan_delta, -t.lateral_offset_m] for t in vehicle.tracks], dtype=float)


def observability(vehicle: Vehicle) -> bool:
    """Check the layout; return True when omega is observable from the tracks alone, False when it is not.

    (v_x, v_y) need two tracks with different tan(delta); omega needs a third constraint that is not a
    combination of the others (three or more tracks whose offsets are not an affine function of tan(delta)).
    A layout that cannot give (v_x, v_y) raises SingularLayoutError naming the tracks.
    """
    if len(vehicle.tracks) < 2:
        raise SingularLayoutError(f"{vehicle.source}: the tracks' kinematics needs at least two tracks")
    steep = [t.name for t in vehicle.tracks if abs(t.tan_delta) > _MAX_TAN]
    if steep:
        raise SingularLayoutError(
            f"{vehicle.source}: roller_delta_deg of {', '.join(steep)} is at 90 deg: the rollers roll freely "
            "along the track, so its speed says nothing about the body (the paper's singular configuration)"
        )
    a = _raw_matrix(vehicle)
    if np.linalg.matrix_rank(a[:, :2], tol=_RANK_TOL) < 2:
        names = ", ".join(t.name for t in vehicle.tracks)
        raise SingularLayoutError(
            f"{vehicle.source}: tracks {names} all have the same tan(roller_delta) "
            f"({vehicle.tracks[0].roller_delta_deg:g} deg, modulo 180): lateral motion is not determined"
        )
    return bool(np.linalg.matrix_rank(a, tol=_RANK_TOL) == 3)


@dataclass(frozen=True, slots=True)
class BodyTwist:
    """The result of forward kinematics.

    ``twist`` = (v_x, v_y, omega) [m/s, m/s, rad/s] in base_link; ``covariance`` its 3x3 covariance from the
    per-track speed noise; ``track_residuals`` [m/s] = measured - implied track speeds, whose norm
    ``residual`` says how much the tracks disagree (the first slip indicator). ``omega_observed`` is False when
    the layout cannot see rotation (two tracks, as the paper's module): then omega is 0 by assumption and its
    variance is reported as 0.
    """

    twist: np.ndarray
    covariance: np.ndarray
    track_residuals: np.ndarray
    omega_observed: bool

    @property
    def v_x(self) -> float:
        return float(self.twist[0])

    @property
    def v_y(self) -> float:
        return float(self.twist[1])

    @property
    def omega(self) -> float:
        return float(self.twist[2])

    @property
    def residual(self) -> float:
        return float(np.linalg.norm(self.track_residuals))


def forward(
    vehicle: Vehicle, track_speeds: Sequence[float], speed_sigma: float | Sequence[float] = 0.01
) -> BodyTwist:
    """Body twist from track speeds: weighted least squares over the tracks' constraints.

    ``twist = (A^T W A)^-1 A^T W s`` with ``W = diag(1 / sigma_n^2)``, covariance ``(A^T W A)^-1``. For
    two tracks in translation this is exactly the paper's module solution (Eqs. 8-13, rotated to REP-103).
    ``speed_sigma`` [m/s] is one value for every track or one per track.
    """
    s = np.asarray(track_speeds, dtype=float)
    n = len(vehicle.tracks)
    if s.shape != (n,):
        raise ValueError(f"expected {n} track speeds for {vehicle.name}, got {s.size}")
    sigma = np.broadcast_to(np.asarray(speed_sigma, dtype=float), (n,))
    if not np.all(np.isfinite(s)) or not np.all(sigma > 0):
        raise ValueError("track speeds must be finite and speed sigmas positive")
    omega_observed = observability(vehicle)
    a_full = _raw_matrix(vehicle)
    # Without an observable omega, solve for (v_x, v_y) with omega = 0, as the paper's module does.
    a = a_full if omega_observed else a_full[:, :2]
    w = 1.0 / sigma**2
    info = a.T @ (a * w[:, None])
    cov = np.linalg.inv(info)
    sol = cov @ (a.T @ (w * s))
    residuals = s - a @ sol
    twist = np.zeros(3)
    twist[: sol.size] = sol
    full_cov = np.zeros((3, 3))
    full_cov[: sol.size, : sol.size] = 0.5 * (cov + cov.T)
    return BodyTwist(twist=twist, covariance=full_cov, track_residuals=residuals, omega_observed=omega_observed)


def inverse(vehicle: Vehicle, v_x: float, v_y: float, omega: float) -> np.ndarray:
    """Track speeds [m/s] that drive the body twist (v_x, v_y, omega): ``s = A @ twist``."""
    for value in (v_x, v_y, omega):
        if not math.isfinite(value):
            raise ValueError("twist components must be finite")
    return _raw_matrix(vehicle) @ np.array([v_x, v_y, omega], dtype=float)
