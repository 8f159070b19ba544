"""Sinks for :func:`omnifuse.runner.run`: estimates into an MCAP file, trajectories into memory for metrics."""

from __future__ import annotations

import math
import re
import sys
from array import array
from typing import TYPE_CHECKING

import numpy as np

from omnifuse.estimator import Estimate
from omnifuse.estimator.emission import EstimateBlock
from omnifuse.geometry import yaw_from_quat
from omnifuse.io.cdr import PlanarPoseEncoder, stamp_fields
from omnifuse.io.ros2_types import ODOMETRY, TF_MESSAGE
from omnifuse.messages import ROLE_GROUND_TRUTH, Message, NavSatFix, Odometry, TFMessage, TransformStamped

if TYPE_CHECKING:  # imported where used: a replay without -o or ground truth needs neither (start-up time)
    from omnifuse.io.mcap_writer import LogWriter, MessageGroup
    from omnifuse.metrics import Trajectory


def odometry_to_tf(odom: Odometry) -> TFMessage:
    """The /tf message of an odometry pose (``frame_id`` -> ``child_frame_id``)."""
    return TFMessage((TransformStamped(odom.stamp_ns, odom.frame_id, odom.child_frame_id, odom.position,
                                       odom.orientation),))


BATCH = 256
"""Estimates a :class:`McapSink` holds back and packs in one go (a replay's -o; about 256 x 0.9 KB of records)."""
_FEW = 8  # below this many, a batch goes estimate by estimate (numpy's per-call costs outweigh it)


