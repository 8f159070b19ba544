"""Trajectory accuracy metrics (pure math): ATE, final error, yaw error, relative drift per distance.

Notation follows evo (Grupp 2017) and Sturm et al. (2012, TUM RGB-D): the absolute trajectory error (ATE)
is the RMSE of the position differences at associated stamps after an optional alignment; the relative
drift is evo's ``point_distance_error_ratio``: for every pair of poses ``delta_m`` metres apart along the true
path, the error of the estimated relative displacement, divided by the distance travelled, in percent.
Both trajectories start at the origin of ``odom``, so no alignment is the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.errors import OmnifuseError


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Planar poses at stamps: ``stamps_ns`` (int64, increasing), ``x``, ``y`` [m], ``yaw`` [rad]."""

    stamps_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    @staticmethod
    def from_lists(stamps_ns: list[int], x: list[float], y: list[float], yaw: list[float]) -> Trajectory:
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        return Trajectory(
            np.asarray(stamps_ns, dtype=np.int64)[order], np.asarray(x, float)[order],
            np.asarray(y, float)[order], np.asarray(yaw, float)[order],
        )

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    @property
    def path_length_m(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y))))


def interpolate(traj: Trajectory, stamps_ns: np.ndarray) -> Trajectory:
    """``traj`` at ``stamps_ns`` (inside its span): linear in position, linear in unwrapped yaw."""
    t = (traj.stamps_ns - traj.stamps_ns[0]).astype(float)
    q = (np.asarray(stamps_ns, dtype=np.int64) - traj.stamps_ns[0]).astype(float)
    yaw = np.interp(q, t, np.unwrap(traj.yaw))
    return Trajectory(np.asarray(stamps_ns, dtype=np.int64), np.interp(q, t, traj.x), np.interp(q, t, traj.y),
                      np.angle(np.exp(1j * yaw)))


def associate(estimate: Trajectory, truth: Trajectory) -> tuple[Trajectory, Trajectory]:
    """Pair every estimate inside the truth's time span with the truth interpolated at its stamp."""
    if len(estimate) == 0 or len(truth) < 2:
        raise OmnifuseError("cannot evaluate: the estimate or the ground truth has too few poses")
    inside = (estimate.stamps_ns >= truth.stamps_ns[0]) & (estimate.stamps_ns <= truth.stamps_ns[-1])
    if not np.any(inside):
        raise OmnifuseError("cannot evaluate: the estimate and the ground truth do not overlap in time")
    est = Trajectory(estimate.stamps_ns[inside], estimate.x[inside], estimate.y[inside], estimate.yaw[inside])
    return est, interpolate(truth, est.stamps_ns)


def align_se2(estimate: Trajectory, truth: Trajectory) -> Trajectory:
    """The estimate moved by the rotation and translation (no scale) that best fit it to the truth (Umeyama)."""
    p = np.stack([estimate.x, estimate.y])
    q = np.stack([truth.x, truth.y])
    mp, mq = p.mean(axis=1, keepdims=True), q.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd((q - mq) @ (p - mp).T)
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    moved = rot @ (p - mp) + mq
    theta = math.atan2(rot[1, 0], rot[0, 0])
    return Trajectory(estimate.stamps_ns, moved[0], moved[1], np.angle(np.exp(1j * (estimate.yaw + theta))))


def drift_percent(estimate: Trajectory, truth: Trajectory, delta_m: float = 1.0) -> float | None:
    """Mean relative drift [% of distance] over pose pairs ``delta_m`` apart along the true path (evo RPE,
    point_distance_error_ratio). None when the path is shorter than ``delta_m``."""
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(truth.x), np.diff(truth.y)))])
    if dist[-1] < delta_m:
        return None
    starts = np.arange(dist.size)
    ends = np.searchsorted(dist, dist + delta_m)
    ok = ends < dist.size
    i, j = starts[ok], ends[ok]

    def relative(tr: Trajectory) -> np.ndarray:
        # Displacement from pose i to pose j in pose i's frame, as evo's RPE takes it.
        c, s = np.cos(tr.yaw[i]), np.sin(tr.yaw[i])
        dx, dy = tr.x[j] - tr.x[i], tr.y[j] - tr.y[i]
        return np.stack([c * dx + s * dy, -s * dx + c * dy])

    ratios = np.linalg.norm(relative(estimate) - relative(truth), axis=0) / (dist[j] - dist[i])
    return float(100.0 * np.mean(ratios))


def trajectory_metrics(estimate: Trajectory, truth: Trajectory, align: bool = False) -> dict[str, float | None]:
    """The contract's metrics: ``ate_rmse_m``, ``final_error_m``, ``path_length_m``, ``final_error_percent``,
    ``yaw_rmse_deg``, plus ``ate_max_m``, ``yaw_max_deg``, ``drift_percent_per_m`` and ``poses``."""
    est, tru = associate(estimate, truth)
    if align:
        est = align_se2(est, tru)
    err = np.hypot(est.x - tru.x, est.y - tru.y)
    yaw_err = np.degrees(np.angle(np.exp(1j * (est.yaw - tru.yaw))))
    path = tru.path_length_m
    final = float(err[-1])
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
        "ate_max_m": float(np.max(err)),
        "final_error_m": final,
        "path_length_m": path,
        "final_error_percent": 100.0 * final / path if path > 0 else None,
        "yaw_rmse_deg": float(np.sqrt(np.mean(yaw_err**2))),
        "yaw_max_deg": float(np.max(np.abs(yaw_err))),
        "drift_percent_per_m": drift_percent(est, tru, 1.0),
        "poses": float(len(est)),
        "aligned": float(align),
    }
