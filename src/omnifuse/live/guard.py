"""A live run never stops for one measurement: the pipeline, wrapped so that a measurement making it raise is
dropped and counted (``internal_errors`` in the summary) and the run goes on. Replay does not use this: there a
failure is a bug to see, here a robot is waiting for the next estimate.

One ``push()`` can apply several measurements (those the reordering window releases together) and emit an
estimate after each. The guard has the pipeline contain a failure per measurement
(:meth:`~omnifuse.estimator.Pipeline.contain_errors`): only the failing measurement is lost, those released
with it are applied and their estimates handed on. A failure outside the measurements (in admission or the
reordering window) fails the whole call; the estimates emitted before it are still handed on: the pipeline
collects a call's estimates in ``Pipeline._out``, a new list at the start of each ``push``/``finish``, so a
list that is not the one of the previous call holds exactly this call's estimates."""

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
        self.estimates_kept = 0  # estimates of a failed call that were still handed on
        contain = getattr(pipeline, "contain_errors", None)
        if contain is not None:
            contain(self._count)

    def _count(self, exc: Exception) -> None:
        name = type(exc).__name__
        self.failures[name] = self.failures.get(name, 0) + 1
        self.last_failure = f"{name}: {exc}"[:300]

    def _fail(self, exc: Exception, before: object) -> list[Estimate]:
        self._count(exc)
        produced = getattr(self.pipeline, "_out", None)
        if not isinstance(produced, list) or produced is before:
            return []  # it raised before applying anything: nothing of this call was emitted
        self.estimates_kept += len(produced)
        return list(produced)

    def push(self, role: str, msg: Message) -> list[Estimate]:
        before = getattr(self.pipeline, "_out", None)
        try:
            return self.pipeline.push(role, msg)
        except Exception as exc:  # counted; the run goes on
            return self._fail(exc, before)

    def finish(self) -> list[Estimate]:
        before = getattr(self.pipeline, "_out", None)
        try:
            return self.pipeline.finish()
        except Exception as exc:  # counted; the run goes on
            return self._fail(exc, before)

    def summary(self) -> dict[str, Any]:
        summary = dict(self.pipeline.summary())
        summary["internal_errors"] = dict(self.failures)
        if self.last_failure:
            summary["last_internal_error"] = self.last_failure
            summary["internal_error_estimates_kept"] = self.estimates_kept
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
