"""ATE, alignment, position-only references and the distance error ratio; agreement with evo where installed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from omnifuse.metrics import Trajectory, align_start, distance_pairs, drift_percent, trajectory_metrics

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "samples" / "circle.mcap"


def arc(n: int = 400, noise: float = 0.0, seed: int = 0) -> Trajectory:
    t = np.linspace(0.0, 20.0, n)
    rng = np.random.default_rng(seed)
    x = 2.0 * np.sin(0.2 * t) + noise * rng.standard_normal(n)
    y = 2.0 * (1 - np.cos(0.2 * t)) + noise * rng.standard_normal(n)
    return Trajectory((t * 1e9).astype(np.int64), x, y, 0.2 * t)


def moved(traj: Trajectory, theta: float, dx: float = 0.0, dy: float = 0.0) -> Trajectory:
    c, s = math.cos(theta), math.sin(theta)
    return Trajectory(traj.stamps_ns, c * traj.x - s * traj.y + dx, s * traj.x + c * traj.y + dy,
                      np.angle(np.exp(1j * (traj.yaw + theta))))


def test_start_alignment_undoes_a_rotation_about_the_start():
    truth = arc()
    est = moved(truth, math.radians(25.0))
    assert trajectory_metrics(est, truth)["ate_rmse_m"] > 0.3
    m = trajectory_metrics(est, truth, align="start")
    assert m["ate_rmse_m"] < 1e-9 and m["yaw_rmse_deg"] < 1e-6 and m["alignment"] == "start"
    # A translation as well: the start is put on the truth's start first.
    shifted = moved(truth, 0.4, 3.0, -1.0)
    assert trajectory_metrics(shifted, truth, align="start")["ate_rmse_m"] < 1e-9


def test_start_alignment_keeps_the_start_fixed_while_se2_may_move_it():
    truth = arc()
    est = moved(truth, 0.0, 0.5, 0.0)  # an offset that only a translation removes
    start = align_start(est, truth)
    assert (start.x[0], start.y[0]) == pytest.approx((truth.x[0], truth.y[0]))
    assert trajectory_metrics(est, truth, align="se2")["ate_rmse_m"] < 1e-9
    assert trajectory_metrics(est, truth, align=True)["alignment"] == "se2"
    assert trajectory_metrics(est, truth, align="none")["ate_rmse_m"] == pytest.approx(0.5)


def test_a_position_only_truth_has_no_yaw_metrics():
    truth = arc()
    blind = Trajectory(truth.stamps_ns, truth.x, truth.y, np.full(len(truth), np.nan))
    est = moved(truth, 0.0, 0.1, 0.0)
    m = trajectory_metrics(est, blind)
    assert m["yaw_rmse_deg"] is None and m["yaw_max_deg"] is None and m["yaw_poses"] == 0
    assert m["ate_rmse_m"] == pytest.approx(0.1)
    assert trajectory_metrics(est, truth)["yaw_rmse_deg"] == pytest.approx(0.0, abs=1e-9)


def test_distance_pairs_are_one_metre_apart_along_the_estimate():
    est = arc()
    i, j = distance_pairs(est, 1.0)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(est.x), np.diff(est.y)))])
    assert i.size > 300 and np.all(j > i)
    assert np.all(np.abs(dist[j] - dist[i] - 1.0) <= 0.1)


def test_drift_of_a_scaled_estimate_is_its_scale_error():
    truth = arc()
    est = Trajectory(truth.stamps_ns, 1.02 * truth.x, 1.02 * truth.y, truth.yaw)
    assert drift_percent(est, truth) == pytest.approx(2.0, rel=1e-9)
    assert drift_percent(truth, truth) == 0.0
    still = Trajectory(truth.stamps_ns[:5], np.zeros(5), np.zeros(5), np.zeros(5))
    assert drift_percent(still, still) is None


# --------------------------------------------------------------------------------------------------- evo
def _evo_pair(est: Trajectory, truth: Trajectory):
    from evo.core.trajectory import PoseTrajectory3D

    def to_evo(tr: Trajectory):
        q = np.stack([np.cos(tr.yaw / 2), 0 * tr.yaw, 0 * tr.yaw, np.sin(tr.yaw / 2)], axis=1)
        return PoseTrajectory3D(np.stack([tr.x, tr.y, 0 * tr.x], axis=1), q, tr.stamps_ns * 1e-9)

    return to_evo(truth), to_evo(est)


@pytest.fixture(scope="module")
def circle_estimate():
    """The shipped circle sample replayed with the defaults: (estimate, truth), associated."""
    from omnifuse.config import load_config
    from omnifuse.estimator import Pipeline
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.sinks import TrajectorySink
    from omnifuse.metrics import associate
    from omnifuse.runner import run

    config = load_config(None)
    log = read_log(SAMPLE, config.topics)
    sink = TrajectorySink()
    run(log.messages(), Pipeline(log.vehicle(), config), [sink])
    return associate(sink.estimate.trajectory(), sink.truth.reference().trajectory)


@pytest.mark.parametrize("alignment", ["none", "se2"])
def test_ate_agrees_with_evo_to_six_digits(circle_estimate, alignment):
    metrics = pytest.importorskip("evo.core.metrics")
    est, truth = circle_estimate
    ref_evo, est_evo = _evo_pair(est, truth)
    if alignment == "se2":
        est_evo.align(ref_evo, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_evo, est_evo))
    ours = trajectory_metrics(est, truth, align=alignment)["ate_rmse_m"]
    assert ours == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)


def test_drift_is_evos_point_distance_error_ratio(circle_estimate):
    metrics = pytest.importorskip("evo.core.metrics")
    est, truth = circle_estimate
    ref_evo, est_evo = _evo_pair(est, truth)
    rpe = metrics.RPE(metrics.PoseRelation.point_distance_error_ratio, 1.0, metrics.Unit.meters, 0.1,
                      all_pairs=True)
    rpe.process_data((ref_evo, est_evo))
    ours = trajectory_metrics(est, truth)["drift_percent_per_m"]
    assert ours == pytest.approx(rpe.get_statistic(metrics.StatisticsType.mean), rel=1e-6)
    assert 0.05 < ours < 1.0
