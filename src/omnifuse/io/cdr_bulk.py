"""Many sensor_msgs/Imu or sensor_msgs/JointState messages of one layout decoded at once (numpy), to the same
messages :func:`omnifuse.io.cdr.decode_imu` and :func:`~omnifuse.io.cdr.decode_joint_state` make one by one.

A log's IMU and joint-state messages repeat their layout message after message (:mod:`omnifuse.io.cdr` says what
a layout is): the bytes of a list of them, joined, are a numpy array of records. Every byte that fixes the layout
(the byte order, the frame_id's length and bytes, the joint names, the sequences' lengths) is checked against the
first message for all of them in one comparison, the floats come out column by column (``tolist``: the same
floats, bit for bit, as ``struct`` unpacks), and a covariance (or frame_id) the same in every message becomes one
shared tuple (one str). Anything else (a message of another length or layout, bytes that do not decode) and the
functions return None: the caller decodes one by one, which is the reference (tests/io/test_cdr.py compares the
two on hostile bytes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from itertools import repeat
from typing import Any

import numpy as np

from omnifuse.io import cdr
from omnifuse.messages import Imu, JointState

_NS = 1_000_000_000
MIN_MESSAGES = 8
"""Fewer messages than this are not worth the numpy calls: decoded one by one."""


class _Plan:
    """Where the fields of one layout sit: byte offsets of the frame_id, the checked block and the float runs."""

    __slots__ = ("big_endian", "check", "floats", "frame", "size", "stamp")

    def __init__(self, size: int, frame: tuple[int, int], floats: list[tuple[int, int]],
                 check: list[tuple[int, int]], big_endian: bool) -> None:
        self.size = size
        self.frame = frame                       # (start, end) of the frame_id's bytes, NUL included
        self.floats = floats                     # (offset, count) of each run of float64
        self.check = check                       # (start, end) byte ranges that must equal the first message's
        # kept, not read back from the dtype: numpy calls the machine's own order "=", not "<" or ">"
        self.big_endian = big_endian
        order = ">" if big_endian else "<"
        self.stamp = np.dtype({"names": ["sec", "nanosec"], "formats": [order + "i4", order + "u4"],
                               "offsets": [4, 8], "itemsize": size})


_plans: dict[int, tuple[object, _Plan]] = {}  # id of a cdr layout -> (the layout, kept alive so, its plan)


def _plan_of(layout: object, make: Callable[[Any], _Plan]) -> _Plan:
    known = _plans.get(id(layout))
    if known is not None and known[0] is layout:
        return known[1]
    plan = make(layout)
    if len(_plans) < 4 * cdr._MAX_LAYOUTS:
        _plans[id(layout)] = (layout, plan)
    return plan


def _imu_plan(layout: cdr._ImuLayout) -> _Plan:
    n = layout.n
    at = cdr._align(16 + n, 8)
    floats = [(at, 4), (at + 32, 9), (at + 104, 3), (at + 128, 9), (at + 200, 3), (at + 224, 9)]
    # the encapsulation header, the frame_id's length and bytes (the stamps vary)
    return _Plan(layout.plain.size, (16, 16 + n), floats, [(0, 4), (12, 16 + n)], layout.kind == 0)


def _joint_plan(layout: cdr._JointLayout) -> _Plan:
    n = layout.n
    pos = cdr._align(16 + n, 4) + len(layout.block)
    check = [(0, 4), (12, pos)]  # the header, the frame_id's length and bytes, the name block
    floats = []
    for count in layout.counts:
        start = cdr._align(pos, 4)
        pos = start + 4
        check.append((start, pos))  # the sequence's length
        if count:
            pos = cdr._align(pos, 8)
            floats.append((pos, count))
            pos += 8 * count
        else:
            floats.append((pos, 0))
    return _Plan(layout.whole.size, (16, 16 + n), floats, check, layout.kind == 0)


def _records(plan: _Plan, datas: Sequence[bytes | memoryview]) -> tuple[bytes, np.ndarray] | None:
    """The messages joined and as rows of bytes, if every one has the layout's size and the first one's bytes
    wherever the layout is fixed."""
    size = plan.size
    joined = b"".join(datas)
    if len(joined) != size * len(datas) or set(map(len, datas)) != {size}:
        return None
    rows = np.frombuffer(joined, np.uint8).reshape(len(datas), size)
    for start, end in plan.check:
        block = rows[:, start:end]
        if not (block == block[0]).all():
            return None
    return joined, rows


def _columns(plan: _Plan, joined: bytes, rows: np.ndarray, count: int) -> list[list[tuple[float, ...]] | repeat]:
    """Per float run: the tuples of every message, or one tuple repeated where all messages carry the same bytes."""
    big = plan.big_endian
    out: list[list[tuple[float, ...]] | repeat] = []
    for offset, n in plan.floats:
        if n == 0:
            out.append(repeat(()))
            continue
        block = rows[:, offset:offset + 8 * n]
        values = np.ndarray((count, n), dtype=">f8" if big else "<f8", buffer=joined, offset=offset,
                            strides=(plan.size, 8))
        if (block == block[0]).all():
            out.append(repeat(tuple(values[0].tolist())))
        else:
            out.append(list(map(tuple, values.tolist())))
    return out


def _stamps_and_frame(plan: _Plan, joined: bytes, rows: np.ndarray, count: int) -> tuple[list[int], str]:
    head = np.frombuffer(joined, dtype=plan.stamp, count=count)
    stamps = (head["sec"].astype(np.int64) * _NS + head["nanosec"].astype(np.int64)).tolist()
    start, end = plan.frame
    return stamps, cdr._frame_id(rows[0, start:end].tobytes())


def _floats(plan: _Plan, joined: bytes, count: int, offset: int, n: int) -> np.ndarray:
    """The run of ``n`` float64 at ``offset`` of every message, as a (count, n) array in the machine's order (the
    same bits)."""
    values = np.ndarray((count, n), dtype=">f8" if plan.big_endian else "<f8", buffer=joined, offset=offset,
                        strides=(plan.size, 8))
    return values.astype(np.float64)


def decode_imus(datas: Sequence[bytes | memoryview], columns: dict[str, Any] | None = None) -> list[Imu] | None:
    """The Imu messages of ``datas`` (CDR bytes), or None when they are not all of the last layout seen.

    ``columns`` (a dict), when given, gets what the replay's compiled run loop reads of them
    (:mod:`omnifuse.estimator.runloop`): ``stamps`` (int64), ``fields`` ((count, 8) float64: angular_velocity,
    orientation, orientation_covariance[8]), ``cov0`` (orientation_covariance[0]), ``rate_cov`` (the
    angular_velocity_covariance tuple when every message has the same, else None) and ``frame_id``."""
    layout = cdr._imu_last[0]
    if layout is None or len(datas) < MIN_MESSAGES:
        return None
    plan = _plan_of(layout, _imu_plan)
    got = _records(plan, datas)
    if got is None or got[1][0, 1] != layout.kind or int.from_bytes(got[1][0, 12:16].tobytes(),
                                                                       "little" if layout.kind else "big") != layout.n:
        return None
    joined, rows = got
    count = len(datas)
    stamps, frame_id = _stamps_and_frame(plan, joined, rows, count)
    o, oc, av, avc, la, lac = _columns(plan, joined, rows, count)
    if columns is not None:
        at = plan.floats[0][0]
        fields = np.empty((count, 8))
        fields[:, 0:3] = _floats(plan, joined, count, at + 104, 3)
        fields[:, 3:7] = _floats(plan, joined, count, at, 4)
        cov = _floats(plan, joined, count, at + 32, 9)
        fields[:, 7] = cov[:, 8]
        columns.update(stamps=np.array(stamps, dtype=np.int64), fields=fields, cov0=cov[:, 0],
                       rate_cov=next(avc) if isinstance(avc, repeat) else None, frame_id=frame_id)
    return list(map(Imu, stamps, repeat(frame_id), o, oc, av, avc, la, lac))


def decode_joint_states(datas: Sequence[bytes | memoryview],
                        columns: dict[str, Any] | None = None) -> list[JointState] | None:
    """The JointState messages of ``datas`` (CDR bytes), or None when they are not all of the last layout seen.

    ``columns`` (a dict), when given, gets ``stamps`` (int64), ``velocity`` ((count, n) float64, n the velocity
    sequence's length), ``names`` (the names tuple every message shares) and ``frame_id``."""
    layout = cdr._joint_last[0]
    if layout is None or len(datas) < MIN_MESSAGES:
        return None
    plan = _plan_of(layout, _joint_plan)
    got = _records(plan, datas)
    if got is None:
        return None
    joined, rows = got
    first = cdr.decode_joint_state(rows[0].tobytes())  # the layout's own check (its names, counts) on one of them
    if cdr._joint_last[0] is not layout or len(first.position) != layout.counts[0]:
        return None
    count = len(datas)
    stamps, frame_id = _stamps_and_frame(plan, joined, rows, count)
    position, velocity, effort = _columns(plan, joined, rows, count)
    if columns is not None:
        offset, n = plan.floats[1]
        columns.update(stamps=np.array(stamps, dtype=np.int64), names=layout.names, frame_id=frame_id,
                       velocity=_floats(plan, joined, count, offset, n) if n else np.zeros((count, 0)))
    return list(map(JointState, stamps, repeat(layout.names), position, velocity, effort, repeat(frame_id)))


KIND_JOINT, KIND_IMU, KIND_OTHER = 0, 1, -1


class Columns:
    """The bulk-decoded fields of one batch's IMU and joint-state messages, per position in the batch (what
    :mod:`omnifuse.estimator.runloop` walks): ``kind`` (int8: :data:`KIND_JOINT`, :data:`KIND_IMU`, or
    :data:`KIND_OTHER` for any other message, or one not bulk-decoded), ``stamps`` (int64), ``data`` ((n, 8)
    float64: an IMU's angular velocity, orientation and orientation_covariance[8]; a joint state's first velocities),
    ``cov0`` (an IMU's orientation_covariance[0]), and what every message of a kind shares: ``roles`` (kind ->
    role), the IMU's ``imu_frame`` and ``imu_rate_cov`` (None where it varies), the joint states' ``joint_names``
    and ``joint_width`` (their velocity's length). ``cache`` is for the reader of the columns (the checks it made of
    them)."""

    __slots__ = ("cache", "cov0", "data", "imu_frame", "imu_rate_cov", "joint_names", "joint_width", "kind",
                 "roles", "stamps")

    def __init__(self, size: int) -> None:
        self.kind = np.full(size, KIND_OTHER, dtype=np.int8)
        self.stamps = np.zeros(size, dtype=np.int64)
        self.data = np.zeros((size, 8))
        self.cov0 = np.zeros(size)
        self.roles: dict[int, str] = {}
        self.imu_frame: str | None = None
        self.imu_rate_cov: tuple[float, ...] | None = None
        self.joint_names: object = None
        self.joint_width = 0
        self.cache: dict[Any, Any] = {}

    def put(self, role: str, at: np.ndarray | slice, columns: dict[str, Any]) -> None:
        """One channel's ``columns`` (:func:`decode_imus`' or :func:`decode_joint_states`') at the positions
        ``at``; a second channel of the same kind leaves that kind out (its messages go as any other)."""
        kind = KIND_IMU if "fields" in columns else KIND_JOINT
        if kind in self.roles:
            self.kind[self.kind == kind] = KIND_OTHER
            self.roles[kind] = ""
            return
        self.roles[kind] = role
        self.kind[at] = kind
        self.stamps[at] = columns["stamps"]
        if kind == KIND_IMU:
            self.data[at] = columns["fields"]
            self.cov0[at] = columns["cov0"]
            self.imu_frame = columns["frame_id"]
            self.imu_rate_cov = columns["rate_cov"]
        else:
            velocity = columns["velocity"]
            width = min(velocity.shape[1], 8)
            self.data[at, :width] = velocity[:, :width]
            self.joint_names = columns["names"]
            self.joint_width = velocity.shape[1]


class Batch(list):  # type: ignore[type-arg]
    """A list of ``(role, message)`` with its :class:`Columns` (``columns``, None when there are none)."""

    __slots__ = ("columns",)
