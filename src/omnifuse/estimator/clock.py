"""Plausibility of measurement stamps: the pieces :class:`~omnifuse.estimator.ordering.ReorderQueue` uses to
decide whether a stamp far off the filter's clock is a bad stamp, a stream on another clock, or time itself
jumping. Pure bookkeeping, no I/O, nothing raises.

- :class:`CandidatePool`: stamps outside the clock's plausible range wait here; :data:`JUMP_CONFIRM` of them
  linked by gaps of at most ``jump_ns``, from enough distinct streams, confirm a new time base. One or two bad
  stamps never do, and neither does a single stream while others keep to the clock.
- :class:`StreamClocks`: which streams were accepted, and per stream the run of off-clock stamps since; a stream
  whose last :data:`MISMATCH_CONFIRM` stamps all sat at one steady offset from the clock while the other streams
  were accepted is on a different clock.
"""

from __future__ import annotations

from collections import deque
from typing import Any

JUMP_CONFIRM = 3  # consistent candidates that confirm a time jump (fewer: bad stamps)
MISMATCH_CONFIRM = 10  # off-clock stamps at a steady offset, with the others accepted meanwhile: another clock
RECENT_PUSHES = 64  # streams that sent within this many messages count as running (a jump needs two of them)
MAX_CANDIDATES = 16  # candidates kept; the oldest beyond are dropped (a burst of garbage stays bounded)

Candidate = tuple[int, str, Any, bool | None]
"""(stamp_ns, role, msg, ahead): ahead of the clock when it came (None: no clock yet)."""


class CandidatePool:
    """The stamps that do not fit the clock, oldest first, at most :data:`MAX_CANDIDATES`."""

    def __init__(self, jump_ns: int) -> None:
        self.jump_ns = jump_ns
        self.items: list[Candidate] = []

    def __len__(self) -> int:
        return len(self.items)

    def add(self, stamp_ns: int, role: str, msg: Any, ahead: bool | None) -> list[Candidate]:
        """Keep one candidate; returns the oldest ones dropped to stay within the bound."""
        self.items.append((stamp_ns, role, msg, ahead))
        if len(self.items) <= MAX_CANDIDATES:
            return []
        dropped = self.items[:-MAX_CANDIDATES]
        del self.items[:-MAX_CANDIDATES]
        return dropped

    def _near(self, stamp_ns: int) -> tuple[list[Candidate], list[Candidate]]:
        """The candidates linked to ``stamp_ns`` by a chain of gaps of at most ``jump_ns``, and the others."""
        if not self.items:
            return [], []
        order = sorted(range(len(self.items)), key=lambda i: self.items[i][0])
        stamps = [self.items[i][0] for i in order]
        lo = hi = min(range(len(stamps)), key=lambda k: abs(stamps[k] - stamp_ns))
        while lo > 0 and stamps[lo] - stamps[lo - 1] <= self.jump_ns:
            lo -= 1
        while hi + 1 < len(stamps) and stamps[hi + 1] - stamps[hi] <= self.jump_ns:
            hi += 1
        inside = set(order[lo:hi + 1])
        near = [c for i, c in enumerate(self.items) if i in inside]
        rest = [c for i, c in enumerate(self.items) if i not in inside]
        return near, rest

    def confirmed(self, stamp_ns: int, min_roles: int) -> tuple[list[Candidate], list[Candidate]]:
        """If the candidates near ``stamp_ns`` confirm a time base: (them, the others), and the pool empties."""
        near, rest = self._near(stamp_ns)
        if len(near) < JUMP_CONFIRM or len({c[1] for c in near}) < min_roles:
            return [], []
        self.items = []
        return near, rest

    def largest(self) -> tuple[list[Candidate], list[Candidate]]:
        """The largest consistent group (latest on ties) and the others; the pool empties."""
        best: tuple[list[Candidate], list[Candidate]] = ([], [])
        for stamp, *_ in self.items:
            near, rest = self._near(stamp)
            if len(near) >= len(best[0]):
                best = (near, rest)
        self.items = []
        return best

    def remove_role(self, role: str) -> list[Candidate]:
        removed = [c for c in self.items if c[1] == role]
        self.items = [c for c in self.items if c[1] != role]
        return removed

    def take_all(self) -> list[Candidate]:
        items, self.items = self.items, []
        return items


