"""The replay's compiled run loop (estimator/runloop.py) against the per-message path, on real MCAP logs with hostile
content: ``runner.run`` on a log's stream (batches with the bulk decoder's columns: the loop) against the same
messages pushed one by one (``Pipeline.push``). Every estimate (values and diagnostics, to the bit), the summary
(in its order), the warnings and the sink calls must be the same, and the loop must have done most of the work."""

from __future__ import annotations

import dataclasses
import json
import math
import signal

import pytest

from omnifuse import runner
from omnifuse.estimator import Pipeline, runloop
from omnifuse.estimator.emission import Estimate
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

from support import REPO

BASE = 7200 * 10**9  # stamps two hours in: room to jump back


@pytest.fixture(scope="module")
def inputs(paper):
    data = generate(SyntheticSpec(paper, plan_turning(), seed=5, gyro_bias_radps=0.01))
    # with the ground truth: no sink takes it here, so the runs pass over it (runner.run counts it)
    return [(role, dataclasses.replace(msg, stamp_ns=msg.stamp_ns + BASE)) for role, msg in data.messages[:3000]]


def _shift(msg, ns):
    return dataclasses.replace(msg, stamp_ns=msg.stamp_ns + ns)


def _straight(out: list, start: int, stop: int, still: int = 0) -> None:
    """Messages ``start .. stop-1``: the tracks at rest before ``still``, then straight; the gyro sees no turn."""
    for j in range(start, stop):
        role, msg = out[j]
        if role == ROLE_JOINT_STATES:
            v = (0.0,) * 4 if j < still else (2.0, 2.0, 2.0, 2.0)
            out[j] = (role, dataclasses.replace(msg, velocity=v))
        elif role == ROLE_IMU:
            w = msg.angular_velocity
            out[j] = (role, dataclasses.replace(msg, angular_velocity=(w[0], w[1], 1e-4)))


def _hostile(inputs: list, kind: str) -> list:
    """The stream with one kind of trouble, in its middle third (k: where)."""
    out = list(inputs)
    n = len(out)
    k = n // 3
    role, msg = out[k]
    if kind == "clean":
        pass
    elif kind == "out_of_order":  # a stamp inside a run earlier than its neighbours (within the window)
        out[k] = (role, _shift(msg, -25_000_000))
    elif kind == "late":  # older than what the window released
        out[k] = (role, _shift(msg, -300_000_000))
    elif kind == "nan":
        for j in range(k, k + 40):
            role, msg = out[j]
            if role == ROLE_IMU:
                out[j] = (role, dataclasses.replace(msg, angular_velocity=(0.0, math.nan, msg.angular_velocity[2])))
            elif role == ROLE_JOINT_STATES and j % 3 == 0:
                out[j] = (role, dataclasses.replace(msg, velocity=(math.nan, *msg.velocity[1:])))
    elif kind == "frame":  # the IMU's frame changes (another layout: one by one) and changes back
        for j in range(k, k + 30):
            role, msg = out[j]
            if role == ROLE_IMU:
                out[j] = (role, dataclasses.replace(msg, frame_id="imu_link"))
    elif kind == "quaternion":
        for j in range(k, k + 30, 2):
            role, msg = out[j]
            if role == ROLE_IMU:
                q = msg.orientation
                out[j] = (role, dataclasses.replace(msg, orientation=(q[0], q[1], q[2], q[3] * 1.5),
                                                    orientation_covariance=(-1.0, *msg.orientation_covariance[1:])
                                                    if j % 4 == 0 else msg.orientation_covariance))
    elif kind == "gap":  # silence beyond the forward jump
        out = out[:k] + [(r, _shift(m, 12 * 10**9)) for r, m in out[k:]]
    elif kind == "back":  # the clock jumps back 5 s for good
        out = out[:k] + [(r, _shift(m, -5 * 10**9)) for r, m in out[k:]]
    elif kind == "duplicate":
        out = [*out[:k], out[k], out[k], *out[k + 1:2 * k], out[2 * k], *out[2 * k:]]
    elif kind == "duplicate_around":  # repeated after the other role's message of the same stamp (A B A)
        while not (out[k][1].stamp_ns == out[k + 1][1].stamp_ns and out[k][0] != out[k + 1][0]
                   and ROLE_GROUND_TRUTH not in (out[k][0], out[k + 1][0])):
            k += 1
        out.insert(k + 2, out[k])
    elif kind == "rest":  # the tracks stand still for 3 s, then drive straight (zero-rotation updates)
        _straight(out, k, min(n, k + 1200), still=k + 900)
    elif kind == "huge":  # finite tracks far beyond any plausible speed
        for j in range(k, k + 60):
            role, msg = out[j]
            if role == ROLE_JOINT_STATES:
                out[j] = (role, dataclasses.replace(msg, velocity=(1e155, -1e155, 1e155, -1e155)))
    elif kind == "imu_only":  # the joint states stop (at rest): the IMU's gap estimates, the yaw walk back
        _straight(out, k - 600, k, still=k)
        out = out[:k] + [(r, m) for r, m in out[k:2 * k] if r == ROLE_IMU] + out[2 * k:]
    return out


