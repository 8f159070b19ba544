"""The one pipeline shared by replay and live: measurements in (any order), estimates out.

    pipeline = Pipeline(vehicle, config)          # config: omnifuse.config.Config (None = defaults)
    for role, msg in source:                      # role: omnifuse.messages.ROLE_*
        for estimate in pipeline.push(role, msg):
            sink(estimate)
    for estimate in pipeline.finish():            # drains the reordering window
        sink(estimate)
    pipeline.summary()                            # JSON-able counts: received, applied, rejected, gated, ...

    Pipeline(vehicle, config, record=True) ... pipeline.smoothed()   # RTS-smoothed estimates (offline replay)

    pipeline.push_many(pairs)                     # push of each (role, msg), in one call (replay's lane)

The pipeline does admission (role and type checks), time ordering (a
:class:`~omnifuse.estimator.ordering.ReorderQueue`), prediction, emission and the order of the updates; each
sensor's model, noise, gate and counts live in its unit (:mod:`omnifuse.estimator.sensors`), the predict/update
algebra in the filter core (:mod:`omnifuse.estimator.core`). Estimates come after every velocity measurement
(joint_states, or wheel_odom for a robot without tracks) and, while that source is silent, at least every
``max_estimate_gap_s`` of the other sensors' time; or, with ``estimate_rate_hz`` > 0, on a fixed grid of
measurement time. Estimates that are not finite or whose covariances are not positive definite are withheld
and counted (:mod:`omnifuse.estimator.emission`). Diagnostics names: docs/estimator.md.
"""

from __future__ import annotations

from collections.abc import Callable, Container, Iterable, Sequence, Sized
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.core import make_core
from omnifuse.estimator.counters import Counters
from omnifuse.estimator.emission import Emitter, Estimate
from omnifuse.estimator.ordering import TIME_RESET, ReorderQueue
from omnifuse.estimator.sensors.at_rest import AtRestUnit
from omnifuse.estimator.sensors.base import SensorUnit, Shared
from omnifuse.estimator.sensors.imu import ImuUnit
from omnifuse.estimator.sensors.omega_walk import W_HOLD2, hold_stale
from omnifuse.estimator.sensors.tracks import TracksUnit
from omnifuse.estimator.sensors.twist import TwistUnit
from omnifuse.estimator.smoother import Recording, smooth_recording
from omnifuse.estimator.state import STATE_NAMES
from omnifuse.messages import (
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_TF_STATIC,
    ROLE_WHEEL_ODOM,
    Imu,
    JointState,
    Message,
    Odometry,
)
from omnifuse.vehicle import Vehicle

if TYPE_CHECKING:  # omnifuse.config imports estimator.settings, so import it lazily here
    from omnifuse.config import Config

__all__ = ["MEASUREMENT_ROLES", "Estimate", "Pipeline"]

MEASUREMENT_ROLES = (ROLE_JOINT_STATES, ROLE_IMU, ROLE_WHEEL_ODOM)  # also the tie-break order of equal stamps
_EXPECTED = {ROLE_JOINT_STATES: JointState, ROLE_IMU: Imu, ROLE_WHEEL_ODOM: Odometry}
_NEVER = -(2**62)
_RUN = 128  # messages per ReorderQueue.push_run call at most


class _Admission:
    """What :meth:`Pipeline.push` keeps per role (one lookup per message)."""

    __slots__ = ("expected", "received")

    def __init__(self, expected: type | None) -> None:
        self.expected = expected
        self.received = 0


