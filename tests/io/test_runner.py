"""omnifuse.runner.run: every input to every sink, truth never to the pipeline, sinks closed even on failure."""

from __future__ import annotations

import pytest
from logs_testdata import motion_messages, paper_vehicle

from omnifuse.estimator import Pipeline
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES
from omnifuse.runner import run

ROLE = {"/imu": ROLE_IMU, "/joint_states": ROLE_JOINT_STATES, "/ground_truth/odom": ROLE_GROUND_TRUTH}


class Recorder:
    def __init__(self) -> None:
        self.inputs: list[str] = []
        self.estimates: list = []
        self.closed = 0

    def on_input(self, role, msg) -> None:
        self.inputs.append(role)

    def on_estimate(self, estimate) -> None:
        self.estimates.append(estimate)

    def close(self) -> None:
        self.closed += 1


class CountingPipeline(Pipeline):
    """The real pipeline, noting the roles it is given."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.roles_pushed: set[str] = set()

    def push(self, role, msg):
        self.roles_pushed.add(role)
        return super().push(role, msg)


def source(seconds: float = 3.0):
    return [(ROLE[t], m) for t, m in motion_messages(paper_vehicle(), seconds)]


def test_run_feeds_sinks_and_pipeline_and_summarises():
    messages = source()
    sinks = [Recorder(), Recorder()]
    pipeline = CountingPipeline(paper_vehicle())
    progress = []
    summary = run(messages, pipeline, sinks, progress=lambda n, t: progress.append(n))
    assert all(s.inputs == [r for r, _ in messages] for s in sinks)
    assert all(s.closed == 1 for s in sinks)
    assert ROLE_GROUND_TRUTH not in pipeline.roles_pushed
    assert pipeline.roles_pushed == {ROLE_IMU, ROLE_JOINT_STATES}
    assert summary["estimates"] == len(sinks[0].estimates) > 0
    last = sinks[0].estimates[-1]
    assert summary["final_pose"] == {"x": last.x, "y": last.y, "yaw": last.yaw}
    assert summary["inputs"] == {ROLE_IMU: 601, ROLE_JOINT_STATES: 301, ROLE_GROUND_TRUTH: 301}
    assert summary["first_stamp_ns"] == messages[0][1].stamp_ns
    assert summary["last_stamp_ns"] == messages[-1][1].stamp_ns
    assert progress == []   # fewer messages than PROGRESS_EVERY


def test_sinks_are_closed_when_the_source_fails():
    def failing():
        yield from source(0.5)
        raise RuntimeError("cable pulled")

    sink = Recorder()
    with pytest.raises(RuntimeError):
        run(failing(), Pipeline(paper_vehicle()), [sink])
    assert sink.closed == 1 and sink.inputs


def test_a_sink_that_takes_no_inputs_gets_only_estimates(tmp_path):
    """An empty ``input_roles`` skips on_input (McapSink without roles to copy says so); estimates still arrive."""
    from omnifuse.io.mcap_writer import LogWriter
    from omnifuse.io.sinks import McapSink

    class EstimatesOnly(Recorder):
        input_roles = frozenset()

    messages = source(1.0)
    sinks = [EstimatesOnly(), Recorder()]
    run(messages, Pipeline(paper_vehicle()), sinks)
    assert sinks[0].inputs == [] and sinks[1].inputs
    assert len(sinks[0].estimates) == len(sinks[1].estimates) > 0
    with LogWriter(tmp_path / "a.mcap") as writer:
        assert McapSink(writer).input_roles == frozenset()
        assert McapSink(writer, copy_roles={ROLE_GROUND_TRUTH: "/ground_truth/odom"}).input_roles == {ROLE_GROUND_TRUTH}

        class Counting(McapSink):  # a subclass with its own on_input (live's RecordingSink) always takes them
            def on_input(self, role, msg) -> None:
                pass

        assert Counting(writer).input_roles is None


def test_a_sink_with_input_roles_gets_only_those_inputs_and_every_estimate():
    from omnifuse.io.sinks import TrajectorySink

    class TruthOnly(Recorder):
        input_roles = frozenset({ROLE_GROUND_TRUTH})

    messages = source()
    picky, everything, trajectory = TruthOnly(), Recorder(), TrajectorySink()
    run(messages, Pipeline(paper_vehicle()), [picky, everything, trajectory])
    assert picky.inputs == [ROLE_GROUND_TRUTH] * 301 and len(everything.inputs) == len(messages)
    assert len(picky.estimates) == len(everything.estimates) == len(trajectory.estimate) > 0
    assert len(trajectory.truth) == 301
    assert list(trajectory.estimate.x) == [e.x for e in everything.estimates]
    assert list(trajectory.estimate.stamps) == [e.stamp_ns for e in everything.estimates]


@pytest.fixture(scope="module")
def cut_log(tmp_path_factory):
    """A noisy synthetic log with ground truth, cut at two thirds (no summary: the reader walks what is left)."""
    from logs_testdata import write_synthetic_log

    path = write_synthetic_log(tmp_path_factory.mktemp("lazy") / "whole.mcap", seconds=16.0)
    cut = path.with_name("cut.mcap")
    data = path.read_bytes()
    cut.write_bytes(data[:len(data) * 2 // 3])
    return cut


class Inputs(Recorder):
    """Every input it takes, floats as their bits; every estimate's values."""

    def __init__(self, roles) -> None:
        super().__init__()
        self.input_roles = roles

    def on_input(self, role, msg) -> None:
        import dataclasses
        import struct

        def of(value):
            return struct.pack("<d", value) if isinstance(value, float) else (
                tuple(map(of, value)) if isinstance(value, tuple) else value)

        self.inputs.append((role, type(msg).__name__, *(of(getattr(msg, f.name)) for f in dataclasses.fields(msg))))

    def on_estimate(self, estimate) -> None:
        self.estimates.append((estimate.stamp_ns, estimate.x, estimate.y, estimate.yaw, *estimate.twist.tolist()))


@pytest.mark.parametrize("takes", [ROLE_GROUND_TRUTH, ROLE_IMU, None])
def test_a_sink_gets_every_input_of_a_log_whose_messages_are_made_lazily(cut_log, takes):
    """A log's lists make their IMU and joint-state messages only when read (the run loop reads the columns): a
    sink that takes inputs (the ground truth only, in any order as the metrics' trajectory does, the IMU, all of
    them) gets every one of them, the same to the bit and in the same order, as from the messages read one by one,
    and the estimates are the same."""
    from omnifuse.io.mcap_reader import read_log

    roles = None if takes is None else frozenset({takes})
    got, want = Inputs(roles), Inputs(roles)
    got.inputs_in_any_order = takes == ROLE_GROUND_TRUTH  # as the metrics' trajectory: the runs pass over truth
    pipeline = Pipeline(paper_vehicle())
    with read_log(cut_log) as log:
        summary = run(log.messages(), pipeline, [got])
        assert log.loss.damaged
    with read_log(cut_log) as log:
        eager = list(log.messages())
    reference = run(iter(eager), Pipeline(paper_vehicle()), [want])  # not a list: message by message
    assert got.inputs == want.inputs and len(got.inputs) == sum(takes in (None, r) for r, _ in eager) > 300
    assert got.estimates == want.estimates and len(got.estimates) > 400
    assert summary["inputs"] == reference["inputs"]
    if takes == ROLE_GROUND_TRUTH:
        assert pipeline._run_loop and pipeline._run_loop.walked > len(eager) // 2  # the run loop did the work