class McapSink:
    """Writes each estimate as ``nav_msgs/Odometry`` on ``estimate_topic`` and ``odom -> base_link`` on ``tf_topic``
    (None: no /tf).

    ``copy_roles`` maps input roles to the topics they are copied to (``--with-input``, and the ground truth so
    that ``omnifuse evaluate`` works on the output). ``close`` finishes the file, unless ``close_writer`` is
    False (then it only flushes, and the caller can write more after a run, e.g. the smoothed trajectory).

    The bytes are those of ``writer.write(topic, estimate.to_odometry())`` and of its :func:`odometry_to_tf`,
    packed directly from the estimate into :class:`~omnifuse.io.cdr.PlanarPoseEncoder`'s layouts in a
    :class:`~omnifuse.io.mcap_writer.MessageGroup` (no message objects between). The channels are registered at
    the first estimate, as ``writer.write`` would.

    Speed: the estimates are held back, up to :data:`BATCH`, and packed together (:class:`_RowPacker`: numpy on
    :meth:`Estimate.rows <omnifuse.estimator.Estimate.rows>`, into ``MessageGroup.rows``: in the open chunk
    itself when the batch fits there whole and no input comes between; one ``MessageGroup.write_rows``), the
    same bytes as one by one (:meth:`_write_one`, the reference; tests/io/test_mcap_writer.py compares the two).
    The writer writes them before anything else it is given (``LogWriter.deferred``), so the file's order is the
    order of the calls, and ``close`` (or the writer's flush and close) writes the rest. A writer with a flush
    interval (live recording: what a crash may lose is bounded by time) gets every estimate at once.
    """

    def __init__(self, writer: LogWriter, estimate_topic: str = "/omnifuse/odom", tf_topic: str | None = "/tf",
                 copy_roles: dict[str, str] | None = None, close_writer: bool = True) -> None:
        self.writer = writer
        self.close_writer = close_writer
        self.estimate_topic = estimate_topic
        self.tf_topic = tf_topic
        self.copy_roles = copy_roles or {}
        self._encoder = PlanarPoseEncoder("odom", "base_link")  # Estimate.to_odometry's frames
        self._group: MessageGroup | None = None
        self._packer: _RowPacker | None = None
        self._pending: list[Estimate | EstimateBlock] = []  # estimates held back (blocks: on_estimates)
        self._held = 0  # how many estimates _pending holds
        self._blocks = False  # whether _pending holds a block
        self._inputs: list[tuple[int, str, Message]] = []  # inputs copied after estimates held back: (before which)
        self._at_once = getattr(writer, "_flush_interval_s", None) is not None
        self._drain_ref = self._drain  # the one bound method LogWriter.deferred is compared with
        self.inputs_not_copied: dict[str, int] = {}  # topic -> inputs whose stamps MCAP cannot hold (on_input)
        from omnifuse.io.mcap_writer import MAX_LOG_TIME_NS  # a sink is built with a writer: the module is loaded

        self._max_log_time = MAX_LOG_TIME_NS

    @property
    def input_roles(self) -> frozenset[str] | None:
        """The roles whose inputs it copies (:func:`omnifuse.runner.run` hands it only those); None, i.e. every
        input, for a subclass that overrides ``on_input`` (live's recording sink)."""
        if type(self).on_input is not McapSink.on_input:
            return None
        return frozenset(self.copy_roles)

    def on_input(self, role: str, msg: Message) -> None:
        topic = self.copy_roles.get(role)
        if topic is not None:
            stamp = msg.stamp_ns
            if not isinstance(stamp, int) or not 0 <= stamp <= self._max_log_time:
                # a stamp MCAP cannot hold as a log time (the pipeline rejects it as bad_stamp): not copied,
                # counted and said at close, rather than stopping the replay
                self.inputs_not_copied[topic] = self.inputs_not_copied.get(topic, 0) + 1
                return
            if self._pending:  # after estimates held back: held back too, in order
                inputs = self._inputs
                inputs.append((self._held, topic, msg))
                if len(inputs) >= BATCH:
                    self._drain()
                return
            self.writer.write(topic, msg)

    def on_estimate(self, estimate: Estimate) -> None:
        pending = self._pending
        if not pending:
            self._hold(estimate)
            return
        pending.append(estimate)
        self._held += 1
        if self._held >= BATCH:
            self._drain()

    def on_estimates(self, block: EstimateBlock) -> None:
        """A block of estimates (:class:`omnifuse.runner.Sink`): held back and packed from its rows, the same bytes
        as :meth:`on_estimate` of each of its estimates."""
        if not len(block):
            return
        if self._at_once:
            for estimate in block.estimates():
                self._write_one(estimate)
            return
        self._blocks = True
        if not self._pending:
            self._hold(block)
        else:
            self._pending.append(block)
            self._held += len(block)
        if self._held >= BATCH:
            self._drain()

    def _hold(self, estimate: Estimate | EstimateBlock) -> None:
        """The first estimate (or block) of a batch: the writer told to write the batch before anything else
        (another sink's held-back estimates first); an estimate written at once with a flush interval."""
        if self._at_once:
            self._write_one(estimate)  # type: ignore[arg-type]
            return
        writer = self.writer
        if writer.deferred is not self._drain_ref:
            writer._settle()
            writer.deferred = self._drain_ref
        self._pending.append(estimate)
        self._held += len(estimate) if type(estimate) is EstimateBlock else 1

    def _drain(self) -> None:
        """Write the estimates held back, and the inputs copied between them."""
        batch, inputs, blocks = self._pending, self._inputs, self._blocks
        if not batch:
            return
        # counted from the items, not from self._held: a Ctrl-C between an append and the count's increment would
        # leave the count short, and the rows reserved below must be the rows packed
        held = sum(len(item) if type(item) is EstimateBlock else 1 for item in batch)
        self._pending, self._inputs, self._held, self._blocks = [], [], 0, False
        writer = self.writer
        if writer.deferred is self._drain_ref:
            writer.deferred = None
        group = self._group
        if group is None or not group.started:
            first = batch[0]
            if type(first) is EstimateBlock:
                batch = [first.after(1), *batch[1:]] if len(first) > 1 else batch[1:]
                first = EstimateBlock(first.stamps[:1], first.rows[:1], first.diagnostics,
                                      first.names).estimates()[0]  # (the block's first, built alone)
            else:
                batch = batch[1:]
            self._write_one(first)  # registers the channels, as writer.write would at the first estimate
            held -= 1  # (an input is held back only after an estimate: none comes before this one)
            inputs = [(i - 1, topic, msg) for i, topic, msg in inputs]
            group = self._group
            assert group is not None
            if group.started:  # once (None: a layout the packer does not know; one by one then)
                self._packer = _RowPacker.of(group, self._encoder, self.tf_topic is not None)
        times = None
        if (self._packer is not None and held >= _FEW
                and not any(topic in (self.estimate_topic, self.tf_topic) for _, topic, _ in inputs)):
            # packed straight into the open chunk where nothing comes between (MessageGroup.rows)
            rows = group.rows(held) if not inputs else np.empty((held, group.row_size), np.uint8)
            times = self._packer.pack(batch, rows, blocks)
        if times is None:  # few, or something only the reference path takes (it also says what is wrong)
            self._write_in_order(_objects(batch), inputs)
            return
        group.write_rows(times, rows, inputs)

    def _write_in_order(self, batch: list[Estimate], inputs: list[tuple[int, str, Message]]) -> None:
        """The estimates one by one (the reference path), each input before the estimate it came before."""
        pending = iter(inputs)
        following = next(pending, None)
        for i, estimate in enumerate(batch):
            while following is not None and following[0] == i:
                self.writer.write(following[1], following[2])
                following = next(pending, None)
            self._write_one(estimate)
        while following is not None:
            self.writer.write(following[1], following[2])
            following = next(pending, None)

    def _make_group(self) -> MessageGroup:
        encoder = self._encoder
        parts = [(self.estimate_topic, ODOMETRY, encoder.odometry_format)]
        if self.tf_topic is not None:
            parts.append((self.tf_topic, TF_MESSAGE, encoder.transform_format))
        self._group = self.writer.group(parts)
        return self._group

    def _write_one(self, estimate: Estimate) -> None:
        """One estimate's records, packed from Python floats: the reference for :class:`_RowPacker`."""
        group = self._group
        if group is None:
            group = self._make_group()
        stamp = int(estimate.stamp_ns)
        sec, nanosec = divmod(stamp, 1_000_000_000)
        if not -2147483648 <= sec <= 2147483647:
            sec, nanosec = stamp_fields(stamp)  # the error saying why
        x, y = estimate.x, estimate.y
        # geometry.quat_from_rpy(0, 0, yaw) term by term (cos 0 = 1, sin 0 = 0), so signed zeros come out the same
        half = estimate.yaw / 2
        cy, sy = math.cos(half), math.sin(half)
        qx, qy, qz, qw = 0.0 * cy - 0.0 * sy, 0.0 * cy + 0.0 * sy, 1.0 * sy - 0.0 * cy, 1.0 * cy + 0.0 * sy
        (vx, vy, omega), pose_covariance, twist_covariance = estimate.lists()  # one conversion to Python floats
        encoder = self._encoder
        odometry = (encoder.odometry_head, sec, nanosec, encoder.odometry_names, x, y, qx, qy, qz, qw,
                    *pose_covariance, vx, vy, omega, *twist_covariance)
        if self.tf_topic is None:
            group.write(stamp, odometry)
        else:
            group.write(stamp, odometry, (encoder.transform_head, sec, nanosec, encoder.transform_names, x, y,
                                          qx, qy, qz, qw))

    def close(self) -> None:
        try:
            self._drain()
        finally:
            for topic, count in self.inputs_not_copied.items():
                print(f"omnifuse: warning: {count} messages not copied to {topic}: stamps outside MCAP's log times "
                      f"(0 to 2^64 - 1 ns)", file=sys.stderr)
            if self.close_writer:
                self.writer.close()
            else:
                self.writer.flush()


