"""Estimates out: the :class:`Estimate` record, and the :class:`Emitter` that builds one from the filter core.

Every estimate emitted has finite values and positive definite pose and twist covariances; one that has not
(a filter driven into NaN by hostile input, a covariance that lost definiteness) is withheld and counted by
reason in ``summary()["estimates_withheld"]`` (:mod:`omnifuse.estimator.validity`: a finite test and
Sylvester's criterion on each 3x3 block, cheap enough to run on every estimate).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import Any

import numpy as np

from omnifuse.estimator.counters import NS_DIAGNOSTICS, SLOT_DIAGNOSTICS, TrackedDict, slot_values
from omnifuse.estimator.sensors.base import Shared
from omnifuse.estimator.smoother import Recording
from omnifuse.estimator.state import GYRO_BIAS, IMU_YAW_DRIFT, IMU_YAW_OFFSET, SLIP, YAW
from omnifuse.estimator.validity import (
    ESTIMATE_VALUES,
    OK,
    REASONS,
    STATE_DIAGNOSTICS,
    estimate_problem_of_lists,
    estimate_values,
)
from omnifuse.geometry import quat_from_rpy
from omnifuse.messages import Odometry


class Estimate:
    """The estimated state at ``stamp_ns``: pose of base_link in odom, body twist, both covariances.

    ``pose_covariance`` is 3x3 over (x, y, yaw); ``twist_covariance`` 3x3 over (v_x, v_y, omega).
    ``diagnostics`` holds named scalars (innovations, slip indicators, gating events) for plots.

    The pipeline's estimates hold their values in one array (:func:`~omnifuse.estimator.validity.estimate_values`'
    layout) and build ``twist`` and the covariances from it when first read (views of it): a consumer that
    reads only the pose (a trajectory) pays for no arrays. Their ``diagnostics`` too: a copy of the state's
    dict into which the diagnostics held in the array (the state's, ``validity.STATE_DIAGNOSTICS``, and the
    slotted ones, ``counters.SLOT_DIAGNOSTICS``) are put when first read.
    """

    __slots__ = ("_diagnostics", "_names", "_pending", "_pose_covariance", "_twist", "_twist_covariance", "_values",
                 "stamp_ns", "x", "y", "yaw")

    def __init__(self, stamp_ns: int, x: float, y: float, yaw: float, twist: np.ndarray,
                 pose_covariance: np.ndarray, twist_covariance: np.ndarray,
                 diagnostics: dict[str, float] | None = None) -> None:
        self.stamp_ns = stamp_ns
        self.x = x
        self.y = y
        self.yaw = yaw
        self._twist: np.ndarray | None = twist
        self._pose_covariance: np.ndarray | None = pose_covariance
        self._twist_covariance: np.ndarray | None = twist_covariance
        self._values: np.ndarray | None = None
        self._pending = _DONE
        self._names = SLOT_DIAGNOSTICS
        self._diagnostics = {} if diagnostics is None else diagnostics

    @classmethod
    def of_values(cls, stamp_ns: int, x: float, y: float, yaw: float, values: np.ndarray,
                  diagnostics: dict[str, float], names: tuple[str | None, ...] = SLOT_DIAGNOSTICS,
                  shared: bool = False) -> Estimate:
        """An estimate whose twist and covariances are read from ``values`` (``estimate_values``' layout: x[0:6],
        the pose block, the twist block, row-major) when first asked for, and whose ``diagnostics`` are
        ``diagnostics`` with the slotted diagnostics of ``values`` (named by slot: ``names``,
        ``Counters.slot_names``) put in; ``shared``: ``diagnostics`` is shared with other estimates (a snapshot
        never written again), copied when first read."""
        est = cls.__new__(cls)
        est.stamp_ns = stamp_ns
        est.x = x
        est.y = y
        est.yaw = yaw
        est._twist = est._pose_covariance = est._twist_covariance = None
        est._values = values
        est._diagnostics = diagnostics
        est._names = names
        est._pending = _SHARED if shared else _OWN
        return est

    @property
    def diagnostics(self) -> dict[str, float]:
        """Named scalars at ``stamp_ns`` (innovations, slip indicators, gating events, health)."""
        d = self._diagnostics
        pending = self._pending
        if pending:
            if pending == _SHARED:
                d = self._diagnostics = dict(d)
            self._pending = _DONE
            values = self._values[_STATE_AND_SLOTTED].tolist()  # type: ignore[index]
            d.update(zip(STATE_DIAGNOSTICS, values[:_NSTATE], strict=True))
            slot_values(d, values[_NSTATE:], self._names)
        return d

    @diagnostics.setter
    def diagnostics(self, value: dict[str, float]) -> None:
        self._diagnostics = value
        self._pending = _DONE

    @property
    def twist(self) -> np.ndarray:
        """(v_x, v_y, omega) [m/s, m/s, rad/s]."""
        t = self._twist
        if t is None:
            t = self._twist = self._values[3:6]  # type: ignore[index]
        return t

    @twist.setter
    def twist(self, value: np.ndarray) -> None:
        self._detach()
        self._twist = value

    @property
    def pose_covariance(self) -> np.ndarray:
        """3x3 over (x, y, yaw)."""
        c = self._pose_covariance
        if c is None:
            c = self._pose_covariance = self._values[6:15].reshape(3, 3)  # type: ignore[index]
        return c

    @pose_covariance.setter
    def pose_covariance(self, value: np.ndarray) -> None:
        self._detach()
        self._pose_covariance = value

    @property
    def twist_covariance(self) -> np.ndarray:
        """3x3 over (v_x, v_y, omega)."""
        c = self._twist_covariance
        if c is None:
            c = self._twist_covariance = self._values[15:24].reshape(3, 3)  # type: ignore[index]
        return c

    @twist_covariance.setter
    def twist_covariance(self, value: np.ndarray) -> None:
        self._detach()
        self._twist_covariance = value

    def _detach(self) -> None:
        """Before a setter replaces one of the three: the others read from ``_values`` (views of it), and
        ``_values`` dropped, so that while it is set it always holds the current twist and covariances (the
        diagnostics it holds are put into the dict first)."""
        if self._values is not None:
            _ = self.twist, self.pose_covariance, self.twist_covariance, self.diagnostics
            self._values = None

    def lists(self) -> tuple[list[float], list[float], list[float]]:
        """(twist, pose covariance, twist covariance) as Python floats, the covariances row-major (9 each): what
        a writer encodes, in one conversion for an estimate of the pipeline's."""
        v = self._values
        if v is not None:  # holds the current values (the setters drop it; the properties are views of it)
            vs = v.tolist()
            return vs[3:6], vs[6:15], vs[15:24]
        return self.twist.tolist(), self.pose_covariance.ravel().tolist(), self.twist_covariance.ravel().tolist()

    @staticmethod
    def rows(estimates: Sequence[Estimate]) -> tuple[tuple[int, ...], np.ndarray]:
        """The stamps of ``estimates``, and what a writer encodes of each in one ``(len(estimates),
        ESTIMATE_VALUES)`` float64 array (a new one, the caller's): in its first 24 columns x, y, yaw, the twist,
        the pose covariance and the twist covariance (both row-major), the values :meth:`lists` gives; the other
        columns are scratch for the caller.

        The pipeline's estimates give theirs in one copy of their value arrays (their first 24 values are these);
        x, y and yaw are still taken from the attributes, which are what :meth:`to_odometry` encodes."""
        stamps, xs, ys, yaws, arrays = zip(*map(_ROW_FIELDS, estimates), strict=True)
        n = len(arrays)
        try:
            values = np.concatenate(arrays)
        except ValueError:  # an estimate built from arrays (no _values)
            values = np.concatenate([a if a is not None else e._row_of_arrays() for a, e in zip(arrays, estimates,
                                                                                        strict=True)])
        rows = values.reshape(n, ESTIMATE_VALUES)
        rows[:, 0] = np.fromiter(xs, float, n)  # (np.fromiter: the float conversions without np.array's discovery)
        rows[:, 1] = np.fromiter(ys, float, n)
        rows[:, 2] = np.fromiter(yaws, float, n)
        return stamps, rows

    def _row_of_arrays(self) -> np.ndarray:
        """:meth:`rows`' row of an estimate built from arrays, in ``estimate_values``' length (the rest zero)."""
        row = np.zeros(ESTIMATE_VALUES)
        row[3:6] = self.twist
        row[6:15] = np.ravel(self.pose_covariance)
        row[15:24] = np.ravel(self.twist_covariance)
        return row

    def to_odometry(self, frame_id: str = "odom", child_frame_id: str = "base_link") -> Odometry:
        """The estimate as nav_msgs/Odometry (/omnifuse/odom), 6x6 covariances over (x, y, z, roll, pitch, yaw)."""
        (vx, vy, omega), pose_covariance, twist_covariance = self.lists()
        return Odometry(
            stamp_ns=self.stamp_ns, frame_id=frame_id, child_frame_id=child_frame_id,
            position=(self.x, self.y, 0.0), orientation=quat_from_rpy(0.0, 0.0, self.yaw),
            pose_covariance=_planar_to_6x6(pose_covariance),
            linear=(vx, vy, 0.0), angular=(0.0, 0.0, omega),
            twist_covariance=_planar_to_6x6(twist_covariance),
        )

    def __repr__(self) -> str:
        return (f"Estimate(stamp_ns={self.stamp_ns!r}, x={self.x!r}, y={self.y!r}, yaw={self.yaw!r}, "
                f"twist={self.twist!r}, pose_covariance={self.pose_covariance!r}, "
                f"twist_covariance={self.twist_covariance!r}, diagnostics={self.diagnostics!r})")


