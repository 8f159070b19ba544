"""Arbitration by evidence (sensors/imu.py, twist.py, at_rest.py) and sensor health (estimator/health.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from estimator_support import REPO, trajectory, truth_trajectory

from omnifuse.estimator.health import Health
from omnifuse.estimator.sensors.imu import BiasWalk
from omnifuse.estimator.state import GYRO_BIAS
from omnifuse.geometry import quat_multiply, yaw_quat
from omnifuse.messages import ROLE_IMU, ROLE_WHEEL_ODOM
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning


def _imu_yaw_offset(messages: list, offset_deg) -> list:
    """The IMU's absolute yaw plus ``offset_deg(t)`` [deg] at t seconds from the first message (its gyro
    untouched): a magnetic disturbance, or an IMU fusion that is wrong for a while."""
    t0 = messages[0][1].stamp_ns
    out = []
    for role, msg in messages:
        if role == ROLE_IMU:
            off = math.radians(offset_deg((msg.stamp_ns - t0) * 1e-9))
            msg = dataclasses.replace(msg, orientation=quat_multiply(yaw_quat(off), msg.orientation))
        out.append((role, msg))
    return out


def _ramp(start: float, ramp: float, hold: float, amplitude: float):
    """0 before ``start``, then linear to ``amplitude`` over ``ramp`` s, held ``hold`` s, back over ``ramp`` s."""
    def offset(t: float) -> float:
        u = t - start
        if u <= 0.0 or u >= 2 * ramp + hold:
            return 0.0
        return amplitude * min(u / ramp, 1.0, (2 * ramp + hold - u) / ramp)
    return offset


def _without_orientation(messages: list) -> list:
    return [(r, dataclasses.replace(m, orientation_covariance=(-1.0,) + (0.0,) * 8) if r == ROLE_IMU else m)
            for r, m in messages]


@pytest.fixture(scope="module")
def turning(paper):
    return generate(SyntheticSpec(paper, plan_turning(), seed=61, gyro_bias_radps=0.008, rotation_slip_factor=0.4))


def test_a_slow_ramp_is_not_followed(paper, run, turning):
    # -9 deg ramping in over 10 s (about 1 deg/s: a level gate alone follows it), held 10 s, ramping out
    messages = _imu_yaw_offset(turning.inputs(), _ramp(12.0, 10.0, 10.0, -9.0))
    estimates, pipeline = run(paper, messages)
    metrics = trajectory_metrics(trajectory(estimates), truth_trajectory(turning.messages))
    assert metrics["yaw_max_deg"] < 1.5  # the 9 deg never reached the estimate
    assert pipeline.summary()["gated"]["imu_yaw"] > 500
    assert max(e.diagnostics["imu_yaw/slope_deg_per_s"] for e in estimates) < -0.5 or \
        min(e.diagnostics["imu_yaw/slope_deg_per_s"] for e in estimates) < -0.5


def test_a_reference_wrong_for_minutes_costs_no_more_than_none(paper, run):
    spec = SyntheticSpec(paper, plan_turning() * 4, seed=62, gyro_bias_radps=0.008, rotation_slip_factor=0.4)
    data = generate(spec)
    truth = truth_trajectory(data.messages)
    # 20 deg ramped in over 10 s, wrong for two minutes, ramping out again; 30 s more of the true reference
    wrong = _imu_yaw_offset(data.inputs(), _ramp(20.0, 10.0, 100.0, 20.0))
    with_wrong, pipeline = run(paper, wrong)
    without, _ = run(paper, _without_orientation(data.inputs()))
    m_wrong = trajectory_metrics(trajectory(with_wrong), truth)
    m_none = trajectory_metrics(trajectory(without), truth)
    # the gyro's own drift is the cost (the re-anchored reference holds the yaw error it had then; without a
    # reference the gyro's random walk goes on): no more than the gyro alone's worst error, plus a little
    assert m_wrong["yaw_max_deg"] <= m_none["yaw_max_deg"] + 0.3
    assert m_wrong["ate_rmse_m"] <= 1.5 * m_none["ate_rmse_m"] + 0.005
    summary = pipeline.summary()
    assert summary["imu"]["yaw_realigned"] >= 2  # re-examined and re-anchored twice, never locked out
    assert summary["health"]["imu_yaw"]["seconds"]["faulted"] > 10.0
    assert summary["health"]["imu_yaw"]["state"] == "healthy"


def test_a_twist_sources_over_reported_rotation_goes_into_k_not_the_bias(vehicle, run):
    robot = vehicle("twist-robot")
    data = generate(SyntheticSpec(robot, plan_turning(), seed=63, gyro_bias_radps=0.004,
                                  wheel_odom_sigma_radps=0.02))
    # a skid-steer computing its yaw rate with the nominal track width: twice the body's
    messages = [(r, dataclasses.replace(m, angular=(m.angular[0], m.angular[1], 2.0 * m.angular[2]))
                 if r == ROLE_WHEEL_ODOM else m) for r, m in data.inputs()]
    estimates, pipeline = run(robot, messages)
    state = pipeline.summary()["state"]
    assert state["rotation_slip"] == pytest.approx(0.5, abs=0.05)
    assert state["gyro_bias"] == pytest.approx(0.004, abs=0.002)
    assert trajectory_metrics(trajectory(estimates), truth_trajectory(data.messages))["yaw_rmse_deg"] < 1.0


def test_imu_yaw_health_goes_disturbed_and_back_to_healthy(paper, run):
    data = generate(SyntheticSpec(paper, plan_turning(), seed=64, rotation_slip_factor=0.4,
                                  disturbances=(Disturbance(12.0, 4.0, 15.0),)))
    estimates, pipeline = run(paper, data.inputs())
    t0 = estimates[0].stamp_ns
    states = [(round((e.stamp_ns - t0) * 1e-9, 2), e.diagnostics.get("health/imu_yaw", 0.0)) for e in estimates]
    assert all(s == 0.0 for t, s in states if t < 11.5)
    assert any(s == 1.0 for t, s in states if 12.5 <= t < 16.0)
    assert states[-1][1] == 0.0
    health = pipeline.summary()["health"]
    assert health["imu_yaw"]["state"] == "healthy" and health["imu_yaw"]["transitions"] >= 2
    assert health["imu_yaw"]["seconds"]["disturbed"] >= 3.5
    assert health["gyro"]["state"] == "healthy" and health["tracks"]["state"] in ("healthy", "disturbed")


def test_health_faults_after_a_long_rejection_and_recovers_at_once():
    diagnostics: dict[str, float] = {}
    health = Health(diagnostics, faulted_s=10.0)
    s = 1_000_000_000
    assert health.report("gyro", 0, True) == 0 and diagnostics["health/gyro"] == 0.0
    assert health.report("gyro", 1 * s, False) == 1
    assert health.report("gyro", 10 * s, False) == 1
    assert health.report("gyro", 11 * s, False) == 2 and diagnostics["health/gyro"] == 2.0
    assert health.report("gyro", 12 * s, True) == 0
    summary = health.summary()["gyro"]
    assert summary["transitions"] == 3 and summary["seconds"] == {"healthy": 1.0, "disturbed": 10.0, "faulted": 1.0}


def test_jackal_end_point_is_within_the_target(run):
    from omnifuse.config import Config
    from omnifuse.io.mcap_reader import read_log
    from omnifuse.io.topics import apply_topic_overrides
    from omnifuse.vehicle import load_vehicle

    topics = apply_topic_overrides(Config().topics, ["imu=/imu/data"])
    log = read_log(REPO / "datasets" / "real" / "jackal-rl-test2.mcap", topics)
    estimates, pipeline = run(load_vehicle(REPO / "datasets" / "vehicles" / "jackal.toml"), log.messages())
    end = math.hypot(estimates[-1].x, estimates[-1].y)
    assert end == pytest.approx(3.58, abs=0.3)  # robot_localization's end point (datasets/real/README.md)
    summary = pipeline.summary()
    assert abs(summary["state"]["gyro_bias"]) < 0.01  # the wheels' 7.4x yaw rate went into k, not the bias
    assert summary["gated"]["imu_yaw"] < 0.2 * summary["applied"]["imu"]  # the IMU yaw is not locked out


def _rests(walk: float, seed: int, intervals: int = 30, gap_s: float = 11.5, rest_s: float = 1.5,
           rate_hz: float = 100.0, noise: float = 0.005, bias: float = 0.01) -> list[tuple[np.ndarray, np.ndarray]]:
    """(stamps, gyro rates) of ``intervals + 1`` rests of ``rest_s`` every ``gap_s``, the bias random-walking with
    density ``walk`` [rad/s/sqrt(s)] throughout (what the gyro reads between the rests does not matter)."""
    rng = np.random.default_rng(seed)
    k = round(rest_s * rate_hz)
    out = []
    for j in range(intervals + 1):
        if j:
            bias += rng.normal(0.0, walk * math.sqrt(gap_s - rest_s))
        steps = np.cumsum(rng.normal(0.0, walk * math.sqrt(1.0 / rate_hz), k))
        out.append((j * gap_s + np.arange(k) / rate_hz, bias + steps + rng.normal(0.0, noise, k)))
        bias += steps[-1]
    return out


def _walk(rests: list, prior: float = 2e-4, floor: float = 1e-5, noise: float = 0.005) -> BiasWalk:
    w = BiasWalk(prior**2, floor**2)
    for t, rate in rests:
        for ti, ri in zip(t.tolist(), rate.tolist(), strict=True):
            w.add(ti, ri, noise**2, True)
        w.add(float(t[-1]) + 0.01, 0.3, noise**2, False)  # moving: the rest ends
    return w


@pytest.mark.parametrize(("walk", "intervals", "gap_s"), [
    (5e-5, 30, 11.5), (1e-4, 10, 11.5), (1e-4, 30, 11.5), (2e-4, 10, 11.5), (2e-4, 30, 11.5), (5e-4, 30, 11.5),
    (1e-4, 30, 1.9),  # 0.4 s moves between the stops: each interval's walk far below the rests' noise
])
def test_the_bias_walk_measured_at_the_rests_is_within_a_factor_3_of_the_truth(walk, intervals, gap_s):
    # Monte-Carlo over 60 seeds at the default gyro noise (0.005 rad/s, 100 Hz) and 1.5 s rests: the measured
    # walk is within a factor 3 of the truth in at least 95 % of the seeds (after 30 intervals: a factor 2 in
    # 90 %), never at the floor (a plain mean of per-interval estimates ended there in 7-17 % of such seeds)
    got = np.array([math.sqrt(_walk(_rests(walk, seed, intervals, gap_s)).density2()) for seed in range(60)])
    ratio = got / walk
    if intervals >= 30:
        assert np.mean((ratio > 0.5) & (ratio < 2.0)) >= 0.9, np.sort(ratio)
    assert np.mean((ratio > 1 / 3) & (ratio < 3.0)) >= 0.95, np.sort(ratio)
    assert got.min() > 2e-5


def test_without_rests_the_prior_walk_stays_and_the_floor_holds():
    w = BiasWalk(2e-4**2, 1e-5**2)
    for i in range(2000):
        w.add(i * 0.005, 0.01, 0.0025**2, False)
    assert w.intervals == 0 and w.density2() == 2e-4**2
    # a bias that does not move at all over 200 rests, without noise: the posterior goes down to the floor's
    # neighbourhood, never below it
    w = _walk(_rests(0.0, seed=8, intervals=200, noise=0.0), noise=0.0025)
    assert w.intervals == 200
    assert 1e-5**2 <= w.density2() < (3e-5) ** 2


def test_a_restarted_clock_measures_no_interval_across_the_jump():
    # two rests on the old clock (488.5 s, 500 s); the clock jumps back, and on the new one the rests come at
    # 505 s and 516.5 s with the bias 0.02 rad/s away: 500 -> 505 s is no interval (a step of 0.02 rad/s in 5 s
    # would say a walk of about 9e-3), the first rest on the new clock starts afresh
    old = _rests(1e-4, seed=3, intervals=1)
    new = _rests(1e-4, seed=4, intervals=1, bias=0.03)
    w = _walk([(t + 488.5, r) for t, r in old])
    assert w.intervals == 1
    before = w.density2()
    w.restart()
    for t, rate in new:
        for ti, ri in zip((t + 505.0).tolist(), rate.tolist(), strict=True):
            w.add(ti, ri, 0.005**2, True)
        w.add(float(t[-1]) + 505.01, 0.3, 0.005**2, False)
    assert w.intervals == 2
    assert w.density2() < 4 * before


def test_a_rest_ends_when_the_tracks_stop_arriving(paper, run):
    # three laps with rests between them; the joint states stop arriving 0.5 s into the second rest (48.5 s) and
    # come back 12 s later, the body having driven and turned meanwhile (0.8 rad/s): that gyro is no rest
    laps = generate(SyntheticSpec(paper, plan_turning() * 3, seed=61, gyro_bias_radps=0.008,
                                  rotation_slip_factor=0.4))
    inputs = laps.inputs()
    t0 = inputs[0][1].stamp_ns
    dropped = [(r, m) for r, m in inputs if not (r == "joint_states" and 49e9 < m.stamp_ns - t0 < 61e9)]
    assert len(dropped) < len(inputs)
    estimates, pipeline = run(paper, dropped)
    assert estimates[-1].diagnostics["gyro/bias_walk_radps_rthz"] < pipeline.settings.gyro_bias_noise_radps_rthz


def test_the_pipeline_uses_the_walk_the_rests_show(paper, run):
    # three laps of the turning plan: a constant gyro bias and a rest between the laps, so the measured walk
    # falls below the prior, and the core's process noise of b_g is that walk; switched off, the prior stays
    laps = generate(SyntheticSpec(paper, plan_turning() * 3, seed=61, gyro_bias_radps=0.008,
                                  rotation_slip_factor=0.4))
    estimates, pipeline = run(paper, laps.inputs())
    walk = estimates[-1].diagnostics["gyro/bias_walk_radps_rthz"]
    prior = pipeline.settings.gyro_bias_noise_radps_rthz
    assert walk < 0.8 * prior
    assert pipeline.core.q[GYRO_BIAS] == pytest.approx(walk**2, rel=1e-12)
    estimates_off, pipeline_off = run(paper, laps.inputs(), gyro_bias_walk_from_rests=False)
    assert estimates_off[-1].diagnostics["gyro/bias_walk_radps_rthz"] == prior
    assert pipeline_off.core.q[GYRO_BIAS] == prior**2