def _objects(batch: list[Estimate | EstimateBlock]) -> list[Estimate]:
    """The estimates held back, blocks as their objects."""
    out: list[Estimate] = []
    for item in batch:
        if type(item) is EstimateBlock:
            out += item.estimates()
        else:
            out.append(item)  # type: ignore[arg-type]
    return out


def _rows_of(batch: list[Estimate | EstimateBlock]) -> tuple[np.ndarray, np.ndarray] | None:
    """The log times (int64) and the first 24 columns of :meth:`Estimate.rows <omnifuse.estimator.Estimate.rows>` in
    a new ``(n, 29)`` array, of the estimates held back: a block's from its rows, a run of estimates' from theirs;
    None where a stamp is no int64."""
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    run: list[Estimate] = []
    for item in (*batch, None):
        if item is None or type(item) is EstimateBlock:
            if run:
                got = _rows_of_estimates(run)
                if got is None:
                    return None
                parts.append(got)
                run = []
            if item is not None:
                parts.append((item.stamps, item.rows))  # type: ignore[union-attr]
        else:
            run.append(item)
    # the 24 columns the records take, into a new array (its 5 more columns the packer's scratch)
    values = np.empty((sum(len(times) for times, _ in parts), _ROW_COLUMNS))
    at = 0
    for times, rows in parts:
        values[at:at + len(times), :24] = rows[:, :24]
        at += len(times)
    return np.concatenate([times for times, _ in parts]), values