class StreamClocks:
    """Which streams were accepted, and per stream the offsets from the clock of its off-clock stamps since its
    last accepted one."""

    def __init__(self, jump_ns: int) -> None:
        self.jump_ns = jump_ns
        self.accepted_roles: set[str] = set()  # the streams with a stamp accepted since time (re)started
        # stamps accepted while a run of off-clock stamps is open: only differences within a run are read
        # (off_clock), so with no run open nothing needs counting
        self.accepted_total = 0
        self.runs: dict[str, tuple[int, deque[int]]] = {}
        self.mismatch_s: dict[str, float] = {}
        self._reference: dict[str, tuple[str, ...]] = {}
        self.seen_at: dict[str, int] = {}
        self.pushes = 0

    def accepted(self, role: str) -> None:
        """A stamp of ``role`` accepted: it ends the role's run of off-clock stamps."""
        self.accepted_roles.add(role)
        runs = self.runs
        if runs:
            self.accepted_total += 1
            if role in runs:
                del runs[role]

    def seen(self, role: str) -> None:
        """Note one message of ``role`` arriving (whatever its stamp)."""
        self.pushes += 1
        self.seen_at[role] = self.pushes

    def recent_roles(self) -> int:
        """How many streams sent anything in the last :data:`RECENT_PUSHES` messages."""
        return sum(1 for i in self.seen_at.values() if self.pushes - i < RECENT_PUSHES)

    def off_clock(self, role: str, offset_ns: int) -> bool:
        """Note one stamp ``offset_ns`` off the clock; True when this makes ``role`` a stream on another clock."""
        run = self.runs.get(role)
        if run is None:
            run = self.runs[role] = (self.accepted_total, deque(maxlen=MISMATCH_CONFIRM))
        start, offsets = run
        offsets.append(offset_ns)
        import statistics  # here: only a stream on another clock needs it (start-up)

        if role in self.mismatch_s:
            self.mismatch_s[role] = statistics.median(offsets) * 1e-9
            return False
        if (len(offsets) < MISMATCH_CONFIRM or self.accepted_total - start < MISMATCH_CONFIRM
                or max(offsets) - min(offsets) > self.jump_ns):
            return False
        self.mismatch_s[role] = statistics.median(offsets) * 1e-9
        self._reference[role] = tuple(sorted(r for r in self.accepted_roles
                                             if r != role and r not in self.mismatch_s))
        return True

    def readmit(self, role: str) -> None:
        """Its stamps fit the clock again."""
        self.mismatch_s.pop(role, None)
        self.runs.pop(role, None)

    def restart(self) -> None:
        """Time restarted (a confirmed backward jump): forget the old stamps."""
        self.accepted_roles.clear()
        self.runs.clear()

    def _describe(self, role: str) -> str:
        offset = self.mismatch_s[role]
        others = ", ".join(self._reference.get(role, ())) or "the other streams"
        return f"{role} stamps are {abs(offset):.6g} s {'ahead of' if offset > 0 else 'behind'} {others}"

    def warning(self, role: str) -> str:
        return (f"{self._describe(role)}: the sensors are on different clocks; {role} messages are dropped "
                "(counted as other_clock)")

    def error_line(self) -> str | None:
        if not self.mismatch_s:
            return None
        return ("sensors on different clocks: " + "; ".join(self._describe(r) for r in sorted(self.mismatch_s))
                + ". Stamp every sensor from one clock (or shift one stream's stamps) and replay again")
