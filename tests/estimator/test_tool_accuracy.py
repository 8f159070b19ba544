"""tools/accuracy.py on real MCAP files (omnifuse.io writer and reader), run as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from estimator_support import REPO

from omnifuse.config import Topics
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning

TOOL = REPO / "tools" / "accuracy.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), RERUN_ANALYTICS="0")
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, env=env, timeout=300)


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
    assert set(result) == {"ekf", "encoders", "encoders+imu_yaw", "encoders+gyro"}
    for name in ("encoders", "encoders+imu_yaw", "encoders+gyro"):
        assert result["ekf"]["ate_rmse_m"] < result[name]["ate_rmse_m"]
        assert result["ekf"]["yaw_rmse_deg"] < result[name]["yaw_rmse_deg"]
    assert result["ekf"]["gated_imu_yaw"] >= 390

    sys.path.insert(0, str(REPO / "tools"))
    import accuracy

    from omnifuse.config import Config

    in_memory = accuracy.evaluate(paper, data.messages, Config())
    assert abs(in_memory["ekf"]["ate_rmse_m"] - result["ekf"]["ate_rmse_m"]) < 1e-9


def test_a_missing_log_is_one_clear_error_line(tmp_path):
    proc = _run(str(tmp_path / "nope.mcap"))
    assert proc.returncode != 0
    lines = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(lines) == 1 and "nope.mcap" in lines[0] and "Traceback" not in proc.stderr
