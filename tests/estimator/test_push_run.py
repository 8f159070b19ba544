"""The replay's lane into the pipeline against the generic path, on hostile streams: Pipeline.push_run and
push_many against push one message at a time, and runner.run on a source that hands out lists against the same
messages one by one. Everything must be the same: every estimate (values and diagnostics), the summary (in its
order), the warnings, and for the runner every call to a sink and to progress, in order."""

from __future__ import annotations

import dataclasses
import json
import random

import pytest

from omnifuse import runner
from omnifuse.estimator import Pipeline
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_TF_STATIC, TFMessage
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning

HOUR = 3600 * 10**9


@pytest.fixture(scope="module")
def inputs(paper):
    data = generate(SyntheticSpec(paper, plan_turning(), seed=11, gyro_bias_radps=0.01))
    truth = [(role, msg) for role, msg in data.messages if role == ROLE_GROUND_TRUTH]
    return data.inputs()[:2400], truth[:600]


def _hostile(inputs: list, seed: int, rate: float) -> list:
    """The stream with, at a rate, neighbours swapped (within the window), duplicates, a copy far ahead or behind,
    bad stamps (negative, a bool, a float), the wrong type, an unknown role, tf_static, values of the wrong size,
    and the whole stream jumping back an hour and forward again."""
    rng = random.Random(seed)
    out = list(inputs)
    for k in range(len(out) - 1):
        if rng.random() < 0.03 * rate:
            out[k], out[k + 1] = out[k + 1], out[k]
    stream = []
    shift = 0
    for k, (role, msg) in enumerate(out):
        if k == len(out) // 2 and rate >= 1.0:
            shift = -HOUR
        elif k == 3 * len(out) // 4 and rate >= 1.0:
            shift = 0
        if shift:
            msg = dataclasses.replace(msg, stamp_ns=msg.stamp_ns + shift)
        stream.append((role, msg))
        r = rng.random() / rate
        if r < 0.02:
            stream.append((role, msg))  # a duplicate
        elif r < 0.03:
            stream.append((role, dataclasses.replace(msg, stamp_ns=msg.stamp_ns + rng.choice([1, -1]) * 40 * 10**9)))
        elif r < 0.035:
            stream.append((role, dataclasses.replace(msg, stamp_ns=rng.choice([-5, True, 1.5]))))
        elif r < 0.04:
            stream.append((role, "not a message"))
        elif r < 0.042:
            stream.append(("other", msg))
        elif r < 0.044:
            stream.append((ROLE_TF_STATIC, TFMessage(())))
        elif r < 0.046 and role == ROLE_JOINT_STATES:
            stream.append((role, dataclasses.replace(msg, stamp_ns=msg.stamp_ns + 1000, velocity=(1.0,))))
    return stream


def _fingerprint(estimate) -> str:
    values = [estimate.stamp_ns, estimate.x, estimate.y, estimate.yaw, *estimate.twist.tolist(),
              *estimate.pose_covariance.ravel().tolist(), *estimate.twist_covariance.ravel().tolist()]
    return repr(values) + repr(sorted(dict(estimate.diagnostics).items()))


def _outcome(pipeline: Pipeline, estimates: list) -> tuple:
    return ([_fingerprint(e) for e in estimates], json.dumps(pipeline.summary(), default=repr),
            list(pipeline.warnings), pipeline.queue.clock_error())


@pytest.mark.parametrize(("seed", "rate"), [(1, 1.0), (2, 1.0), (3, 0.05), (4, 3.0)])
def test_push_run_and_push_many_give_what_push_gives(paper, inputs, seed, rate):
    stream = _hostile(inputs[0], seed, rate)
    reference = Pipeline(paper)
    expected = [e for role, msg in stream for e in reference.push(role, msg)] + reference.finish()
    expected = _outcome(reference, expected)
    assert len(expected[0]) > 500
    summary = reference.summary()
    if rate >= 1.0:  # the hostile cases happened
        time = summary["time"]
        assert time["duplicates"] and time["reordered"] and time["backward_jumps"] and summary["rejected_total"]

    many = Pipeline(paper)
    assert _outcome(many, many.push_many(stream) + many.finish()) == expected

    # in pieces of any length, with the runner's kind of role filter: a role outside it stops the run there
    rng = random.Random(seed)
    pieces = Pipeline(paper)
    got: list = []
    roles = {ROLE_IMU} if seed % 2 else {ROLE_IMU, ROLE_JOINT_STATES}
    i = 0
    stops = 0
    while i < len(stream):
        stop = min(len(stream), i + rng.randint(1, 400))
        made, j = pieces.push_run(stream, i, stop, roles)
        got += made
        assert i <= j <= stop
        if j < stop:
            assert stream[j][0] not in roles
            stops += 1
            got += pieces.push(*stream[j])
            j += 1
        i = j
    assert stops
    assert _outcome(pieces, got + pieces.finish()) == expected


