"""References an estimate is evaluated against: an Odometry ground truth, or a GPS track (NavSatFix).

::

    recorder = TruthRecorder()
    for msg in truth_messages:                 # Odometry or NavSatFix, in any order
        recorder.add(msg)
    reference = recorder.reference()           # planar Trajectory + what it is and how noisy
    metrics = evaluate_against(estimate, reference, align=None)    # None: the reference's default alignment

- ``nav_msgs/Odometry``: its planar pose. Without orientation (``pose_covariance[21]`` or ``[35]`` = -1, the ROS
  "not given" marker, or an all-zero quaternion) it is position-only: yaw unknown (NaN), no yaw metrics.
- ``sensor_msgs/NavSatFix``: east and north in the WGS-84 tangent plane at the first valid fix
  (:mod:`omnifuse.geodesy`); position-only. Fixes with status -1 (no fix), non-finite or out-of-range
  coordinates, or exactly 0/0 (a driver's placeholder before its first fix) are skipped and counted by
  reason. The reference's own noise is the median over fixes of the horizontal RMS error their covariance
  claims, ``sqrt(var_east + var_north)`` (fixes with covariance type UNKNOWN do not count there). An ENU frame's
  x is east, not the robot's start heading, so a GPS reference is
  compared after rotating the estimate about its start (alignment ``start``) unless asked otherwise.
- The path length (for ``final_error_percent``) of a GPS reference with a known sigma is summed over points at
  least :data:`PATH_STEP_SIGMAS` sigmas apart: summed over every fix, its noise would lengthen it (x1.6 for
  fixes 3 cm apart with 2 cm noise).
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.geodesy import geodetic_to_enu
from omnifuse.geometry import yaw_from_quat
from omnifuse.messages import COVARIANCE_TYPE_UNKNOWN, STATUS_NO_FIX, NavSatFix, Odometry
from omnifuse.metrics import ALIGNMENTS, Trajectory, trajectory_metrics

PATH_STEP_SIGMAS = 10.0
"""A noisy reference's path length counts steps of at least this many of its sigmas."""

KIND_ODOMETRY = "odometry"
KIND_NAV_SAT_FIX = "navsatfix"


def odometry_has_orientation(msg: Odometry) -> bool:
    """False where the pose's orientation is marked as not given (covariance -1) or is no rotation at all."""
    cov = msg.pose_covariance
    if len(cov) == 36 and (cov[21] == -1.0 or cov[35] == -1.0):
        return False
    return any(q != 0.0 for q in msg.orientation)


def fix_problem(msg: NavSatFix) -> str | None:
    """Why a fix cannot be used as a position (a counter key), or None for a valid one."""
    if msg.status.status <= STATUS_NO_FIX:
        return "no_fix"
    if not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
        return "not_finite"
    if not (-90.0 <= msg.latitude <= 90.0 and -180.0 <= msg.longitude <= 180.0):
        return "out_of_range"
    if msg.latitude == 0.0 and msg.longitude == 0.0:  # what some drivers publish before their first fix
        return "zero"
    return None


def fix_horizontal_sigma(msg: NavSatFix) -> float | None:
    """``sqrt(var_east + var_north)`` [m] from the fix's covariance, None when it is unknown or unusable."""
    if msg.position_covariance_type == COVARIANCE_TYPE_UNKNOWN or len(msg.position_covariance) != 9:
        return None
    var = msg.position_covariance[0] + msg.position_covariance[4]
    return math.sqrt(var) if math.isfinite(var) and var > 0.0 else None


@dataclass(frozen=True)
class Reference:
    """A planar reference: its trajectory (yaw NaN where unknown) and what it is."""

    trajectory: Trajectory
    kind: str                                   # KIND_ODOMETRY or KIND_NAV_SAT_FIX
    position_only: bool
    sigma_m: float | None = None                # median horizontal sigma the reference claims
    skipped: dict[str, int] = field(default_factory=dict)
    origin: dict[str, float] | None = None      # the ENU origin fix (latitude, longitude, altitude)

    @property
    def default_alignment(self) -> str:
        """``start`` for a GPS track (its axes are east/north), ``none`` for an Odometry truth in odom."""
        return "start" if self.kind == KIND_NAV_SAT_FIX else "none"

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.kind, "position_only": self.position_only, "poses": len(self.trajectory),
                "sigma_m": self.sigma_m, "skipped": dict(self.skipped), "origin": self.origin}