def _write(path, stream, vehicle) -> None:
    with LogWriter(path, vehicle=vehicle) as log:
        for j, (role, msg) in enumerate(stream):
            topic = {ROLE_IMU: "/imu", ROLE_JOINT_STATES: "/joint_states"}.get(role, "/ground_truth/odom")
            log.write(topic, msg, BASE + j * 1000)  # in arrival order


class _Sink:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def on_input(self, role, msg) -> None:  # pragma: no cover - not called: input_roles is empty
        self.calls.append(role)

    def on_estimate(self, estimate) -> None:
        self.calls.append(repr([estimate.stamp_ns, estimate.x, estimate.y, estimate.yaw, *estimate.twist.tolist(),
                                *estimate.pose_covariance.ravel().tolist(),
                                *estimate.twist_covariance.ravel().tolist()])
                          + repr(sorted(dict(estimate.diagnostics).items())))

    def close(self) -> None:
        self.calls.append("close")


class _BlockSink(_Sink):
    """A sink that takes the run loop's estimates as blocks (runner.Sink.on_estimates), each as its objects."""

    taken = 0  # blocks taken (by every instance)

    def on_estimates(self, block) -> None:
        _BlockSink.taken += 1
        for estimate in block.estimates():
            self.on_estimate(estimate)


def _replay(source, vehicle, progress: bool, sink_class=_Sink) -> tuple:
    pipeline = Pipeline(vehicle)
    sink = sink_class()
    sink.input_roles = set()
    marks: list = []
    summary = runner.run(source, pipeline, [sink], (lambda n, s: marks.append((n, s))) if progress else None)
    summary.pop("wall_time_s")
    return (sink.calls, json.dumps(summary, default=repr), list(pipeline.warnings), marks), pipeline

def _one_by_one(path, paper):
    """The log at ``path`` replayed from a plain list of its messages (no columns: message by message), with its
    number of messages."""
    with read_log(path) as log:
        messages = list(log.messages())
    reference, _ = _replay(iter(messages), paper, progress=True)
    return reference, len(messages)


@pytest.mark.parametrize("kind", ["clean", "nan", "frame", "imu_only"])
def test_blocks_give_what_objects_give(paper, inputs, tmp_path, monkeypatch, kind):
    """A sink that takes blocks gets the estimates a sink of objects gets through the per-message path, in order,
    with the same summary, warnings and progress marks (hostile streams: the walk stops and resumes)."""
    monkeypatch.setattr(runner, "PROGRESS_EVERY", 700)
    path = tmp_path / f"{kind}.mcap"
    _write(path, _hostile(inputs, kind), paper)
    _BlockSink.taken = 0
    with read_log(path) as log:
        by_block, pipeline = _replay(log.messages(), paper, progress=True, sink_class=_BlockSink)
    reference, count = _one_by_one(path, paper)
    assert by_block == reference
    assert _BlockSink.taken > 5
    assert pipeline._run_loop.walked > count // 3
    assert not pipeline.estimate_blocks  # the runner's setting, undone


