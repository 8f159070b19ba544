"""The live guard: a measurement that makes the estimator raise is counted and the run goes on; only that
measurement is lost (those released with it are applied), and a failure outside the measurements still hands
on the estimates its call emitted before it."""

from __future__ import annotations

import dataclasses
import itertools
import json
import socket
import threading
from typing import Any

from omnifuse.config import Config
from omnifuse.estimator import Estimate, Pipeline
from omnifuse.live.api import LiveEstimator
from omnifuse.live.guard import GuardedPipeline, drops_by_reason
from omnifuse.messages import ROLE_IMU, ROLE_JOINT_STATES
from omnifuse.runner import run
from omnifuse.synthetic import SyntheticSpec, generate, plan_turning
from omnifuse.vehicle import load_vehicle

from support import VEHICLES


class FailingUnit:
    """The pipeline's real IMU unit, except that every ``every``-th measurement it gets raises (a defect in the
    estimator, injected: no real input is known to make it raise, and one that did would be fixed)."""

    def __init__(self, unit: Any, every: int) -> None:
        self.unit, self.every, self.calls, self.raised = unit, every, 0, 0

    def apply(self, stamp: int, msg: Any) -> bool:
        self.calls += 1
        if self.calls % self.every == 0:
            self.raised += 1
            raise RuntimeError(f"injected failure {self.raised}")
        return self.unit.apply(stamp, msg)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.unit, name)


def _inputs() -> tuple[Any, list]:
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    return vehicle, generate(SyntheticSpec(vehicle=vehicle, plan=plan_turning()[:3], seed=1)).inputs()


def _config() -> Config:
    # a wide reordering window: a push can release several measurements (joint states and IMU readings in stamp
    # order), so a failing IMU reading can come after joint states that already emitted estimates in that push
    return Config(filter=dataclasses.replace(Config().filter, reorder_window_s=0.5))


def _failing(pipeline: Pipeline, every: int) -> FailingUnit:
    unit = FailingUnit(pipeline.units[ROLE_IMU], every)
    pipeline.units[ROLE_IMU] = unit
    return unit


def test_estimates_emitted_before_a_failure_in_the_same_push_reach_the_sinks() -> None:
    vehicle, inputs = _inputs()
    guarded = GuardedPipeline(Pipeline(vehicle, _config()))
    failing = _failing(guarded.pipeline, every=7)
    got: list[Estimate] = []

    class Collect:
        def on_input(self, role: str, msg: Any) -> None:
            pass

        def on_estimate(self, estimate: Estimate) -> None:
            got.append(estimate)

        def close(self) -> None:
            pass

    summary = run(inputs, guarded, [Collect()])
    pipeline = summary["pipeline"]
    assert failing.raised > 10
    assert pipeline["internal_errors"] == {"RuntimeError": failing.raised}
    assert pipeline["last_internal_error"] == f"RuntimeError: injected failure {failing.raised}"
    # every estimate the pipeline emitted was handed on, none twice, in stamp order
    assert summary["estimates"] == len(got) == pipeline["estimates"] > 50
    assert len({e.stamp_ns for e in got}) == len(got)
    assert all(a.stamp_ns < b.stamp_ns for a, b in itertools.pairwise(got))
    # only the failing measurements are lost: those the window released with them were applied (before the
    # pipeline contained failures per measurement, a failing IMU reading took the rest of its push with it)
    assert pipeline["applied"][ROLE_IMU] == pipeline["received"][ROLE_IMU] - failing.raised
    assert pipeline["applied"][ROLE_JOINT_STATES] == pipeline["received"][ROLE_JOINT_STATES]
    assert drops_by_reason(None, {}, pipeline) == {"internal_error_RuntimeError": failing.raised}


def test_live_estimator_hands_on_every_estimate_despite_failures() -> None:
    vehicle, inputs = _inputs()
    got: list[Estimate] = []
    with LiveEstimator(vehicle, _config(), on_estimate=got.append, maxsize=len(inputs)) as estimator:
        failing = _failing(estimator.pipeline.pipeline, every=5)  # before the first push: the thread waits
        for role, msg in inputs:
            assert estimator.push(role, msg)
    pipeline = estimator.summary["pipeline"]
    assert failing.raised > 10 and pipeline["internal_errors"] == {"RuntimeError": failing.raised}
    assert estimator.summary["estimates"] == len(got) == pipeline["estimates"] > 50


def test_a_failure_before_anything_is_applied_returns_nothing_twice() -> None:
    """A push that raises before it applies anything must not hand on the previous call's estimates again."""
    vehicle, inputs = _inputs()
    guarded = GuardedPipeline(Pipeline(vehicle, Config()))
    first = []
    for role, msg in inputs:
        first = guarded.push(role, msg)
        if first:
            break
    assert first
    queue = guarded.pipeline.queue

    class BrokenQueue:
        def push(self, *args: Any) -> Any:
            raise RuntimeError("injected before any measurement")

    guarded.pipeline.queue = BrokenQueue()
    assert guarded.push(*inputs[-1]) == []
    guarded.pipeline.queue = queue
    assert guarded.summary()["internal_error_estimates_kept"] == 0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_bound(port: int) -> None:
    """Until something has bound ``port`` (a bind of ours fails): the receiver is listening."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        threading.Event().wait(0.02)


def test_live_cli_reports_the_failures_in_one_warning_and_keeps_the_estimates(monkeypatch, tmp_path, capsys):
    """``omnifuse live`` as run by ``omnifuse.cli.main``, datagrams over loopback, the estimator failing on every
    5th IMU reading: the run goes on, every estimate is recorded, one warning line names the failures."""
    from mcap_ros2.reader import read_ros2_messages

    import omnifuse.live.guard as guard
    from omnifuse.cli import main
    from omnifuse.live import datagram as dg
    from omnifuse.live.sender import DatagramSender, stream

    class FailingGuard(GuardedPipeline):
        def __init__(self, pipeline: Pipeline) -> None:
            super().__init__(pipeline)
            _failing(pipeline, every=5)

    monkeypatch.setattr(guard, "GuardedPipeline", FailingGuard)
    vehicle, inputs = _inputs()
    port = _free_udp_port()
    out = tmp_path / "live.mcap"

    def send() -> None:
        _wait_bound(port)
        sender = DatagramSender("127.0.0.1", port, dg.Context(joint_names=vehicle.track_names))
        try:
            stream(inputs, sender, rate=None, max_rate_hz=2000.0)
        finally:
            sender.close()

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    code = main(["live", "--listen", f"udp://127.0.0.1:{port}", "-o", str(out), "--max-idle", "1", "--quiet",
                 "--vehicle", str(VEHICLES / "paper-omnitrack.toml"), "--json"])
    sender.join(30)
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    pipeline = result["run"]["pipeline"]
    raised = pipeline["internal_errors"]["RuntimeError"]
    assert code == 0 and raised > 10 and result["dropped"]["internal_error_RuntimeError"] == raised
    warnings = [line for line in captured.err.splitlines() if "made the estimator raise" in line]
    assert warnings == [f"omnifuse: warning: {raised} measurement(s) made the estimator raise (last: RuntimeError: "
                        f"injected failure {raised}): each dropped alone, the run went on; please report this"]
    recorded = sum(1 for _ in read_ros2_messages(str(out), topics=["/omnifuse/odom"]))
    assert recorded == result["estimates"] == pipeline["estimates"] > 50
