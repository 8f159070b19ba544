"""The fast path (numba and numpy kernels) against the reference, filterpy's ExtendedKalmanFilter, to 1e-9."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from estimator_support import REPO, estimates_array, trajectory, truth_trajectory

from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.metrics import trajectory_metrics
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning


@pytest.fixture(scope="module")
def disturbed(paper):
    return generate(SyntheticSpec(paper, plan_turning()[:6], seed=21, rotation_slip_factor=0.4,
                                  translation_slip_per_radps=0.05, disturbances=(Disturbance(8.0, 3.0, 20.0),)))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_fast_path_matches_filterpy_reference(paper, disturbed, run, backend):
    if backend == "numba" and not NUMBA_AVAILABLE:
        pytest.skip("numba not installed (the fast extra)")
    reference, ref_pipeline = run(paper, disturbed.inputs(), kind="filterpy-ekf")
    fast, fast_pipeline = run(paper, disturbed.inputs(), backend=backend)
    assert fast_pipeline.summary()["filter"] == {"kind": "ekf", "backend": backend}
    assert ref_pipeline.summary()["gated"]["imu_yaw"] > 250  # the comparison covers gating too
    assert fast_pipeline.summary()["gated"] == ref_pipeline.summary()["gated"]
    np.testing.assert_allclose(estimates_array(fast), estimates_array(reference), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast_pipeline.covariance, ref_pipeline.covariance, rtol=0, atol=1e-9)


_NO_NUMBA = """
import json, sys
sys.modules["numba"] = None          # as on a robot without the fast extra: importing numba fails
from omnifuse.estimator import Pipeline
from omnifuse.estimator.jit import NUMBA_AVAILABLE
from omnifuse.synthetic import Disturbance, SyntheticSpec, generate, plan_turning
from omnifuse.vehicle import load_vehicle
vehicle = load_vehicle(sys.argv[1])
data = generate(SyntheticSpec(vehicle, plan_turning()[:6], seed=21, rotation_slip_factor=0.4,
                              translation_slip_per_radps=0.05, disturbances=(Disturbance(8.0, 3.0, 20.0),)))
p = Pipeline(vehicle)
out = []
for r, m in data.inputs():
    out += p.push(r, m)
out += p.finish()
e = out[-1]
print(json.dumps({"numba": NUMBA_AVAILABLE, "backend": p.summary()["filter"]["backend"],
                  "pose": [e.x, e.y, e.yaw], "P": p.covariance.ravel().tolist()}))
"""


def test_the_core_install_without_numba_runs_the_numpy_fallback_and_agrees(paper, disturbed, run):
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    proc = subprocess.run([sys.executable, "-c", _NO_NUMBA, str(REPO / "datasets/vehicles/paper-omnitrack.toml")],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["numba"] is False and got["backend"] == "numpy"
    estimates, pipeline = run(paper, disturbed.inputs())
    np.testing.assert_allclose(got["pose"], [estimates[-1].x, estimates[-1].y, estimates[-1].yaw], atol=1e-9)
    np.testing.assert_allclose(got["P"], pipeline.covariance.ravel(), atol=1e-9)


def test_ukf_alternative_agrees_with_the_ekf(paper, disturbed, run):
    ekf, _ = run(paper, disturbed.inputs())
    ukf, pipeline = run(paper, disturbed.inputs(), kind="ukf")
    assert pipeline.summary()["filter"]["kind"] == "ukf"
    truth = truth_trajectory(disturbed.messages)
    m_ekf = trajectory_metrics(trajectory(ekf), truth)
    m_ukf = trajectory_metrics(trajectory(ukf), truth)
    assert m_ukf["ate_rmse_m"] < 1.5 * m_ekf["ate_rmse_m"] + 0.01 and m_ukf["yaw_rmse_deg"] < 0.5
    assert abs(ukf[-1].x - ekf[-1].x) < 0.02 and abs(ukf[-1].y - ekf[-1].y) < 0.02