KINDS = ["clean", "out_of_order", "late", "nan", "frame", "quaternion", "gap", "back", "duplicate",
         "duplicate_around", "rest", "huge", "imu_only"]



@pytest.mark.parametrize("kind", KINDS)
def test_run_loop_gives_what_push_gives(paper, inputs, tmp_path, monkeypatch, kind):
    monkeypatch.setattr(runner, "PROGRESS_EVERY", 700)  # runs end at the progress marks, mid-batch
    stream = _hostile(inputs, kind)
    path = tmp_path / f"{kind}.mcap"
    _write(path, stream, paper)
    with read_log(path) as log:
        fast, pipeline = _replay(log.messages(), paper, progress=True)
    reference, _ = _one_by_one(path, paper)
    assert fast == reference
    loop = pipeline._run_loop
    assert loop, "the log took the compiled run loop"
    assert loop.walked > len(stream) // 3  # most measurements went through the compiled loop
    assert json.loads(fast[1])["inputs"]["ground_truth"] >= 400
    if kind == "rest":
        assert json.loads(fast[1])["pipeline"]["zero_velocity_updates"] > 50
    if kind == "imu_only":  # the last joint state (at rest) switched the walk off; the IMU's predictions restore it
        from omnifuse.estimator.state import YAW

        last = max(m.stamp_ns for r, m in stream[:len(inputs) // 3] if r == ROLE_JOINT_STATES)
        for until, off in ((last, True), (last + 150_000_000, False)):
            p = Pipeline(paper)
            for role, msg in stream:
                if msg.stamp_ns > until:
                    break
                if role in (ROLE_IMU, ROLE_JOINT_STATES):
                    p.push(role, msg)
            p.finish()
            if off:
                assert p.core.q[YAW] == 0.0 and p.shared.walk_off_ns == last
            else:
                assert p.core.q[YAW] == p.shared.yaw_walk2 > 0.0 and p.shared.walk_off_ns is None


# --- an interruption (Ctrl-C) or an exception around the compiled walk loses nothing ---------------------------

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"


class _Count:
    """A sink that keeps each estimate's values (as _Sink does) and counts them."""

    def __init__(self) -> None:
        self.input_roles: set = set()
        self.got: list[str] = []

    def on_input(self, role, msg) -> None:  # pragma: no cover - not called: input_roles is empty
        raise AssertionError(role)

    def on_estimate(self, estimate) -> None:
        self.got.append(repr([estimate.stamp_ns, estimate.x, estimate.y, estimate.yaw, *estimate.twist.tolist(),
                                  *estimate.pose_covariance.ravel().tolist()])
                        + repr(sorted(dict(estimate.diagnostics).items())))

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def circle():
    """circle.mcap's messages, its vehicle, and its uninterrupted replay: the estimates and the summary."""
    with read_log(CIRCLE) as log:
        vehicle = log.vehicle()
        messages = list(log.messages())
        pipeline = Pipeline(vehicle)
        sink = _Count()
        runner.run(log.messages(), pipeline, [sink])
    return messages, vehicle, sink.got, pipeline.summary()


def _interrupted(monkeypatch, at: int, how: str, cuts: int, sink_class=None) -> tuple:
    """circle.mcap replayed with a Ctrl-C right after the ``at``-th call of the compiled walk returned (``how``:
    ``raise``, or ``signal``: a real SIGINT raised in the process), ``cuts`` more while the walk's estimates are
    stored. Returns the pipeline, the sink and the walk's estimates."""
    real = runloop._compiled_walk()
    calls = [0]
    made: list[int] = []

    def walk(*args):
        got = real(*args)
        calls[0] += 1
        if calls[0] == at:
            made.append(int(args[14][runloop.S_N_EST]))
            if how == "signal":
                signal.raise_signal(signal.SIGINT)  # the default handler: KeyboardInterrupt at the next check
            raise KeyboardInterrupt
        return got

    of_values = Estimate.of_values.__func__
    left = [cuts]

    def cut(cls, *args):  # a second (third) Ctrl-C while the walk's estimates are stored
        if made and left[0]:
            left[0] -= 1
            raise KeyboardInterrupt
        return of_values(cls, *args)

    monkeypatch.setattr(runloop, "_compiled_walk", lambda: walk)
    monkeypatch.setattr(Estimate, "of_values", classmethod(cut))
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with read_log(CIRCLE) as log:
            pipeline = Pipeline(log.vehicle())
            sink = (sink_class or _Count)()
            with pytest.raises(KeyboardInterrupt):
                runner.run(log.messages(), pipeline, [sink])
    finally:
        signal.signal(signal.SIGINT, old)
        monkeypatch.undo()
    assert made and made[0] > 0, "the walk made estimates before the interruption"
    return pipeline, sink


def _counts_agree(summary: dict, delivered: int) -> None:
    assert summary["estimates"] == delivered
    assert summary["applied"]["joint_states"] == delivered - sum(summary["estimates_withheld"].values())


@pytest.mark.parametrize(("at", "how", "cuts"), [(80, "raise", 0), (40, "signal", 0), (80, "signal", 1),
                                                 (10, "raise", 2)])
def test_an_interrupted_walk_loses_no_estimate(monkeypatch, circle, at, how, cuts):
    """A Ctrl-C right after a compiled walk (also a second and a third one while its estimates are stored): what was
    delivered is what an uninterrupted replay makes first, the counts agree with it, and going on with the rest of
    the messages gives the uninterrupted replay to the bit (estimates and summary); ``finish()`` instead gives what
    a pipeline that got the same messages one by one gives."""
    messages, vehicle, whole, whole_summary = circle
    pipeline, sink = _interrupted(monkeypatch, at, how, cuts)
    delivered = list(sink.got)
    assert delivered == whole[:len(delivered)]
    assert 0 < len(delivered) < len(whole) // 2
    _counts_agree(pipeline.summary(), len(delivered))
    assert len(pipeline.queue._deferred.ints)  # the window's messages not made yet: push makes them, loses none
    pushed = _go_on(pipeline, sink, messages)
    assert sink.got == whole
    assert pipeline.summary() == whole_summary
    # finishing instead: what the same messages pushed one by one give
    pipeline, sink = _interrupted(monkeypatch, at, how, cuts)
    reference = Pipeline(vehicle)
    wanted = _Count()
    for role, msg in [item for item in messages if item[0] != "ground_truth"][:pushed]:
        for est in reference.push(role, msg):
            wanted.on_estimate(est)
    for pipe, got in ((pipeline, sink), (reference, wanted)):
        for est in pipe.finish():
            got.on_estimate(est)
    assert sink.got == wanted.got
    assert pipeline.summary() == reference.summary()
    pipeline.salvage()  # nothing left to store: another call changes nothing
    assert pipeline.summary() == reference.summary()


def _go_on(pipeline, sink, messages) -> int:
    """After an interruption: the messages the pipeline has not received pushed one by one (the per-message path)
    into ``sink``, then finish; returns how many it had received."""
    pushed = sum(pipeline.received_counts().values())
    for role, msg in [item for item in messages if item[0] != "ground_truth"][pushed:]:
        for est in pipeline.push(role, msg):
            sink.on_estimate(est)
    for est in pipeline.finish():
        sink.on_estimate(est)
    return pushed


class _CountBlocks(_Count):
    """_Count that takes blocks (runner.Sink.on_estimates)."""

    def on_estimates(self, block) -> None:
        for estimate in block.estimates():
            self.on_estimate(estimate)


@pytest.mark.parametrize(("at", "how"), [(80, "raise"), (40, "signal")])
def test_an_interrupted_walk_loses_no_estimate_of_a_block(monkeypatch, circle, at, how):
    """The same with a sink that takes blocks: the walk's block is delivered, the counts agree, and going on gives
    the uninterrupted replay."""
    messages, _, whole, whole_summary = circle
    pipeline, sink = _interrupted(monkeypatch, at, how, 0, _CountBlocks)
    delivered = list(sink.got)
    assert 0 < len(delivered) < len(whole) // 2
    assert delivered == whole[:len(delivered)]
    _counts_agree(pipeline.summary(), len(delivered))
    assert not pipeline.estimate_blocks
    _go_on(pipeline, sink, messages)
    assert sink.got == whole
    assert pipeline.summary() == whole_summary


def test_a_kernel_raising_in_the_walk_keeps_what_came_before(monkeypatch, circle):
    """An exception inside the walk (here its Python form, a kernel raising at one IMU measurement: numba raises
    after the same stores): the estimates of every measurement before it are delivered, the counts and the clock
    agree with them."""
    messages, vehicle, whole, _ = circle
    runloop._compiled_walk()  # sets the kernels it calls
    imu_apply = runloop._IMU_APPLY
    stamps = sorted(m.stamp_ns for r, m in messages if r == ROLE_IMU)
    bad = stamps[1000] + 1  # the first IMU measurement after it raises

    def raising(*args):
        if args[-3] >= bad:
            raise ZeroDivisionError("float division by zero")
        return imu_apply(*args)

    monkeypatch.setattr(runloop, "_IMU_APPLY", raising)
    monkeypatch.setattr(runloop, "_compiled_walk", lambda: runloop._walk)
    with read_log(CIRCLE) as log:
        pipeline = Pipeline(vehicle)
        sink = _Count()
        with pytest.raises(ZeroDivisionError):
            runner.run(log.messages(), pipeline, [sink])
    assert pipeline._run_loop.walked > 1000
    got = sink.got
    made = [int(e[1:e.index(",")]) for e in whole]
    before = sum(1 for s in made if s <= stamps[1001])  # an estimate at the same stamp comes first (its rank)
    assert got == whole[:before]
    _counts_agree(pipeline.summary(), len(got))
    assert pipeline._t <= stamps[1001] and pipeline.summary()["applied"]["imu"] == 1001


# --- what the loop leaves in the window: deferred, the same as the pushes leave it ------------------------------


def _window(queue, entries) -> tuple:
    """The window's state as tests/estimator/test_ordering.py compares it: the held entries (their messages by
    value), the counters, each lane's stamps (settled)."""
    lanes = {}
    for role, lane in queue._lanes.items():
        lane.settle()
        lanes[role] = (list(lane.released), set(lane.known), lane.rank)
    return ([(*h[:4], h[4]) for h in entries], queue._seq, queue.newest_ns, queue.released_ns, lanes)


@pytest.mark.parametrize("kind", ["clean", "out_of_order", "duplicate", "back"])
def test_the_window_the_loop_defers_is_the_one_push_leaves(paper, inputs, tmp_path, kind):
    """After each batch through ``Pipeline.push_run`` (the run loop, the window's held measurements and the two
    lanes' state deferred in its arrays) the window made from them is the one the same measurements pushed one by
    one leave; its messages are made once (the same objects at each reading, the batch's own), and reading the
    window does not change what the loop does next (checked at every batch, the replay goes on alike)."""
    path = tmp_path / f"{kind}.mcap"
    _write(path, _hostile(inputs, kind), paper)
    with read_log(path) as log:
        wanted = [item for item in log.messages() if item[0] != "ground_truth"]
    pipeline = Pipeline(paper)
    reference = Pipeline(paper).queue
    skip = {"ground_truth": [0]}
    pushed = deferred = 0
    with read_log(path) as log:
        for batch in log.messages().batches():
            pipeline.push_run(batch, 0, len(batch), {ROLE_IMU, ROLE_JOINT_STATES}, skip)
            received = sum(pipeline.received_counts().values())
            for role, msg in wanted[pushed:received]:
                reference.push(msg.stamp_ns, role, msg)
            pushed = received
            queue = pipeline.queue
            tail = queue._deferred
            if tail is None:
                assert _window(queue, queue._held) == _window(reference, reference._held)
                continue
            deferred += tail.recent is not None
            entries = tail.held()  # the queue's own reading (ReorderQueue._undefer) makes these
            assert _window(queue, entries) == _window(reference, reference._held)
            for entry, again, (*_, pos, src) in zip(entries, tail.held(), tail.ints.tolist(), strict=True):
                assert entry[4] is again[4] is tail.sources[src].items[pos][1]
    assert deferred > 3
    assert pipeline._run_loop.walked > len(wanted) // 3
    pipeline.queue._undefer()
    assert _window(pipeline.queue, pipeline.queue._held) == _window(reference, reference._held)
    assert [(s, r, m) for s, r, m in pipeline.queue.drain()] == reference.drain()


def test_a_duplicate_that_starts_a_run_is_found_in_the_deferred_lanes(paper, inputs, tmp_path, monkeypatch):
    """A measurement repeated right after a progress mark (where a run ends): the next run's first item has the
    newest stamp, and the lane's state (deferred in the loop's arrays) knows it: a duplicate, as push finds it."""
    monkeypatch.setattr(runner, "PROGRESS_EVERY", 700)
    stream = list(inputs)
    for mark in (2100, 1400):
        at = mark - 1
        while stream[at][0] == "ground_truth":
            at -= 1
        stream.insert(mark, stream[at])  # the last measurement before the mark (the ground truth is not pushed)
    path = tmp_path / "boundary.mcap"
    _write(path, stream, paper)
    found = []
    knows = runloop._Tail.knows
    monkeypatch.setattr(runloop._Tail, "knows", lambda self, kind, stamp: found.append(knows(self, kind, stamp))
                        or found[-1])
    with read_log(path) as log:
        fast, _ = _replay(log.messages(), paper, progress=True)
    reference, _ = _one_by_one(path, paper)
    assert fast == reference
    assert True in found
    assert json.loads(fast[1])["pipeline"]["time"]["duplicates"] >= 2


def _holds_an_array(t) -> bool:
    from numba import types

    return isinstance(t, types.Array) or any(_holds_an_array(e) for e in getattr(t, "types", ()))


def test_no_compiled_kernel_of_a_replay_returns_an_array(paper, inputs, tmp_path):
    """The kernels' scratch on the stack and their borrowed arrays (``jit.stack_zeros``, ``jit.borrowed``) have no
    owner once the call returns: no kernel a replay compiles may return an array (nor a tuple holding one)."""
    from omnifuse.estimator import imu_kernel, tracks_kernel

    path = tmp_path / "clean.mcap"
    _write(path, _hostile(inputs, "clean"), paper)
    with read_log(path) as log:
        _, pipeline = _replay(log.messages(), paper, progress=False)
    kernels = [pipeline._run_loop.walk, *imu_kernel._COMPILED.values(), *tracks_kernel._COMPILED.values()]
    signatures = [(kernel, sig) for kernel in kernels for sig in kernel.nopython_signatures]
    assert len({id(kernel) for kernel, _ in signatures}) >= 3  # the walk, the IMU's and the tracks' kernels ran
    assert not [(kernel, sig) for kernel, sig in signatures if _holds_an_array(sig.return_type)]
