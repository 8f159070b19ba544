"""Read an MCAP log by role: ``(role, message)`` in log-time order, streaming, recovering a damaged file.

::

    log = read_log("run.mcap", config.topics)        # opens, checks the topics, reads the summary
    vehicle = log.vehicle(args.vehicle)              # --vehicle, else the log's vehicle.toml attachment
    for role, msg in log.messages():                 # omnifuse.messages dataclasses
        ...
    log.loss                                         # what could not be read (after iterating)
    log.skipped                                      # channels present but not used: {topic: type}

Topics map to roles through :class:`omnifuse.config.Topics` (every topic remappable). A channel on a role's topic
with another message type is an error that names both; a log lacking the topics a command needs is an error
that lists the topics it has.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from itertools import chain, repeat
from operator import itemgetter
from pathlib import Path
from typing import Any

from mcap import records as mr

from omnifuse.config import Topics
from omnifuse.errors import OmnifuseError
from omnifuse.io.cdr import DECODERS, CdrError
from omnifuse.io.mcap_scan import Damage, LogIndex, McapWalker, Records
from omnifuse.io.ros2_types import (
    IMU,
    JOINT_STATE,
    MESSAGE_ENCODING,
    NAV_SAT_FIX,
    ODOMETRY,
    TF_MESSAGE,
    VEHICLE_ATTACHMENT,
    normalise_type_name,
)
from omnifuse.messages import (
    INPUT_ROLES,
    ROLE_ESTIMATE,
    ROLE_GROUND_TRUTH,
    ROLE_IMU,
    ROLE_JOINT_STATES,
    ROLE_TF,
    ROLE_TF_STATIC,
    ROLE_WHEEL_ODOM,
    Message,
)
from omnifuse.text import printable
from omnifuse.vehicle import Vehicle, load_vehicle, parse_vehicle

BATCH = 512
"""Messages per list of :meth:`LogReader.messages`' ``batches()`` at most: a chunk's messages decoded all at once
would stay alive together long enough for the garbage collector to walk them again and again (measured: 1.6x
the decoding time per message for a whole chunk of 3500, none for 128)."""

TYPE_OF_ROLE: dict[str, str] = {
    ROLE_JOINT_STATES: JOINT_STATE, ROLE_IMU: IMU, ROLE_WHEEL_ODOM: ODOMETRY, ROLE_GROUND_TRUTH: ODOMETRY,
    ROLE_ESTIMATE: ODOMETRY, ROLE_TF: TF_MESSAGE, ROLE_TF_STATIC: TF_MESSAGE,
}
"""The ROS 2 type a role's topic must carry (its usual one, named in errors)."""

OTHER_TYPES_OF_ROLE: dict[str, tuple[str, ...]] = {ROLE_GROUND_TRUTH: (NAV_SAT_FIX,)}
"""Further types a role accepts: a position-only reference (GPS) as the ground truth."""


def accepts(role: str, ros_type: str) -> bool:
    """Whether a channel of ``ros_type`` can play ``role``."""
    return ros_type == TYPE_OF_ROLE[role] or ros_type in OTHER_TYPES_OF_ROLE.get(role, ())


