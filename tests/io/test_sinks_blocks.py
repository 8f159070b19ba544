"""Sinks fed the compiled run loop's estimates as blocks (``on_estimates``, :class:`omnifuse.runner.Sink`) against the
same sinks fed every estimate as an object (``on_estimate``): a real replay of a sample log through
``runner.run``, the MCAP output read back by mcap's own reader record by record, the trajectory's arrays, and a
sink without ``on_estimates`` beside block sinks getting the same objects as without them."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader

from omnifuse import runner
from omnifuse.estimator import Pipeline
from omnifuse.io.mcap_reader import read_log
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.io.sinks import McapSink, TrajectorySink
from omnifuse.messages import ROLE_GROUND_TRUTH

from support import REPO

CIRCLE = REPO / "datasets" / "samples" / "circle.mcap"


@pytest.fixture(scope="module")
def sparse_truth(tmp_path_factory):
    """circle.mcap's first 15 s with every 50th ground-truth message only: runs long enough for the run loop between
    them, so that copied inputs come between the estimates an MCAP sink holds back."""
    path = tmp_path_factory.mktemp("blocks") / "sparse-truth.mcap"
    with read_log(CIRCLE) as log, LogWriter(path, vehicle=log.vehicle()) as out:
        topics = {c.role: c.topic for c in log.channels() if c.role}
        truth = 0
        start = log.index.statistics.message_start_time
        for role, msg in log.messages():
            if msg.stamp_ns > start + 15 * 10**9:
                break
            if role == ROLE_GROUND_TRUTH:
                truth += 1
                if truth % 50:
                    continue
            out.write(topics[role], msg)
    return path


class _Objects:
    """A sink as one without ``on_estimates``: every estimate goes to its ``on_estimate``."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self.input_roles = sink.input_roles
        self.inputs_in_any_order = getattr(sink, "inputs_in_any_order", False)

    def on_input(self, role, msg) -> None:
        self.sink.on_input(role, msg)

    def on_estimate(self, estimate) -> None:
        self.sink.on_estimate(estimate)

    def close(self) -> None:
        self.sink.close()


class _Seen:
    """Keeps each estimate's values and diagnostics (no ``on_estimates``)."""

    input_roles: frozenset = frozenset()

    def __init__(self) -> None:
        self.got: list[str] = []

    def on_input(self, role, msg) -> None:  # pragma: no cover - input_roles is empty
        raise AssertionError(role)

    def on_estimate(self, e) -> None:
        self.got.append(repr([e.stamp_ns, e.x, e.y, e.yaw, *e.twist.tolist(), *e.pose_covariance.ravel().tolist(),
                              *e.twist_covariance.ravel().tolist(), sorted(dict(e.diagnostics).items())]))

    def close(self) -> None:
        pass


def _records(path) -> list[tuple]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _replay(path, blocks: bool, copy: dict[str, str], extra=(), source=CIRCLE) -> tuple:
    """A log (circle.mcap) through runner.run into an MCAP sink and a trajectory sink; returns the output's records, the
    trajectory's arrays, the summary and the number of blocks the MCAP sink took."""
    taken = [0]
    with read_log(source) as log:
        vehicle = log.vehicle()
        writer = LogWriter(path, vehicle=vehicle)
        mcap = McapSink(writer, copy_roles=copy)
        trajectory = TrajectorySink()
        if blocks:
            take = mcap.on_estimates

            def counted(block) -> None:
                taken[0] += 1
                take(block)

            mcap.on_estimates = counted
            sinks = [mcap, trajectory, *extra]
        else:
            sinks = [_Objects(mcap), _Objects(trajectory), *extra]
        pipeline = Pipeline(vehicle)
        summary = runner.run(log.messages(), pipeline, sinks)
    assert pipeline._run_loop, "the replay took the compiled run loop"
    summary.pop("wall_time_s")
    poses = trajectory.estimate
    arrays = [bytes(a) for a in (poses.stamps, poses.x, poses.y, poses.yaw)]
    return _records(path), arrays, summary, taken[0]


def test_block_fed_sinks_write_what_object_fed_ones_write(tmp_path, sparse_truth):
    copy = {ROLE_GROUND_TRUTH: "/ground_truth/odom"}  # inputs copied between the estimates held back
    by_block = _replay(tmp_path / "blocks.mcap", True, copy, source=sparse_truth)
    by_object = _replay(tmp_path / "objects.mcap", False, copy, source=sparse_truth)
    assert by_block[3] > 10, "the MCAP sink took blocks"
    assert by_object[3] == 0
    records = by_block[0]
    assert records == by_object[0]
    assert sum(1 for r in records if r[0] == "/omnifuse/odom") == by_block[2]["estimates"] > 1000
    assert sum(1 for r in records if r[0] == "/ground_truth/odom") >= 25
    assert by_block[1] == by_object[1]
    assert len(by_block[1][0]) == 8 * by_block[2]["estimates"]
    assert by_block[2] == by_object[2]


