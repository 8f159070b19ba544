"""A live run never stops for one measurement: the pipeline, wrapped so that a measurement making it raise is
dropped and counted (``internal_errors`` in the summary) and the run goes on. Replay does not use this: there a
failure is a bug to see, here a robot is waiting for the next estimate."""

from __future__ import annotations

from typing import Any

from omnifuse.estimator import Estimate
from omnifuse.messages import Message


class GuardedPipeline:
    """Duck-types :class:`~omnifuse.estimator.Pipeline` for :func:`omnifuse.runner.run`."""

    def __init__(self, pipeline: Any) -> None:
        self.pipeline = pipeline
        self.failures: dict[str, int] = {}
        self.last_failure = ""

    def _fail(self, exc: Exception) -> list[Estimate]:
        name = type(exc).__name__
        self.failures[name] = self.failures.get(name, 0) + 1
        self.last_failure = f"{name}: {exc}"[:300]
        return []

    def push(self, role: str, msg: Message) -> list[Estimate]:
        try:
            return self.pipeline.push(role, msg)
        except Exception as exc:  # counted; the run goes on
            return self._fail(exc)

    def finish(self) -> list[Estimate]:
        try:
            return self.pipeline.finish()
        except Exception as exc:  # counted; the run goes on
            return self._fail(exc)

    def summary(self) -> dict[str, Any]:
        summary = dict(self.pipeline.summary())
        summary["internal_errors"] = dict(self.failures)
        if self.last_failure:
            summary["last_internal_error"] = self.last_failure
        return summary

    def __getattr__(self, name: str) -> Any:
        return getattr(self.pipeline, name)


def drops_by_reason(receiver: dict[str, Any] | None, queue: dict[str, Any], pipeline: dict[str, Any]) -> dict[str, int]:
    """Every datagram or measurement a live run dropped, by reason (the names are those of docs/live.md)."""
    drops: dict[str, int] = {}
    if receiver is not None:
        for kind, n in receiver.get("invalid", {}).items():
            drops[f"datagram_{kind}"] = n
        if receiver.get("ignored_estimates"):  # type 4 flows out, not in
            drops["datagram_estimate"] = receiver["ignored_estimates"]
        if receiver.get("refused"):
            drops["refused_sender"] = receiver["refused"]
    if queue.get("dropped_queue_full"):
        drops["queue_full"] = queue["dropped_queue_full"]
    time = pipeline.get("time", {})
    for key in ("too_late", "duplicates", "future_stamps", "other_clock"):
        if time.get(key):
            drops[key] = time[key]
    for sensor, reasons in pipeline.get("rejected", {}).items():
        for reason, n in reasons.items():
            drops[f"{sensor}_{reason}"] = n
    for name, n in pipeline.get("internal_errors", {}).items():
        drops[f"internal_error_{name}"] = n
    return {k: v for k, v in sorted(drops.items()) if v}
