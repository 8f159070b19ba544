"""A runner sink that draws a run in Rerun: trajectories, the posed vehicle, its covariance, and time series.

Used by ``omnifuse replay --rrd/--connect``, ``omnifuse view`` and ``omnifuse live --connect``. Everything sits
on one timeline, ``stamp``, the sensors' measurement time. Data is buffered and sent in columns
(``send_columns``: about 0.5 us per row against about 78 us per ``log`` call, FACTS.md), in batches of
``batch_rows`` rows, and at least every ``flush_interval_s`` of wall time when one is set (live).

Entities (all SI; the 3D view in ``odom``)::

    /world/estimate                 Transform3D per estimate (base_link in odom)
    /world/estimate/body, /tracks   the drawn vehicle (static boxes, omnifuse.viz.shapes), each track in the colour
                                    of its series in the track-speed plot
    /world/estimate/heading         an arrow along base_link's x (the body is drawn square: it shows which way is ahead)
    /world/truth                    Transform3D per ground-truth message, with /world/truth/body
    /world/covariance               2-sigma ellipse of the position covariance (at most covariance_rate_hz)
    /world/paths/estimate, /truth   the trajectories so far (static line strips, thinned to path_step_m)
    /plots/track_speed/<track>/measured, /implied   s_n from the encoders vs A @ (v_x, v_y, omega)
    /plots/gyro/x|y|z               IMU angular velocity [rad/s]
    /plots/yaw/estimate, /imu       yaw [rad]; the IMU's yaw aligned to the estimate at its first reading
    /plots/twist/v_x|v_y|omega      the estimated body twist
    /plots/diagnostics/<name>       every scalar in Estimate.diagnostics (innovations, gating, slip; health/<sensor>
                                    0 healthy, 1 disturbed, 2 faulted, in its own tab)
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from omnifuse.errors import OmnifuseError
from omnifuse.estimator import Estimate
from omnifuse.geometry import quat_conjugate, quat_from_rpy, quat_multiply, wrap_angle, yaw_from_quat, yaw_quat
from omnifuse.kinematics import constraint_matrix, motor_rates_to_track_speeds
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, Imu, JointState, Message, Odometry
from omnifuse.vehicle import Vehicle
from omnifuse.viz.shapes import covariance_ellipse, vehicle_boxes
from omnifuse.viz.urls import check_connect_url, require_viewer

TIMELINE = "stamp"
MAX_PATH_POINTS = 20000  # a longer path keeps every other point: bounded memory and re-send cost in live runs
CLOSE_TIMEOUT_S = 30.0  # longest wait for buffered Rerun data to leave at the end
PATH_RESEND_S = 1.0  # the (static) paths are re-sent at most this often while running, and at the end
ESTIMATE_COLOR = (40, 140, 255)
TRUTH_COLOR = (60, 200, 90)
# one colour per track, used for its box in the 3D view and its series in the track-speed plot
TRACK_COLORS = ((214, 39, 40), (148, 103, 189), (255, 127, 14), (23, 190, 207), (140, 86, 75), (227, 119, 194),
                (188, 189, 34), (127, 127, 127))
ESTIMATE_PATH_LIFT_M = 0.002  # the estimate's path is drawn just above the truth's, thinner, so both stay visible


def track_color(index: int) -> tuple[int, int, int]:
    return TRACK_COLORS[index % len(TRACK_COLORS)]


def _lighter(color: tuple[int, int, int]) -> tuple[int, int, int]:
    r, g, b = color
    return ((r + 255) // 2, (g + 255) // 2, (b + 255) // 2)


def eye_over(points: list[tuple[float, float, float]], margin_m: float = 0.0) -> rrb.EyeControls3D | None:
    """A camera that frames every point, ``margin_m`` around them, from behind, to the right and above (None without
    points): the whole trajectory is in view when a recording opens, not wherever the viewer's heuristic puts it."""
    if not points:
        return None
    xyz = np.asarray(points, float)
    low, high = xyz.min(axis=0), xyz.max(axis=0)
    centre = (low + high) / 2
    size = max(float(np.max(high[:2] - low[:2])) + 2 * margin_m, 1.0)
    position = centre + np.array([-0.4, -0.9, 1.0]) * size
    return rrb.EyeControls3D(position=position.tolist(), look_target=[float(centre[0]), float(centre[1]), 0.0],
                             eye_up=[0.0, 0.0, 1.0])