@dataclass
class LossReport:
    """What could not be read from a log: counts as far as the file's own indexes allow."""

    damaged: bool = False
    chunks_damaged: int = 0
    bytes_lost: int = 0
    messages_lost: int | None = 0          # exact; None when unknowable (see the estimate)
    messages_lost_estimate: int = 0
    undecodable: int = 0                   # messages whose bytes did not decode as their type
    summary_missing: bool = False
    problems: list[str] = field(default_factory=list)

    @staticmethod
    def from_index(index: LogIndex, read: int, undecodable: int = 0) -> LossReport:
        """Sum up a walk's damage; ``read`` is how many messages (all channels) were read."""
        damage: list[Damage] = index.damage
        report = LossReport(undecodable=undecodable)
        report.summary_missing = not index.has_summary
        report.chunks_damaged = sum(1 for d in damage if d.chunk)
        report.bytes_lost = sum(d.length for d in damage)
        report.damaged = bool(damage) or undecodable > 0
        report.problems = [d.what for d in damage[:10]] + ([f"... and {len(damage) - 10} more"]
                                                             if len(damage) > 10 else [])
        exact = [d.messages_lost for d in damage if d.chunk]
        if index.statistics is not None:
            report.messages_lost = max(0, index.statistics.message_count - read)
        elif any(m is None for m in exact):
            report.messages_lost = None
        else:
            report.messages_lost = sum(m or 0 for m in exact)
        if report.messages_lost is not None:
            report.messages_lost += undecodable
        estimates = sum(d.messages_lost_estimate if d.messages_lost is None else d.messages_lost
                        for d in damage if d.chunk)
        report.messages_lost_estimate = (report.messages_lost if report.messages_lost is not None
                                         else estimates + undecodable)
        return report

    @property
    def lost_anything(self) -> bool:
        return self.chunks_damaged > 0 or self.undecodable > 0 or bool(self.messages_lost) or self.bytes_lost > 0

    def warning(self, path: str) -> str | None:
        """One line for stderr, or None when nothing was lost."""
        if not self.damaged:
            return None
        if not self.lost_anything:
            return f"{path}: damaged but no messages lost ({'; '.join(self.problems[:2])})"
        lost = (f"{self.messages_lost} messages lost" if self.messages_lost is not None
                else f"at least {self.messages_lost_estimate} messages lost (estimated from sizes)")
        parts = [lost, f"{self.chunks_damaged} chunk(s) damaged", f"{self.bytes_lost} bytes unreadable"]
        if self.undecodable:
            parts.append(f"{self.undecodable} messages did not decode")
        return f"{path}: damaged log: {', '.join(parts)} ({self.problems[0] if self.problems else ''})"

    def to_dict(self) -> dict[str, Any]:
        return {
            "damaged": self.damaged, "chunks_damaged": self.chunks_damaged, "bytes_lost": self.bytes_lost,
            "messages_lost": self.messages_lost, "messages_lost_estimate": self.messages_lost_estimate,
            "undecodable": self.undecodable, "summary_missing": self.summary_missing, "problems": self.problems,
            "messages_lost_exact": self.messages_lost is not None,
        }


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """One channel of a log: its topic, ROS type, message count (None if unknown yet) and role (None: unused)."""

    id: int
    topic: str
    type: str
    encoding: str
    count: int | None
    role: str | None


