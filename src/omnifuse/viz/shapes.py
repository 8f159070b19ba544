"""Pure geometry for the 3D view: the drawn vehicle (body and track boxes) and covariance ellipses. No Rerun here.

A vehicle description gives the tracks' lateral offsets but not the body's size, so the drawing is sized from
the tracks: the body spans the outermost tracks plus a margin and is as long as it is wide (at least 0.3 m).
It is an illustration, not a collision model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from omnifuse.vehicle import Vehicle

TRACK_WIDTH_M = 0.06
TRACK_HEIGHT_M = 0.06
BODY_HEIGHT_M = 0.08
MIN_LENGTH_M = 0.3


@dataclass(frozen=True, slots=True)
class Boxes:
    """Axis-aligned boxes in base_link: centres and half sizes (m), one row each, and a label each."""

    centers: np.ndarray
    half_sizes: np.ndarray
    labels: tuple[str, ...]


def vehicle_boxes(vehicle: Vehicle) -> tuple[Boxes, Boxes]:
    """(body, tracks) boxes of the drawn vehicle in base_link (x forward, y left, z up, ground at z = 0)."""
    offsets = [t.lateral_offset_m for t in vehicle.tracks] or [0.0]
    half_width = max(abs(y) for y in offsets) + TRACK_WIDTH_M
    half_length = max(half_width, MIN_LENGTH_M / 2)
    body = Boxes(np.array([[0.0, 0.0, TRACK_HEIGHT_M + BODY_HEIGHT_M / 2]]),
                 np.array([[half_length, half_width, BODY_HEIGHT_M / 2]]), (vehicle.name,))
    n = len(vehicle.tracks)
    tracks = Boxes(np.array([[0.0, y, TRACK_HEIGHT_M / 2] for y in offsets[:n]]).reshape(-1, 3),
                   np.array([[half_length, TRACK_WIDTH_M / 2, TRACK_HEIGHT_M / 2]] * n).reshape(-1, 3),
                   vehicle.track_names)
    return body, tracks


@lru_cache(maxsize=8)
def _unit_circle(segments: int) -> np.ndarray:
    angle = np.linspace(0.0, 2 * math.pi, segments + 1)
    return np.stack([np.cos(angle), np.sin(angle)])


def covariance_ellipse(x: float, y: float, cov_xy: np.ndarray, n_sigma: float = 2.0,
                       segments: int = 32) -> np.ndarray:
    """Closed line (segments + 1, 3) at z = 0 around (x, y): the n-sigma contour of the 2x2 position covariance."""
    cov = 0.5 * (np.asarray(cov_xy, float) + np.asarray(cov_xy, float).T)
    values, vectors = np.linalg.eigh(cov)
    radii = n_sigma * np.sqrt(np.clip(values, 0.0, None))
    circle = _unit_circle(segments)
    unit = circle * radii[:, None]
    xy = vectors @ unit
    return np.column_stack([xy[0] + x, xy[1] + y, np.zeros(segments + 1)])