def _rows_of_estimates(estimates: list[Estimate]) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`_rows_of` of estimates only."""
    stamps, values = Estimate.rows(estimates)
    times = np.array(stamps)
    if times.dtype != np.int64 or times.ndim != 1:
        return None
    return times, values


_STRUCT_ITEM = re.compile(r"(\d*)([a-zA-Z])")
_ROW_COLUMNS = 29  # Estimate.rows' 24, the quaternion (x, y, z, w), a zero (in its scratch columns)


class _RowPacker:
    """:meth:`McapSink._write_one`'s records of many estimates at once, as rows of a
    :meth:`MessageGroup.write_rows <omnifuse.io.mcap_writer.MessageGroup.write_rows>` (numpy, a few calls a
    batch instead of a few dozen Python operations an estimate).

    A row is a copy of a template (the message heads left to the group, the payloads' constant bytes: CDR
    headers and frame names; the zeros of z, roll, pitch and their covariances are zero bytes); the stamp's
    seconds and nanoseconds and the doubles are written into it through views. Every payload's doubles
    follow its frame names without a gap that is not a whole number of doubles
    (:class:`~omnifuse.io.cdr.PlanarPoseEncoder`'s layouts), so each payload's doubles are one float64 view,
    filled with one gather from :meth:`Estimate.rows <omnifuse.estimator.Estimate.rows>` and the quaternion.
    The quaternion is :meth:`McapSink._write_one`'s, term by term: ``math.cos`` and ``math.sin`` (numpy's may
    differ in the last bit), then IEEE products and sums, which numpy computes to the same bits."""

    def __init__(self, template: np.ndarray, stamps: list[tuple[int, int]], doubles: list[tuple[int, np.ndarray]]):
        self.template = template
        self.stamps = stamps  # the byte offsets of each payload's seconds (int32) and nanoseconds (uint32)
        self.doubles = doubles  # each payload's first double's offset, and the rows' column of each double

    @classmethod
    def of(cls, group: MessageGroup, encoder: PlanarPoseEncoder, with_tf: bool) -> _RowPacker | None:
        """The packer of ``group``'s rows (None when a layout is not the one described above)."""
        parts = [(encoder.odometry_format, encoder.odometry_head, encoder.odometry_names,
                  [0, 1, 24, 25, 26, 27, *range(6, 15), 3, 4, 5, *range(15, 24)])]
        if with_tf:
            parts.append((encoder.transform_format, encoder.transform_head, encoder.transform_names,
                          [0, 1, 24, 25, 26, 27]))
        template = np.zeros(group.row_size, np.uint8)
        stamps, doubles = [], []
        for (fmt, head, names, columns), at in zip(parts, group.payload_offsets, strict=True):
            layout = _payload_layout(fmt, len(head), len(names))
            if layout is None or len(layout[1]) != len(columns):
                return None
            first, slots = layout
            template[at:at + len(head)] = np.frombuffer(head, np.uint8)
            template[at + len(head) + 8:at + len(head) + 8 + len(names)] = np.frombuffer(names, np.uint8)
            stamps.append((at + len(head), at + len(head) + 4))
            source = np.full(max(slots) + 1, _ROW_COLUMNS - 1)  # the zero column
            source[slots] = columns
            doubles.append((at + first, source))
        return cls(template, stamps, doubles)

    def pack(self, estimates: list[Estimate | EstimateBlock], rows: np.ndarray,
             blocks: bool = True) -> np.ndarray | None:
        """The log times of ``estimates`` (blocks: their estimates), their records' payloads packed into ``rows``
        (uint8, one row an estimate; the message heads are zeros, left to the group), or None for a batch with something
        :meth:`McapSink._write_one` alone takes (a stamp that is no int64 or outside the log times and the
        seconds of ROS, an infinite yaw, a value that is no number): written one by one, that path writes the
        estimates before it and raises its own error."""
        try:
            # columns 24 on are scratch: the quaternion, a zero (``blocks`` False: estimates only, no block)
            got = _rows_of(estimates) if blocks else _rows_of_estimates(estimates)  # type: ignore[arg-type]
            if got is None:
                return None
            times, values = got
            if int(times.min()) < 0:
                return None
            sec, nanosec = np.divmod(times, 1_000_000_000)
            if int(sec.max()) > 2147483647:
                return None
            n = len(times)
            halves = (values[:, 2] / 2).tolist()
            cy = np.fromiter(map(math.cos, halves), float, n)
            sy = np.fromiter(map(math.sin, halves), float, n)
        except (TypeError, ValueError, OverflowError):
            return None
        zc = 0.0 * cy
        zs = 0.0 * sy
        np.subtract(zc, zs, out=values[:, 24])
        np.add(zc, zs, out=values[:, 25])
        np.subtract(sy, zc, out=values[:, 26])  # 1.0 * sy is sy, bit for bit
        np.add(cy, zs, out=values[:, 27])
        values[:, 28] = 0.0
        rows[...] = self.template
        for s, ns in self.stamps:
            rows[:, s:s + 4].view("<i4")[:, 0] = sec
            rows[:, ns:ns + 4].view("<u4")[:, 0] = nanosec
        for first, source in self.doubles:
            rows[:, first:first + 8 * len(source)].view("<f8")[...] = values[:, source]
        return times


