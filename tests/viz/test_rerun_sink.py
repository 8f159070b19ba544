"""The Rerun sink: a recording read back has the expected entities, the stamp timeline and the row counts."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from omnifuse.estimator import Estimate
from omnifuse.geometry import yaw_from_quat
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES
from omnifuse.vehicle import Vehicle
from omnifuse.viz.rerun_sink import TIMELINE, RerunSink
from omnifuse.viz.shapes import covariance_ellipse, vehicle_boxes


def _run(sink: RerunSink, vehicle: Vehicle, messages) -> int:
    """Feed the sink the drive and, per joint state, the estimate of a perfect estimator (the truth's pose and
    twist), so the counts and values below depend on the sink alone."""
    n = 0
    truth = None
    for role, msg in messages:
        sink.on_input(role, msg)
        if role == ROLE_GROUND_TRUTH:
            truth = msg
        if role == ROLE_JOINT_STATES and truth is not None:
            sink.on_estimate(Estimate(msg.stamp_ns, truth.position[0], truth.position[1],
                                      yaw_from_quat(truth.orientation),
                                      np.array([truth.linear[0], truth.linear[1], truth.angular[2]]),
                                      np.diag([1e-4, 4e-4, 1e-3]), np.eye(3) * 1e-4,
                                      {"innovation_gyro": 0.01 * n, "gated_imu_yaw": float(n % 2),
                                       "health/imu_yaw": float(n % 3)}))
            n += 1
    sink.close()
    return n


def _read(path: Path) -> tuple[Counter, dict[str, set[str]], set[str]]:
    """Temporal rows per entity, the timelines per entity, and the entities with static data."""
    rows: Counter = Counter()
    timelines: dict[str, set[str]] = {}
    static: set[str] = set()
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        rows[chunk.entity_path] += chunk.num_rows
        timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    return rows, timelines, static


def test_recording_holds_trajectories_vehicle_and_series(tmp_path: Path, vehicle: Vehicle, drive) -> None:
    messages = drive(vehicle, seconds=3.0)
    out = tmp_path / "run.rrd"
    n_est = _run(RerunSink(vehicle, rrd_path=out, batch_rows=1000), vehicle, messages)
    roles = Counter(role for role, _ in messages)
    rows, timelines, static = _read(out)
    assert n_est == roles[ROLE_JOINT_STATES] == 300
    for entity, expected in {
        "/world/estimate": n_est, "/world/truth": roles[ROLE_GROUND_TRUTH],
        "/plots/track_speed/track_1/implied": n_est, "/plots/track_speed/track_4/measured": n_est,
        "/plots/gyro/z": roles[ROLE_IMU], "/plots/yaw/imu": roles[ROLE_IMU], "/plots/yaw/estimate": n_est,
        "/plots/twist/omega": n_est, "/plots/diagnostics/innovation_gyro": n_est,
        "/world/covariance": 30,  # 10 Hz of 3 s
    }.items():
        assert rows[entity] == expected, entity
        assert timelines[entity] == {TIMELINE}, entity  # sensor stamps only, no wall-clock timeline
    assert {"/world/estimate/body", "/world/estimate/tracks", "/world/paths/estimate", "/world/paths/truth",
            "/plots/yaw/imu"} <= static
    assert rows["/plots/diagnostics/health/imu_yaw"] == n_est  # a sensor's health: its own series (0, 1, 2)


def test_implied_track_speeds_match_measured_on_a_clean_drive(tmp_path: Path, vehicle: Vehicle, drive) -> None:
    out = tmp_path / "run.rrd"
    _run(RerunSink(vehicle, rrd_path=out), vehicle, drive(vehicle, seconds=1.0))
    series: dict[str, list[float]] = {}
    for chunk in RrdReader(str(out)).stream():
        if chunk.entity_path.startswith("/plots/track_speed/track_2/") and not chunk.is_static:
            batch = chunk.to_record_batch()
            col = next(name for name in batch.schema.names if name.endswith("scalars"))
            series.setdefault(chunk.entity_path, []).extend(v[0] for v in batch.column(col).to_pylist())
    measured = series["/plots/track_speed/track_2/measured"]
    implied = series["/plots/track_speed/track_2/implied"]
    assert len(measured) == len(implied) == 100
    np.testing.assert_allclose(implied, measured, atol=1e-9)


def test_vehicle_drawing_and_ellipse(vehicle: Vehicle) -> None:
    body, tracks = vehicle_boxes(vehicle)
    assert tracks.labels == vehicle.track_names
    np.testing.assert_allclose(tracks.centers[:, 1], [0.225, 0.075, -0.075, -0.225])
    assert body.half_sizes[0, 1] > 0.225
    ring = covariance_ellipse(1.0, 2.0, np.diag([4.0, 1.0]))
    np.testing.assert_allclose(np.ptp(ring[:, 0]), 8.0, atol=1e-9)  # 2 sigma each side of sigma_x = 2
    np.testing.assert_allclose(np.ptp(ring[:, 1]), 4.0, atol=1e-2)
    np.testing.assert_allclose(ring[0], ring[-1])


def test_streaming_to_the_bundled_viewer_binary(rerun_viewer, vehicle: Vehicle, drive) -> None:
    url, stop = rerun_viewer()
    n_est = _run(RerunSink(vehicle, connect_url=url, flush_interval_s=0.1), vehicle, drive(vehicle, seconds=1.0))
    time.sleep(0.5)
    rows, timelines, _ = _read(stop())
    assert rows["/world/estimate"] == n_est == 100
    assert rows["/plots/gyro/z"] == 100
    assert TIMELINE in timelines["/world/estimate"]


def test_rerun_sink_needs_a_destination(vehicle: Vehicle) -> None:
    from omnifuse.errors import OmnifuseError

    with pytest.raises(OmnifuseError, match="--rrd"):
        RerunSink(vehicle)



def test_recording_carries_the_blueprint(tmp_path: Path, vehicle: Vehicle, drive) -> None:
    out = tmp_path / "run.rrd"
    _run(RerunSink(vehicle, rrd_path=out), vehicle, drive(vehicle, seconds=0.5))
    reader = RrdReader(str(out))
    # sent when the run starts, and again at the end with a camera that frames the whole run (the reader lists the
    # two stores in no particular order)
    blueprints = reader.blueprints()
    assert len(blueprints) == 2
    with_eye = 0
    for blueprint in blueprints:
        entities = {chunk.entity_path for chunk in reader.stream(store=blueprint)}
        views = {e for e in entities if e.startswith("/view/") and e.count("/") == 2}
        assert len(views) == 10  # 3D, track speeds, yaw, twist, gyro, five diagnostics tabs (one is health)
        with_eye += any("eye" in e.lower() for e in entities)
    assert with_eye == 1


def test_long_paths_are_thinned_not_unbounded(tmp_path: Path, vehicle: Vehicle) -> None:
    from omnifuse.viz.rerun_sink import MAX_PATH_POINTS

    sink = RerunSink(vehicle, rrd_path=tmp_path / "long.rrd", covariance_rate_hz=0.0)
    n = 3 * MAX_PATH_POINTS
    for i in range(n):
        sink.on_estimate(Estimate(i * 10_000_000 + 1, 0.02 * i, 0.0, 0.0, np.zeros(3), np.eye(3) * 1e-4,
                                  np.eye(3) * 1e-4))
    path = sink._paths["estimate"]
    assert len(path) <= MAX_PATH_POINTS
    assert path[0][0] == 0.0 and path[-1][0] == pytest.approx(0.02 * (n - 1))
    sink.close()
    rows, _, static = _read(tmp_path / "long.rrd")
    assert rows["/world/estimate"] == n and "/world/paths/estimate" in static


def test_the_final_camera_looks_at_the_middle_of_the_run_from_behind_and_above() -> None:
    from omnifuse.viz.rerun_sink import eye_over

    assert eye_over([]) is None
    small = eye_over([(0.0, 0.0, 0.0), (2.0, 1.0, 0.0)], margin_m=0.3)
    large = eye_over([(0.0, 0.0, 0.0), (20.0, 10.0, 0.0)], margin_m=0.3)
    assert small.look_target.as_arrow_array().to_pylist() == [[1.0, 0.5, 0.0]]
    eye = np.array(small.position.as_arrow_array().to_pylist()[0]) - [1.0, 0.5, 0.0]
    assert eye[0] < 0 and eye[1] < 0 and eye[2] > 0  # behind (-x), to the right (-y), above
    far = np.array(large.position.as_arrow_array().to_pylist()[0]) - [10.0, 5.0, 0.0]
    assert np.linalg.norm(far) > 5 * np.linalg.norm(eye)  # it backs off with the run's size (2.6 m -> 20.6 m)
