"""Measurement-time ordering: where time is admitted. A bounded reordering window, plausibility of stamps, and
what to do with what does not fit.

Measurements are held until the newest stamp seen is ``window_ns`` past them, then released in stamp order
(ties by role rank, then arrival, so the order never depends on arrival within the window). What arrives
older than the last released stamp (by up to ``jump_ns``) is *too late* (dropped, counted); the same
(role, stamp) twice is a *duplicate* (dropped, counted).

The clock. A stamp more than ``jump_ns`` ahead of the newest accepted stamp, or behind the last released one,
is implausible: it is never integrated, so one bad stamp cannot drag the filter's clock. It is held as a
*candidate* (:mod:`omnifuse.estimator.clock`). :data:`JUMP_CONFIRM` mutually consistent candidates (linked by
gaps of at most ``jump_ns``) from at least two streams (one, if only one stream is sending) confirm that time
itself jumped, as when a log restarts or a clock is set:

- backward: the queue is flushed and time restarts from them (``TIME_RESET``; the caller keeps its state but
  restarts its clock);
- forward: they are admitted, and the caller predicts across the gap as it would across any silence;
- at the start, nothing is admitted before the first consistent candidates (of any one stream) confirm a
  clock, so a first message stamped far off does not set it.

Candidates never confirmed are dropped: far in the past they count as ``too_late``, ahead as
``future_stamps``. A stream whose stamps stay off the clock by a steady offset while the other streams are
accepted runs on a different clock (joint states in boot time, the IMU in wall time): from then on its
messages are dropped as ``other_clock`` (until its stamps fit the clock again), and :attr:`clock_mismatch`
and :attr:`warnings` say so; replay turns that into an error (:meth:`ReorderQueue.clock_error`). Nothing here
raises.
"""

from __future__ import annotations

from bisect import insort
from collections import deque
from collections.abc import Sequence
from typing import Any

from omnifuse.estimator.clock import JUMP_CONFIRM, MISMATCH_CONFIRM, Candidate, CandidatePool, StreamClocks

TIME_RESET = "__time_reset__"  # the pseudo-role that marks a restarted clock
_RECENT = 256  # per role: how many released stamps are remembered to spot duplicates

__all__ = ["JUMP_CONFIRM", "MISMATCH_CONFIRM", "TIME_RESET", "ReorderQueue"]


class _Lane:
    """One stream's stamps for spotting duplicates: those held and its last :data:`_RECENT` released (one set),
    the released ones oldest first (which stamp leaves the set next), and its rank in the tie-break order.

    :meth:`ReorderQueue.push`'s inline path only appends what it releases; :meth:`settle` then takes the oldest
    out of the set, as each release would have, before the set is next read or grows by a stamp that could be
    among them (:meth:`ReorderQueue.push` says why its own stamps cannot)."""

    __slots__ = ("known", "rank", "released")

    def __init__(self, rank: int) -> None:
        self.known: set[int] = set()
        self.released: list[int] = []
        self.rank = rank

    def settle(self) -> None:
        """Take the stamps released before the last :data:`_RECENT` out of the set, in one go: the same set as
        one at a time, as the stamps added since are none of them."""
        released = self.released
        excess = len(released) - _RECENT
        if excess > 0:
            self.known.difference_update(released[:excess])
            del released[:excess]