class Pipeline:
    """Orders measurements by stamp, hands each to its sensor unit and emits estimates; see the module
    docstring."""

    def __init__(self, vehicle: Vehicle, config: Config | None = None, *, record: bool = False) -> None:
        from omnifuse.config import Config

        self.vehicle = vehicle
        self.config = config or Config()
        fs = self.config.filter
        self.settings = fs
        self.record = record
        self.core = make_core(fs)
        self.counters = Counters()
        self._applied = self.counters.applied
        # per role, made at its first message: its received count (summary() writes them into counters.received,
        # in the order the roles first came) and the message type it must have
        self._admission: dict[str, _Admission] = {}
        self.shared = Shared(self.core, fs, self.counters)
        self.shared.advance = self._advance
        self.shared.advance_dt = self._advance_dt
        self.at_rest = AtRestUnit(self.shared)
        self.imu = ImuUnit(vehicle, self.shared)
        tracks = TracksUnit(vehicle, self.shared, self.at_rest)
        self.units: dict[str, SensorUnit] = {
            ROLE_JOINT_STATES: tracks,
            ROLE_IMU: self.imu,
            ROLE_WHEEL_ODOM: TwistUnit(self.shared),
        }
        self.primary_role = ROLE_WHEEL_ODOM if vehicle.is_twist_source else ROLE_JOINT_STATES
        self.queue = ReorderQueue(round(fs.reorder_window_s * 1e9), round(fs.time_jump_s * 1e9), MEASUREMENT_ROLES)
        self._period_ns = round(1e9 / fs.estimate_rate_hz) if fs.estimate_rate_hz > 0 else 0
        self._max_gap_ns = round(fs.max_estimate_gap_s * 1e9)
        self._forward_jump_ns = 10 * self.queue.jump_ns  # a gap this long in measurement time is counted
        self._last_emit_ns = _NEVER
        self._t: int | None = None
        self._next_emit: int | None = None
        self._forward_jumps = 0
        self._out: list[Estimate] = []  # where the estimates of the measurement being applied go
        self._recording = Recording(len(self.core.x)) if record else None
        self.emitter = Emitter(self.shared, self._recording)
        if self.primary_role == ROLE_JOINT_STATES and not self._period_ns:
            tracks.hand_estimates_to(self.emitter)  # an estimate follows every applied joint-state message
        self.warnings: list[str] = self.shared.warnings
        self._on_error: Callable[[Exception], None] | None = None  # see contain_errors
        self._fast_admit: tuple[Any, ...] | None = None  # see _admit_fast
        self._run_loop: Any = None  # push_run's compiled loop (runloop.RunLoop; False: not for this pipeline)
        # push_run's compiled loop puts its estimates into the lists it returns as emission.EstimateBlock items
        # (not Estimate objects): set by omnifuse.runner.run while it delivers to sinks that take blocks
        self.estimate_blocks = False

    # --- public API ------------------------------------------------------------------------------------

    def push(self, role: str, msg: Message) -> list[Estimate]:
        """Add one measurement (any order within the reordering window); returns the estimates it completes."""
        out = self._out = []
        if self._run_loop:  # replay only (live has none)
            self._run_loop.resume(out)
        self._admit(role, msg)
        return out

    def push_many(self, items: Sequence[tuple[str, Message]]) -> list[Estimate]:
        """:meth:`push` each ``(role, msg)`` of ``items`` in order; returns the estimates they complete, in order.

        The same as pushing them one by one (the same estimates, counts, warnings and state), and faster for the
        common replay case: runs of messages in stamp order go through the reordering window's in-order lane
        in one call (:meth:`push_run`)."""
        return self.push_run(items, 0, len(items))[0]

    def push_run(self, items: Sequence[tuple[str, Message]], start: int, stop: int,
                 roles: Container[str] | None = None,
                 skip: dict[str, list[int]] | None = None) -> tuple[list[Estimate], int]:
        """:meth:`push_many` of ``items[start:stop]``, stopping before the first item whose role is not in ``roles``
        (None: every role goes); returns the estimates of the items pushed and the index where it stopped. An item
        whose role is in ``skip`` (not in ``roles``) is passed over, not pushed: only counted, in the first element
        of its list (the runner's count of a role that goes nowhere).

        Where the stamps are in order (:meth:`ReorderQueue.push_run <omnifuse.estimator.ordering.ReorderQueue.
        push_run>` takes them) the measurements the window releases are applied after the run; anything else
        (out of order, a duplicate, a bad stamp, a wrong type, a time jump, a new role) goes through :meth:`push`'s
        own path, one item, and the run goes on after it. Applying a run's releases after its admission is the
        same as applying them after each push: the queue never reads what applying changes, and the run admits
        without a count, warning or rejection (those stop it). :func:`omnifuse.runner.run` uses it for a source
        that hands out lists (a log's :meth:`~omnifuse.io.mcap_reader.LogReader.messages`)."""
        out = self._out = []
        loop = self._run_loop
        if loop:
            loop.resume(out)  # what an interruption cut short (see salvage)
        admissions = self._admission
        known = len(admissions)
        admit = self._admit_fast(roles)
        queue_run = self.queue.push_run
        if loop is None and getattr(items, "columns", None) is not None:  # a log's batch: the compiled run loop
            from omnifuse.estimator.runloop import run_loop_for

            loop = self._run_loop = run_loop_for(self) or False
        try:
            i = self._push_run(items, start, stop, roles, skip, loop, admissions, known, admit, queue_run)
        except BaseException:  # what the run loop's walk made is in the state and in self._out (see salvage)
            self.salvage()
            raise
        return out, i

    def salvage(self) -> None:
        """After an exception or an interruption (Ctrl-C) out of :meth:`push_run`: the compiled run loop's walk in
        progress (if any) into the pipeline's state, its estimates into ``self._out`` (see
        :meth:`RunLoop.salvage <omnifuse.estimator.runloop.RunLoop.salvage>`). :meth:`push_run` calls it on its way
        out, :meth:`summary` on its way in; a second call does nothing. The measurements the window had released
        to the loop and it had not applied yet are applied by the next :meth:`push`, :meth:`push_run` or
        :meth:`finish` (first, in their order): continuing after an interruption gives what an uninterrupted run
        gives."""
        loop = self._run_loop
        if loop:
            loop.salvage(self._out)

    def _push_run(self, items: Sequence[tuple[str, Message]], start: int, stop: int, roles: Container[str] | None,
                  skip: dict[str, list[int]] | None, loop: Any, admissions: dict[str, _Admission], known: int,
                  admit: dict[str, _Admission], queue_run: Any) -> int:
        """:meth:`push_run`'s loop; returns the index where it stopped."""
        i = start
        while i < stop:
            if loop:  # as much as it takes of a run of bulk-decoded messages (runloop.py), in one go
                j = loop.run(items, i, stop, admit, skip)
                if j > i:
                    i = j
                    continue
            # runs of at most _RUN: the releases of a long one would live long enough to be collected in vain
            end = min(stop, i + _RUN)
            released, i = queue_run(items, i, end, admit)
            if released:
                self._apply_all(released)
            if i < end:  # the lane stopped before the end of its run: a message it does not take
                role, msg = items[i]
                if roles is not None and role not in roles:
                    if skip is None or role not in skip:
                        break
                    skip[role][0] += 1
                    i += 1
                    continue
                self._admit(role, msg)
                i += 1
                if len(admissions) != known:  # a role's first message: it can take the in-order lane from now on
                    known = len(admissions)
                    admit = self._admit_fast(roles)
        return i

    def received_counts(self) -> dict[str, int]:
        """Messages pushed so far per role (whatever became of them), in the order the roles first came."""
        return {role: admission.received for role, admission in self._admission.items()}

    # --- admission -------------------------------------------------------------------------------------

    def _admit_fast(self, roles: Container[str] | None) -> dict[str, _Admission]:
        """The admissions :meth:`ReorderQueue.push_run` may count into: measurement roles only (in ``roles``); kept
        while neither the roles admitted nor ``roles`` (a set that may grow) change."""
        key = (roles, len(roles) if isinstance(roles, Sized) else -1, len(self._admission))
        cached = self._fast_admit
        if cached is not None and cached[0] is key[0] and cached[1:3] == key[1:]:
            return cached[3]
        admit = {role: admission for role, admission in self._admission.items()
                 if admission.expected is not None and (roles is None or role in roles)}
        self._fast_admit = (*key, admit)
        return admit

    def _admit(self, role: str, msg: Message) -> None:
        """One measurement through admission and the window; its estimates go to ``self._out``."""
        admission = self._admission.get(role)
        if admission is None:
            admission = self._admission[role] = _Admission(_EXPECTED.get(role))
        admission.received += 1  # into counters.received by summary()
        expected = admission.expected
        if expected is None:
            if role == ROLE_TF_STATIC:
                self.imu.tf_static(msg)
            else:
                self.counters.ignored += 1
            return
        if not isinstance(msg, expected):
            self.counters.reject(role, "wrong_type")
            return
        stamp = msg.stamp_ns
        if not isinstance(stamp, int) or stamp < 0:
            self.counters.reject(role, "bad_stamp")
            return
        released = self.queue.push(stamp, role, msg)
        if released:
            self._apply_all(released)

    def finish(self) -> list[Estimate]:
        """Apply everything still held in the reordering window; the last estimate is at the last stamp."""
        out = self._out = []
        if self._run_loop:
            self._run_loop.resume(out)
        self._apply_all(self.queue.drain())
        if self._t is not None and self._period_ns and self._next_emit is not None and self._next_emit <= self._t:
            self._emit(self._t)
            self._next_emit = self._t + self._period_ns
        return out

    def smoothed(self) -> list[Estimate]:
        """RTS-smoothed estimates at the stamps of every estimate emitted so far (needs ``record=True``)."""
        if not self.record:
            raise OmnifuseError("smoothing needs the pipeline built with record=True")
        rec = self._recording
        if rec is None or self._t is None:
            return []
        # each step predicted with the density it was predicted with (the bias walk changes core.q in a run)
        xs, Ps = smooth_recording(rec, (self._t, self.core.x.copy(), self.core.P.copy()),
                                  self.core.kernels.predict, rec.qs or (self.core.q,), rec.q_of_step,
                                  self.settings.max_predict_step_s)
        out = []
        for index, est in self.emitter.emitted:
            x, P = xs[index], Ps[index]
            out.append(Estimate(est.stamp_ns, float(x[0]), float(x[1]), float(x[2]), x[3:6].copy(),
                                P[:3, :3].copy(), P[3:6, 3:6].copy(), {"smoothed": 1.0}))
        return out

    @property
    def state(self) -> np.ndarray:
        """The current state vector (see :mod:`omnifuse.estimator.state`), a copy."""
        return self.core.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """The current state covariance, a copy."""
        return self.core.P.copy()

    def summary(self) -> dict[str, Any]:
        """JSON-able counts and the final state."""
        self.salvage()
        c = self.counters
        for role, admission in self._admission.items():
            c.received[role] = admission.received
        return {
            "filter": {"kind": self.core.kind, "backend": self.core.backend},
            "received": dict(c.received),
            "applied": dict(c.applied),
            "rejected": {k: dict(v) for k, v in c.rejected.items()},
            "rejected_total": c.rejected_total(),
            "gated": dict(c.gated),
            "zero_velocity_updates": self.at_rest.zero_velocity_updates,
            "zero_rotation_updates": self.at_rest.zero_rotation_updates,
            "covariance_replaced": dict(c.covariance_replaced),
            "time": dict(self.queue.counts, forward_jumps=self._forward_jumps),
            "ignored": c.ignored,
            "estimates": self.emitter.count,
            "estimates_withheld": dict(self.emitter.withheld),
            "imu": self.imu.summary(),
            "health": self.shared.health.summary(),
            "state": {n: float(v) for n, v in zip(STATE_NAMES, self.core.x, strict=True)},
            "warnings": list(self.warnings),
            "warnings_count": len(self.warnings),
        }

    def contain_errors(self, on_error: Callable[[Exception], None]) -> None:
        """Live: a measurement that makes the estimator raise is handed to ``on_error`` (which counts it) and
        the measurements released with it are still applied. Replay does not call this: there a failure is a
        bug to see."""
        self._on_error = on_error

    # --- internals -------------------------------------------------------------------------------------

    def _apply_all(self, released: Iterable[tuple[int, str, Any]]) -> None:
        """Apply the measurements the reordering window released, in order: each goes to its unit (only a
        usable one predicts and updates), then an estimate if one is due. With :meth:`contain_errors`, a
        failing measurement goes to ``on_error`` and the next one goes on."""
        units = self.units
        applied = self._applied
        primary, period, max_gap = self.primary_role, self._period_ns, self._max_gap_ns
        emit = self.emitter.emit
        for stamp, role, msg in released:
            try:
                if role == TIME_RESET:
                    self._restart()
                    continue
                try:
                    ok = units[role].apply(stamp, msg)
                except (TypeError, ValueError, IndexError, AttributeError, OverflowError):
                    # fields of the wrong kind or size (hand-built messages): checked before any state changes
                    self.counters.reject(role, "malformed")
                    continue
                if ok:
                    applied[role] = applied.get(role, 0) + 1
                    if not period and (role == primary or stamp - self._last_emit_ns > max_gap):
                        est = emit(stamp)  # _emit, inline
                        if est is not None:
                            self._last_emit_ns = stamp
                            self._out.append(est)
            except Exception as exc:
                if self._on_error is None:
                    raise
                self._on_error(exc)  # live only: counted by on_error; the next measurement goes on

    def _restart(self) -> None:
        """A backward time jump: the state stays, the clock (and what depends on it) restarts."""
        self._last_emit_ns = _NEVER
        if self._recording is not None and self._t is not None:
            self._recording.append(self._t, self.core.x, self.core.P, self.core.q)
            self._recording.new_segment()
        self._t = None
        self.shared.rest_ns = None
        for unit in self.units.values():
            unit.restart()
        self.at_rest.restart()
        self.shared.health.restart()

    def _advance(self, stamp: int) -> None:
        """Emit the grid estimates before ``stamp`` and predict the filter to it (called by the units once a
        measurement has passed its checks)."""
        if self.shared.walk_off_ns is not None:
            self.shared.walk_stale(stamp)
        w = self.shared.omega_walk
        if w is not None and w[W_HOLD2] != 0.0:  # the omega walk's hold, lapsed as the yaw walk (rule 10)
            hold_stale(w, self.shared.slots, self.core.q, stamp)
        t = self._t
        if t is not None and not self._period_ns and stamp - t <= self._forward_jump_ns:
            if stamp > t:  # the common case: _predict_to, inline
                if self._recording is not None:
                    self._recording.append(t, self.core.x, self.core.P, self.core.q)
                self.core.predict((stamp - t) * 1e-9)
                self._t = stamp
            return
        if t is None:
            self._t = stamp
            if self._next_emit is None or self._period_ns == 0 or self._next_emit < stamp:
                self._next_emit = stamp
            return
        if stamp - t > self._forward_jump_ns:
            self._forward_jumps += 1
            if self._period_ns:
                self._next_emit = stamp
        if self._period_ns:
            while self._next_emit < stamp:  # type: ignore[operator]
                self._predict_to(self._next_emit)  # type: ignore[arg-type]
                self._emit(self._next_emit)  # type: ignore[arg-type]
                self._next_emit += self._period_ns  # type: ignore[operator]
        self._predict_to(stamp)

    def _advance_dt(self, stamp: int) -> float:
        """:meth:`_advance` for a unit whose compiled step predicts (the IMU's, the tracks'): in the common case
        (a step forward within the forward jump, no estimate grid, no recording) the clock moves to ``stamp`` and
        the dt [s] to predict by is returned, the same dt ``core.predict`` would get; otherwise :meth:`_advance`,
        and 0.0."""
        if self.shared.walk_off_ns is not None:
            self.shared.walk_stale(stamp)
        w = self.shared.omega_walk
        if w is not None and w[W_HOLD2] != 0.0:  # the omega walk's hold, lapsed as the yaw walk (rule 10)
            hold_stale(w, self.shared.slots, self.core.q, stamp)
        t = self._t
        if (t is not None and stamp > t and not self._period_ns and self._recording is None
                and stamp - t <= self._forward_jump_ns):
            self._t = stamp
            return (stamp - t) * 1e-9
        self._advance(stamp)
        return 0.0

    def _predict_to(self, stamp: int) -> None:
        """Predict the core to ``stamp``, recording the step."""
        dt = (stamp - self._t) * 1e-9  # type: ignore[operator]
        if dt <= 0.0:
            return
        if self._recording is not None:
            self._recording.append(self._t, self.core.x, self.core.P, self.core.q)  # type: ignore[arg-type]
        self.core.predict(dt)
        self._t = stamp

    def _emit(self, stamp: int) -> None:
        """An estimate at ``stamp`` into the current output, unless withheld."""
        est = self.emitter.emit(stamp)
        if est is not None:
            self._last_emit_ns = stamp
            self._out.append(est)
