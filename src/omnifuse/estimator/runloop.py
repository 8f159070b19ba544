"""Replay's compiled run loop: an in-order run of bulk-decoded IMU and joint-state messages through the reordering
window, the units' common cases and the estimates, with one compiled call instead of Python per message.

:meth:`Pipeline.push_run <omnifuse.estimator.pipeline.Pipeline.push_run>` hands a list that carries the bulk
decoder's columns (:class:`omnifuse.io.cdr_bulk.Columns`: a log's batches) to :meth:`RunLoop.run` first. It takes
the longest prefix that :meth:`ReorderQueue.push_run <omnifuse.estimator.ordering.ReorderQueue.push_run>` would take
(stamps in order from the newest, within the plausible range, of roles with a lane, no duplicate), works out in
numpy what the window releases over it (the held measurements and the run's, in the window's order: stamp, role
rank, arrival) and what it still holds after it, and updates the queue as those pushes would have (what the window
holds, and the two lanes' duplicate stamps, stay in the loop's arrays, ``ReorderQueue._deferred``, until the next
run takes them or the queue reads them: only then are their entries and messages made). The released
measurements then go through :func:`_walk` (numba): for each, while it is the plain common case that the units'
inline paths handle (``ImuUnit.apply``, ``TracksUnit.apply``'s compiled branch: the same checks, from the same
floats), it calls the same compiled kernels with the same arguments (``imu_kernel.imu_apply``,
``tracks_kernel.tracks_apply``, ``validity.estimate_values``), keeps the pipeline's clock, the latest gyro reading,
the rest, the counts and the estimates' values, and writes each estimate's values into a block. It stops at the
first measurement that is anything else: before its unit changed anything (the measurement goes through
``Pipeline._apply_all``, the generic path), or after its kernel returned a code that leaves bookings to the unit
(the unit's own booking of that code, then the pipeline's count and emission), or when an estimate needs the
emitter (a withheld one, the IMU's gap estimate). The Python state is brought up to date before that measurement
and read again after it, so each measurement has the effect it has through the per-message path: the outputs are
the same to the bit (tests/estimator/test_runloop.py compares them on hostile streams; the digests and
tests/estimator/test_push_run.py pin the rest).

An exception or a Ctrl-C around the walk loses nothing: :func:`_walk` keeps the pipeline's state in its state
arrays after each complete measurement and marks its start and its return, and :meth:`RunLoop.salvage` stores from
them (not from the call's return value, which a KeyboardInterrupt raised right after the call never assigns) in a
``finally``, once (a second interruption during it, or a second call, neither counts nor delivers twice);
``Pipeline.push_run`` and the runner's handler call it before the runner delivers ``Pipeline._out``. The released
measurements the loop had not applied yet are applied first by the next ``push``/``push_run``/``finish``
(:meth:`RunLoop.resume`), so going on after an interruption gives what an uninterrupted run gives. A kernel that
raises inside the walk (numba's ``error_model="python"``: e.g. a float division by zero) leaves the estimates,
counts and clock of every measurement before it stored; the core's x and P may hold part of that measurement's
update (as through the per-message path), and it is passed over.

Only the EKF core with numba, 4 tracks with slotted diagnostics, an estimate after every joint-state message (no
estimate grid, no recording, no error containment) take it; anything else goes message by message as before.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from omnifuse.estimator.emission import Estimate, EstimateBlock
from omnifuse.estimator.imu_kernel import O_RATE, W_O, W_W
from omnifuse.estimator.jit import borrowed
from omnifuse.estimator.ordering import _RECENT
from omnifuse.estimator.sensors.at_rest import ZR_APPLIED
from omnifuse.estimator.sensors.base import GYRO_FRESH_NS, REST_FRESH_NS, WALK_OFF_FRESH_NS
from omnifuse.estimator.sensors.imu import _BOOKINGS
from omnifuse.estimator.sensors.omega_walk import NW, W_HOLD2, hold_stale
from omnifuse.estimator.state import OMEGA, YAW
from omnifuse.estimator.tracks_kernel import (
    APPLIED,
    AT_REST,
    HEALTH_CHANGED,
    HEALTH_FIRST,
    PROBLEM_SHIFT,
    ROTATION_SHIFT,
    VALUES,
    ZERO_ROTATION,
)
from omnifuse.estimator.validity import ESTIMATE_VALUES
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES, Imu, JointState

if TYPE_CHECKING:
    from omnifuse.estimator.pipeline import Pipeline

__all__ = ["RunLoop", "run_loop_for"]

KIND_JOINT, KIND_IMU, KIND_OTHER = 0, 1, -1  # omnifuse.io.cdr_bulk's kinds
TRACKS = 4  # the number of tracks the loop is compiled for (every tracked vehicle in datasets/vehicles)
MIN_RUN = 16  # a shorter run is not worth the numpy calls: it goes message by message
_CHUNKS = 8  # the released-stamp chunks a deferred window keeps at most (_Tail.chunks)

# _walk's int64 state (si) and float state (sf)
(S_T, S_HAS_T, S_GYRO_T, S_HAS_GYRO, S_REST, S_HAS_REST, S_LAST_EMIT, S_ROW, S_N_EST, S_N_IMU, S_N_JOINT,
 S_FORWARD_JUMP, S_MAX_GAP, S_IMU_READY, S_JOINT_READY, S_PRIOR, S_STATUS, S_CODE, S_E, S_RETURNED, S_WALK_OFF,
 S_HAS_WALK_OFF, NSI) = range(23)
F_GYRO_RATE, F_RATE_VAR, F_PRIOR2, F_YAW_WALK2, NSF = range(5)
# why _walk stopped: the end; before the measurement (nothing changed); after its kernel (the unit books the code);
# after its unit (the pipeline counts it and emits)
DONE, PRE, POST, EMIT = range(4)
_TRACKS_STOP = HEALTH_FIRST | HEALTH_CHANGED


def _walk(kind: np.ndarray, ok: np.ndarray, stamps: np.ndarray, data: np.ndarray, e: int, stop: int,
          x: np.ndarray, P: np.ndarray, q: np.ndarray, imu_work: np.ndarray, tracks_work: np.ndarray,
          slots: np.ndarray, block: np.ndarray, emitted: np.ndarray, si: np.ndarray, sf: np.ndarray) -> int:
    """The released measurements ``e .. stop-1`` (``kind``, ``ok``: plain by the checks of their fields, ``stamps``,
    ``data``: :class:`omnifuse.io.cdr_bulk.Columns`' fields) for as long as each is the plain common case; returns
    the index where it stopped (``si[S_STATUS]`` says why, ``si[S_CODE]`` holds the last kernel's code). The
    pipeline's state in ``si``/``sf`` (see :class:`RunLoop`); each estimate's values in the next row of ``block``,
    its (measurement, row) in ``emitted``."""
    # every array below is the caller's for the whole call: no reference counting on them or their views
    kind, ok, stamps, data, emitted = borrowed(kind), borrowed(ok), borrowed(stamps), borrowed(data), borrowed(emitted)
    x, P, q, imu_work, tracks_work = borrowed(x), borrowed(P), borrowed(q), borrowed(imu_work), borrowed(tracks_work)
    slots, block, si, sf = borrowed(slots), borrowed(block), borrowed(si), borrowed(sf)
    t = si[S_T]
    has_t = si[S_HAS_T] != 0
    gyro_t = si[S_GYRO_T]
    has_gyro = si[S_HAS_GYRO] != 0
    rest = si[S_REST]
    has_rest = si[S_HAS_REST] != 0
    last_emit = si[S_LAST_EMIT]
    row = si[S_ROW]
    n_est = si[S_N_EST]
    n_imu = si[S_N_IMU]
    n_joint = si[S_N_JOINT]
    forward_jump = si[S_FORWARD_JUMP]
    max_gap = si[S_MAX_GAP]
    imu_ready = si[S_IMU_READY] != 0
    joint_ready = si[S_JOINT_READY] != 0
    prior = si[S_PRIOR] != 0
    gyro_rate = sf[F_GYRO_RATE]
    rate_var = sf[F_RATE_VAR]
    prior2 = sf[F_PRIOR2]
    walk_off = si[S_WALK_OFF]
    has_walk_off = si[S_HAS_WALK_OFF] != 0
    yaw_walk2 = sf[F_YAW_WALK2]
    omega_walk = imu_work[W_W:W_W + NW]
    status = DONE
    code = 0
    si[S_RETURNED] = -1  # running (RunLoop.salvage: a kernel raised if it stays so)
    while e < stop:
        s = stamps[e]
        # Pipeline._advance_dt's common case (or its no-op: a stamp not after the clock); else the generic path
        if not ok[e] or not has_t or s - t > forward_jump:
            status = PRE
            break
        dt = (s - t) * 1e-9 if s > t else 0.0
        if kind[e] == KIND_IMU:
            if not imu_ready:
                status = PRE
                break
            at_rest = has_rest and 0 <= s - rest <= REST_FRESH_NS
            if has_walk_off and not 0 <= s - walk_off <= WALK_OFF_FRESH_NS:  # Shared.walk_stale
                q[YAW] = yaw_walk2
                has_walk_off = False
            if omega_walk[W_HOLD2] != 0.0:  # Pipeline._advance: the omega walk's hold lapses (rule 10)
                hold_stale(omega_walk, slots, q, s)
            if s > t:
                t = s
            code = _IMU_APPLY(x, P, q, imu_work, dt, data[e, 0], data[e, 1], data[e, 2], rate_var, data[e, 3],
                              data[e, 4], data[e, 5], data[e, 6], data[e, 7], s, at_rest, slots)
            if code & _BOOKINGS:
                status = POST
                break
            has_gyro = True
            gyro_t = s
            gyro_rate = imu_work[W_O + O_RATE]
            if s - last_emit > max_gap:
                status = EMIT
                break
            n_imu += 1
        else:
            if not joint_ready:
                status = PRE
                break
            fresh = has_gyro and s - gyro_t <= GYRO_FRESH_NS
            if not fresh and prior and q[OMEGA] != prior2:  # Shared.omega_prior
                q[OMEGA] = prior2
            if has_walk_off and not 0 <= s - walk_off <= WALK_OFF_FRESH_NS:  # Shared.walk_stale
                q[YAW] = yaw_walk2
                has_walk_off = False
            if omega_walk[W_HOLD2] != 0.0:  # Pipeline._advance: the omega walk's hold lapses (rule 10)
                hold_stale(omega_walk, slots, q, s)
            if s > t:
                t = s
            values = block[row]
            row += 1
            code = _TRACKS_APPLY(x, P, q, (data[e, 0], data[e, 1], data[e, 2], data[e, 3]), tracks_work, values,
                                 slots, dt, fresh, gyro_rate, s, gyro_t if fresh else 0)
            has_walk_off = q[YAW] == 0.0  # TracksUnit._after_step: the kernel switched the walk off
            walk_off = s
            if code & AT_REST:
                if not (code >> ROTATION_SHIFT) & ZR_APPLIED:
                    status = POST
                    break
                has_rest = True
                rest = s
                if _ESTIMATE_VALUES(x, P, values, slots) != 0:  # withheld: the emitter counts it
                    status = EMIT
                    break
            else:
                if (code & _TRACKS_STOP or not code & APPLIED or not code & VALUES or code >> PROBLEM_SHIFT != 0
                        or (code & ZERO_ROTATION and not (code >> ROTATION_SHIFT) & ZR_APPLIED)):
                    status = POST
                    break
                has_rest = False
            n_joint += 1
            last_emit = s
            emitted[n_est, 0] = e
            emitted[n_est, 1] = row - 1
            n_est += 1
        e += 1
        # the state after each complete measurement: what RunLoop.salvage stores if a kernel raises in the next
        si[S_T] = t
        si[S_GYRO_T] = gyro_t
        si[S_HAS_GYRO] = 1 if has_gyro else 0
        si[S_REST] = rest
        si[S_HAS_REST] = 1 if has_rest else 0
        si[S_WALK_OFF] = walk_off
        si[S_HAS_WALK_OFF] = 1 if has_walk_off else 0
        si[S_LAST_EMIT] = last_emit
        si[S_ROW] = row
        si[S_N_EST] = n_est
        si[S_N_IMU] = n_imu
        si[S_N_JOINT] = n_joint
        sf[F_GYRO_RATE] = gyro_rate
        si[S_E] = e
    si[S_T] = t
    si[S_GYRO_T] = gyro_t
    si[S_HAS_GYRO] = 1 if has_gyro else 0
    si[S_REST] = rest
    si[S_HAS_REST] = 1 if has_rest else 0
    si[S_WALK_OFF] = walk_off
    si[S_HAS_WALK_OFF] = 1 if has_walk_off else 0
    si[S_LAST_EMIT] = last_emit
    si[S_ROW] = row
    si[S_N_EST] = n_est
    si[S_N_IMU] = n_imu
    si[S_N_JOINT] = n_joint
    sf[F_GYRO_RATE] = gyro_rate
    si[S_E] = e
    si[S_STATUS] = status
    si[S_CODE] = code
    si[S_RETURNED] = 1  # last: the state above is _walk's whole result (RunLoop.salvage stores it, once)
    return e


_IMU_APPLY: Any = None  # the compiled kernels _walk calls (set before it is compiled)
_TRACKS_APPLY: Any = None
_ESTIMATE_VALUES: Any = None
_COMPILED: list[Any] = []


def _compiled_walk() -> Any:
    """:func:`_walk` compiled (cached on disk; stale when any estimator source changed: it compiles the kernels
    in)."""
    if not _COMPILED:
        global _IMU_APPLY, _TRACKS_APPLY, _ESTIMATE_VALUES
        from omnifuse.estimator import emission, imu_kernel, tracks_kernel
        from omnifuse.estimator.jit import invalidate_stale_cache, njit

        _IMU_APPLY = imu_kernel._compiled(imu_kernel.imu_apply, "numba")
        _TRACKS_APPLY = tracks_kernel.compiled_tracks_apply(TRACKS)
        _ESTIMATE_VALUES = emission._values_kernel()
        here = Path(__file__).parent
        invalidate_stale_cache(__file__, sorted(str(p) for p in [*here.glob("*.py"), *here.glob("sensors/*.py")]))
        _COMPILED.append(njit(_walk))
    return _COMPILED[0]


def run_loop_for(pipeline: Pipeline) -> RunLoop | None:
    """The pipeline's run loop, or None where it does not apply (see the module docstring)."""
    from omnifuse.estimator.jit import NUMBA_AVAILABLE

    core = pipeline.core
    tracks = pipeline.units[ROLE_JOINT_STATES]
    if (not NUMBA_AVAILABLE or core.kind != "ekf" or core.backend != "numba" or pipeline.imu._step is None
            or pipeline.primary_role != ROLE_JOINT_STATES or pipeline._period_ns or pipeline.record
            or getattr(tracks, "_compiled", None) is None or not tracks._slotted or tracks._n != TRACKS
            or tracks._emitter is not pipeline.emitter or not pipeline.emitter._tracked
            or pipeline.queue.window_ns <= 0):
        return None
    return RunLoop(pipeline)


class _Checked:
    """What :class:`RunLoop` checked once of a batch's columns: per position, whether its fields pass the unit's
    checks (``ok``), the data as C-contiguous rows."""

    __slots__ = ("ok",)

    def __init__(self, columns: Any, norm_tolerance: float) -> None:
        kind, data = columns.kind, columns.data
        imu = kind == KIND_IMU
        with np.errstate(all="ignore"):
            w0, w1, w2, q0, q1, q2, q3 = (data[:, i] for i in range(7))
            # ImuUnit.apply's checks, in its order of operations (the same floats: the same outcome)
            finite = np.isfinite(w0 + w1 + w2 + q0 + q1 + q2 + q3)
            norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            imu_ok = imu & finite & ~(norm < 1e-6) & ~(np.abs(norm - 1.0) > norm_tolerance) & (columns.cov0 != -1.0)
            # TracksUnit.apply's: 4 velocities whose sum is finite
            joint_ok = (kind == KIND_JOINT) & (columns.joint_width == TRACKS) & np.isfinite(
                data[:, 0] + data[:, 1] + data[:, 2] + data[:, 3])
        self.ok = imu_ok | joint_ok


# a held measurement's row in a _Tail: its key in the window (stamp, role rank, arrival), its kind, whether its
# fields pass the checks of its batch, and where its message is (the position in its source's items, the source)
_STAMP, _RANK, _SEQ, _KIND, _OK, _POS, _SRC, _NI = range(8)
_SOURCES = 8  # a tail's sources kept at most beyond those its measurements come from (older batches let go)


class _Source:
    """Where held measurements come from: a batch (its items, columns, and per kind its role and lane at the
    run), or one measurement the per-message path put (its pair as the items; its role and lane for every
    kind)."""

    __slots__ = ("columns", "items", "lanes", "roles")

    def __init__(self, items: Any, columns: Any, roles: tuple[Any, Any], lanes: tuple[Any, Any]) -> None:
        self.items = items
        self.columns = columns
        self.roles = roles
        self.lanes = lanes


def _entry(row: list[int], sources: list[_Source]) -> tuple[int, int, int, str, Any, Any]:
    """The window's entry (``ReorderQueue._held``'s) of a tail's row: its message read from its source (a
    :class:`omnifuse.io.cdr_bulk.Batch` makes it at its first reading and keeps it)."""
    stamp, rank, seq, kind, _, pos, src = row
    source = sources[src]
    return stamp, rank, seq, source.roles[kind], source.items[pos][1], source.lanes[kind]


class _Tail:
    """What the window holds after a run of :class:`RunLoop` (``ints``: a row per measurement, in the window's
    order; ``data``: their fields), deferred in ``ReorderQueue._deferred``: the queue makes its entries
    (:meth:`held`) when it next reads the window; the loop's next run takes the rows as they are.

    ``recent``, where not None, holds the state of the two lanes ``lanes`` (the joint states', the IMU's) in its
    place: what the window released of them since (and the lanes' released stamps before), as chunks of (kinds,
    stamps, how many of the IMU's) in its order, the oldest let go once the rest has :data:`omnifuse.estimator.
    ordering._RECENT` stamps of each lane; a lane's stamps are its last ``_RECENT`` of those and its held ones
    (``_Lane``'s, settled). :meth:`held` puts them back into the lanes."""

    __slots__ = ("data", "ints", "lanes", "loop", "recent", "sources")

    def __init__(self, ints: np.ndarray, data: np.ndarray, sources: list[_Source], loop: RunLoop,
                 lanes: tuple[Any, Any], recent: list[tuple[np.ndarray, np.ndarray, int]] | None) -> None:
        self.ints = ints
        self.data = data
        self.sources = sources
        self.loop = loop
        self.lanes = lanes
        self.recent = recent

    def held(self) -> deque[tuple[int, int, int, str, Any, Any]]:
        """The window's entries, their messages made now (the same objects each time), and the lanes' state."""
        if self.recent is not None:
            self.put_lanes()
        sources = self.sources
        return deque([_entry(row, sources) for row in self.ints.tolist()])

    def put_lanes(self) -> None:
        """``recent`` into the lanes (the same each time: interrupted, it is done again)."""
        chunks = self.recent or []
        kinds = np.concatenate([kinds for kinds, _, _ in chunks] or [np.zeros(0, dtype=np.int64)])
        stamps = np.concatenate([stamps for _, stamps, _ in chunks] or [np.zeros(0, dtype=np.int64)])
        held_kinds = self.ints[:, _KIND]
        held = self.ints[:, _STAMP]
        for kind, lane in enumerate(self.lanes):
            if lane is not None:
                released = stamps[kinds == kind][-_RECENT:].tolist()
                known = lane.known
                known.clear()
                known.update(released)
                known.update(held[held_kinds == kind].tolist())
                lane.released[:] = released

    @staticmethod
    def chunks(recent: list[tuple[np.ndarray, np.ndarray, int]], kinds: np.ndarray,
               stamps: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """``recent`` with what the window released now (``kinds``, ``stamps``), the oldest chunks no lane needs
        let go (those whose stamps of each lane are older than its last ``_RECENT``)."""
        out = [*recent, (kinds, stamps, int(np.count_nonzero(kinds)))]
        joints = sum(len(k) - i for k, _, i in out)
        imus = sum(i for _, _, i in out)
        while len(out) > 1:
            chunk_kinds, _, chunk_imus = out[0]
            chunk_joints = len(chunk_kinds) - chunk_imus
            if (chunk_joints and joints - chunk_joints < _RECENT) or (chunk_imus and imus - chunk_imus < _RECENT):
                break
            joints -= chunk_joints
            imus -= chunk_imus
            del out[0]
        if len(out) > _CHUNKS:  # a sparse lane keeps old chunks for a few stamps each: one chunk of what is needed
            kinds = np.concatenate([k for k, _, _ in out])
            stamps = np.concatenate([t for _, t, _ in out])
            keep = np.zeros(len(kinds), dtype=bool)
            for kind in (KIND_JOINT, KIND_IMU):
                keep[np.flatnonzero(kinds == kind)[-_RECENT:]] = True
            kinds, stamps = kinds[keep], stamps[keep]
            out = [(kinds, stamps, int(np.count_nonzero(kinds)))]
        return out

    def knows(self, kind: int, stamp: int) -> bool:
        """Whether the lane of ``kind`` (one of ``lanes``, with ``recent``) has ``stamp``, the newest stamp: held
        (what the window released is at least its length older than the newest)."""
        return bool(((self.ints[:, _STAMP] == stamp) & (self.ints[:, _KIND] == kind)).any())

    def compact(self) -> None:
        """The sources no measurement comes from let go (but the last: the batch a next run may go on with)."""
        src = self.ints[:, _SRC]
        used = sorted({*src.tolist(), len(self.sources) - 1})
        remap = np.zeros(len(self.sources), dtype=np.int64)
        remap[used] = np.arange(len(used))
        self.ints[:, _SRC] = remap[src]
        self.sources = [self.sources[k] for k in used]


class RunLoop:
    """:meth:`run`: a run of a batch with columns through the window and :func:`_walk` (see the module docstring)."""

    def __init__(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline
        self.walk = _compiled_walk()
        self.si = np.zeros(NSI, dtype=np.int64)
        self.sf = np.zeros(NSF)
        self.si[S_FORWARD_JUMP] = pipeline._forward_jump_ns
        self.si[S_MAX_GAP] = pipeline._max_gap_ns
        prior2 = pipeline.shared.omega_prior2
        self.si[S_PRIOR] = 0 if prior2 is None else 1
        self.sf[F_PRIOR2] = 0.0 if prior2 is None else prior2
        self.sf[F_YAW_WALK2] = pipeline.shared.yaw_walk2
        self.emitted = np.zeros((0, 2), dtype=np.int64)
        # what the window held after this loop's last run (in the queue's _deferred until it reads them)
        self._last: _Tail | None = None
        self._ranks: tuple[tuple[Any, Any], np.ndarray] = ((None, None), np.zeros(2, dtype=np.int64))
        self._columns: Any = None  # the batch being applied
        # the walk in progress, until salvage stored it: (block, stamps, the emitter's count and the output list
        # with its length before it, its start and end); the applied counts before it
        self._pending: tuple[np.ndarray, np.ndarray, int, tuple[list[Estimate], int], int, int] | None = None
        self._base = (0, 0)
        # a run's commit in progress (_take, _finish_commit): the step it is at and what it sets
        self._commit: list[Any] | None = None
        # the released measurements _go_on is at (what resume goes on with after an interruption): the arrays
        # and where it is (see _go_on)
        self._job: tuple[Any, ...] | None = None
        self._at = (0, False)
        self.walked = 0  # measurements applied in the compiled loop (the rest went the per-message way)

    def run(self, items: Any, start: int, stop: int, admit: dict[str, Any],
            skip: dict[str, list[int]] | None = None) -> int:
        """Push ``items[start:stop]`` for as long as :meth:`ReorderQueue.push_run` would take them (passing over, and
        counting, those of a role in ``skip``: see :meth:`Pipeline.push_run`), and apply what the window releases;
        returns the index of the first item not taken (``start``: none, the caller goes on message by message)."""
        columns = getattr(items, "columns", None)
        if columns is None or stop - start < MIN_RUN:
            return start
        p = self.pipeline
        queue = p.queue
        newest = queue.newest_ns
        streams = queue._streams
        if newest is None or newest < 0 or streams.mismatch_s or streams.runs or p._on_error is not None:
            return start
        lanes = queue._lanes
        roles = columns.roles
        allowed = np.zeros(2, dtype=bool)
        expected = (JointState, Imu)
        for kind in (KIND_JOINT, KIND_IMU):
            role = roles.get(kind)
            admission = admit.get(role) if role else None
            allowed[kind] = admission is not None and admission.expected is expected[kind] and role in lanes
        kinds = columns.kind[start:stop]
        size = len(kinds)
        limit = size  # the first position neither of the columns nor passed over
        passed: list[int] = []
        others = np.flatnonzero(kinds < 0).tolist()
        for j in others:
            if skip is None or items[start + j][0] not in skip:
                limit = j
                break
            passed.append(j)
        if passed:
            at = np.ones(limit, dtype=bool)
            at[passed] = False
            at = np.flatnonzero(at)
            kinds = kinds[at]
            stamps = columns.stamps[start + at]
        else:
            at = None
            kinds = kinds[:limit]
            stamps = columns.stamps[start:start + limit]
        if len(kinds) < MIN_RUN:
            return start
        bad = ~allowed[kinds]
        prev = np.empty_like(stamps)
        prev[0] = newest
        prev[1:] = stamps[:-1]
        bad |= (stamps < prev) | (stamps - prev > queue._ahead_ns)
        # duplicates: a role's stamp equal to one it has. Up to the first stamp out of order (where the run ends)
        # equal stamps are neighbours: an item is one if its stamp is its neighbour's and so is its kind, or the
        # neighbour's stamp is the one before (three items of two kinds); the first items, if of the newest stamp,
        # may be one of the lane's
        same = stamps == prev
        dup = same[1:] & (kinds[1:] == kinds[:-1])
        dup[1:] |= same[2:] & same[1:-1]
        bad[1:] |= dup
        if same[0]:
            first = (0, 1) if same[1] and kinds[1] != kinds[0] else (0,)
            tail = queue._deferred
            for j in first:
                kind = int(kinds[j])
                if not allowed[kind]:
                    continue
                lane = lanes[roles[kind]]
                if tail is not None and tail.loop is self and tail.recent is not None and lane in tail.lanes:
                    known = tail.knows(tail.lanes.index(lane), newest)  # the lane's state is in the tail
                else:
                    if len(lane.released) > _RECENT:
                        lane.settle()
                    known = newest in lane.known
                if known:
                    bad[j] = True
        n = int(np.argmax(bad)) if bad.any() else len(bad)
        if n < MIN_RUN:
            return start
        end = limit if n == len(kinds) else n if at is None else int(at[n])  # those before: taken or passed over
        for j in passed:
            if j >= end:
                break
            skip[items[start + j][0]][0] += 1  # type: ignore[index]
        self._take(items, columns, slice(start, start + n) if at is None else start + at[:n], kinds[:n], stamps[:n],
                   admit)
        return start + end

    def _take(self, items: Any, columns: Any, positions: np.ndarray | slice, kinds: np.ndarray, stamps: np.ndarray,
              admit: dict[str, Any]) -> None:
        """The items at ``positions`` (taken: a run, but for what was passed over; a slice where nothing was) into
        the window, what it releases applied. What the window still holds after it stays in this loop's arrays (a
        :class:`_Tail`), its messages unmade until the queue reads them (``ReorderQueue._undefer``) or the next
        run takes them; so does the state of the two lanes, while every measurement held is of one of them."""
        n = len(stamps)
        p = self.pipeline
        queue = p.queue
        lanes = queue._lanes
        roles = columns.roles
        checked = columns.cache.get(self)
        if checked is None:
            checked = columns.cache[self] = _Checked(columns, p.imu._norm_tolerance)
        role_of = (roles.get(KIND_JOINT), roles.get(KIND_IMU))
        lane_of = (lanes.get(role_of[0]), lanes.get(role_of[1]))
        # the window: the held measurements, then the run's, in its order (stamp, role rank, arrival)
        tail = queue._deferred
        if tail is None or tail.loop is not self:  # the per-message path had the window since (or nothing did)
            if tail is not None:
                queue._undefer()
            tail = self._tail_of(queue._held, roles)
        recent = tail.recent
        if recent is not None and tail.lanes != lane_of:  # other lanes now: their state kept in them from here on
            tail.put_lanes()
            recent = None
        held, sources = tail.ints, tail.sources
        h = len(held)
        source = sources[-1] if sources else None
        if source is None or source.items is not items or source.lanes != lane_of or source.roles != role_of:
            sources = [*sources, _Source(items, columns, role_of, lane_of)]
        seq0 = queue._seq
        rows = np.empty((h + n, _NI), dtype=np.int64)
        rows[:h] = held
        run = rows[h:]
        run[:, _STAMP] = stamps
        ranks = self._ranks
        if ranks[0] != lane_of:
            ranks = self._ranks = (lane_of, np.array([0 if lane is None else lane.rank for lane in lane_of]))
        run[:, _RANK] = ranks[1][kinds]
        run[:, _SEQ] = np.arange(seq0, seq0 + n)
        run[:, _KIND] = kinds
        run[:, _OK] = checked.ok[positions]
        run[:, _POS] = np.arange(positions.start, positions.stop) if type(positions) is slice else positions
        run[:, _SRC] = len(sources) - 1
        all_data = np.empty((h + n, 8))
        all_data[:h] = tail.data
        all_data[h:] = columns.data[positions]
        all_ok = rows[:, _OK].astype(bool)
        if h:
            self._held_ok(all_ok, held, sources, columns)
        all_stamps = rows[:, _STAMP]
        order = np.lexsort((rows[:, _SEQ], rows[:, _RANK], all_stamps))
        limit = int(stamps[-1]) - queue.window_ns
        released = int(np.searchsorted(all_stamps[order], limit, side="right"))
        out_order = order[:released]
        out = rows[out_order]
        rel_kinds = out[:, _KIND]
        rel_stamps = np.ascontiguousarray(out[:, _STAMP])
        keep = order[released:]
        if recent is not None:  # the lanes' state, in their place: what they released
            recent = _Tail.chunks(recent, rel_kinds, rel_stamps)
        # what the window holds after the run
        self._last = kept = _Tail(rows[keep], all_data[keep], sources, self, lane_of, recent)
        if len(sources) > _SOURCES:
            kept.compact()
        # what the n pushes change (ReorderQueue.push_run's inline path, message by message), worked out first and
        # then committed in steps that an interruption can have done again (_finish_commit), the job last: a
        # Ctrl-C anywhere in between loses no measurement and counts none twice (resume and salvage finish it)
        streams = queue._streams
        pushes = streams.pushes
        imus = int(np.count_nonzero(kinds))  # the run's kinds are KIND_JOINT (0) and KIND_IMU (1)
        backwards = kinds[::-1]
        counts = [(admit[role_of[kind]], admit[role_of[kind]].received + count, role_of[kind],
                   pushes + n - int(last), None if recent is not None else stamps[kinds == kind].tolist(),
                   lane_of[kind])
                  for kind, count, last in ((KIND_JOINT, n - imus, backwards.argmin()),
                                            (KIND_IMU, imus, backwards.argmax())) if count]
        booked = None if recent is not None else self._lanes_after(out, rel_kinds, rel_stamps, held, sources,
                                                                   lane_of)
        job = None
        if released:
            def entry_of(j: int) -> tuple[int, int, int, str, Any, Any]:
                return _entry(rows[j].tolist(), sources)

            job_kinds = rel_kinds.astype(np.int8)
            block = np.empty((int((job_kinds == KIND_JOINT).sum()) + 1, ESTIMATE_VALUES))
            job = (out_order, entry_of, job_kinds, all_ok[out_order], rel_stamps, all_data[out_order], block)
        self._commit = [0, (kept, seq0 + n, int(stamps[-1]), int(rel_stamps[-1]) if released else None, counts,
                            booked, lane_of, pushes + n, columns, job)]
        self._finish_commit()
        if job is not None:
            self._go_on()

    def _finish_commit(self) -> None:
        """:meth:`_take`'s commit of a run from the step it is at: each step sets values (doing it again gives the
        same), the step count moves on after it, and the job comes last."""
        commit = self._commit
        if commit is None:
            return
        kept, seq, newest, released_ns, counts, booked, lane_of, pushes, columns, job = commit[1]
        queue = self.pipeline.queue
        streams = queue._streams
        while commit[0] < 5:
            step = commit[0]
            if step == 0:
                queue._deferred = kept
                queue._seq = seq
                queue.newest_ns = newest
                if released_ns is not None:
                    queue.released_ns = released_ns
            elif step == 1:
                for admission, received, role, seen_at, known, lane in counts:
                    admission.received = received
                    streams.seen_at[role] = seen_at
                    if known is not None:
                        lane.known.update(known)
            elif step == 2 and booked is not None:
                for lane, length, added in booked:  # what the window released, after what each lane had
                    lane.released[length:] = added
            elif step == 3 and booked is not None:
                for lane in lane_of:
                    if lane is not None and len(lane.released) > _RECENT:
                        lane.settle()
                if not self._foreign(kept.ints[:, _SRC], kept.sources, lane_of):  # from here on, in the tail
                    kept.recent = [(np.full(len(lane.released), kind, dtype=np.int64),
                                    np.array(lane.released, dtype=np.int64), len(lane.released) * kind)
                                   for kind, lane in enumerate(lane_of) if lane is not None]
            elif step == 4:
                streams.pushes = pushes
                self._columns = columns
                if job is not None:
                    if self.emitted.shape[0] < len(job[0]):
                        self.emitted = np.zeros((len(job[0]), 2), dtype=np.int64)
                    self.si[S_ROW] = 0
                    self._at = (0, False)
                    self._job = job
            commit[0] = step + 1
        self._commit = None

    @staticmethod
    def _lanes_after(out: np.ndarray, kinds: np.ndarray, stamps: np.ndarray, held: np.ndarray,
                     sources: list[_Source], lane_of: tuple[Any, Any]) -> list[tuple[Any, int, list[int]]]:
        """What the window released (``out``: rows; their ``kinds`` and ``stamps``) for the lanes' released
        stamps, in its order (as ``ReorderQueue._pop``): per lane, its length now and the stamps it gets."""
        added: dict[int, tuple[Any, list[int]]] = {}
        if len(held) and RunLoop._foreign(held[:, _SRC], sources, lane_of):  # each measurement's own lane
            for stamp, _, _, kind, _, _, src in out.tolist():
                lane = sources[src].lanes[kind]
                added.setdefault(id(lane), (lane, []))[1].append(stamp)
        else:
            for kind in (KIND_JOINT, KIND_IMU):
                gone = stamps[kinds == kind]
                if gone.size:  # what the window released of the role (held before the run, or pushed in it)
                    added[id(lane_of[kind])] = (lane_of[kind], gone.tolist())
        return [(lane, len(lane.released), got) for lane, got in added.values()]

    @staticmethod
    def _foreign(src: np.ndarray, sources: list[_Source], lane_of: tuple[Any, Any]) -> bool:
        """Whether a released measurement's lane may be other than its kind's in this batch (``lane_of``): one
        the per-message path put, or of a batch with other roles or lanes."""
        return any(sources[k].lanes != lane_of for k in set(src.tolist()))

    def _tail_of(self, held: Any, roles: dict[int, str]) -> _Tail:
        """The window's held measurements (``ReorderQueue._held``, as the per-message path left them) as a
        :class:`_Tail`: those this loop put keep their rows (their batch's checks and data), the others go the
        generic way (not ok)."""
        last = self._last
        mine = {} if last is None else dict(zip(last.ints[:, _SEQ].tolist(), range(len(last.ints)), strict=True))
        h = len(held)
        ints = np.zeros((h, _NI), dtype=np.int64)
        data = np.zeros((h, 8))
        sources = [] if last is None else list(last.sources)
        for j, (stamp, rank, seq, role, msg, lane) in enumerate(held):
            r = mine.get(seq)
            if r is not None:
                ints[j] = last.ints[r]  # type: ignore[union-attr]
                data[j] = last.data[r]  # type: ignore[union-attr]
            else:
                kind = KIND_IMU if role == roles.get(KIND_IMU) else (
                    KIND_JOINT if role == roles.get(KIND_JOINT) else KIND_OTHER)
                ints[j] = (stamp, rank, seq, kind, 0, 0, len(sources))
                sources.append(_Source(((role, msg),), None, (role, role), (lane, lane)))
        return _Tail(ints, data, sources, self, (None, None), None)

    @staticmethod
    def _held_ok(ok: np.ndarray, held: np.ndarray, sources: list[_Source], columns: Any) -> None:
        """``ok`` of the held measurements (the first ``len(held)``) whose batch is not this one: also whether it
        shares what the checks of this one's assume (the IMU's frame and rate covariance, the joint states'
        names)."""
        src = held[:, _SRC]
        for k in set(src.tolist()):
            source = sources[k].columns
            if source is columns or source is None:  # None: the per-message path's (not ok)
                continue
            imu_same = source.imu_frame == columns.imu_frame and source.imu_rate_cov == columns.imu_rate_cov
            joint_same = source.joint_names is columns.joint_names
            if not (imu_same and joint_same):
                at = src == k
                kinds = held[:, _KIND]
                h = len(held)
                if not imu_same:
                    ok[:h][at & (kinds == KIND_IMU)] = False
                if not joint_same:
                    ok[:h][at & (kinds != KIND_IMU)] = False

    def resume(self, out: list[Estimate]) -> None:
        """After an exception or an interruption out of :meth:`_take`: its commit finished (:meth:`_finish_commit`),
        the walk it cut short stored (:meth:`salvage`), the released measurements it had not applied yet applied
        (their estimates into ``out``): what the window released is applied once, in its order, as if nothing had
        come between."""
        self.salvage(out)
        if self._job is not None:
            self._go_on()

    def _go_on(self) -> None:
        """The released measurements of ``self._job`` (:meth:`_take`'s) through :func:`_walk`, with the generic
        path at each stop, from ``self._at``: (the next measurement, whether it is a walk's stop to book)."""
        p = self.pipeline
        si, sf = self.si, self.sf
        order, entry_of, kinds, ok, stamps, data, block = self._job  # type: ignore[misc]
        m = len(order)
        emitted = self.emitted
        core = p.core
        tracks = p.units[ROLE_JOINT_STATES]
        while True:
            e, stop = self._at
            if stop:  # the measurement _walk stopped at (si still holds why)
                # its message made first (that changes no state: cut short, it is made again), then the mark: an
                # interruption in what follows leaves the measurement as the per-message path does
                stamp, _, _, role, msg, _ = entry_of(int(order[e]))
                self._at = (e + 1, False)
                status = si[S_STATUS]
                if status == PRE:
                    p._apply_all(((stamp, role, msg),))
                elif status == POST:
                    code = int(si[S_CODE])
                    if role == ROLE_IMU:
                        ok_ = p.imu._book(stamp, msg, code)
                    else:
                        ok_ = tracks._after_step(stamp, code, block[si[S_ROW] - 1])
                    self._tail(stamp, role, ok_)
                else:
                    self._tail(stamp, role, True)
                continue
            if e >= m:
                break
            self._load(e)
            self._pending = (block, stamps, p.emitter.count, self._target_of(p._out), e, m)
            try:  # stored from si/sf, not from the return value: the call may end in an exception or a Ctrl-C
                self.walk(kinds, ok, stamps, data, e, m, core.x, core.P, core.q, p.imu._work, tracks._work,
                          p.shared.slots, block, emitted, si, sf)
            finally:
                self.salvage()
        self._job = None

    def _tail(self, stamp: int, role: str, ok: bool) -> None:
        """``Pipeline._apply_all`` after the unit: the count and the estimate."""
        p = self.pipeline
        if ok:
            applied = p._applied
            applied[role] = applied.get(role, 0) + 1
            if role == p.primary_role or stamp - p._last_emit_ns > p._max_gap_ns:
                est = p.emitter.emit(stamp)
                if est is not None:
                    p._last_emit_ns = stamp
                    p._out.append(est)

    def _load(self, e: int) -> None:
        """The Python state into ``si``/``sf`` for a walk from ``e`` (and whether each unit's common case applies
        now)."""
        p = self.pipeline
        si, sf = self.si, self.sf
        si[S_E] = e
        si[S_RETURNED] = 0
        t = p._t
        si[S_HAS_T] = 0 if t is None else 1
        si[S_T] = 0 if t is None else t
        gyro = p.shared.gyro
        si[S_HAS_GYRO] = 0 if gyro.stamp_ns is None else 1
        si[S_GYRO_T] = 0 if gyro.stamp_ns is None else gyro.stamp_ns
        sf[F_GYRO_RATE] = gyro.rate
        rest = p.shared.rest_ns
        si[S_HAS_REST] = 0 if rest is None else 1
        si[S_REST] = 0 if rest is None else rest
        walk_off = p.shared.walk_off_ns
        si[S_HAS_WALK_OFF] = 0 if walk_off is None else 1
        si[S_WALK_OFF] = 0 if walk_off is None else walk_off
        si[S_LAST_EMIT] = p._last_emit_ns
        si[S_N_EST] = si[S_N_IMU] = si[S_N_JOINT] = 0
        applied = p._applied
        self._base = (applied.get(ROLE_IMU, 0), applied.get(ROLE_JOINT_STATES, 0))
        emitter = p.emitter
        imu = p.imu
        columns = self._columns
        imu_ready = (imu._step is not None and imu.aligned and ROLE_IMU in applied
                     and columns.imu_rate_cov is not None and columns.imu_frame == imu._frame_seen)
        if imu_ready:
            rate_cov = columns.imu_rate_cov
            if rate_cov != imu._rate_cov:  # ImuUnit.apply's conversion, once
                var = imu.decoder.rate_variance(rate_cov)
                imu._rate_cov, imu._rate_var = rate_cov, -1.0 if var is None else var
            sf[F_RATE_VAR] = imu._rate_var
        si[S_IMU_READY] = 1 if imu_ready else 0
        tracks = p.units[ROLE_JOINT_STATES]
        si[S_JOINT_READY] = 1 if (ROLE_JOINT_STATES in applied and emitter._placed
                                  and columns.joint_names is tracks.joints.plain_names) else 0

    @staticmethod
    def _target_of(out: list[Estimate]) -> tuple[list[Estimate], int]:
        """Where a walk's estimates go: the list and its length before them (the length counts what was put)."""
        return out, len(out)

    def salvage(self, out: list[Estimate] | None = None) -> None:
        """What the walk in progress changed (if any), into the Python state; its estimates into its output list
        (``out``, if given: the rest of them, where an earlier call was cut short).

        :func:`_walk` keeps the pipeline's state in ``si``/``sf`` after each complete measurement and marks its
        return (``si[S_RETURNED]``), so this stores the same whether it is called after the walk returned, after a
        Ctrl-C landed right after the call (before its result was assigned), or after a kernel raised in it (the
        measurements before the one in progress; that one's kernel may have changed the core, as it would through
        the per-message path). Every step sets a value from ``si`` or puts the estimates not yet in the list, and
        the walk counts as stored only at the end: a second interruption during it, or a second call, neither
        counts nor puts anything twice. A run's commit that an interruption cut short is finished first (the walk
        comes after it)."""
        if self._commit is not None:
            self._finish_commit()
        pending = self._pending
        if pending is None:
            return
        block, stamps, count0, (target, length0), e0, m = pending
        if out is not None and out is not target:  # the rest go to ``out``
            length0 = len(out) - (len(target) - length0)
            target = out
            self._pending = (block, stamps, count0, (target, length0), e0, m)
        p = self.pipeline
        si, sf = self.si.tolist(), self.sf.tolist()  # Python ints and floats: one conversion each
        if si[S_HAS_T]:
            p._t = si[S_T]
        gyro = p.shared.gyro
        if si[S_HAS_GYRO]:
            gyro.stamp_ns = si[S_GYRO_T]
            gyro.rate = sf[F_GYRO_RATE]
        p.shared.rest_ns = si[S_REST] if si[S_HAS_REST] else None
        p.shared.walk_off_ns = si[S_WALK_OFF] if si[S_HAS_WALK_OFF] else None
        applied = p._applied
        imu0, joint0 = self._base
        if si[S_N_IMU]:
            applied[ROLE_IMU] = imu0 + si[S_N_IMU]
        if si[S_N_JOINT]:
            applied[ROLE_JOINT_STATES] = joint0 + si[S_N_JOINT]
        n_est = si[S_N_EST]
        if n_est:
            p._last_emit_ns = si[S_LAST_EMIT]
            emitter = p.emitter
            emitter._ready = None
            diag = emitter.diagnostics
            if diag.version != emitter._snapshot_version:  # type: ignore[attr-defined]
                emitter._snapshot = dict(diag)
                emitter._snapshot_version = diag.version  # type: ignore[attr-defined]
            snapshot, names = emitter._snapshot, emitter._counters.slot_names
            emitter.count = count0 + n_est
            done = len(target) - length0  # put before a cut
            if p.estimate_blocks:  # one block, put in one step (a cut puts it or not)
                if not done:
                    pairs = self.emitted[:n_est]
                    first, last = pairs[0, 1].item(), pairs[-1, 1].item()
                    rows = (block[first:first + n_est] if last - first == n_est - 1
                            else block[pairs[:, 1]])  # (a walk's rows are consecutive: each estimate takes the next)
                    target.append(EstimateBlock(stamps[pairs[:, 0]], rows, snapshot, names))
            elif done < n_est:
                pairs = self.emitted[done:n_est]
                rows = pairs[:, 1].tolist()
                firsts = block[pairs[:, 1], :3].tolist()
                append = target.append
                of_values = Estimate.of_values
                for (x, y, yaw), stamp, r in zip(firsts, stamps[pairs[:, 0]].tolist(), rows, strict=True):
                    append(of_values(stamp, x, y, yaw, block[r], snapshot, names, True))
        e = si[S_E]
        returned = si[S_RETURNED]
        # where to go on: the stop to book (it returned), past the measurement a kernel raised in (as the
        # per-message path leaves it), or where it was to start (it did not)
        self._at = (e, e < m) if returned > 0 else (e + 1, False) if returned < 0 else (e, False)
        self._pending = None
        self.walked += e - e0
