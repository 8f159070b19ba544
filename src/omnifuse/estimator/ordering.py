"""Measurement-time ordering: a bounded reordering window, and what to do with what does not fit.

Measurements are held until the newest stamp seen is ``window_ns`` past them, then released in stamp order
(ties by role rank, then arrival, so the order never depends on arrival within the window). What arrives
older than the last released stamp is *too late* (dropped, counted); the same (role, stamp) twice is a
*duplicate* (dropped, counted); three messages in a row more than ``jump_ns`` older than the last released
one are a *backward time jump* (a restarted clock or a looped log): the queue is flushed and time restarts
from them (the caller keeps its state but restarts its clock); one or two such stray messages are too late.
Nothing here raises.
"""

from __future__ import annotations

import heapq
from collections import deque
from typing import Any

TIME_RESET = "__time_reset__"  # the pseudo-role that marks a restarted clock
JUMP_CONFIRM = 3  # consecutive messages far in the past that make a backward time jump (fewer: too late)
_RECENT = 256  # per role: how many released stamps are remembered to spot duplicates


class ReorderQueue:
    """Holds ``(stamp_ns, role, msg)`` for up to ``window_ns`` of measurement time."""

    def __init__(self, window_ns: int, jump_ns: int, role_order: tuple[str, ...] = ()) -> None:
        self.window_ns = max(0, int(window_ns))
        self.jump_ns = max(1, int(jump_ns))
        self._heap: list[tuple[int, int, int, str, Any]] = []
        self._rank = {r: i for i, r in enumerate(role_order)}
        self._seq = 0
        self._queued_keys: set[tuple[str, int]] = set()
        self._recent: dict[str, tuple[deque[int], set[int]]] = {}
        self._jump_candidates: list[tuple[int, str, Any]] = []
        self.newest_ns: int | None = None
        self.released_ns: int | None = None
        self.counts = {"reordered": 0, "too_late": 0, "duplicates": 0, "backward_jumps": 0}

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        """Add one measurement; returns what the window releases, in stamp order.

        When a backward jump restarts time, the list holds the flushed old measurements, then
        ``(stamp, TIME_RESET, None)``, then anything from the new time base.
        """
        key = (role, stamp_ns)
        recent = self._recent.get(role)
        if key in self._queued_keys or (recent is not None and stamp_ns in recent[1]):
            self.counts["duplicates"] += 1
            return []
        out: list[tuple[int, str, Any]] = []
        if self.released_ns is not None and stamp_ns < self.released_ns:
            if self.released_ns - stamp_ns <= self.jump_ns:
                self.counts["too_late"] += 1
                return []
            # far in the past: a restarted clock only if JUMP_CONFIRM messages in a row say so
            self._jump_candidates.append((stamp_ns, role, msg))
            if len(self._jump_candidates) < JUMP_CONFIRM:
                return []
            self.counts["backward_jumps"] += 1
            candidates, self._jump_candidates = self._jump_candidates, []
            out = self.drain()
            self._recent.clear()
            self.newest_ns = None
            self.released_ns = None
            candidates.sort(key=lambda c: (c[0], self._rank.get(c[1], 99)))  # the new time base, in order
            out.append((candidates[0][0], TIME_RESET, None))
            for c_stamp, c_role, c_msg in candidates:
                if (c_role, c_stamp) in self._queued_keys:
                    self.counts["duplicates"] += 1
                    continue
                out.extend(self._insert(c_stamp, c_role, c_msg))
            return out
        if self._jump_candidates:
            self.counts["too_late"] += len(self._jump_candidates)
            self._jump_candidates = []
        return self._insert(stamp_ns, role, msg)

    def _insert(self, stamp_ns: int, role: str, msg: Any) -> list[tuple[int, str, Any]]:
        key = (role, stamp_ns)
        out: list[tuple[int, str, Any]] = []
        if self.newest_ns is None or stamp_ns >= self.newest_ns:
            self.newest_ns = stamp_ns
        else:
            self.counts["reordered"] += 1
        heapq.heappush(self._heap, (stamp_ns, self._rank.get(role, 99), self._seq, role, msg))
        self._seq += 1
        self._queued_keys.add(key)
        limit = self.newest_ns - self.window_ns
        heap = self._heap
        while heap and heap[0][0] <= limit:
            out.append(self._pop())
        return out

    def _pop(self) -> tuple[int, str, Any]:
        stamp, _, _, role, msg = heapq.heappop(self._heap)
        self._queued_keys.discard((role, stamp))
        recent = self._recent.get(role)
        if recent is None:
            recent = self._recent[role] = (deque(), set())
        recent[0].append(stamp)
        recent[1].add(stamp)
        if len(recent[0]) > _RECENT:
            recent[1].discard(recent[0].popleft())
        self.released_ns = stamp
        return stamp, role, msg

    def drain(self) -> list[tuple[int, str, Any]]:
        """Release everything still held, in stamp order."""
        out = []
        if self._jump_candidates:
            self.counts["too_late"] += len(self._jump_candidates)
            self._jump_candidates = []
        while self._heap:
            out.append(self._pop())
        return out