class _Recorder:
    """A sink that notes every call, in order (the estimates by fingerprint)."""

    def __init__(self, calls: list, name: str, input_roles: frozenset[str] | None = None) -> None:
        self.calls, self.name = calls, name
        if input_roles is not None:
            self.input_roles = input_roles

    def on_input(self, role, msg) -> None:
        self.calls.append((self.name, "input", role, repr(msg)))

    def on_estimate(self, estimate) -> None:
        self.calls.append((self.name, "estimate", _fingerprint(estimate)))

    def close(self) -> None:
        self.calls.append((self.name, "close"))


class _Lists:
    """A source like a log's stream: iterable, and its messages as lists."""

    def __init__(self, lists: list[list]) -> None:
        self.lists = lists

    def __iter__(self):
        return (m for batch in self.lists for m in batch)

    def batches(self):
        return iter(self.lists)


@pytest.mark.parametrize(("copy", "with_all"), [(frozenset(), True), (frozenset({ROLE_IMU}), True),
                                               (frozenset(), False), (frozenset({ROLE_IMU}), False)])
def test_the_runner_on_lists_makes_the_calls_it_makes_one_by_one(paper, inputs, copy, with_all, monkeypatch):
    """With ground truth (to a sink only) among the messages, sinks that take some inputs or none, and progress
    every 97 messages: from a list (taken in slices) and from a source with lists of its own, the same calls in
    the same order, and the same summary, as from an iterator (one message at a time). Without a sink that
    takes every input, the measurements no sink takes go in runs (``push_run``, counted)."""
    monkeypatch.setattr(runner, "PROGRESS_EVERY", 97)
    runs = [0]
    push_run = Pipeline.push_run

    def counted(self, *args, **kwargs):
        runs[0] += 1
        return push_run(self, *args, **kwargs)

    monkeypatch.setattr(Pipeline, "push_run", counted)
    measurements, truth = inputs
    stream = _hostile(measurements, 5, 1.0)
    rng = random.Random(5)
    for msg in truth:
        stream.insert(rng.randrange(len(stream)), msg)
    stream.insert(0, truth[0])
    results = []
    for source in (iter(stream), stream, None):
        if source is None:
            cuts = sorted(rng.sample(range(1, len(stream)), 40))
            source = _Lists([stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)])
        calls: list = []
        sinks = [_Recorder(calls, "truth", frozenset({ROLE_GROUND_TRUTH})), _Recorder(calls, "copy", copy)]
        if with_all:
            sinks.insert(0, _Recorder(calls, "all"))
        summary = runner.run(source, Pipeline(paper), sinks, lambda n, stamp, calls=calls: calls.append((n, stamp)))
        summary.pop("wall_time_s")
        results.append((calls, json.dumps(summary, default=repr)))
    assert results[1] == results[0]
    assert results[2] == results[0]
    assert sum(1 for c in results[0][0] if c[1] == "estimate") > 1000
    if not with_all:
        assert runs[0] > 20  # the lists took the lane (the iterator never does)


class _AnyOrder(_Recorder):
    """A truth sink that keeps its inputs apart from its estimates (as the trajectory sink does)."""

    inputs_in_any_order = True


def test_a_sink_taking_inputs_in_any_order_gets_them_in_order_while_runs_pass_over_them(paper, inputs, monkeypatch):
    """A sink with ``inputs_in_any_order`` gets the same inputs in the same order and the same estimates from a
    source with lists as one message at a time, and the summary is the same; its inputs do not end the runs (far
    fewer ``push_run`` calls than for a sink that needs them in turn)."""
    runs = [0]
    push_run = Pipeline.push_run

    def counted(self, *args, **kwargs):
        runs[0] += 1
        return push_run(self, *args, **kwargs)

    monkeypatch.setattr(Pipeline, "push_run", counted)
    measurements, truth = inputs
    stream = list(measurements)
    rng = random.Random(7)
    for msg in truth:
        stream.insert(rng.randrange(len(stream)), msg)
    cuts = sorted(rng.sample(range(1, len(stream)), 20))
    lists = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    results, counts = [], []
    for kind, source in (("any", iter(stream)), ("any", _Lists(lists)), ("turn", _Lists(lists))):
        calls: list = []
        sink = (_AnyOrder if kind == "any" else _Recorder)(calls, "truth", frozenset({ROLE_GROUND_TRUTH}))
        runs[0] = 0
        summary = runner.run(source, Pipeline(paper), [sink])
        summary.pop("wall_time_s")
        counts.append(runs[0])
        inputs_seen = [c for c in calls if c[1] == "input"]
        estimates = [c for c in calls if c[1] == "estimate"]
        results.append((inputs_seen, estimates, json.dumps(summary, default=repr)))
    assert results[1] == results[0]
    assert results[2] == results[0]
    assert len(results[0][0]) == len(truth) and len(results[0][1]) > 500
    assert counts[0] == 0 and 0 < 2 * counts[1] < counts[2]
