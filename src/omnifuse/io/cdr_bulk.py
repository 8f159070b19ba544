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

For the replay, the reader keeps a channel's decoded list as a :class:`Group` (the arrays) inside a :class:`Batch`
(its list of ``(role, message)``), which makes a message object only when it is read: the compiled run loop reads
the :class:`Columns`, and only the messages it hands to the per-message path, to a sink or to an iteration are
made, the same to the bit as the eager decoders' (tests/io/test_mcap_reader.py, tests/io/test_runner.py).
"""

from __future__ import annotations

import struct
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

    __slots__ = ("big_endian", "check", "cuts", "first", "fixed", "floats", "frame", "runs", "size", "stamp")

    def __init__(self, size: int, frame: tuple[int, int], floats: list[tuple[int, int]],
                 check: list[tuple[int, int]], big_endian: bool) -> None:
        self.size = size
        self.frame = frame                       # (start, end) of the frame_id's bytes, NUL included
        self.floats = floats                     # (offset, count) of each run of float64
        self.check = check                       # (start, end) byte ranges that must equal the first message's
        self.fixed = np.concatenate([np.arange(a, b) for a, b in check])  # the bytes of those ranges
        # kept, not read back from the dtype: numpy calls the machine's own order "=", not "<" or ">"
        self.big_endian = big_endian
        order = ">" if big_endian else "<"
        self.stamp = np.dtype({"names": ["sec", "nanosec"], "formats": [order + "i4", order + "u4"],
                               "offsets": [4, 8], "itemsize": size})
        # every float run of one message in one unpack (from ``first`` on, skipping the bytes between the runs),
        # ``cuts`` the run's (start, end) in what it unpacks: for Group.one
        self.first = floats[0][0] if floats else 0
        fmt, cursor, taken = order, self.first, 0
        self.cuts: list[tuple[int, int]] = []
        for offset, n in floats:
            if not n:
                self.cuts.append((0, 0))
                continue
            fmt += (f"{offset - cursor}x" if offset > cursor else "") + f"{n}d"
            self.cuts.append((taken, taken + n))
            taken, cursor = taken + n, offset + 8 * n
        self.runs = struct.Struct(fmt).unpack_from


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
    return (joined, rows) if _fixed(plan, rows) else None


def _fixed(plan: _Plan, rows: np.ndarray) -> bool:
    """Whether every row has the first one's bytes wherever the layout is fixed."""
    block = rows[:, plan.fixed]  # one comparison for all the ranges
    return bool((block == block[0]).all())


