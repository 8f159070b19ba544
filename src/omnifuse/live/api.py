"""The Python API for code on the robot that already has the data: push messages, get estimates back.

::

    with LiveEstimator(vehicle, config, on_estimate=controller.update) as estimator:
        estimator.push(ROLE_JOINT_STATES, joint_state)     # from any thread, never blocks
        estimator.push(ROLE_IMU, imu)
    estimator.summary                                      # the runner's summary and the queue's counts

It is the same :class:`~omnifuse.live.source.LiveSource`, pipeline and runner as ``omnifuse live``, on a thread of
its own; ``on_estimate`` is called on that thread for every estimate.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Any

from omnifuse.config import Config
from omnifuse.estimator import Estimate, Pipeline
from omnifuse.live.guard import GuardedPipeline
from omnifuse.live.source import LiveSource
from omnifuse.messages import Message
from omnifuse.runner import Sink, run
from omnifuse.vehicle import Vehicle


class _Callback:
    def __init__(self, on_estimate: Callable[[Estimate], None]) -> None:
        self.on_estimate = on_estimate

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def close(self) -> None:
        pass


class LiveEstimator:
    """Runs the pipeline on its own thread over a bounded queue that :meth:`push` feeds."""

    def __init__(self, vehicle: Vehicle, config: Config | None = None, *, sinks: Iterable[Sink] = (),
                 on_estimate: Callable[[Estimate], None] | None = None, maxsize: int = 4096) -> None:
        self.source = LiveSource(maxsize)
        all_sinks: list[Any] = list(sinks) + ([_Callback(on_estimate)] if on_estimate is not None else [])
        self.summary: dict[str, Any] = {}
        self._error: BaseException | None = None
        self.pipeline = GuardedPipeline(Pipeline(vehicle, config))  # one bad measurement never stops it
        self._thread = threading.Thread(target=self._run, args=(self.pipeline, all_sinks),
                                        name="omnifuse-live-estimator", daemon=True)
        self._thread.start()

    def _run(self, pipeline: GuardedPipeline, sinks: list[Any]) -> None:
        try:
            self.summary = run(self.source, pipeline, sinks)
        except BaseException as exc:  # handed to the caller by close()
            self._error = exc
            self.source.close("error")

    def push(self, role: str, msg: Message) -> bool:
        """Queue a measurement (a ``omnifuse.messages`` dataclass); False if the queue was full (counted)."""
        return self.source.push(role, msg)

    def close(self, timeout_s: float | None = None) -> dict[str, Any]:
        """Process what is queued, finish the pipeline, close the sinks; returns the summary."""
        self.source.close()
        self._thread.join(timeout_s)
        if self._error is not None:
            raise self._error
        self.summary["queue"] = self.source.counts()
        return self.summary

    def __enter__(self) -> LiveEstimator:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
