"""tools/accuracy.py on real MCAP files (omnifuse.io writer and reader), run as a user runs it; today's margins."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from estimator_support import REPO

from omnifuse.config import Topics
from omnifuse.estimator.baselines import BASELINES
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning

TOOL = REPO / "tools" / "accuracy.py"
sys.path.insert(0, str(REPO / "tools"))
import accuracy  # noqa: E402


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), RERUN_ANALYTICS="0")
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, env=env, timeout=600)


def test_accuracy_of_an_mcap_log_equals_the_in_memory_run(paper, tmp_path):
    spec = SyntheticSpec(paper, plan_turning()[:6], seed=51, rotation_slip_factor=0.4,
                         disturbances=(Disturbance(10.0, 4.0, 15.0),))
    data = generate(spec)
    path = tmp_path / "run.mcap"
    topics = Topics()
    with LogWriter(path, vehicle=paper) as writer:
        for role, msg in data.messages:
            writer.write(getattr(topics, role), msg)
    proc = _run("--json", str(path))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)["datasets"]["run.mcap"]
    methods = result["methods"]
    assert set(methods) == {"ekf", *BASELINES}
    for name in ("encoders", "encoders+imu_yaw", "encoders+gyro"):
        assert methods["ekf"]["ate_rmse_m"] < methods[name]["ate_rmse_m"]
        assert methods["ekf"]["yaw_rmse_deg"] < methods[name]["yaw_rmse_deg"]
    assert set(result["targets"]["checks"]) >= {"ate", "yaw", "ate_half"}  # it turns

    from omnifuse.config import Config

    in_memory = accuracy.evaluate(paper, data.messages, Config())
    assert abs(in_memory["ekf"]["ate_rmse_m"] - methods["ekf"]["ate_rmse_m"]) < 1e-9


def test_a_missing_log_is_one_clear_error_line(tmp_path):
    proc = _run(str(tmp_path / "nope.mcap"))
    assert proc.returncode != 0
    lines = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(lines) == 1 and "nope.mcap" in lines[0] and "Traceback" not in proc.stderr


def test_the_manifest_gives_tuning_and_heldout_logs_in_the_cache(tmp_path):
    manifest = tmp_path / "manifest.toml"
    manifest.write_text('[[dataset]]\nscenario = "a.toml"\ntuning_seeds = [1, 2]\nheldout_seeds = [101]\n')
    logs = accuracy.manifest_logs(manifest, tmp_path / "cache")
    assert [(n, g, s) for n, g, _, _, s in logs] == [("a__seed1", "tuning", 1), ("a__seed2", "tuning", 2),
                                                     ("a__seed101", "heldout", 101)]
    assert logs[2][3] == tmp_path / "cache" / "a__seed101.mcap" and logs[0][2] == tmp_path / "a.toml"


# Today's margins on the shipped samples and the Jackal log, with the defaults (EKF ATE / best baseline ATE,
# yaw RMSE likewise, the Jackal's end-point miss). Measured 2026-12-15 with
#   PYTHONPATH=src python tools/accuracy.py --only samples real
# as ratios 1.624 / 0.740 (circle), 0.916 / 19.0 (square-magnetic), 0.797 / 23.8 (translate-x), 0.157 m
# (Jackal, 3.737 m from the start against 3.58; 0.141 m while an onset's gyro reading was fused at once, which
# also fused a lone gyro spike: now it is held until the next reading confirms it, Arbitration rule 7).
# The limits are today's figures plus about 3 %: they may only get better (lower them when the fusion
# improves; the targets are ratios of 1.0 and 0.5, and 0.3 m).
# The ATE limits of the two translation samples were raised (0.86 -> 0.94, 0.72 -> 0.82) when the process noise
# was integrated through each step and the omega walk's density measured from the gyro (issue 10): the estimate
# no longer depends on how often the filter predicts (at estimate_rate_hz = 1000 the old code gave
# square-magnetic 0.74 cm / 0.36 deg, translate-x 0.29 deg), and these two logs' ATE went 0.27 -> 0.29 cm and
# 0.21 -> 0.24 cm at the default rate while their yaw improved (0.0495 -> 0.0422, 0.0223 -> 0.0206 deg) and
# circle's ATE and yaw improved (4.18 -> 3.89 cm, 0.33 -> 0.27 deg); docs/estimator.md, Limits.
# circle's ATE ratio was 0.997 before the tracks' rotation uncertainty was put along the whole rotation column
# (translation = the forward kinematics'): the old figure came from a leak of omega / k's error into (v_x, v_y)
# that happened to point along this fixed-roller model's lateral slip while turning (the forward kinematics
# integrated with the true yaw give 3.27 cm here; the best baseline's 2.39 cm comes from its yaw errors
# cancelling its translation errors; docs/estimator.md, "Translation"). The yaw ratios of the two translation
# samples are large because the fixed-roller MuJoCo tracks are kinematically exact there: the encoders alone keep
# yaw to 0.001-0.002 deg, the EKF to 0.02-0.05 deg (the zero-rotation update's sigma comes from evidence, with a
# floor of zero_rotation_sigma_radps: square-magnetic was 37.6 at the start of this work; docs/estimator.md).
# Lowered (square-magnetic 0.94 / 19.6 -> 0.83 / 2.32, translate-x yaw 24.6 -> 15.3) when the yaw's own random
# walk was dropped while the tracks command no rotation (Arbitration rule 9): the ratios went 0.916 -> 0.797 /
# 19.0 -> 2.25 (EKF 0.29 -> 0.26 cm, 0.042 -> 0.005 deg) and 0.797 -> 0.795 / 23.8 -> 14.8 (0.021 -> 0.013 deg);
# circle 1.624 / 0.740 -> 1.625 / 0.741, the Jackal unchanged (0.157 m).
# Lowered (square-magnetic yaw 2.32 -> 1.36, translate-x yaw 15.3 -> 5.45) when the gyro's omega walk was held
# while the tracks' zero-rotation update holds omega (Arbitration rule 10): the ratios went 0.797 -> 0.791 / 2.25 ->
# 1.31 (EKF 0.0050 -> 0.0029 deg) and 0.795 -> 0.793 / 14.8 -> 5.28 (0.0128 -> 0.0046 deg); circle 1.625 / 0.741
# and the Jackal (0.157 m) unchanged.
PINNED = {
    "circle": {"ate": 1.67, "yaw": 0.77},
    "square-magnetic": {"ate": 0.82, "yaw": 1.36},
    "translate-x": {"ate": 0.82, "yaw": 5.45},
}
PINNED_JACKAL_OFF_M = 0.162


@pytest.fixture(scope="module")
def today():
    proc = _run("--json", "--only", "samples", "real")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)["datasets"]


def test_samples_keep_todays_margins_over_the_best_baseline(today):
    for name, limits in PINNED.items():
        checks = today[name]["targets"]["checks"]
        for key, limit in limits.items():
            assert checks[key]["ratio"] <= limit, (name, key, checks[key])


def test_jackal_end_point_does_not_get_further_from_robot_localizations(today):
    jackal = today["jackal-rl-test2"]
    end = jackal["targets"]["checks"]["end_point"]
    assert end["reference"] == 3.58 and end["off_m"] <= PINNED_JACKAL_OFF_M, end
    # The gyro alone is within the target; the table reports every baseline's miss beside the EKF's.
    assert end["baselines_off_m"]["encoders+gyro"] < 0.3
    assert set(jackal["methods"]) == {"ekf", *BASELINES} and jackal["methods"]["ekf"].get("ate_rmse_m") is None