class EstimateBlock:
    """Consecutive estimates of the compiled run loop (:mod:`omnifuse.estimator.runloop`) as arrays, for sinks that
    take them so (``on_estimates``, :class:`omnifuse.runner.Sink`): ``stamps`` (int64, one an estimate) and
    ``rows`` (float64, ``(len, ESTIMATE_VALUES)``: each estimate's values in
    :func:`~omnifuse.estimator.validity.estimate_values`' layout, x, y and yaw first), which sinks must not write
    to; ``diagnostics`` (the state's dict at these estimates, shared, never written again) and ``names`` (the
    slots' names) complete each one's diagnostics.

    :meth:`estimates` gives the same :class:`Estimate` objects, in the same order, as the loop builds one by one
    (``Estimate.of_values`` of each row: the same stamps, floats and views); x, y and yaw of an estimate are
    ``rows[i, 0:3]`` (what its attributes hold)."""

    __slots__ = ("diagnostics", "names", "rows", "stamps")

    def __init__(self, stamps: np.ndarray, rows: np.ndarray, diagnostics: dict[str, float],
                 names: tuple[str | None, ...] = SLOT_DIAGNOSTICS) -> None:
        self.stamps = stamps
        self.rows = rows
        self.diagnostics = diagnostics
        self.names = names

    def __len__(self) -> int:
        return len(self.stamps)

    def estimates(self) -> list[Estimate]:
        """The block's estimates as objects (their twist, covariances and diagnostics views of ``rows``)."""
        rows = self.rows
        of_values = Estimate.of_values
        snapshot, names = self.diagnostics, self.names
        return [of_values(stamp, x, y, yaw, row, snapshot, names, True)
                for (x, y, yaw), stamp, row in zip(rows[:, :3].tolist(), self.stamps.tolist(), rows, strict=True)]

    def after(self, n: int) -> EstimateBlock:
        """The estimates after the first ``n``."""
        return EstimateBlock(self.stamps[n:], self.rows[n:], self.diagnostics, self.names)

    def last_pose(self) -> dict[str, float]:
        """x, y, yaw of the last estimate (Python floats, as its attributes)."""
        x, y, yaw = self.rows[-1, :3].tolist()
        return {"x": x, "y": y, "yaw": yaw}


