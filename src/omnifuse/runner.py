"""Drive measurements through the one pipeline to the sinks: shared by replay (source: a log) and live (UDP).

::

    summary = run(source, Pipeline(vehicle, config), [McapSink(...), TrajectorySink()])

``source`` yields ``(role, message)`` (roles from :mod:`omnifuse.messages`); every message goes to every sink's
``on_input`` (so a sink can copy inputs or collect the ground truth; a sink with an ``input_roles`` set gets
the messages of those roles only), and every role but the ground truth goes to the pipeline (truth must never
reach the estimate). Each estimate the pipeline returns goes to every sink's ``on_estimate``; at the end the
pipeline is drained with ``finish()`` and the sinks are closed, also when the source fails or the user
interrupts, so nothing recorded is lost. :func:`emit_estimates` does the same for
estimates made after the run (the RTS smoother's).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from omnifuse.estimator import Estimate, Pipeline
from omnifuse.messages import ROLE_GROUND_TRUTH, Message

PROGRESS_EVERY = 4096
"""Messages between progress callbacks (a clock read per message would cost more than the check)."""


class Sink(Protocol):
    """Where inputs and estimates go: an MCAP file, Rerun, a socket, a list in a test.

    A sink may have an ``input_roles`` attribute (a set of roles): then :func:`run` hands it only the inputs of
    those roles (a trajectory that wants the ground truth only is not called for every message)."""

    def on_input(self, role: str, msg: Message) -> None: ...

    def on_estimate(self, estimate: Estimate) -> None: ...

    def close(self) -> None: ...


Progress = Callable[[int, int], None]
"""Called as ``progress(messages_so_far, latest_stamp_ns)`` every :data:`PROGRESS_EVERY` messages."""


def run(source: Iterable[tuple[str, Message]], pipeline: Pipeline, sinks: list[Sink],
        progress: Progress | None = None) -> dict[str, Any]:
    """Feed every message of ``source`` through ``pipeline`` to ``sinks``; return a JSON-able summary.

    The summary has ``inputs`` (count per role), ``estimates``, ``first_stamp_ns``/``last_stamp_ns`` (of the
    inputs), ``wall_time_s``, ``final_pose`` (``x``, ``y``, ``yaw`` of the last estimate, or None) and the
    pipeline's own ``summary()`` under ``pipeline``.
    """
    estimates = 0
    last: Estimate | None = None
    first_stamp: int | None = None
    start = time.perf_counter()
    n = 0
    # per role, made at its first message: [its count, the sinks' on_input (bound, in order), whether it goes to
    # the pipeline]; one lookup per message (the loop below runs per message)
    routes: dict[str, list[Any]] = {}
    wants = [(getattr(s, "input_roles", None), s.on_input) for s in sinks]
    on_estimate = [s.on_estimate for s in sinks]
    push = pipeline.push
    report_at = PROGRESS_EVERY if progress is not None else -1
    msg: Message | None = None

    def deliver(batch: list[Estimate]) -> None:
        nonlocal estimates, last
        for estimate in batch:
            for deliver_one in on_estimate:
                deliver_one(estimate)
        if batch:
            estimates += len(batch)
            last = batch[-1]

    try:
        for role, msg in source:
            n += 1
            route = routes.get(role)
            if route is None:
                route = routes[role] = [0, tuple(take for roles, take in wants if roles is None or role in roles),
                                        role != ROLE_GROUND_TRUTH]
            route[0] += 1
            if first_stamp is None:
                first_stamp = msg.stamp_ns
            takers = route[1]
            if takers:
                for take in takers:
                    take(role, msg)
            if route[2]:
                batch = push(role, msg)
                if batch:
                    for estimate in batch:  # deliver, inline
                        for deliver_one in on_estimate:
                            deliver_one(estimate)
                    estimates += len(batch)
                    last = batch[-1]
            if n == report_at:
                report_at += PROGRESS_EVERY
                progress(n, msg.stamp_ns)  # type: ignore[misc]
        deliver(pipeline.finish())
    finally:
        for sink in sinks:
            sink.close()
    return {
        "inputs": {role: route[0] for role, route in routes.items()},
        "estimates": estimates,
        "first_stamp_ns": first_stamp,
        "last_stamp_ns": None if msg is None else msg.stamp_ns,  # the last message's (the loop's variable)
        "wall_time_s": time.perf_counter() - start,
        "final_pose": None if last is None else {"x": last.x, "y": last.y, "yaw": last.yaw},
        "pipeline": pipeline.summary(),
    }


def emit_estimates(estimates: Iterable[Estimate], sinks: list[Sink]) -> dict[str, Any]:
    """Feed already-made estimates (e.g. ``Pipeline.smoothed()``) to ``sinks`` and close them, also on failure.

    Returns ``estimates`` (how many) and ``final_pose`` (of the last, or None), as :func:`run` does.
    """
    count = 0
    last: Estimate | None = None
    try:
        for estimate in estimates:
            for sink in sinks:
                sink.on_estimate(estimate)
            count += 1
            last = estimate
    finally:
        for sink in sinks:
            sink.close()
    return {"estimates": count, "final_pose": None if last is None else {"x": last.x, "y": last.y, "yaw": last.yaw}}