def blueprint(vehicle: Vehicle, eye: rrb.EyeControls3D | None = None) -> rrb.Blueprint:
    """3D view on the left (camera ``eye`` if given); on the right track speeds, yaw, twist/gyro and the estimator's
    diagnostics in tabs (innovations, NIS against the gates, slip indicators, sensor health, everything)."""
    diagnostics = rrb.Tabs(
        rrb.TimeSeriesView(origin="/plots/diagnostics/innovation", name="innovations"),
        rrb.TimeSeriesView(origin="/plots/diagnostics/nis", name="NIS (gating)"),
        rrb.TimeSeriesView(origin="/plots/diagnostics/slip", name="slip"),
        rrb.TimeSeriesView(origin="/plots/diagnostics/health", name="health (0 ok, 1 disturbed, 2 faulted)"),
        rrb.TimeSeriesView(origin="/plots/diagnostics", name="all diagnostics"),
    )
    plots: list[Any] = [rrb.TimeSeriesView(origin="/plots/yaw", name="yaw: estimate vs IMU"),
                        rrb.Tabs(rrb.TimeSeriesView(origin="/plots/twist", name="body twist"),
                                 rrb.TimeSeriesView(origin="/plots/gyro", name="gyro")),
                        diagnostics]
    shares = [1.0, 1.0, 1.0]
    if vehicle.tracks:
        plots.insert(0, rrb.TimeSeriesView(origin="/plots/track_speed", name="track speeds: measured vs implied"))
        shares.insert(0, 1.0 + 0.1 * len(vehicle.tracks))  # room for its legend: two entries per track
    view = rrb.Spatial3DView(origin="/world", name=f"odom: {vehicle.name}", eye_controls=eye)
    return rrb.Blueprint(rrb.Horizontal(view, rrb.Vertical(*plots, row_shares=shares), column_shares=[3, 2]),
                         collapse_panels=True)