_DONE, _OWN, _SHARED = 0, 1, 2  # Estimate._pending: diagnostics complete; to complete in the own dict; in a copy
_ROW_FIELDS = operator.attrgetter("stamp_ns", "x", "y", "yaw", "_values")  # Estimate.rows' one pass (C)


def _planar_to_6x6(cov3: list[float]) -> tuple[float, ...]:
    """A 3x3 covariance over (x, y, yaw), row-major, as the row-major 6x6 over (x, y, z, roll, pitch, yaw) of a
    ROS message, zeros elsewhere."""
    a, b, c, d, e, f, g, h, i = cov3
    z = 0.0
    return (a, b, z, z, z, c,
            d, e, z, z, z, f,
            z, z, z, z, z, z,
            z, z, z, z, z, z,
            z, z, z, z, z, z,
            g, h, z, z, z, i)


class Emitter:
    """Builds estimates from the core with the state's diagnostics; withholds and counts unusable ones; keeps
    the recorded step index of each estimate when the run is recorded (for smoothing).

    Compiled (the numba kernels), one call (:func:`~omnifuse.estimator.validity.estimate_values`) checks the
    estimate and copies into one new array its values, the diagnostics read off the state
    (:data:`~omnifuse.estimator.validity.STATE_DIAGNOSTICS`) and the slotted ones (``counters.slots``), or the
    tracks' compiled step did it in its own call (:meth:`prepared`); the estimate's ``diagnostics`` are a copy
    of the state's dict (the diagnostics written as Python values) with those put in when first read
    (:meth:`Estimate.diagnostics`). So the state's dict holds the state diagnostics' keys, in their place from
    the first estimate, not their values. Where the units keep their per-message diagnostics in the slots (the
    compiled core: the dict is a ``counters.TrackedDict``), the estimates share one copy of the dict, made again
    only when it was written since (a gate's count, a health state, a unit that writes the dict: the twist
    source), and each estimate copies it when its diagnostics are first read. Uncompiled, the same values come
    from Python floats (cheaper there than a loop over the elements) and are written into the dict."""

    def __init__(self, shared: Shared, recording: Recording | None) -> None:
        self.core = shared.core
        self.diagnostics = shared.diagnostics
        self._counters = shared.counters
        self._slots = shared.slots
        self._compiled_check = shared.core.kernels.estimate_problem
        self._values = _values_kernel() if self._compiled_check is not None else None
        n = shared.core.P.shape[1]  # flat indices of P's pose block (rows, columns 0-2) and twist block (3-5)
        self._blocks = np.array([[[r * n + c for c in range(o, o + 3)] for r in range(o, o + 3)] for o in (0, 3)])
        self.recording = recording
        self.count = 0
        self.withheld: dict[str, int] = {}
        self.emitted: list[tuple[int, Estimate]] = []
        self._placed = False  # the state diagnostics' keys are in the dict (from the first compiled estimate on)
        self._ready: np.ndarray | None = None  # values a unit's compiled step computed for the next emit
        self._ready_problem = OK
        self._ready_stamp = 0
        # with the units' per-message diagnostics in the slots (a TrackedDict), the estimates share one copy of the
        # dict until it changes (its version): no copy per estimate
        self._tracked = isinstance(self.diagnostics, TrackedDict)
        self._snapshot: dict[str, float] = {}
        self._snapshot_version = -1

    def prepared(self, values: np.ndarray, problem: int, stamp: int) -> None:
        """The next :meth:`emit`, if at ``stamp``, takes ``values`` and ``problem`` as :func:`estimate_values` of
        the current x, P and slots instead of computing them (the tracks' compiled step computed them in its own
        call). It must come before any further change of x, P or the slots: the unit calls this last, and the
        pipeline emits right after it (an emit at another stamp computes its own)."""
        self._ready = values
        self._ready_problem = problem
        self._ready_stamp = stamp

    def emit(self, stamp: int) -> Estimate | None:
        """The estimate at ``stamp`` (the core already predicted to it), or None when withheld."""
        values = self._ready
        if values is not None and self._ready_stamp == stamp:
            self._ready = None
            problem = self._ready_problem
        else:
            self._ready = None
            kernel = self._values
            if kernel is None:
                return self._emit_uncompiled(stamp)
            core = self.core
            values = np.empty(ESTIMATE_VALUES)
            problem = kernel(core.x, core.P, values, self._slots)
        diag = self.diagnostics
        if not self._placed:  # the first estimate: validity.STATE_DIAGNOSTICS take their place in the dict
            self._placed = True
            diag.update(zip(STATE_DIAGNOSTICS, values[_STATE].tolist(), strict=True))
        if problem != OK:
            reason = REASONS[problem]
            self.withheld[reason] = self.withheld.get(reason, 0) + 1
            return None
        if self._tracked:
            if diag.version != self._snapshot_version:  # type: ignore[attr-defined]
                self._snapshot = dict(diag)
                self._snapshot_version = diag.version  # type: ignore[attr-defined]
            est = Estimate.of_values(stamp, values.item(0), values.item(1), values.item(2), values, self._snapshot,
                                     self._counters.slot_names, True)
        else:
            est = Estimate.of_values(stamp, values.item(0), values.item(1), values.item(2), values, dict(diag),
                                     self._counters.slot_names)
        self.count += 1
        if self.recording is not None:
            self.emitted.append((len(self.recording), est))
        return est

    def _emit_uncompiled(self, stamp: int) -> Estimate | None:
        """:meth:`emit` on Python floats (the numpy and filterpy cores)."""
        core = self.core
        x = core.x
        P = core.P
        xs = x.tolist()  # Python floats: one conversion instead of one per element
        var = P.diagonal().tolist()
        diag = self.diagnostics
        diag["slip/rotation_factor"] = xs[SLIP]
        diag["slip/rotation_factor_sigma"] = math.sqrt(max(var[SLIP], 0.0))
        diag["gyro_bias"] = xs[GYRO_BIAS]
        diag["gyro_bias_sigma"] = math.sqrt(max(var[GYRO_BIAS], 0.0))
        diag["sigma/yaw_deg"] = math.degrees(math.sqrt(max(var[YAW], 0.0)))
        diag["imu_yaw_offset_deg"] = math.degrees(xs[IMU_YAW_OFFSET])
        diag["imu_yaw_drift_deg_per_min"] = math.degrees(xs[IMU_YAW_DRIFT]) * 60.0
        blocks = P.take(self._blocks)  # both 3x3 blocks in one copy (C-contiguous)
        pose_covariance = blocks[0]  # indexing, not unpacking: iterating an array costs more
        twist_covariance = blocks[1]
        problem = estimate_problem_of_lists(xs, pose_covariance.ravel().tolist(), twist_covariance.ravel().tolist())
        if problem != OK:
            reason = REASONS[problem]
            self.withheld[reason] = self.withheld.get(reason, 0) + 1
            return None
        est = Estimate(stamp, xs[0], xs[1], xs[2], x[3:6].copy(), pose_covariance, twist_covariance,
                       self._counters.diagnostics_now())
        self.count += 1
        if self.recording is not None:
            self.emitted.append((len(self.recording), est))
        return est


_STATE = slice(24, 31)  # the state diagnostics in estimate_values' out
_STATE_AND_SLOTTED = slice(24, 31 + NS_DIAGNOSTICS)  # the state's and the slotted diagnostics in its out
_NSTATE = len(STATE_DIAGNOSTICS)
_VALUES_KERNEL: list[Any] = []  # the compiled estimate_values, once built


def _values_kernel() -> Any:
    """:func:`estimate_values`, compiled on first use (cached on disk; stale when validity or state changed)."""
    if not _VALUES_KERNEL:
        from omnifuse.estimator import counters, state, validity
        from omnifuse.estimator.jit import invalidate_stale_cache, njit

        invalidate_stale_cache(validity.__file__, [validity.__file__, state.__file__, counters.__file__])
        _VALUES_KERNEL.append(njit(estimate_values))
    return _VALUES_KERNEL[0]
