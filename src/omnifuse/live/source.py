"""The live source: a bounded queue of ``(role, msg)`` that producers push into and the runner iterates.

Producers are the UDP receiver thread (:mod:`omnifuse.live.receiver`) and user code that already has the data
(the Python API: ``source.push(ROLE_IMU, imu)``). The consumer is :func:`omnifuse.runner.run`, the same runner
and pipeline that replay uses. The queue never grows past ``maxsize``: a message arriving when it is full is
dropped and counted (``dropped_queue_full``), so input faster than the pipeline bounds memory instead of
growing it.

Iteration ends when :meth:`LiveSource.close` is called (e.g. by a SIGINT/SIGTERM handler), after ``duration_s``
of wall time, or ``max_idle_s`` after the last message (the idle clock starts with the first one, so a source
waiting for its sender does not give up); messages already queued are still delivered.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from omnifuse.messages import Message

_POLL_S = 0.1  # how often an idle iterator checks its stop conditions and calls on_idle


class LiveSource:
    """A bounded, thread-safe source of ``(role, msg)`` for the runner."""

    def __init__(self, maxsize: int = 4096, *, duration_s: float | None = None, max_idle_s: float | None = None,
                 on_idle: Callable[[], None] | None = None) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        # Not queue.SimpleQueue: in CPython 3.11 its get(timeout=...) can pass a negative remaining time to the
        # lock (meaning "forever") after a signal or a spurious wake-up, and then hangs until the next message.
        self._queue: queue.Queue[tuple[str, Any, float]] = queue.Queue(maxsize)
        self.maxsize = maxsize
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self.duration_s = duration_s
        self.max_idle_s = max_idle_s
        self.on_idle = on_idle
        self.pushed = 0
        self.delivered = 0
        self.dropped_queue_full = 0
        self.max_queue_depth = 0
        self.stop_reason = ""
        self.last_arrival_s: float = 0.0  # perf_counter at which the message last delivered arrived

    def push(self, role: str, msg: Message, arrival_s: float | None = None) -> bool:
        """Queue one message without blocking; returns False (and counts a drop) if the queue is full or closed."""
        if self._closed.is_set():
            return False
        item = (role, msg, time.perf_counter() if arrival_s is None else arrival_s)
        with self._lock:  # producers: the receiver thread and any user threads
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                self.dropped_queue_full += 1
                return False
            self.pushed += 1
            depth = self._queue.qsize()
            if depth > self.max_queue_depth:
                self.max_queue_depth = depth
        return True

    def close(self, reason: str = "closed") -> None:
        """Stop after the messages already queued (safe from signal handlers and other threads)."""
        if not self._closed.is_set():
            self.stop_reason = self.stop_reason or reason
            self._closed.set()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def __iter__(self) -> Iterator[tuple[str, Message]]:
        start = time.monotonic()
        last: float | None = None  # the idle clock starts with the first message
        while True:
            try:
                role, msg, arrival = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                now = time.monotonic()
                if self._closed.is_set():
                    return
                if self.duration_s is not None and now - start >= self.duration_s:
                    self.close("duration")
                    return
                if self.max_idle_s is not None and last is not None and now - last >= self.max_idle_s:
                    self.close("idle")
                    return
                if self.on_idle is not None:
                    self.on_idle()
                continue
            last = time.monotonic()
            self.delivered += 1
            self.last_arrival_s = arrival
            yield role, msg
            if self.duration_s is not None and last - start >= self.duration_s:
                self.close("duration")  # drains what is queued, then ends

    def counts(self) -> dict[str, Any]:
        return {"pushed": self.pushed, "delivered": self.delivered, "dropped_queue_full": self.dropped_queue_full,
                "queue_size": self.maxsize, "max_queue_depth": self.max_queue_depth,
                "stop_reason": self.stop_reason}
