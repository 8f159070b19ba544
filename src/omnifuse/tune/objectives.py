"""Objectives (pure math): what a trial's configuration scores on a set of logs; lower is better.

- ``ate``: the mean over logs of the ATE RMSE [m] against the log's ground truth, associated and (not) aligned
  exactly as ``omnifuse evaluate`` does by default (:func:`omnifuse.metrics.trajectory_metrics`).
- ``ate+yaw``: the mean of ATE RMSE [m] + :data:`YAW_WEIGHT_M_PER_DEG` * yaw RMSE [deg] (a 1 deg heading error
  counts like a 10 cm position error).
- ``nis``: no reference needed. With the NIS of every update pooled over the logs per sensor s (mean NIS_s,
  m_s its dimension), ``J = sum_s ln(mean NIS_s / m_s)^2 + mean NLL_imu_yaw``: the first term is 0 when every
  sensor's innovations are as large as their covariance says (E[NIS] = m for a consistent filter); the second
  is the mean Gaussian negative log-likelihood [nats] of the IMU yaw innovations, the one scalar innovation
  whose value the pipeline reports, which penalises covariances inflated beyond what consistency needs.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.metrics import Trajectory, trajectory_metrics
from omnifuse.tune.run import NisStats, RunResult

OBJECTIVES = ("ate", "ate+yaw", "nis")
NEEDS_REFERENCE = {"ate", "ate+yaw"}
YAW_WEIGHT_M_PER_DEG = 0.1


def log_figures(name: str, result: RunResult, truth: Trajectory | None) -> dict[str, Any]:
    """JSON-able figures of one run over one log: metrics against the truth (where there is one) and NIS sums."""
    if not len(result.trajectory):
        raise OmnifuseError(f"{name}: no estimate (do the joint names match the vehicle's tracks?)")
    figures: dict[str, Any] = {"log": name, "estimates": len(result.trajectory)}
    if truth is not None:
        metrics = trajectory_metrics(result.trajectory, truth)
        figures["ate_rmse_m"] = metrics["ate_rmse_m"]
        figures["yaw_rmse_deg"] = metrics["yaw_rmse_deg"]
        figures["final_error_m"] = metrics["final_error_m"]
    figures["nis"] = {s: {"dof": v.dof, "count": v.count, "sum": v.total, "mean": v.mean,
                          "nll_count": v.nll_count, "nll_sum": v.nll_total} for s, v in result.nis.items()}
    return figures


def pooled_nis(figures: list[dict[str, Any]]) -> dict[str, NisStats]:
    """NIS sums per sensor over several logs' figures."""
    pooled: dict[str, NisStats] = {}
    for fig in figures:
        for sensor, v in fig["nis"].items():
            stats = NisStats(v["dof"], v["count"], v["sum"], v["nll_count"], v["nll_sum"])
            if sensor in pooled:
                pooled[sensor].merge(stats)
            else:
                pooled[sensor] = stats
    return pooled


def nis_parts(figures: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``nis`` objective's parts: mean NIS / dof per sensor, the consistency sum, the yaw NLL."""
    pooled = pooled_nis(figures)
    ratios = {s: v.mean / v.dof for s, v in pooled.items() if v.mean is not None and v.dof > 0}
    if not ratios:
        raise OmnifuseError("no sensor update with an innovation: nothing to measure consistency on")
    if any(r <= 0 or not math.isfinite(r) for r in ratios.values()):
        raise OmnifuseError(f"a sensor's mean NIS is not a positive number: {ratios}")
    consistency = sum(math.log(r) ** 2 for r in ratios.values())
    nll = pooled["imu_yaw"].mean_nll if "imu_yaw" in pooled else None
    return {"nis_over_dof": ratios, "consistency": consistency, "nll_imu_yaw": nll}


def objective_value(objective: str, figures: list[dict[str, Any]]) -> tuple[float, dict[str, Any]]:
    """The objective over these logs' figures and its parts (JSON-able). Raises when it cannot be computed."""
    if not figures:
        raise OmnifuseError("no logs to compute the objective on")
    if objective in NEEDS_REFERENCE:
        missing = [f["log"] for f in figures if "ate_rmse_m" not in f]
        if missing:
            raise OmnifuseError(f"objective {objective} needs ground truth; none in {', '.join(missing)}")
        ate = sum(f["ate_rmse_m"] for f in figures) / len(figures)
        yaw = sum(f["yaw_rmse_deg"] for f in figures) / len(figures)
        parts: dict[str, Any] = {"ate_rmse_m": ate, "yaw_rmse_deg": yaw}
        value = ate if objective == "ate" else ate + YAW_WEIGHT_M_PER_DEG * yaw
    elif objective == "nis":
        parts = nis_parts(figures)
        value = parts["consistency"] + (parts["nll_imu_yaw"] or 0.0)
    else:
        raise OmnifuseError(f"unknown objective {objective!r} (one of {', '.join(OBJECTIVES)})")
    if not math.isfinite(value):
        raise OmnifuseError(f"objective {objective} is not finite ({value})")
    if objective != "nis" and all("nis" in f for f in figures):
        with contextlib.suppress(OmnifuseError):
            parts["consistency"] = nis_parts(figures)["consistency"]
    return value, parts