class TruthRecorder:
    """Collects a reference from Odometry and NavSatFix messages (one kind per reference, as one topic has)."""

    def __init__(self) -> None:
        self.stamps = array("q")
        self.x = array("d")
        self.y = array("d")
        self.yaw = array("d")
        self.kind: str | None = None
        self.sigmas: list[float] = []
        self.skipped: dict[str, int] = {}
        self._fixes: list[tuple[int, float, float, float]] = []

    def __len__(self) -> int:
        return len(self.stamps) + len(self._fixes)

    def _kind(self, kind: str) -> None:
        if self.kind is None:
            self.kind = kind
        elif self.kind != kind:
            raise OmnifuseError("the reference mixes nav_msgs/Odometry and sensor_msgs/NavSatFix messages")

    def add(self, msg: Odometry | NavSatFix) -> None:
        if isinstance(msg, NavSatFix):
            self.add_fix(msg)
        elif isinstance(msg, Odometry):
            self.add_odometry(msg)

    def add_odometry(self, msg: Odometry) -> None:
        self._kind(KIND_ODOMETRY)
        self.stamps.append(msg.stamp_ns)
        self.x.append(msg.position[0])
        self.y.append(msg.position[1])
        self.yaw.append(yaw_from_quat(msg.orientation) if odometry_has_orientation(msg) else math.nan)
        cov = msg.pose_covariance
        if len(cov) == 36 and cov[0] > 0.0 and cov[7] > 0.0:
            self.sigmas.append(math.sqrt(cov[0] + cov[7]))

    def add_fix(self, msg: NavSatFix) -> None:
        self._kind(KIND_NAV_SAT_FIX)
        problem = fix_problem(msg)
        if problem is not None:
            self.skipped[problem] = self.skipped.get(problem, 0) + 1
            return
        self._fixes.append((msg.stamp_ns, msg.latitude, msg.longitude,
                            msg.altitude if math.isfinite(msg.altitude) else 0.0))
        sigma = fix_horizontal_sigma(msg)
        if sigma is None:
            self.skipped["covariance_unknown"] = self.skipped.get("covariance_unknown", 0) + 1
        else:
            self.sigmas.append(sigma)

    def reference(self) -> Reference:
        """The reference collected so far (an error when nothing usable arrived)."""
        sigma = float(np.median(self.sigmas)) if self.sigmas else None
        if self.kind == KIND_NAV_SAT_FIX:
            if not self._fixes:
                raise OmnifuseError(f"the GPS reference has no valid fix (skipped: {self.skipped})")
            fixes = np.array(sorted(self._fixes, key=lambda f: f[0]), dtype=float)
            stamps = np.array([f[0] for f in sorted(self._fixes, key=lambda f: f[0])], dtype=np.int64)
            lat0, lon0, alt0 = fixes[0, 1:4]
            enu = geodetic_to_enu(fixes[:, 1], fixes[:, 2], fixes[:, 3], lat0, lon0, alt0)
            traj = Trajectory(stamps, enu[:, 0], enu[:, 1], np.full(len(stamps), math.nan))
            return Reference(traj, KIND_NAV_SAT_FIX, True, sigma, dict(self.skipped),
                             {"latitude": float(lat0), "longitude": float(lon0), "altitude": float(alt0)})
        traj = Trajectory.from_lists(list(self.stamps), list(self.x), list(self.y), list(self.yaw))
        position_only = len(traj) > 0 and not bool(np.any(np.isfinite(traj.yaw)))
        return Reference(traj, KIND_ODOMETRY, position_only, sigma, dict(self.skipped))


def evaluate_against(estimate: Trajectory, reference: Reference, align: str | None = None) -> dict[str, Any]:
    """:func:`omnifuse.metrics.trajectory_metrics` against ``reference`` with its alignment (``None``: the
    reference's default), plus ``reference_sigma_m`` and ``reference_type``."""
    alignment = reference.default_alignment if align is None else align
    if alignment not in ALIGNMENTS:
        raise OmnifuseError(f"alignment {alignment!r}: expected one of {', '.join(ALIGNMENTS)}")
    # The path length of a noisy reference is summed over points PATH_STEP_SIGMAS sigma apart, not over its jitter.
    noisy = reference.kind == KIND_NAV_SAT_FIX and reference.sigma_m is not None
    step = PATH_STEP_SIGMAS * reference.sigma_m if noisy else 0.0  # type: ignore[operator]
    metrics: dict[str, Any] = trajectory_metrics(estimate, reference.trajectory, align=alignment,
                                                 path_min_step_m=step)
    metrics["reference_type"] = reference.kind
    metrics["reference_sigma_m"] = reference.sigma_m
    return metrics