class RerunSink:
    """Sink for :func:`omnifuse.runner.run`: ``on_input``, ``on_estimate``, ``flush``, ``close``.

    ``rrd_path`` writes a recording file, ``connect_url`` streams to a viewer (``rerun+http://HOST:PORT/proxy``);
    either or both. With ``check_viewer`` a viewer must already listen at ``connect_url`` (else a one-line error);
    live runs pass False, since the SDK connects once the viewer comes up.
    """

    def __init__(self, vehicle: Vehicle, *, rrd_path: str | Path | None = None, connect_url: str | None = None,
                 recording_name: str = "omnifuse", batch_rows: int = 20000, flush_interval_s: float | None = None,
                 covariance_rate_hz: float = 10.0, path_step_m: float = 0.01, check_viewer: bool = True) -> None:
        if rrd_path is None and connect_url is None:
            raise OmnifuseError("Rerun output needs --rrd PATH or --connect URL")
        # a recording file gets the blueprint again at the end, with a camera framing the whole run; a viewer the
        # run streams to keeps the layout its user may have changed meanwhile
        self._frame_at_close = connect_url is None
        os.environ.setdefault("RERUN_ANALYTICS", "0")
        self.vehicle = vehicle
        self.batch_rows = batch_rows
        self.flush_interval_s = flush_interval_s
        # ellipses at most covariance_rate_hz per second of log; 0 draws none
        self.covariance_period_ns = int(1e9 / covariance_rate_hz) if covariance_rate_hz > 0 else None
        self.path_step_m = path_step_m
        self.rec = rr.RecordingStream("omnifuse", recording_id=f"{recording_name}-{time.time_ns()}")
        self.has_file = rrd_path is not None
        self.has_viewer = connect_url is not None
        self.file_error: str | None = None   # set by close() when the .rrd file could not be written
        sinks: list[Any] = []
        if rrd_path is not None:
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(rrd_path)))
        if connect_url is not None:
            sinks.append(rr.GrpcSink(require_viewer(connect_url) if check_viewer else check_connect_url(connect_url)))
        rr.set_sinks(*sinks, recording=self.rec)
        self.rec.send_blueprint(blueprint(vehicle))
        self._log_static()
        self._track_index = {name: i for i, name in enumerate(vehicle.track_names)}
        self._a = constraint_matrix(vehicle) if vehicle.tracks else None
        mount = vehicle.imu.rotation_rpy_deg if vehicle.imu else (0.0, 0.0, 0.0)
        self._mount_conj = quat_conjugate(quat_from_rpy(*(math.radians(a) for a in mount)))
        self._imu_yaw_offset: float | None = None
        self._last_yaw = 0.0
        self._scalars: dict[str, tuple[list[int], list[float]]] = defaultdict(lambda: ([], []))
        self._poses: dict[str, tuple[list[int], list[tuple[float, float, float]], list[tuple[float, ...]]]] = \
            defaultdict(lambda: ([], [], []))
        self._ellipses: tuple[list[int], list[np.ndarray]] = ([], [])
        self._last_ellipse_ns: int | None = None
        self._paths: dict[str, list[tuple[float, float, float]]] = {"estimate": [], "truth": []}
        self._paths_dirty = False
        self._last_path_send = 0.0
        self._rows = 0
        self._last_flush = time.monotonic()
        self.rows_sent = 0
        self.estimates = 0

    # ----------------------------------------------------------------------------------------------------------
    def _log_static(self) -> None:
        body, tracks = vehicle_boxes(self.vehicle)
        self._vehicle_size_m = float(2 * body.half_sizes[0, :2].max())
        log = self.rec.log
        # no labels drawn: at any zoom that shows a trajectory, the tracks' names pile up on each other; the colours
        # tie each track to its series in the track-speed plot, and the names show on hover and in the selection
        log("/world/estimate/body", rr.Boxes3D(centers=body.centers, half_sizes=body.half_sizes,
                                               labels=list(body.labels), show_labels=False,
                                               colors=[ESTIMATE_COLOR]), static=True)
        length = float(body.half_sizes[0, 0])
        log("/world/estimate/heading", rr.Arrows3D(origins=[[0.0, 0.0, float(body.centers[0, 2])]],
                                                   vectors=[[1.6 * length, 0.0, 0.0]], colors=[ESTIMATE_COLOR],
                                                   radii=[0.012]), static=True)
        if len(tracks.labels):
            log("/world/estimate/tracks", rr.Boxes3D(centers=tracks.centers, half_sizes=tracks.half_sizes,
                                                     labels=list(tracks.labels), show_labels=False,
                                                     colors=[track_color(i) for i in range(len(tracks.labels))],
                                                     fill_mode="solid"), static=True)
        log("/world/truth/body", rr.Boxes3D(centers=body.centers, half_sizes=body.half_sizes,
                                            colors=[TRUTH_COLOR]), static=True)
        for i, name in enumerate(self.vehicle.track_names):
            log(f"/plots/track_speed/{name}/measured", rr.SeriesLines(names=f"{name} measured",
                                                                      colors=[track_color(i)], widths=[2.0]),
                static=True)
            log(f"/plots/track_speed/{name}/implied", rr.SeriesLines(names=f"{name} implied",
                                                                     colors=[_lighter(track_color(i))], widths=[1.0]),
                static=True)
        log("/plots/yaw/estimate", rr.SeriesLines(names="estimate", colors=[ESTIMATE_COLOR]), static=True)
        log("/plots/yaw/imu", rr.SeriesLines(names="IMU (aligned)", colors=[(230, 120, 30)]), static=True)

    def _scalar(self, path: str, stamp_ns: int, value: float) -> None:
        stamps, values = self._scalars[path]
        stamps.append(stamp_ns)
        values.append(float(value))
        self._rows += 1

    def _pose(self, entity: str, stamp_ns: int, position: tuple[float, float, float],
              quat: tuple[float, ...]) -> None:
        stamps, positions, quats = self._poses[entity]
        stamps.append(stamp_ns)
        positions.append(position)
        quats.append(quat)
        path = self._paths[entity.rsplit("/", 1)[-1]]
        if not path or math.dist(path[-1], position) >= self.path_step_m:
            path.append(position)
            self._paths_dirty = True
            if len(path) > MAX_PATH_POINTS:
                del path[1:-1:2]
        self._rows += 1

    # ----------------------------------------------------------------------------------------------------------
    def on_input(self, role: str, msg: Message) -> None:
        if role == ROLE_JOINT_STATES and isinstance(msg, JointState) and msg.velocity:
            rates = dict(zip(msg.name, msg.velocity, strict=False))
            if all(name in rates for name in self._track_index):
                speeds = motor_rates_to_track_speeds([rates[n] for n in self._track_index], self.vehicle)
                for name, speed in zip(self._track_index, speeds, strict=True):
                    self._scalar(f"/plots/track_speed/{name}/measured", msg.stamp_ns, speed)
        elif role == ROLE_IMU and isinstance(msg, Imu):
            for axis, value in zip("xyz", msg.angular_velocity, strict=True):
                self._scalar(f"/plots/gyro/{axis}", msg.stamp_ns, value)
            if msg.has_orientation:
                yaw = yaw_from_quat(quat_multiply(msg.orientation, self._mount_conj))
                if self._imu_yaw_offset is None:
                    self._imu_yaw_offset = self._last_yaw - yaw
                self._scalar("/plots/yaw/imu", msg.stamp_ns, wrap_angle(yaw + self._imu_yaw_offset))
        elif role == ROLE_GROUND_TRUTH and isinstance(msg, Odometry):
            self._pose("/world/truth", msg.stamp_ns, msg.position, msg.orientation)
        self._maybe_flush()

    def on_estimate(self, estimate: Estimate) -> None:
        t = estimate.stamp_ns
        self.estimates += 1
        self._last_yaw = estimate.yaw
        self._pose("/world/estimate", t, (estimate.x, estimate.y, 0.0), yaw_quat(estimate.yaw))
        twist = np.asarray(estimate.twist, float)
        for name, value in zip(("v_x", "v_y", "omega"), twist, strict=True):
            self._scalar(f"/plots/twist/{name}", t, value)
        self._scalar("/plots/yaw/estimate", t, estimate.yaw)
        if self._a is not None:
            for name, speed in zip(self.vehicle.track_names, self._a @ twist, strict=True):
                self._scalar(f"/plots/track_speed/{name}/implied", t, speed)
        for name, value in estimate.diagnostics.items():
            if isinstance(value, int | float) and math.isfinite(value):
                self._scalar(f"/plots/diagnostics/{name}", t, value)
        if self.covariance_period_ns is not None and (
                self._last_ellipse_ns is None or t - self._last_ellipse_ns >= self.covariance_period_ns):
            self._last_ellipse_ns = t
            self._ellipses[0].append(t)
            self._ellipses[1].append(covariance_ellipse(estimate.x, estimate.y,
                                                        np.asarray(estimate.pose_covariance)[:2, :2]))
            self._rows += 1
        self._maybe_flush()

    # ----------------------------------------------------------------------------------------------------------
    def _maybe_flush(self) -> None:
        if self._rows >= self.batch_rows or (
                self.flush_interval_s is not None and self._rows
                and time.monotonic() - self._last_flush >= self.flush_interval_s):
            self.flush()

    @staticmethod
    def _times(stamps: list[int]) -> list[rr.TimeColumn]:
        return [rr.TimeColumn(TIMELINE, timestamp=np.asarray(stamps, dtype=np.int64).astype("datetime64[ns]"))]

    def flush(self, final: bool = False) -> None:
        """Send everything buffered, in columns (one ``send_columns`` per entity)."""
        send = self.rec.send_columns
        for path, (stamps, values) in self._scalars.items():
            if stamps:
                send(path, indexes=self._times(stamps), columns=rr.Scalars.columns(scalars=np.asarray(values)))
                self.rows_sent += len(stamps)
                stamps.clear()
                values.clear()
        for entity, (stamps, positions, quats) in self._poses.items():
            if stamps:
                send(entity, indexes=self._times(stamps),
                     columns=rr.Transform3D.columns(translation=np.asarray(positions), quaternion=np.asarray(quats)))
                self.rows_sent += len(stamps)
                for buf in (stamps, positions, quats):
                    buf.clear()
        stamps, strips = self._ellipses
        if stamps:
            send("/world/covariance", indexes=self._times(stamps),
                 columns=rr.LineStrips3D.columns(strips=strips, colors=[ESTIMATE_COLOR] * len(strips)))
            self.rows_sent += len(stamps)
            stamps.clear()
            strips.clear()
        if self._paths_dirty and (final or time.monotonic() - self._last_path_send >= PATH_RESEND_S):
            self._last_path_send = time.monotonic()
            for name, color, radius, lift in (("estimate", ESTIMATE_COLOR, 0.004, ESTIMATE_PATH_LIFT_M),
                                              ("truth", TRUTH_COLOR, 0.009, 0.0)):
                if len(self._paths[name]) > 1:
                    strip = np.asarray(self._paths[name], float) + np.array([0.0, 0.0, lift])
                    self.rec.log(f"/world/paths/{name}", rr.LineStrips3D([strip], colors=[color], radii=[radius]),
                                 static=True)
            self._paths_dirty = False
        self._rows = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Send the rest and wait (at most ``CLOSE_TIMEOUT_S``) until it left; a viewer that never answered is a
        warning, not an exception, so the sinks closed after this one (recordings) still finish."""
        self.flush(final=True)
        eye = eye_over(self._paths["truth"] + self._paths["estimate"], margin_m=self._vehicle_size_m / 2)
        if self._frame_at_close and eye is not None:
            self.rec.send_blueprint(blueprint(self.vehicle, eye))
        try:
            self.rec.flush(timeout_sec=CLOSE_TIMEOUT_S)
        except RuntimeError as exc:  # rerun-sdk 0.41 raises RuntimeError when a gRPC sink could not connect
            # ... or when its file writer failed (full disk): then the command must fail, not keep half a file
            if self.has_file and (not self.has_viewer or "file" in str(exc).lower()):
                self.file_error = str(exc)
            else:
                print(f"omnifuse: warning: Rerun: {exc}; the viewer did not get this run", file=sys.stderr)
        self.rec.disconnect()

    def counts(self) -> dict[str, Any]:
        return {"estimates": self.estimates, "rows_sent": self.rows_sent}


def estimate_from_odometry(odom: Odometry) -> Estimate:
    """An /omnifuse/odom message back as an Estimate (planar part; diagnostics are not in the message)."""
    idx = [0, 1, 5]
    pose = np.asarray(odom.pose_covariance, float).reshape(6, 6)[np.ix_(idx, idx)]
    twist = np.asarray(odom.twist_covariance, float).reshape(6, 6)[np.ix_(idx, idx)]
    return Estimate(odom.stamp_ns, odom.position[0], odom.position[1], yaw_from_quat(odom.orientation),
                    np.array([odom.linear[0], odom.linear[1], odom.angular[2]]), pose, twist)