class LogReader:
    """A log opened for reading by role; see the module docstring. Use :func:`read_log` to open one."""

    def __init__(self, path: str | Path, topics: Topics | None = None, roles: Iterable[str] = INPUT_ROLES) -> None:
        self.path = str(path)
        self.topics = topics if topics is not None else Topics()
        self.roles = tuple(roles)
        self._walker = McapWalker(path)
        self.index = self._walker.index
        self.loss: LossReport = LossReport()
        self.messages_read = 0
        if not self.index.has_summary:
            # No summary (a truncated or unfinished file): walk it once to learn its channels and attachments.
            for _ in self._walker.messages(lambda _channel: False):
                pass
            self.loss = LossReport.from_index(self.index, sum(self.index.message_counts.values()))
        self._type_of_channel: dict[int, str] = {}
        self._role_of_channel = self._map_roles()

    # ------------------------------------------------------------------------------------------------ channels
    def _map_roles(self) -> dict[int, str]:
        out: dict[int, str] = {}
        wanted = {getattr(self.topics, role): role for role in self.roles}
        for channel in self.index.channels.values():
            role = wanted.get(channel.topic)
            if role is None:
                continue
            ros_type = normalise_type_name(self.index.schema_name(channel.id))
            if not accepts(role, ros_type) or channel.message_encoding != MESSAGE_ENCODING:
                expected = " or ".join((TYPE_OF_ROLE[role], *OTHER_TYPES_OF_ROLE.get(role, ())))
                raise OmnifuseError(
                    f"{self.path}: topic {printable(channel.topic)} ({role}) carries "
                    f"{printable(ros_type) or 'no schema'} ({printable(channel.message_encoding)}); "
                    f"omnifuse expects {expected} (cdr). "
                    f"Remap with --topic {role}=/other/topic")
            out[channel.id] = role
            self._type_of_channel[channel.id] = ros_type
        return out

    def channels(self) -> list[ChannelInfo]:
        """Every channel, in id order, with its message count where known."""
        counts = self._counts()
        return [ChannelInfo(c.id, c.topic, normalise_type_name(self.index.schema_name(c.id)), c.message_encoding,
                            counts.get(c.id) if counts is not None else None, self._role_of_channel.get(c.id))
                for c in sorted(self.index.channels.values(), key=lambda c: c.id)]

    def _counts(self) -> dict[int, int] | None:
        if self.index.walked:
            return self.index.message_counts
        if self.index.statistics is not None:
            return dict(self.index.statistics.channel_message_counts)
        return None

    @property
    def roles_present(self) -> set[str]:
        return set(self._role_of_channel.values())

    @property
    def skipped(self) -> dict[str, str]:
        """Channels present but not used: {topic: ROS type}."""
        return {c.topic: c.type for c in self.channels() if c.role is None}

    def require(self, *roles: str, any_of: Iterable[str] = ()) -> None:
        """Raise an error naming the log's topics unless it has every role in ``roles`` and one of ``any_of``."""
        missing = [r for r in roles if r not in self.roles_present]
        options = tuple(any_of)
        if options and not self.roles_present.intersection(options):
            missing.append(" or ".join(options))
        if not missing:
            return
        wanted = ", ".join(
            " or ".join(f"{getattr(self.topics, r)} ({TYPE_OF_ROLE[r].rsplit('/', 1)[-1]})" for r in m.split(" or "))
            for m in missing)
        have = ", ".join(f"{printable(c.topic)} ({printable(c.type)})" for c in self.channels()) or "no channels at all"
        roles_hint = " ".join(f"--topic {m.split(' or ')[0]}=/your/topic" for m in missing)
        raise OmnifuseError(f"{self.path}: no {wanted} in this log; it has: {have}. Remap with {roles_hint}")

    # -------------------------------------------------------------------------------------------- attachments
    @property
    def vehicle_toml(self) -> str | None:
        for attachment in self.index.attachments:
            if attachment.name == VEHICLE_ATTACHMENT:
                return attachment.data.decode("utf-8", "replace")
        return None

    def vehicle(self, override: str | Path | None = None) -> Vehicle:
        """``--vehicle`` when given, else the log's ``vehicle.toml`` attachment (else an error saying so)."""
        if override is not None:
            return load_vehicle(override)
        text = self.vehicle_toml
        if text is None:
            raise OmnifuseError(f"{self.path}: has no {VEHICLE_ATTACHMENT} attachment; pass --vehicle V.toml")
        return parse_vehicle(text, f"{self.path}:{VEHICLE_ATTACHMENT}")

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self.index.metadata}

    @property
    def attachments(self) -> list[mr.Attachment]:
        return list(self.index.attachments)

    # ------------------------------------------------------------------------------------------------ messages
    def messages(self) -> MessageStream:
        """``(role, message)`` for every readable message of a mapped topic, in log-time order.

        Memory stays bounded (one chunk or two at a time). Afterwards :attr:`loss` says what was lost. The
        stream iterates message by message, or list by list with its ``batches()`` (:func:`omnifuse.runner.run`
        takes them so).
        """
        wanted = [False]  # set by MessageStream.batches: the lists carry the bulk decoder's columns from then on
        return MessageStream(self._batches(wanted), wanted)

    def _batches(self, wanted: list[bool] | None = None) -> Iterator[list[tuple[str, Message]]]:
        role_of = self._role_of_channel
        route = {cid: (role, DECODERS[self._type_of_channel[cid]]) for cid, role in role_of.items()}
        roles = {cid: role for cid, (role, _) in route.items()}
        decoders = {cid: decode for cid, (_, decode) in route.items()}
        decode_batch = _BatchDecoder(roles, decoders, self._type_of_channel, wanted)
        columns = decode_batch.wanted
        undecodable = 0
        read = 0
        for whole in self._walker.tables(lambda c: c.id in role_of):
            size = len(whole)
            for at in range(0, size, BATCH):
                records = whole[at:at + BATCH] if size > BATCH else whole
                read += len(records)
                batch = None
                try:  # the common case: every message of the batch decodes, many at once where they can
                    if type(records) is list:  # loose messages (a file without chunks), as the walker's batches
                        batch = records
                        out = decode_batch(batch)
                    elif columns[0] and size >= 16:
                        out = decode_batch.records(records)
                    else:
                        batch = records.tuples()
                        out = decode_batch(batch)
                except (CdrError, struct.error, ValueError, IndexError):
                    # one does not: again one by one, dropping those that do not (the decoders are pure)
                    out = []
                    for _log_time, channel_id, data in batch if batch is not None else records.tuples():
                        role, decode = route[channel_id]
                        try:
                            msg = decode(data)
                        except (CdrError, struct.error, ValueError, IndexError):
                            undecodable += 1
                            read -= 1
                            continue
                        out.append((role, msg))
                if out:
                    yield out
        self.messages_read = read
        self.loss = LossReport.from_index(self.index, sum(self.index.message_counts.values()), undecodable)

    def close(self) -> None:
        self._walker.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _BatchDecoder:
    """``[(role, message)]`` of a list of raw messages, in its order: the IMU's and joint states' of each channel
    many at once (:mod:`omnifuse.io.cdr_bulk`), where their layout repeats; the rest, and any whose bytes the bulk
    decoder does not take, one by one."""

    def __init__(self, roles: dict[int, str], decoders: dict[int, Callable[[Any], Message]],
                 types: dict[int, str], wanted: list[bool] | None = None) -> None:
        self.roles, self.decoders = roles, decoders
        self.wanted = wanted if wanted is not None else [False]  # [True]: with columns (cdr_bulk.Columns)
        self.bulk: dict[int, Callable[..., Any]] = {}
        self.role_at: Any = None
        if any(types[cid] in (IMU, JOINT_STATE) for cid in roles):
            from omnifuse.io import cdr_bulk  # numpy: only for a log that has them

            self.bulk = {cid: cdr_bulk.decode_imus if types[cid] == IMU else cdr_bulk.decode_joint_states
                         for cid in roles if types[cid] in (IMU, JOINT_STATE)}
            self.groups = {cid: cdr_bulk.imu_group if types[cid] == IMU else cdr_bulk.joint_group
                           for cid in roles if types[cid] in (IMU, JOINT_STATE)}
            self.np = cdr_bulk.np
            self.cdr_bulk = cdr_bulk

    def __call__(self, batch: list[tuple[int, int, Any]]) -> list[tuple[str, Message]]:
        roles, decoders = self.roles, self.decoders
        channels = list(map(_CHANNEL, batch))
        kinds = set(channels)
        if len(batch) < 16 or not any(cid in self.bulk for cid in kinds):
            return [(roles[cid], decoders[cid](data)) for _t, cid, data in batch]
        if not self.wanted[0]:
            return self._plain(batch, channels, kinds)
        cdr_bulk = self.cdr_bulk
        columns = cdr_bulk.Columns(len(batch))
        group_of = self.groups
        if len(kinds) == 1:
            (cid,) = kinds
            datas = list(map(_DATA, batch))
            group = group_of[cid](datas) if cid in group_of else None
            if group is None:
                return cdr_bulk.Batch.of(list(zip(repeat(roles[cid]), map(decoders[cid], datas), strict=False)),
                                         columns)
            got: dict[str, Any] = {}
            group.columns(got)
            columns.put(roles[cid], slice(None), got)
            return cdr_bulk.Batch(len(batch), columns, roles[cid], None, [(roles[cid], group, None)])
        np = self.np
        ids = np.array(channels)
        objects = np.empty(len(batch), dtype=object)
        groups = []
        for cid in kinds:
            at = np.flatnonzero(ids == cid)
            datas = list(map(_DATA, map(batch.__getitem__, at.tolist())))
            group = group_of[cid](datas) if cid in group_of else None
            if group is None:
                objects[at] = list(map(decoders[cid], datas))
            else:
                got = {}
                group.columns(got)
                columns.put(roles[cid], at, got)
                groups.append((roles[cid], group, at))
        return cdr_bulk.Batch(len(batch), columns, list(map(roles.__getitem__, channels)), objects, groups)

    def records(self, records: Records) -> list[tuple[str, Message]]:
        """:meth:`__call__` with the columns of ``records`` (:class:`omnifuse.io.mcap_scan.Records`): the same list,
        the bulk-decoded channels' bytes gathered from the chunks by numpy rather than sliced out one by one."""
        size = len(records)
        if size < 16 or not self.bulk:
            return self(records.tuples())
        np = self.np
        ids = records.channels
        first_id = int(ids[0])
        other = ids != first_id
        if not other.any():
            order = [first_id]
        else:  # the channels in the order first met: the set below is the same set as __call__'s
            second = int(ids[other.argmax()])
            if (other & (ids != second)).any():
                found, first = np.unique(ids, return_index=True)
                order = found[np.argsort(first)].tolist()
            else:
                order = [first_id, second]
        kinds = set(order)
        if not any(cid in self.bulk for cid in kinds):
            return self(records.tuples())
        roles, decoders = self.roles, self.decoders
        cdr_bulk = self.cdr_bulk
        columns = cdr_bulk.Columns(size)
        group_of = self.groups
        if len(kinds) == 1:
            cid = first_id
            group = group_of[cid]((), records) if cid in group_of else None
            if group is None:
                return cdr_bulk.Batch.of(list(zip(repeat(roles[cid]), map(decoders[cid], records.datas()),
                                                  strict=False)), columns)
            got: dict[str, Any] = {}
            group.columns(got)
            columns.put(roles[cid], slice(None), got)
            return cdr_bulk.Batch(size, columns, roles[cid], None, [(roles[cid], group, None)])
        objects = np.empty(size, dtype=object)
        groups = []
        for cid in kinds:
            at = np.flatnonzero(ids == cid)
            mine = records.taken(at, bytes_only=True)
            group = group_of[cid]((), mine) if cid in group_of else None
            if group is None:
                objects[at] = list(map(decoders[cid], mine.datas()))
            else:
                got = {}
                group.columns(got)
                columns.put(roles[cid], at, got)
                groups.append((roles[cid], group, at))
        role_at = self.role_at
        if role_at is None:  # channel id -> role, for a whole list at once
            role_at = self.role_at = np.empty(max(roles) + 1, dtype=object)
            for cid, role in roles.items():
                role_at[cid] = role
        return cdr_bulk.Batch(size, columns, role_at[ids].tolist(), objects, groups)

    def _plain(self, batch: list[tuple[int, int, Any]], channels: list[int], kinds: set[int]) -> list[
            tuple[str, Message]]:
        """:meth:`__call__` without the columns (a stream read message by message)."""
        roles, decoders = self.roles, self.decoders
        if len(kinds) == 1:
            (cid,) = kinds
            datas = list(map(_DATA, batch))
            msgs = self.bulk[cid](datas) if cid in self.bulk else None
            if msgs is None:
                msgs = list(map(decoders[cid], datas))
            return list(zip(repeat(roles[cid]), msgs, strict=False))
        np = self.np
        ids = np.array(channels)
        out = np.empty(len(batch), dtype=object)
        for cid in kinds:
            at = np.flatnonzero(ids == cid)
            datas = list(map(_DATA, map(batch.__getitem__, at.tolist())))
            msgs = self.bulk[cid](datas) if cid in self.bulk else None
            if msgs is None:
                msgs = list(map(decoders[cid], datas))
            out[at] = msgs
        return list(zip(map(roles.__getitem__, channels), out.tolist(), strict=True))


