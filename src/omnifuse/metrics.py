"""Trajectory accuracy metrics (pure math): ATE, final error, yaw error, distance error ratio.

Notation follows evo (Grupp 2017) and Sturm et al. (2012, TUM RGB-D): the absolute trajectory error (ATE)
is the RMSE of the position differences at associated stamps after an optional alignment (``none``; ``start``:
the estimate's start put on the reference's and the path rotated about it to fit best; ``se2``: rotation and
translation fit over the whole path, Umeyama 1991). The drift figure ``drift_percent_per_m`` is evo's RPE with
``point_distance_error_ratio``, ``delta = 1 m``, ``all_pairs``: for every estimate pose i, the pose j further
along the *estimate's* path whose travelled distance from i is nearest 1 m (within 10 %); the error is
``| |q_j - q_i| - |p_j - p_i| | / |q_j - q_i|`` (q the reference, p the estimate), in percent, and the figure is
its mean. It compares straight-line distances only, so no alignment changes it and a position-only reference
gives it too. Yaw metrics need a reference with orientation; where the reference has none (yaw NaN) they are
None. Both trajectories start at the origin of ``odom``, so no alignment is the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omnifuse.errors import OmnifuseError

ALIGNMENTS = ("none", "start", "se2")
"""Alignment choices: none, rotation about the start, SE(2) Umeyama."""


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Planar poses at stamps: ``stamps_ns`` (int64, increasing), ``x``, ``y`` [m], ``yaw`` [rad] (NaN: unknown)."""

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

    @property
    def has_yaw(self) -> bool:
        return bool(np.any(np.isfinite(self.yaw)))


def interpolate(traj: Trajectory, stamps_ns: np.ndarray) -> Trajectory:
    """``traj`` at ``stamps_ns`` (inside its span): linear in position, linear in unwrapped yaw."""
    t = (traj.stamps_ns - traj.stamps_ns[0]).astype(float)
    q = (np.asarray(stamps_ns, dtype=np.int64) - traj.stamps_ns[0]).astype(float)
    known = np.isfinite(traj.yaw)
    if known.all():
        yaw = np.angle(np.exp(1j * np.interp(q, t, np.unwrap(traj.yaw))))
    elif known.sum() >= 2:  # interpolate between the poses that carry a yaw; NaN outside them
        yaw = np.angle(np.exp(1j * np.interp(q, t[known], np.unwrap(traj.yaw[known]), left=np.nan,
                                             right=np.nan)))
    else:
        yaw = np.full(q.shape, np.nan)
    return Trajectory(np.asarray(stamps_ns, dtype=np.int64), np.interp(q, t, traj.x), np.interp(q, t, traj.y),
                      yaw)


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


def align_start(estimate: Trajectory, truth: Trajectory) -> Trajectory:
    """The estimate moved so that its first pose lies on the truth's first position, then rotated about that
    point by the angle that best fits the rest (least squares): ``theta = atan2(sum a x b, sum a . b)`` with
    ``a = p_i - p_0``, ``b = q_i - q_0``. Associated trajectories (same stamps)."""
    ax, ay = estimate.x - estimate.x[0], estimate.y - estimate.y[0]
    bx, by = truth.x - truth.x[0], truth.y - truth.y[0]
    cross, dot = float(np.sum(ax * by - ay * bx)), float(np.sum(ax * bx + ay * by))
    theta = math.atan2(cross, dot) if (cross or dot) else 0.0
    c, s = math.cos(theta), math.sin(theta)
    return Trajectory(estimate.stamps_ns, truth.x[0] + c * ax - s * ay, truth.y[0] + s * ax + c * ay,
                      np.angle(np.exp(1j * (estimate.yaw + theta))))


def apply_alignment(estimate: Trajectory, truth: Trajectory, alignment: str) -> Trajectory:
    """The associated ``estimate`` after ``alignment`` (one of :data:`ALIGNMENTS`)."""
    if alignment == "none":
        return estimate
    if alignment == "start":
        return align_start(estimate, truth)
    if alignment == "se2":
        return align_se2(estimate, truth)
    raise OmnifuseError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")


def _accumulated(traj: Trajectory) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(traj.x), np.diff(traj.y)))])