class ReorderQueue:
    """Holds ``(stamp_ns, role, msg)`` for up to ``window_ns`` of measurement time."""

    def __init__(self, window_ns: int, jump_ns: int, role_order: tuple[str, ...] = ()) -> None:
        self.window_ns = max(0, int(window_ns))
        self.jump_ns = max(1, int(jump_ns))
        self._ahead_ns = self.jump_ns + self.window_ns  # a stamp further ahead of the newest is implausible
        # held measurements as (stamp, role rank, arrival, role, msg, lane), sorted by the first three (arrival is
        # unique, so the rest is never compared): in-order arrivals append, released from the front
        self._held: deque[tuple[int, int, int, str, Any, _Lane]] = deque()
        # or, while not None, the held measurements as the replay's run loop left them: its object's ``held()``
        # makes the entries (and their messages) when the queue next reads them (:meth:`_undefer`)
        self._deferred: Any = None
        self._rank = {r: i for i, r in enumerate(role_order)}
        self._seq = 0
        # per role accepted since the clock (re)started: what spots its duplicates (see _Lane)
        self._lanes: dict[str, _Lane] = {}
        self._pool = CandidatePool(self.jump_ns)
        self._streams = StreamClocks(self.jump_ns)
        self.newest_ns: int | None = None
        self.released_ns: int | None = None
        self.counts = {"reordered": 0, "too_late": 0, "duplicates": 0, "backward_jumps": 0, "clock_set_forward": 0,
                       "future_stamps": 0, "other_clock": 0, "streams_on_other_clocks": 0}
        self.warnings: list[str] = []

    def __len__(self) -> int:
        if self._deferred is not None:
            self._undefer()
        return len(self._held)

    def _undefer(self) -> None:
        """The held measurements a run loop left deferred (:attr:`_deferred`) made into :attr:`_held`'s entries,
        before anything reads or changes the window: each method that does calls it first. Interrupted, it leaves
        them deferred (``held()`` makes the same entries again: its messages are made once and kept)."""
        self._held = self._deferred.held()
        self._deferred = None

    @property
    def clock_mismatch(self) -> dict[str, float]:
        """Streams found on a different clock: role -> its offset from the filter's clock [s]."""
        return self._streams.mismatch_s

    def clock_error(self) -> str | None:
        """One line naming the streams on a different clock (None if there is none)."""
        return self._streams.error_line()

    def push(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        """Add one measurement; returns what the window releases, in stamp order.

        When a backward jump restarts time, the list holds the flushed old measurements, then
        ``(stamp, TIME_RESET, None)``, then anything from the new time base.

        The common case is inline here, as it runs per message: a stream with a lane (accepted since time
        (re)started), stamped at or after the newest stamp, within the plausible range, not a duplicate. Every
        stamp a lane knows or released is at most ``newest_ns`` (both restart together), so only a stamp equal
        to the newest can be a duplicate, and a later one is none of the stamps its lane has yet to settle.
        What it does is what :meth:`_place` and :meth:`_insert` do, which handle every case and are the
        reference (tests/estimator/test_ordering.py runs hostile streams through both and compares).
        """
        if self._deferred is not None:
            self._undefer()
        streams = self._streams
        pushes = streams.pushes = streams.pushes + 1  # StreamClocks.seen, inline
        streams.seen_at[role] = pushes
        newest = self.newest_ns
        lane = self._lanes.get(role)
        if lane is None or newest is None or not newest <= stamp_ns <= newest + self._ahead_ns:
            return self._place(stamp_ns, role, msg, lane)
        known = lane.known
        if stamp_ns == newest:
            if len(lane.released) > _RECENT:
                lane.settle()
            if stamp_ns in known:
                return self._place(stamp_ns, role, msg, lane)
        mismatch = streams.mismatch_s
        if mismatch and role in mismatch:
            streams.readmit(role)
        runs = streams.runs  # StreamClocks.accepted, inline (the role is among accepted_roles: it has a lane)
        if runs:
            streams.accepted_total += 1
            if role in runs:
                del runs[role]
        self.newest_ns = stamp_ns
        held = self._held
        seq = self._seq
        self._seq = seq + 1
        rank = lane.rank
        key = (stamp_ns, rank, seq, role, msg, lane)
        # every held stamp is at most the newest: a later one goes last; one equal to it goes before the held ones
        # of that stamp with a higher rank (a suffix: where insort would put it)
        if stamp_ns > newest or not held:
            held.append(key)
        else:
            at = len(held)
            while at and held[at - 1][0] == stamp_ns and held[at - 1][1] > rank:
                at -= 1
            held.insert(at, key)
        known.add(stamp_ns)
        if len(lane.released) > 2 * _RECENT:  # bounded: its releases happen between its own pushes
            lane.settle()
        limit = stamp_ns - self.window_ns
        if held[0][0] > limit:
            return []
        # release: _pop, inline, the lanes settled later; mostly one measurement
        stamp, _, _, r, m, owner = held.popleft()
        owner.released.append(stamp)
        if held and held[0][0] > limit:
            self.released_ns = stamp
            return [(stamp, r, m)]
        out = [(stamp, r, m)]
        while held and held[0][0] <= limit:
            stamp, _, _, r, m, owner = held.popleft()
            owner.released.append(stamp)
            out.append((stamp, r, m))
        self.released_ns = stamp
        return out

    def push_run(self, items: Sequence[tuple[str, Any]], start: int, stop: int,
                 admit: dict[str, Any]) -> tuple[list[tuple[int, str, Any]], int]:
        """:meth:`push` of ``items[start:stop]`` (``(role, msg)`` pairs, the stamp read from ``msg.stamp_ns``) for as
        long as each is :meth:`push`'s inline case and passes admission; returns what the window released (in
        order) and the index of the first item not taken (``stop`` when all were).

        ``admit`` maps a role to its admission (:class:`omnifuse.estimator.pipeline.Pipeline`'s): an object with
        ``expected`` (the type its messages must have: exactly, a subclass is left to the caller) and ``received``
        (counted up for every item taken). An item is taken when its role is in ``admit``, its message of that type,
        its stamp an ``int`` (not a bool) at or after the newest stamp, at least 0 and within the plausible range,
        its role has a lane and it is no duplicate: exactly the arrivals :meth:`push` handles inline, with the
        same effect, so pushing the items taken one by one would leave the queue in the same state and release the
        same. The first item that is anything else stops the run: the caller hands it to the generic path (one
        :meth:`push`) and may go on from the next. The queue's state stays in locals over the run (the replay's
        per-message cost); tests/estimator/test_ordering.py compares it with :meth:`push` on hostile streams.
        """
        newest = self.newest_ns
        if newest is None or newest < 0 or start >= stop:
            return [], start
        if self._deferred is not None:
            self._undefer()
        streams = self._streams
        seen_at = streams.seen_at
        pushes = streams.pushes
        lanes = self._lanes
        held = self._held
        top = newest + self._ahead_ns
        window = self.window_ns
        seq = self._seq
        released_ns = self.released_ns
        mismatch = streams.mismatch_s  # the same dicts over the run (readmit pops, restart clears: never replaced)
        runs = streams.runs
        out: list[tuple[int, str, Any]] = []
        i = start
        while i < stop:
            role, msg = items[i]
            admission = admit.get(role)
            if admission is None or type(msg) is not admission.expected:
                break
            stamp = msg.stamp_ns
            if type(stamp) is not int or not newest <= stamp <= top:
                break
            lane = lanes.get(role)
            if lane is None:
                break
            known = lane.known
            if stamp == newest:
                if len(lane.released) > _RECENT:
                    lane.settle()
                if stamp in known:
                    break
            # taken: Pipeline.push's count, then push's inline path
            admission.received += 1
            pushes += 1
            seen_at[role] = pushes
            if mismatch and role in mismatch:
                streams.readmit(role)
            if runs:
                streams.accepted_total += 1
                if role in runs:
                    del runs[role]
            rank = lane.rank
            key = (stamp, rank, seq, role, msg, lane)
            seq += 1
            if stamp > newest or not held:
                held.append(key)
                if stamp > newest:
                    newest = stamp
                    top = stamp + self._ahead_ns
            else:
                at = len(held)
                while at and held[at - 1][0] == stamp and held[at - 1][1] > rank:
                    at -= 1
                held.insert(at, key)
            known.add(stamp)
            if len(lane.released) > 2 * _RECENT:
                lane.settle()
            limit = stamp - window
            while held and held[0][0] <= limit:
                s, _, _, r, m, owner = held.popleft()
                owner.released.append(s)
                out.append((s, r, m))
                released_ns = s
            i += 1
        streams.pushes = pushes
        self.newest_ns = newest
        self._seq = seq
        self.released_ns = released_ns
        return out, i

    def _push_generic(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        """:meth:`push` without its inline case: every measurement through :meth:`_place` (the reference the
        tests compare :meth:`push` with)."""
        if self._deferred is not None:
            self._undefer()
        self._streams.seen(role)
        return self._place(stamp_ns, role, msg, self._lanes.get(role))

    def _place(self, stamp_ns: int, role: str, msg: Any, lane: _Lane | None) -> list[tuple[int, str, Any]]:
        """Every case of :meth:`push` after its arrival is noted: a duplicate, the clock's candidates, too late, or
        into the window. ``lane``: the role's, if it has one."""
        streams = self._streams
        if lane is not None:
            lane.settle()
            if stamp_ns in lane.known:
                self.counts["duplicates"] += 1
                return []
        newest = self.newest_ns
        if newest is None:
            return self._candidate(stamp_ns, role, msg)
        floor = (self.released_ns if self.released_ns is not None else newest - self.window_ns) - self.jump_ns
        # ahead: by more than the jump, plus the window by which the newest stamp can lag behind the stream
        if stamp_ns > newest + self._ahead_ns or stamp_ns < floor:
            if role in streams.mismatch_s:
                self.counts["other_clock"] += 1
                streams.off_clock(role, stamp_ns - newest)
                return []
            return self._candidate(stamp_ns, role, msg)
        if self.released_ns is not None and stamp_ns < self.released_ns:
            self.counts["too_late"] += 1
            return []
        if role in streams.mismatch_s:
            streams.readmit(role)
        return self._insert(stamp_ns, role, msg)

    # --- the clock ---------------------------------------------------------------------------------------

    def _count_dropped(self, dropped: list[Candidate]) -> None:
        for stamp, _, _, ahead in dropped:
            if ahead if ahead is not None else self.newest_ns is None or stamp > self.newest_ns:
                self.counts["future_stamps"] += 1
            else:
                self.counts["too_late"] += 1

    def _candidate(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        newest = self.newest_ns
        self._count_dropped(self._pool.add(stamp_ns, role, msg, None if newest is None else stamp_ns > newest))
        if newest is not None and self._streams.off_clock(role, stamp_ns - newest):
            removed = self._pool.remove_role(role)
            self.counts["other_clock"] += len(removed)
            self.counts["streams_on_other_clocks"] = len(self._streams.mismatch_s)
            self.warnings.append(self._streams.warning(role))
            return []
        # a jump needs two streams when two are running (one alone is a bad stamp or another clock); the start
        # takes the first consistent group
        needed = min(2, self._streams.recent_roles()) if newest is not None else 1
        cluster, rest = self._pool.confirmed(stamp_ns, needed)
        if not cluster:
            return []
        cluster.sort(key=lambda c: (c[0], self._rank.get(c[1], 99)))
        out: list[tuple[int, str, Any]] = []
        if newest is not None and stamp_ns < newest:
            self.counts["backward_jumps"] += 1
            out = self._flush()
            self._lanes.clear()  # nothing is held after the flush: these are released stamps only
            self.newest_ns = None
            self.released_ns = None
            self._streams.restart()
            out.append((cluster[0][0], TIME_RESET, None))
        elif newest is not None:
            self.counts["clock_set_forward"] += 1
        for c_stamp, c_role, c_msg, _ in cluster:
            if self._is_held(c_role, c_stamp):
                self.counts["duplicates"] += 1
                continue
            out.extend(self._insert(c_stamp, c_role, c_msg))
        self._count_dropped(rest)  # against the clock just confirmed
        return out

    # --- the window --------------------------------------------------------------------------------------

    def _is_held(self, role: str, stamp_ns: int) -> bool:
        """``(role, stamp_ns)`` is in the window now (a candidate confirmed twice is a duplicate)."""
        lane = self._lanes.get(role)
        if lane is None:
            return False
        lane.settle()
        return stamp_ns in lane.known and any(h[0] == stamp_ns and h[3] == role for h in self._held)

    def _insert(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        out: list[tuple[int, str, Any]] = []
        if self.newest_ns is None or stamp_ns >= self.newest_ns:
            self.newest_ns = stamp_ns
        else:
            self.counts["reordered"] += 1
        self._streams.accepted(role)
        lane = self._lanes.get(role)
        if lane is None:
            lane = self._lanes[role] = _Lane(self._rank.get(role, 99))
        lane.settle()
        held = self._held
        key = (stamp_ns, lane.rank, self._seq, role, msg, lane)
        if not held or key > held[-1]:
            held.append(key)
        else:
            insort(held, key)
        self._seq += 1
        lane.known.add(stamp_ns)
        limit = self.newest_ns - self.window_ns
        while held and held[0][0] <= limit:
            out.append(self._pop())
        return out

    def _pop(self) -> tuple[int, str, Any]:
        stamp, _, _, role, msg, lane = self._held.popleft()
        lane.released.append(stamp)
        lane.settle()
        self.released_ns = stamp
        return stamp, role, msg

    def _flush(self) -> list[tuple[int, str, Any]]:
        out = []
        while self._held:
            out.append(self._pop())
        return out

    def drain(self) -> list[tuple[int, str, Any]]:
        """Release everything still held, in stamp order (unconfirmed candidates are dropped, counted).

        A stream too short to confirm a clock at all (fewer than :data:`JUMP_CONFIRM` messages) releases its
        largest consistent group."""
        if self._deferred is not None:
            self._undefer()
        out: list[tuple[int, str, Any]] = []
        if self.newest_ns is None:
            cluster, rest = self._pool.largest()
            self._count_dropped(rest)
            for c_stamp, c_role, c_msg, _ in sorted(cluster, key=lambda c: (c[0], self._rank.get(c[1], 99))):
                if self._is_held(c_role, c_stamp):
                    self.counts["duplicates"] += 1
                    continue
                out.extend(self._insert(c_stamp, c_role, c_msg))
        else:
            self._count_dropped(self._pool.take_all())
        out.extend(self._flush())
        return out
