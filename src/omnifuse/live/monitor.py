"""Watching a live run: processing latency (arrival to estimate) and a periodic status line, both sinks."""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Any

import numpy as np

from omnifuse.estimator import Estimate
from omnifuse.live.source import LiveSource
from omnifuse.messages import Message
from omnifuse.text import warn


class LatencySink:
    """Records arrival-to-estimate time of the newest input for each estimate (last ``keep`` samples only)."""

    def __init__(self, source: LiveSource, keep: int = 100_000) -> None:
        self.source = source
        self.samples_s: deque[float] = deque(maxlen=keep)

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def on_estimate(self, estimate: Estimate) -> None:
        if self.source.last_arrival_s and not self.source.closed:  # not the estimates finish() drains at the end
            self.samples_s.append(time.perf_counter() - self.source.last_arrival_s)

    def close(self) -> None:
        pass

    def counts(self) -> dict[str, Any]:
        if not self.samples_s:
            return {"samples": 0}
        us = np.asarray(self.samples_s) * 1e6
        return {"samples": len(us), "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
                "max_us": float(us.max())}


class StatusLine:
    """A sink that prints one status line to stderr every ``every_s`` seconds (also called while idle)."""

    def __init__(self, receiver: Any, source: Any, latency: Any, every_s: float = 5.0) -> None:
        self.receiver, self.source, self.latency = receiver, source, latency
        self.every_s = every_s
        self.next_s = time.monotonic() + every_s
        self.estimates = 0

    def on_input(self, role: str, msg: Any) -> None:
        now = time.monotonic()
        if now < self.next_s:
            return
        self.next_s = now + self.every_s
        r = self.receiver
        refused = f", {r.refused} refused" if getattr(r, "refused", 0) else ""
        print(f"omnifuse live: {r.datagrams} datagrams ({sum(r.errors.values())} invalid, {r.seq_gaps} lost{refused}), "
              f"{self.source.dropped_queue_full} dropped, {self.estimates} estimates", file=sys.stderr, flush=True)

    def on_estimate(self, estimate: Any) -> None:
        self.estimates += 1

    def close(self) -> None:
        pass


class ClockWatch:
    """A sink that prints each new time warning of the pipeline (a stream found on another clock) once, when it
    happens: the run goes on without that stream, the user should know now rather than at the end."""

    def __init__(self, pipeline: Any) -> None:
        self.queue = getattr(pipeline, "queue", None)
        self.shown = 0

    def _check(self) -> None:
        warnings = getattr(self.queue, "warnings", ())
        while self.shown < len(warnings):
            warn(warnings[self.shown])
            self.shown += 1

    def on_input(self, role: str, msg: Any) -> None:
        self._check()

    def on_estimate(self, estimate: Any) -> None:
        self._check()

    def close(self) -> None:
        self._check()