def distance_pairs(traj: Trajectory, delta_m: float, rel_tol: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)``, ``j > i``, whose distance along ``traj`` is the nearest to ``delta_m`` from i and
    within ``delta_m * rel_tol`` of it (evo's ``filter_pairs_by_path`` with ``all_pairs``; on ties the first j)."""
    dist = _accumulated(traj)
    n = dist.size
    if n < 2:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    i = np.arange(n - 1)
    k = np.clip(np.searchsorted(dist, dist[i] + delta_m, side="left"), i + 1, n - 1)
    below = np.maximum(k - 1, i + 1)           # the last candidate before the target distance
    err_k = np.abs((dist[k] - dist[i]) - delta_m)
    err_b = np.abs((dist[below] - dist[i]) - delta_m)
    take_below = err_b <= err_k
    value = np.where(take_below, dist[below], dist[k])
    best = np.where(take_below, err_b, err_k)
    # The first index holding the chosen distance (a standing vehicle repeats one distance many times).
    j = np.maximum(np.searchsorted(dist, value, side="left"), i + 1)
    ok = best <= delta_m * rel_tol
    return i[ok], j[ok]


def drift_percent(estimate: Trajectory, truth: Trajectory, delta_m: float = 1.0) -> float | None:
    """evo's RPE ``point_distance_error_ratio`` mean [%] for ``delta_m`` (all pairs, pairs from the estimate's
    path): see the module docstring. None when no pair is ``delta_m`` apart. Associated trajectories."""
    i, j = distance_pairs(estimate, delta_m)
    if i.size == 0:
        return None
    ref = np.hypot(truth.x[j] - truth.x[i], truth.y[j] - truth.y[i])
    est = np.hypot(estimate.x[j] - estimate.x[i], estimate.y[j] - estimate.y[i])
    nonzero = ref != 0.0
    if not np.any(nonzero):
        return None
    return float(100.0 * np.mean(np.abs(ref - est)[nonzero] / ref[nonzero]))


def path_length(traj: Trajectory, min_step_m: float = 0.0) -> float:
    """Length of the polyline [m]; with ``min_step_m`` only through points at least that far from the last one
    kept, so that a noisy reference's jitter does not add to it (the last point always counts)."""
    if min_step_m <= 0.0 or len(traj) < 2:
        return traj.path_length_m
    total, kx, ky = 0.0, float(traj.x[0]), float(traj.y[0])
    for px, py in zip(traj.x[1:].tolist(), traj.y[1:].tolist(), strict=True):
        step = math.hypot(px - kx, py - ky)
        if step >= min_step_m:
            total, kx, ky = total + step, px, py
    return total + math.hypot(float(traj.x[-1]) - kx, float(traj.y[-1]) - ky)


def trajectory_metrics(estimate: Trajectory, truth: Trajectory, align: str | bool = "none",
                       path_min_step_m: float = 0.0) -> dict[str, float | str | None]:
    """The contract's metrics: ``ate_rmse_m``, ``final_error_m``, ``path_length_m``, ``final_error_percent``,
    ``yaw_rmse_deg`` (None for a position-only truth), plus ``ate_max_m``, ``yaw_max_deg``,
    ``drift_percent_per_m``, ``poses``, ``yaw_poses`` and ``alignment`` (``none``, ``start`` or ``se2``; a bool is
    read as se2 or none). ``path_min_step_m``: see :func:`path_length` (for a noisy reference)."""
    alignment = ("se2" if align else "none") if isinstance(align, bool) else align
    est, tru = associate(estimate, truth)
    est = apply_alignment(est, tru, alignment)
    err = np.hypot(est.x - tru.x, est.y - tru.y)
    known = np.isfinite(tru.yaw)
    yaw_err = np.degrees(np.angle(np.exp(1j * (est.yaw[known] - tru.yaw[known]))))
    path = path_length(tru, path_min_step_m)
    final = float(err[-1])
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
        "ate_max_m": float(np.max(err)),
        "final_error_m": final,
        "path_length_m": path,
        "final_error_percent": 100.0 * final / path if path > 0 else None,
        "yaw_rmse_deg": float(np.sqrt(np.mean(yaw_err**2))) if yaw_err.size else None,
        "yaw_max_deg": float(np.max(np.abs(yaw_err))) if yaw_err.size else None,
        "drift_percent_per_m": drift_percent(est, tru, 1.0),
        "poses": float(len(est)),
        "yaw_poses": float(yaw_err.size),
        "alignment": alignment,
    }