_CHANNEL = itemgetter(1)
_DATA = itemgetter(2)


class MessageStream:
    """:meth:`LogReader.messages`: an iterator of ``(role, message)``, read list by list underneath.

    Iterating it (or ``next``) gives the messages one by one; :meth:`batches` gives the same messages as lists
    (a chunk's or less), for a consumer that loops over each list itself (no iterator step per message). Both
    draw on the same reading: :meth:`batches` after some ``next`` calls starts with the rest of the list those
    took from, so a stream that was peeked at and then handed on loses nothing."""

    __slots__ = ("_batches", "_it", "_messages", "_wanted")

    def __init__(self, batches: Iterator[list[tuple[str, Message]]], wanted: list[bool] | None = None) -> None:
        self._batches = batches
        self._wanted = wanted
        self._it: Iterator[tuple[str, Message]] = iter(())  # the current list's iterator: where iterating stands
        self._messages = self._walk()

    def _walk(self) -> Iterator[tuple[str, Message]]:
        for current in self._batches:
            self._it = it = iter(current)
            yield from it

    def __iter__(self) -> Iterator[tuple[str, Message]]:
        return self._messages

    def __next__(self) -> tuple[str, Message]:
        return next(self._messages)

    def batches(self) -> Iterator[list[tuple[str, Message]]]:
        """The messages not yet taken, list by list (a list is never empty); decoded in bulk, a list is a
        :class:`omnifuse.io.cdr_bulk.Batch`: it carries the decoder's columns (``columns``:
        :class:`omnifuse.io.cdr_bulk.Columns`, for the replay's run loop) and makes its IMU and joint-state messages
        when they are read (indexing, iterating, slicing: the same pairs as a list of them)."""
        if self._wanted is not None:
            self._wanted[0] = True
        rest = list(self._it)  # what ``next`` left of its list
        self._it = iter(())
        return chain((rest,), self._batches) if rest else self._batches


def read_log(path: str | Path, topics: Topics | None = None, roles: Iterable[str] = INPUT_ROLES) -> LogReader:
    """Open ``path`` for reading by role (the interface of docs/contract.md); see :class:`LogReader`."""
    return LogReader(path, topics, roles)