def test_a_sink_without_blocks_beside_block_sinks_gets_the_same_estimates(tmp_path, sparse_truth):
    beside, alone = _Seen(), _Seen()
    by_block = _replay(tmp_path / "blocks.mcap", True, {}, [beside], sparse_truth)
    _replay(tmp_path / "objects.mcap", False, {}, [alone], sparse_truth)
    assert by_block[3] > 10
    assert beside.got == alone.got
    assert len(beside.got) == by_block[2]["estimates"]


class _Failing(_Seen):
    """Takes blocks and raises at its ``at``-th estimate (in the middle of a block)."""

    def __init__(self, at: int, exc: type[BaseException]) -> None:
        super().__init__()
        self.at, self.exc, self.count = at, exc, 0

    def on_estimate(self, e) -> None:
        if self.count == self.at:
            raise self.exc("sink failed")
        self.count += 1
        super().on_estimate(e)

    def on_estimates(self, block) -> None:
        for estimate in block.estimates():
            self.on_estimate(estimate)


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_a_sink_that_fails_inside_a_block_keeps_it_from_no_sink_after_it(sparse_truth, exc):
    """The sinks after a failing (or interrupted) block sink still get the whole block: the output file and the
    metrics' trajectory end on the same estimate; the failure is raised after them."""
    failing, after = _Failing(700, exc), _Seen()
    with read_log(sparse_truth) as log:
        pipeline = Pipeline(log.vehicle())
        with pytest.raises(exc):
            runner.run(log.messages(), pipeline, [failing, after])
    assert pipeline._run_loop
    assert len(failing.got) == 700
    assert len(after.got) > 700, "the sink after the failing one got the rest of the block"


def test_an_mcap_sink_whose_count_fell_behind_its_held_estimates_writes_them_all(tmp_path):
    """A Ctrl-C between appending a held-back estimate and counting it leaves the count short: closing still
    writes every held estimate (the rows are counted from the items)."""
    got = _Seen()
    objects = []
    got.on_estimate = objects.append  # type: ignore[method-assign]
    with read_log(CIRCLE) as log:
        vehicle = log.vehicle()
        runner.run(log.messages(), Pipeline(vehicle), [got])
    path = tmp_path / "held.mcap"
    sink = McapSink(LogWriter(path, vehicle=vehicle))
    for estimate in objects[:300]:
        sink.on_estimate(estimate)
    sink._pending.append(objects[300])  # what the interrupted on_estimate had done
    sink.close()
    assert sum(1 for r in _records(path) if r[0] == "/omnifuse/odom") == 301


def test_a_trajectory_interrupted_between_its_appends_keeps_whole_poses_only(sparse_truth):
    """A Ctrl-C between the appends of one pose (object or block) leaves no pose without its stamp: the trajectory and
    the final pose are the complete ones, and the poses appended after it line up."""
    blocks: list = []
    whole = TrajectorySink()
    seen = _Seen()
    seen.on_estimates = blocks.append  # type: ignore[attr-defined]
    with read_log(sparse_truth) as log:
        runner.run(log.messages(), Pipeline(log.vehicle()), [whole, seen])
    assert blocks, "the run loop made no block"
    block = blocks[0]
    sink = TrajectorySink()
    e = sink.estimate
    e.x.frombytes(block.rows[:, 0].copy().tobytes())  # what an interrupted extend had done: x in, no stamps
    assert len(sink.estimate.trajectory().stamps_ns) == 0 and sink.estimate.final_pose() is None
    sink.on_estimates(block)
    e.x.append(1.0)  # an interrupted on_estimate: x and y of the next pose, not its stamp
    e.y.append(2.0)
    traj = e.trajectory()
    assert len(e.x) == len(e.y) == len(e.yaw) == len(e.stamps) == len(block)
    assert len(traj.stamps_ns) == len(block) and e.final_pose() == {"x": block.rows[-1, 0], "y": block.rows[-1, 1],
                                                            "yaw": block.rows[-1, 2]}
    e.x.append(3.0)
    sink.on_estimates(block)  # goes on after it: the poses line up
    assert len(e.x) == len(e.y) == len(e.yaw) == len(e.stamps) == 2 * len(block)
    assert list(e.x[len(block):]) == block.rows[:, 0].tolist()