def _payload_layout(fmt: str, head: int, names: int) -> tuple[int, list[int]] | None:
    """For a payload format ``<{head}siI{names}s`` then doubles and pad bytes: the offset of the first double,
    and the slot (in doubles from there) of each double; None when it is not of that form or a pad is not a
    whole number of doubles."""
    items = [(int(count) if count else 1, code) for count, code in _STRUCT_ITEM.findall(fmt.lstrip("<"))]
    if items[:4] != [(head, "s"), (1, "i"), (1, "I"), (names, "s")]:
        return None
    first = head + 8 + names
    slots: list[int] = []
    at = 0
    for count, code in items[4:]:
        if code == "d":
            slots += range(at, at + count)
            at += count
        elif code == "x" and count % 8 == 0:
            at += count // 8
        else:
            return None
    return first, slots


class PoseRecorder:
    """Planar poses (stamp, x, y, yaw) in compact arrays: 32 bytes a pose.

    A pose counts once its stamp is in: every append puts x, y and yaw first and the stamp last, and the readers
    take ``len(stamps)`` poses, so an interruption (Ctrl-C) between the appends leaves no half pose behind."""

    def __init__(self) -> None:
        self.stamps = array("q")
        self.x = array("d")
        self.y = array("d")
        self.yaw = array("d")

    def add(self, stamp_ns: int, x: float, y: float, yaw: float) -> None:
        self._settle()
        self.x.append(x)
        self.y.append(y)
        self.yaw.append(yaw)
        self.stamps.append(stamp_ns)

    def extend(self, block: EstimateBlock) -> None:
        """The poses of a block of estimates (the same values as :meth:`add` of each)."""
        self._settle()
        stamps = np.ascontiguousarray(block.stamps, np.int64).tobytes()
        rows = block.rows
        for column, values in enumerate((self.x, self.y, self.yaw)):
            values.frombytes(np.ascontiguousarray(rows[:, column]).tobytes())
        self.stamps.frombytes(stamps)

    def _settle(self) -> None:
        """Drop what an interrupted append left of a pose without its stamp (x, y or yaw beyond the stamps)."""
        n = len(self.stamps)
        for values in (self.x, self.y, self.yaw):
            if len(values) > n:
                del values[n:]

    def add_odometry(self, odom: Odometry) -> None:
        self.add(odom.stamp_ns, odom.position[0], odom.position[1], yaw_from_quat(odom.orientation))

    def __len__(self) -> int:
        return len(self.stamps)

    def final_pose(self) -> dict[str, float] | None:
        if not self.stamps:
            return None
        last = len(self.stamps) - 1
        return {"x": self.x[last], "y": self.y[last], "yaw": self.yaw[last]}

    def trajectory(self) -> Trajectory:
        from omnifuse.metrics import Trajectory

        self._settle()
        return Trajectory.from_lists(self.stamps, self.x, self.y, self.yaw)


class TrajectorySink:
    """Keeps the estimated trajectory and the reference (where the log has one: Odometry or NavSatFix)."""

    input_roles = frozenset({ROLE_GROUND_TRUTH})  # omnifuse.runner.run hands it only these inputs
    inputs_in_any_order = True  # the reference and the estimates are kept apart: a log's runs pass over its inputs

    def __init__(self) -> None:
        from omnifuse.truth import TruthRecorder

        self.estimate = PoseRecorder()
        self.truth = TruthRecorder()
        e = self.estimate  # the arrays' appends, looked up once: on_estimate runs per estimate
        self._append = (e.stamps.append, e.x.append, e.y.append, e.yaw.append)

    def on_input(self, role: str, msg: Message) -> None:
        if role == ROLE_GROUND_TRUTH and isinstance(msg, (Odometry, NavSatFix)):
            self.truth.add(msg)

    def on_estimate(self, estimate: Estimate) -> None:
        stamps, xs, ys, yaws = self._append  # PoseRecorder.add, inline (the stamp last: a pose counts once it is in)
        e = self.estimate
        if len(e.x) != len(e.stamps):
            e._settle()
        xs(estimate.x)
        ys(estimate.y)
        yaws(estimate.yaw)
        stamps(estimate.stamp_ns)

    def on_estimates(self, block: EstimateBlock) -> None:
        self.estimate.extend(block)

    def close(self) -> None:
        pass
