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

A source that hands out lists (a log's :meth:`~omnifuse.io.mcap_reader.LogReader.messages`, or a list) goes
through the same calls list by list: runs of messages that only the pipeline takes enter it in one call
(:meth:`Pipeline.push_run <omnifuse.estimator.Pipeline.push_run>`; a log's lists, which carry the bulk decoder's
columns, through the compiled run loop, :mod:`omnifuse.estimator.runloop`), which is what makes replay cheaper per
message than live's one at a time; the result is the same (tests/estimator/test_push_run.py, test_runloop.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

from omnifuse.estimator import Estimate, Pipeline
from omnifuse.estimator.emission import EstimateBlock
from omnifuse.messages import ROLE_GROUND_TRUTH, Message

PROGRESS_EVERY = 4096
"""Messages between progress callbacks (a clock read per message would cost more than the check)."""


class Sink(Protocol):
    """Where inputs and estimates go: an MCAP file, Rerun, a socket, a list in a test.

    A sink may have an ``input_roles`` attribute (a set of roles): then :func:`run` hands it only the inputs of
    those roles (a trajectory that wants the ground truth only is not called for every message). A sink whose
    ``inputs_in_any_order`` is True keeps its inputs apart from its estimates (the trajectory sink's reference):
    it gets its inputs in their order, but not necessarily before the estimates made after them, so a log's runs
    need not stop at its inputs (:func:`_run_batches`).

    A sink may also have ``on_estimates(block)``: then a log's replay hands it the estimates of the compiled run
    loop as :class:`~omnifuse.estimator.emission.EstimateBlock` items (arrays of stamps and values, no objects;
    :meth:`EstimateBlock.estimates <omnifuse.estimator.emission.EstimateBlock.estimates>` gives the objects), the
    others through ``on_estimate``, each in the order made: what it gets must be what ``on_estimate`` of each
    of the block's estimates would give (the MCAP and trajectory sinks: tests/io/test_sinks_blocks.py). A sink
    without it gets every estimate through ``on_estimate``, the same objects in the same order as without
    blocks; only the order between sinks within a block differs (each sink gets the block's estimates in turn)."""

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

    lists = _lists_of(source) if isinstance(pipeline, Pipeline) else None
    if lists is not None:
        blocks = pipeline.estimate_blocks
        # the run loop's estimates as blocks where no sink needs objects or one takes blocks (else the loop
        # builds the objects, as for push_run's other callers)
        pipeline.estimate_blocks = not sinks or any(_block_taker(s) is not None for s in sinks)
        try:
            return _run_batches(lists, pipeline, sinks, progress, start)
        finally:
            pipeline.estimate_blocks = blocks
            for sink in sinks:
                sink.close()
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


def _block_taker(sink: Sink) -> Callable[[EstimateBlock], None] | None:
    """The sink's ``on_estimates`` (see :class:`Sink`), or None."""
    take = getattr(sink, "on_estimates", None)
    return take if callable(take) else None


def _deliverer(sinks: list[Sink]) -> Callable[[EstimateBlock], None]:
    """Hands a block to each sink in turn: to ``on_estimates`` where it has one, else its estimates one by one
    (the objects built once, for every such sink)."""
    calls = [(_block_taker(s), s.on_estimate) for s in sinks]

    def deliver_block(block: EstimateBlock) -> None:
        objects: list[Estimate] | None = None
        failure: BaseException | None = None
        for on_estimates, on_estimate in calls:
            # a sink that raises (or a Ctrl-C inside one) does not keep the block from the sinks after it: the
            # output file and the metrics' trajectory end alike; the first failure is raised after the last sink
            try:
                if on_estimates is not None:
                    on_estimates(block)
                else:
                    if objects is None:
                        objects = block.estimates()
                    for estimate in objects:
                        on_estimate(estimate)
            except BaseException as exc:
                if failure is None:
                    failure = exc
        if failure is not None:
            raise failure

    return deliver_block


def _pose_of(last: Estimate | EstimateBlock | None) -> dict[str, float] | None:
    """The summary's ``final_pose``: of the last estimate delivered (an estimate or a block's last)."""
    if last is None:
        return None
    if type(last) is EstimateBlock:
        return last.last_pose()
    return {"x": last.x, "y": last.y, "yaw": last.yaw}  # type: ignore[union-attr]


LIST_SLICE = 512
"""Messages per run of a source that is a list (decoded once, replayed many times): taken in slices of this many."""


def _lists_of(source: Iterable[tuple[str, Message]]) -> Iterable[list[tuple[str, Message]]] | None:
    """The messages of ``source`` as lists, where it has them: a log's stream (its ``batches()``) or a list (in
    slices); None for any other source (live's queue), which goes one message at a time."""
    batches = getattr(source, "batches", None)
    if callable(batches):
        return batches()
    if type(source) is list:
        return (source[at:at + LIST_SLICE] for at in range(0, len(source), LIST_SLICE))
    return None


def _run_batches(batches: Iterable[list[tuple[str, Message]]], pipeline: Pipeline, sinks: list[Sink],
                 progress: Progress | None, start: float) -> dict[str, Any]:
    """:func:`run`'s loop for a source that hands out lists of ``(role, message)`` (a log's): the same calls to the
    sinks, the pipeline and ``progress``, in the same order, and the same summary.

    The messages of a role that goes to the pipeline and to no sink's ``on_input`` go in runs through
    :meth:`Pipeline.push_run <omnifuse.estimator.Pipeline.push_run>` (their estimates delivered after the run: no
    sink call lies between), which passes over (and counts) those of a role that goes nowhere (the ground truth
    without a sink that takes it); the others one by one, as :func:`run` does (estimates made before a sink's
    ``on_input`` are delivered before it). A role's count is the pipeline's received count for a role that goes
    to the pipeline (every message of it is pushed once, one way or the other), else the messages seen here.
    Runs end at the progress marks, so ``progress`` sees what it would see from :func:`run`."""
    estimates = 0
    last: Estimate | EstimateBlock | None = None
    first_stamp: int | None = None
    last_stamp: int | None = None
    n = 0
    routes: dict[str, list[Any]] = {}
    wants = [(getattr(s, "input_roles", None), s.on_input) for s in sinks]
    any_order = {s.on_input for s in sinks if getattr(s, "inputs_in_any_order", False) is True}
    on_estimate = [s.on_estimate for s in sinks]
    fast: set[str] = set()  # roles routed to the pipeline only: these go in runs
    # roles not routed to the pipeline whose sinks (if any) take them in any order (the ground truth into the
    # trajectory sink): runs pass over them (counted there); `later` holds the sinks' on_input per such role, called
    # for the run's messages of that role after the run
    inert: dict[str, list[Any]] = {}
    later: dict[str, tuple[Any, ...]] = {}
    base = pipeline.received_counts()
    push_run = pipeline.push_run
    push = pipeline.push
    every = PROGRESS_EVERY if progress is not None else 0
    report_at = every or -1

    deliver_block = _deliverer(sinks)

    def deliver(batch: list[Estimate | EstimateBlock]) -> None:
        nonlocal estimates, last
        for estimate in batch:
            if type(estimate) is EstimateBlock:  # the run loop's (Pipeline.estimate_blocks)
                deliver_block(estimate)
                estimates += len(estimate) - 1
            else:
                for deliver_one in on_estimate:
                    deliver_one(estimate)
        estimates += len(batch)
        last = batch[-1]

    def hand_over(batch: list[tuple[str, Message]], start: int, stop: int) -> None:
        """The inputs of ``later``'s roles among ``batch[start:stop]`` to their sinks, in order."""
        positions = getattr(batch, "positions", None)
        if positions is not None:  # a log's lazy list (cdr_bulk.Batch): only those messages are made
            for k in positions(later, start, stop):
                role, msg = batch[k]
                for take in later[role]:
                    take(role, msg)
            return
        for role, msg in batch[start:stop]:
            takers = later.get(role)
            if takers is not None:
                for take in takers:
                    take(role, msg)

    for batch in batches:
        size = len(batch)
        if not size:
            continue
        columns = getattr(batch, "columns", None)
        lazy = columns is not None and hasattr(batch, "eager")
        if lazy and (getattr(pipeline, "_run_loop", None) is False
                     or not fast.issuperset(filter(None, columns.roles.values()))):
            # a log's list whose messages are made when read (cdr_bulk.Batch): where the run loop will not read its
            # columns (none for this pipeline, or a role that goes one by one, to a sink), every message is read:
            # made at once
            batch = batch.eager()
        if first_stamp is None:
            first_stamp = _stamp_at(batch, columns, 0)
        i = 0
        while i < size:
            stop = min(size, i + report_at - n) if every else size
            if batch[i][0] in fast or batch[i][0] in inert:
                try:
                    made, j = push_run(batch, i, stop, fast, inert)
                except BaseException:
                    try:  # a walk of the compiled run loop a second interruption cut short (a no-op otherwise)
                        pipeline.salvage()
                    finally:
                        if pipeline._out:  # what was made before the failure or the interruption is not lost
                            deliver(pipeline._out)
                        if later:  # nor the inputs passed over (those of the whole slice: the sinks keep them apart)
                            hand_over(batch, i, stop)
                    raise
                if later:
                    hand_over(batch, i, j)
                n += j - i
                i = j
                if made:
                    deliver(made)
            if i < stop:  # a role that is not in the runs: one message, as run() does
                role, msg = batch[i]
                i += 1
                n += 1
                route = routes.get(role)
                if route is None:
                    route = routes[role] = [0, tuple(take for roles, take in wants if roles is None or role in roles),
                                            role != ROLE_GROUND_TRUTH]
                    if route[2] and not route[1]:
                        fast.add(role)
                    elif not route[2] and all(take in any_order for take in route[1]):
                        inert[role] = route
                        if route[1]:
                            later[role] = route[1]
                route[0] += 1
                for take in route[1]:
                    take(role, msg)
                if route[2]:
                    made = push(role, msg)
                    if made:
                        deliver(made)
            if n == report_at:
                report_at += every
                progress(n, _stamp_at(batch, columns, i - 1))  # type: ignore[misc]
        last_stamp = _stamp_at(batch, columns, size - 1)
    made = pipeline.finish()
    if made:
        deliver(made)
    pushed = pipeline.received_counts()
    return {
        "inputs": {role: pushed[role] - base.get(role, 0) if route[2] else route[0] for role, route in routes.items()},
        "estimates": estimates,
        "first_stamp_ns": first_stamp,
        "last_stamp_ns": last_stamp,
        "wall_time_s": time.perf_counter() - start,
        "final_pose": _pose_of(last),
        "pipeline": pipeline.summary(),
    }


def _stamp_at(batch: list[tuple[str, Message]], columns: Any, k: int) -> Any:
    """The stamp of ``batch[k]``'s message: from the bulk decoder's columns where they have it (a lazy batch
    makes no message for it), else the message's."""
    if columns is not None and columns.kind[k] >= 0:
        return int(columns.stamps[k])
    return batch[k][1].stamp_ns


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