def _gathered(plan: _Plan, records: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_records` of the messages of ``records`` (:class:`omnifuse.io.mcap_scan.Records`: their bytes where
    they lie in the chunks read), gathered by numpy: the same rows, no Python object per message."""
    size = plan.size
    starts = records.starts
    if not ((records.ends - starts) == size).all():
        return None
    bufs, src = records.bufs, records.src
    if src is None:
        rows = _window(bufs[0], size)[starts]
    elif (src == src[0]).all():  # all in one of the buffers (the common case: a list of one chunk)
        rows = _window(bufs[int(src[0])], size)[starts]
    else:
        rows = np.empty((len(starts), size), np.uint8)
        for k, buf in enumerate(bufs):
            mine = src == k
            if mine.any():
                rows[mine] = _window(buf, size)[starts[mine]]
    return (rows, rows) if _fixed(plan, rows) else None


def _window(buf: Any, size: int) -> np.ndarray:
    """The ``size`` bytes of ``buf`` from every offset on, as rows (a view: row k starts at byte k)."""
    return np.ndarray((len(buf) - size + 1, size), np.uint8, buffer=buf, strides=(1, 1))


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


def _floats(plan: _Plan, joined: bytes, count: int, offset: int, n: int) -> np.ndarray:
    """The run of ``n`` float64 at ``offset`` of every message, as a (count, n) array in the machine's order (the
    same bits)."""
    values = np.ndarray((count, n), dtype=">f8" if plan.big_endian else "<f8", buffer=joined, offset=offset,
                        strides=(plan.size, 8))
    return values.astype(np.float64)


def _view(plan: _Plan, joined: bytes, count: int, offset: int, n: int) -> np.ndarray:
    """The run of ``n`` float64 at ``offset`` of every message, as a (count, n) view of ``joined`` (the bytes'
    order)."""
    return np.ndarray((count, n), dtype=">f8" if plan.big_endian else "<f8", buffer=joined, offset=offset,
                      strides=(plan.size, 8))


class Group:
    """One channel's messages of a list, decoded in bulk (:func:`imu_group`, :func:`joint_group`): their stamps and
    float runs as arrays over the joined bytes, and the message objects made only when asked: :meth:`all` (the
    list the eager decoders return: :func:`decode_imus`, :func:`decode_joint_states`) or :meth:`one` (message
    ``k`` alone, the same values to the bit: a row of the same arrays, ``tolist`` as :meth:`all` does)."""

    __slots__ = ("count", "frame_id", "imu", "joined", "names", "plan", "rows", "stamps")

    def __init__(self, plan: _Plan, joined: bytes, rows: np.ndarray, count: int, imu: bool, names: object) -> None:
        self.plan, self.joined, self.rows, self.count = plan, joined, rows, count
        self.imu, self.names = imu, names
        head = np.frombuffer(joined, dtype=plan.stamp, count=count)
        self.stamps = head["sec"].astype(np.int64) * _NS + head["nanosec"].astype(np.int64)
        start, end = plan.frame
        self.frame_id = cdr._frame_id(rows[0, start:end].tobytes())

    def all(self) -> list[Imu] | list[JointState]:
        """Every message, as the eager decoders made them (a run the same in every message: one shared tuple)."""
        stamps = self.stamps.tolist()
        runs = _columns(self.plan, self.joined, self.rows, self.count)
        if self.imu:
            return list(map(Imu, stamps, repeat(self.frame_id), *runs))
        position, velocity, effort = runs
        return list(map(JointState, stamps, repeat(self.names), position, velocity, effort, repeat(self.frame_id)))

    def one(self, k: int) -> Imu | JointState:
        """Message ``k`` alone (what :meth:`all` gives at ``k``, field by field: its floats unpacked by ``struct``,
        the same to the bit as numpy's ``tolist``)."""
        plan = self.plan
        flat = plan.runs(self.joined, k * plan.size + plan.first)
        runs = [flat[a:b] for a, b in plan.cuts]
        stamp = int(self.stamps[k])
        if self.imu:
            return Imu(stamp, self.frame_id, *runs)
        return JointState(stamp, self.names, runs[0], runs[1], runs[2], self.frame_id)

    def columns(self, columns: dict[str, Any]) -> None:
        """What the replay's run loop reads of them into ``columns`` (see :func:`decode_imus`,
        :func:`decode_joint_states`)."""
        plan, joined, count = self.plan, self.joined, self.count
        if self.imu:
            at = plan.floats[0][0]
            fields = np.empty((count, 8))
            # straight from the bytes (an assignment converts from the bytes' order as astype does)
            fields[:, 0:3] = _view(plan, joined, count, at + 104, 3)
            fields[:, 3:7] = _view(plan, joined, count, at, 4)
            cov = _view(plan, joined, count, at + 32, 9)
            fields[:, 7] = cov[:, 8]
            offset, n = plan.floats[3]  # angular_velocity_covariance
            block = self.rows[:, offset:offset + 8 * n]
            rate_cov = tuple(_view(plan, joined, 1, offset, n)[0].tolist()) if (block == block[0]).all() else None
            columns.update(stamps=self.stamps, fields=fields, cov0=cov[:, 0].astype(np.float64), rate_cov=rate_cov,
                           frame_id=self.frame_id)
        else:
            offset, n = plan.floats[1]
            columns.update(stamps=self.stamps, names=self.names, frame_id=self.frame_id,
                           velocity=_floats(plan, joined, count, offset, n) if n else np.zeros((count, 0)))


def imu_group(datas: Sequence[bytes | memoryview], records: Any = None) -> Group | None:
    """The Imu messages of ``datas`` (CDR bytes) as a :class:`Group`, or None when they are not all of the last
    layout seen. ``records`` (:class:`omnifuse.io.mcap_scan.Records`), when given, are the messages instead of
    ``datas`` (None then)."""
    layout = cdr._imu_last[0]
    if layout is None or len(datas if records is None else records) < MIN_MESSAGES:
        return None
    plan = _plan_of(layout, _imu_plan)
    got = _records(plan, datas) if records is None else _gathered(plan, records)
    if got is None or got[1][0, 1] != layout.kind or int.from_bytes(got[1][0, 12:16].tobytes(),
                                                                       "little" if layout.kind else "big") != layout.n:
        return None
    joined, rows = got
    return Group(plan, joined, rows, len(rows), True, None)


def joint_group(datas: Sequence[bytes | memoryview], records: Any = None) -> Group | None:
    """The JointState messages of ``datas`` (CDR bytes) as a :class:`Group`, or None when they are not all of the
    last layout seen; ``records`` as :func:`imu_group`'s."""
    layout = cdr._joint_last[0]
    if layout is None or len(datas if records is None else records) < MIN_MESSAGES:
        return None
    plan = _plan_of(layout, _joint_plan)
    got = _records(plan, datas) if records is None else _gathered(plan, records)
    if got is None:
        return None
    joined, rows = got
    first = cdr.decode_joint_state(rows[0].tobytes())  # the layout's own check (its names, counts) on one of them
    if cdr._joint_last[0] is not layout or len(first.position) != layout.counts[0]:
        return None
    return Group(plan, joined, rows, len(rows), False, layout.names)


def decode_imus(datas: Sequence[bytes | memoryview], columns: dict[str, Any] | None = None) -> list[Imu] | None:
    """The Imu messages of ``datas`` (CDR bytes), or None when they are not all of the last layout seen.

    ``columns`` (a dict), when given, gets what the replay's compiled run loop reads of them
    (:mod:`omnifuse.estimator.runloop`): ``stamps`` (int64), ``fields`` ((count, 8) float64: angular_velocity,
    orientation, orientation_covariance[8]), ``cov0`` (orientation_covariance[0]), ``rate_cov`` (the
    angular_velocity_covariance tuple when every message has the same, else None) and ``frame_id``."""
    group = imu_group(datas)
    if group is None:
        return None
    if columns is not None:
        group.columns(columns)
    return group.all()  # type: ignore[return-value]


def decode_joint_states(datas: Sequence[bytes | memoryview],
                        columns: dict[str, Any] | None = None) -> list[JointState] | None:
    """The JointState messages of ``datas`` (CDR bytes), or None when they are not all of the last layout seen.

    ``columns`` (a dict), when given, gets ``stamps`` (int64), ``velocity`` ((count, n) float64, n the velocity
    sequence's length), ``names`` (the names tuple every message shares) and ``frame_id``."""
    group = joint_group(datas)
    if group is None:
        return None
    if columns is not None:
        group.columns(columns)
    return group.all()  # type: ignore[return-value]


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


MATERIALISE_AFTER = 32
"""Messages of a :class:`Batch` made one by one at most: a consumer that reads more of them (a sink that copies
inputs, the per-message path) gets the whole list made at once from then on, which costs less per message."""


class Batch(Sequence):  # type: ignore[type-arg]
    """A log's list of ``(role, message)`` (what :class:`omnifuse.io.mcap_reader.MessageStream`'s ``batches()``
    hands out) with its :class:`Columns` (``columns``): the messages of a bulk-decoded channel (a :class:`Group`)
    are made only when read, so that the replay's run loop, which reads the columns, makes only those it hands to
    the per-message path. Indexing, iterating and slicing give the same pairs, the same values to the bit, as the
    eager list did; one message is made at its first reading and kept (a second reading gives the same object);
    after :data:`MATERIALISE_AFTER` of them, or at the first iteration or slice, the whole list is made at once
    (:meth:`Group.all`, keeping those already made)."""

    __slots__ = ("_built", "_groups", "_index", "_list", "_msgs", "_objects", "_role", "_roles", "_where", "columns")

    def __init__(self, size: int, columns: Columns | None, roles: list[str] | str,
                 objects: np.ndarray | None, groups: list[tuple[str, Group, np.ndarray | None]]) -> None:
        """``roles``: one role (a list of one channel) or one per position; ``objects``: the messages already made
        (an object array: None where a group's message goes; None for a list of one group); ``groups``: (role,
        group, its positions: None for the whole list)."""
        self.columns = columns
        self._groups = groups
        self._built: list[int] = []
        self._list: list[tuple[str, Any]] | None = None
        self._objects = objects
        if isinstance(roles, str):
            self._role, self._roles = roles, None
        else:
            self._role, self._roles = None, roles
        if objects is None:
            self._msgs: list[Any] = [None] * size
            self._where = self._index = None
        else:
            self._msgs = objects.tolist()
            self._where = np.full(size, -1, dtype=np.int8)
            self._index = np.zeros(size, dtype=np.int64)
            for g, (_role, group, at) in enumerate(groups):
                self._where[at] = g
                self._index[at] = np.arange(group.count)

    @classmethod
    def of(cls, pairs: list[tuple[str, Any]], columns: Columns | None) -> Batch:
        """A batch of pairs already made."""
        batch = cls(0, columns, "", None, [])
        batch._list = pairs
        return batch

    def __len__(self) -> int:
        full = self._list
        return len(full) if full is not None else len(self._msgs)

    def __getitem__(self, i: Any) -> Any:
        full = self._list
        if full is not None:
            return full[i]
        if isinstance(i, slice):
            return self.pairs()[i]
        msg = self._msgs[i]
        if msg is None:
            msg = self._one(i)
        roles = self._roles
        return (self._role if roles is None else roles[i]), msg

    def __iter__(self) -> Any:
        return iter(self.pairs())

    def __repr__(self) -> str:
        return f"Batch({self.pairs()!r})"

    def _one(self, i: int) -> Any:
        size = len(self._msgs)
        if i < 0:
            i += size
        if self._where is None:
            msg = self._groups[0][1].one(i)
        else:
            msg = self._groups[int(self._where[i])][1].one(int(self._index[i]))
        self._msgs[i] = msg
        self._built.append(i)
        if len(self._built) > MATERIALISE_AFTER:
            self.pairs()
        return msg

    def positions(self, roles: Any, start: int, stop: int) -> list[int]:
        """The positions in ``start .. stop-1`` whose role is in ``roles``, without making any message."""
        full = self._list
        if full is not None:
            return [k for k in range(start, stop) if full[k][0] in roles]
        if self._roles is None:
            return list(range(start, stop)) if self._role in roles else []
        got = self._roles[start:stop]
        return [start + k for k, role in enumerate(got) if role in roles]

    def eager(self) -> Pairs:
        """The whole list made now, as a list that carries the columns (for a consumer that reads every message:
        list indexing, no method call per message)."""
        out = Pairs(self.pairs())
        out.columns = self.columns
        return out

    def pairs(self) -> list[tuple[str, Any]]:
        """The whole list of ``(role, message)`` (made now if it was not yet)."""
        full = self._list
        if full is not None:
            return full
        msgs, built = self._msgs, self._built
        if self._objects is None:
            ((role, group, _),) = self._groups
            made = group.all()
            for i in built:  # those already handed out stay the objects they were
                made[i] = msgs[i]
            full = list(zip(repeat(role), made, strict=False))
        else:
            objects, where, index = self._objects, self._where, self._index
            kept: dict[int, list[int]] = {}
            for i in built:
                kept.setdefault(int(where[i]), []).append(i)  # type: ignore[index]
            for g, (_role, group, at) in enumerate(self._groups):
                made = group.all()
                for i in kept.get(g, ()):
                    made[int(index[i])] = msgs[i]  # type: ignore[index]
                objects[at] = made
            full = list(zip(self._roles, objects.tolist(), strict=True))  # type: ignore[arg-type]
        self._list = full
        self._msgs = self._objects = self._groups = None  # type: ignore[assignment]
        return full


class Pairs(list):  # type: ignore[type-arg]
    """A list of ``(role, message)`` with its :class:`Columns` (``columns``): :meth:`Batch.eager`."""

    __slots__ = ("columns",)
