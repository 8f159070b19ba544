"""The simulator's MCAP: every contract topic, ROS 2 types and encodings, the vehicle.toml attachment and the
scenario metadata, read back with mcap + rosbags (not omnifuse's reader); and the CLI around it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from sim_testing import SCENARIOS, read_log, scenario_text, stamp_ns, twist_commands

from omnifuse.sim.output import write_log
from omnifuse.sim.scenario import load_scenario, load_scenario_text
from omnifuse.vehicle import parse_vehicle


@pytest.fixture(scope="module")
def square_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "square.mcap"
    scenario = load_scenario(SCENARIOS / "square-magnetic.toml", overrides={"duration_s": 12.0})
    summary = write_log(scenario, path)
    return path, scenario, summary


def test_log_has_every_contract_topic_with_ros2_types(square_log):
    path, scenario, summary = square_log
    log = read_log(path)
    assert log["types"] == {
        "/imu": "sensor_msgs/msg/Imu ros2msg cdr",
        "/joint_states": "sensor_msgs/msg/JointState ros2msg cdr",
        "/ground_truth/odom": "nav_msgs/msg/Odometry ros2msg cdr",
    }
    counts = {t: len(m) for t, m in log["messages"].items()}
    assert counts == {"/imu": 12 * 200 + 1, "/joint_states": 12 * 100 + 1, "/ground_truth/odom": 12 * 100 + 1}
    assert summary["messages"] == sum(counts.values())
    for topic, msgs in log["messages"].items():
        stamps = np.array([stamp_ns(m.header) for m in msgs])
        assert np.all(np.diff(stamps) > 0), topic
        assert np.all(np.array(log["log_times"][topic]) >= stamps), topic
    js = log["messages"]["/joint_states"][-1]
    assert list(js.name) == list(scenario.vehicle.track_names)
    assert len(js.position) == len(js.velocity) == 4


def test_log_carries_the_vehicle_and_the_scenario(square_log):
    path, scenario, _ = square_log
    log = read_log(path)
    media, data = log["attachments"]["vehicle.toml"]
    assert media == "application/toml"
    assert parse_vehicle(data.decode()) == scenario.vehicle
    meta = log["metadata"]["scenario"]
    assert meta["name"] == "square-magnetic" and meta["seed"] == "5"
    assert "magnetic_disturbances" in meta["toml"]
    assert float(log["metadata"]["physics"]["body_mass_kg"]) == 86.0


def test_ground_truth_starts_at_the_odom_origin_and_imu_yaw_is_offset(square_log):
    path, scenario, _ = square_log
    log = read_log(path)
    gt = log["messages"]["/ground_truth/odom"]
    first = gt[0].pose.pose
    assert (first.position.x, first.position.y) == (0.0, 0.0)
    assert gt[-1].pose.pose.position.x > 1.0          # the first side of the square: 1.2 m along x
    q = log["messages"]["/imu"][0].orientation
    yaw = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2)))
    assert abs(yaw - scenario.sensors.imu.yaw_offset_deg) < 2.0     # the IMU's world frame is not odom


def test_cli_simulate_writes_a_log_and_reports_json(cli, tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(scenario_text(twist_commands((0.2, (0.1, 0.0, 0.0))), duration_s=2.0))
    out = tmp_path / "short.mcap"
    result = cli("simulate", scenario, "-o", out, "--seed", "9", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["seed"] == 9 and summary["output"] == str(out)
    assert abs(summary["final_pose"]["x"] - 0.1 * (1.8 - 0.25 - 0.02)) < 0.006   # ramp 0.5 s, drive lag 20 ms
    assert "simulated" in result.stderr                      # progress on stderr
    assert read_log(out)["metadata"]["scenario"]["seed"] == "9"
    assert not (tmp_path / "short.mcap.part").exists()


def test_cli_simulate_bad_scenario_is_one_line_error(cli, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario_text(twist_commands((0.0, (0.1, 0.0, 0.0))) + "[physics]\nfrction = 0.5\n"))
    result = cli("simulate", bad, "-o", tmp_path / "x.mcap")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "frction" in lines[0]
    assert not (tmp_path / "x.mcap").exists()
    missing = cli("simulate", tmp_path / "nope.toml", "-o", tmp_path / "x.mcap")
    assert missing.returncode == 2 and "no such scenario" in missing.stderr


def test_cli_simulate_paper_dispatches_to_the_paper_experiment(cli):
    pytest.importorskip("mujoco")
    result = cli("simulate", "paper", "--json", timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert len(report["table5"]) == 9 and report["table6"]


def test_cli_simulate_needs_a_scenario_or_a_sweep(cli, tmp_path):
    result = cli("simulate")
    assert result.returncode == 2 and "SCENARIO.toml" in result.stderr
    no_out = cli("simulate", "--sweep", tmp_path / "s.toml")
    assert no_out.returncode == 2 and "--out" in no_out.stderr


def test_block_wise_writing_gives_exactly_the_whole_runs_messages(tmp_path):
    """write_log streams blocks (bounded memory); the log is the same as from the whole run at once."""
    from omnifuse.io.cdr import encode
    from omnifuse.sim.generator import simulate
    from omnifuse.sim.output import record_messages

    body = twist_commands((0.1, (0.1, 0.05, 0.2))) + "[sensors.encoders]\nvelocity_noise_radps = 0.05\n"
    scenario = load_scenario_text(scenario_text(body, duration_s=3.0), "<blocks>")
    whole = [(t, encode(m), lt) for t, m, lt in record_messages(simulate(scenario))]
    path = tmp_path / "blocks.mcap"
    summary = write_log(scenario, path, block_s=0.7)
    with open(path, "rb") as f:
        from mcap.reader import make_reader

        logged = [(c.topic, bytes(m.data), m.log_time)
                  for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    assert summary["messages"] == len(whole)
    assert logged == whole


def test_shipped_sample_matches_its_scenario(tmp_path):
    """datasets/samples/translate-x.mcap is what tools/make_datasets.py makes today (regenerate if this fails)."""
    from sim_testing import REPO

    shipped = read_log(REPO / "datasets" / "samples" / "translate-x.mcap")
    fresh_path = tmp_path / "fresh.mcap"
    write_log(load_scenario(SCENARIOS / "translate-x.toml"), fresh_path)
    fresh = read_log(fresh_path)
    assert {t: len(m) for t, m in fresh["messages"].items()} == {t: len(m) for t, m in shipped["messages"].items()}
    for topic in ("/ground_truth/odom", "/imu"):
        a, b = fresh["messages"][topic][-1], shipped["messages"][topic][-1]
        if topic == "/imu":
            got, want = (a.linear_acceleration.x, a.orientation.z), (b.linear_acceleration.x, b.orientation.z)
        else:
            pa, pb = a.pose.pose.position, b.pose.pose.position
            got, want = (pa.x, pa.y), (pb.x, pb.y)
        np.testing.assert_allclose(got, want, atol=1e-6)
    assert fresh["metadata"]["scenario"]["toml"] == shipped["metadata"]["scenario"]["toml"]


def test_the_simulator_does_not_import_the_command_line():
    """``omnifuse.sim`` is a library: the command line imports it, never the other way round."""
    import subprocess
    import sys

    from support import cli_env

    code = ("import sys, omnifuse.sim.paper, omnifuse.sim.paper_report, omnifuse.sim.paper_studies, "
            "omnifuse.sim.sweep, omnifuse.sim.scenario; "
            "print(sorted(m for m in sys.modules if m.startswith('omnifuse.cli')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env=cli_env())
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
