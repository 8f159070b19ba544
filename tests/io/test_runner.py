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
