"""The EKF's translation is never worse than the forward kinematics it is built on (issue 10).

While the tracks turn, the tracks' commanded yaw rate is uncertain (rotation slip, R's rotation term). When that
uncertainty is put only on the part of the rotation column A[:, 2] that translation cannot explain, every error
of omega / k against the tracks' own commanded rate leaks into (v_x, v_y) through the rest of the column (for
the 30/150 layout v_y takes -0.13 m times that error) and, through P's cross terms, into the position.
"""

from __future__ import annotations

import sys

import numpy as np
from estimator_support import REPO

from omnifuse.config import Config, Topics
from omnifuse.estimator.baselines import dead_reckoning
from omnifuse.estimator.inputs import JointDecoder
from omnifuse.io.mcap_writer import LogWriter
from omnifuse.kinematics import forward
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_JOINT_STATES
from omnifuse.synthetic import Segment, SyntheticSpec, generate, plan_turning

sys.path.insert(0, str(REPO / "tools"))
import translation_split

# rotation in place at three rates with stops between; the body achieves half the commanded rotation, so k
# (prior 1.0) is wrong while it is learned, and the tracks' commanded rate is twice the gyro's
ROTATE = (Segment(2.0), Segment(10.0, omega=0.6), Segment(2.0), Segment(10.0, omega=-0.3), Segment(2.0),
          Segment(8.0, omega=0.9), Segment(2.0))


def _rotation_in_place(vehicle):
    data = generate(SyntheticSpec(vehicle("omnitrack-30-150"), ROTATE, seed=3, rotation_slip_factor=0.5))
    return data, [(r, m) for r, m in data.messages if r != ROLE_GROUND_TRUTH]


def test_rotation_in_place_with_slip_drifts_no_more_than_the_forward_kinematics(vehicle, run):
    data, inputs = _rotation_in_place(vehicle)
    assert np.abs(data.truth_pose[:, :2]).max() < 1e-9  # the body turns in place: every position error is drift
    estimates, _ = run(data.spec.vehicle, inputs)
    ekf = np.array([[e.x, e.y] for e in estimates])
    baseline = dead_reckoning(data.spec.vehicle, inputs, "encoders+gyro_standstill")
    fk = np.column_stack([baseline.x, baseline.y])
    rms_ekf = float(np.sqrt(np.mean(np.sum(ekf**2, axis=1))))
    rms_fk = float(np.sqrt(np.mean(np.sum(fk**2, axis=1))))
    # with the rotation uncertainty on a_perp only: 8.3 mm against the forward kinematics' 3.3 mm
    assert rms_ekf <= rms_fk, (rms_ekf, rms_fk)
    assert np.abs(ekf).max() <= 1.05 * np.abs(fk).max()


def test_while_turning_the_body_velocity_follows_the_tracks_least_squares(vehicle, run):
    data, inputs = _rotation_in_place(vehicle)
    veh = data.spec.vehicle
    estimates, _ = run(veh, inputs)
    by_stamp = {e.stamp_ns: e.twist for e in estimates}
    joints = JointDecoder(veh)
    differences = []
    for role, msg in inputs:
        if role != ROLE_JOINT_STATES:
            continue
        speeds, _ = joints.track_speeds(msg)
        twist = by_stamp.get(msg.stamp_ns)
        if speeds is None or twist is None:
            continue
        fk = forward(veh, speeds).twist
        if abs(fk[2]) > 0.2:  # turning: the tracks command at least 0.2 rad/s
            differences.append(twist[:2] - fk[:2])
    d = np.array(differences)
    assert len(d) > 500
    # the EKF smooths the encoders' noise a little, so it need not equal the least squares exactly; a leak of
    # omega / k's error adds 0.13 m times it to v_y: 2.4 mm/s rms here with the rotation uncertainty on a_perp
    # only, 0.1 mm/s without the leak
    rms = np.sqrt(np.mean(d**2, axis=0))
    assert rms[0] < 0.0005 and rms[1] < 0.0005, rms


def test_translation_split_tool_on_a_turning_log(vehicle, tmp_path):
    """tools/translation_split.py on a real MCAP file: the EKF's velocity drifts no more than the forward
    kinematics' (drive, spin, arcs, sideways while turning), with the true yaw and with the EKF's."""
    veh = vehicle("omnitrack-30-150")
    # plan_turning backwards: with the leak of omega / k's error, 3.27 cm against the kinematics' 1.27 cm (the
    # plan forwards happened to favour the leak: 2.73 against 4.23; on random plans it went either way)
    data = generate(SyntheticSpec(veh, tuple(reversed(plan_turning())), seed=4, rotation_slip_factor=0.5,
                                  translation_slip_per_radps=0.03))
    path = tmp_path / "turning.mcap"
    topics = Topics()
    with LogWriter(path, vehicle=veh) as writer:
        for role, msg in data.messages:
            writer.write(getattr(topics, role), msg)
    row = translation_split.split(str(path), Config())
    assert row["ekf_v+true_yaw"] <= 1.01 * row["fk+true_yaw"], row
    assert row["ekf_v+ekf_yaw"] <= 1.01 * row["fk+ekf_yaw"], row
    # the bound table against a tools/accuracy.py --json report: a baseline at 1.5x the bound is out of reach of
    # the half target (bound / best 0.67), one at 3x is not (0.33)
    report = {"datasets": {"turning.mcap": {"methods": {
        "ekf": {"ate_rmse_m": 0.0}, "encoders": {"ate_rmse_m": 1.5 * row["fk+true_yaw"]},
        "encoders+gyro": {"ate_rmse_m": 2.0 * row["fk+true_yaw"]}}},
        "other": {"methods": {"encoders": {"ate_rmse_m": 3.0 * row["fk+true_yaw"]}}}}}
    best = translation_split.best_baselines(report)
    assert best["turning"] == ("encoders", 1.5 * row["fk+true_yaw"])
    lines = translation_split.bound_table({"turning": row, "other": row}, best)
    assert lines[2].endswith("| 0.67 |") and lines[3].endswith("| 0.33 |"), lines
    assert lines[-1].endswith("1 of 2 logs: the kinematics with the true yaw exceed half the best baseline's ATE")


def test_translation_split_tool_refuses_a_report_that_is_not_one(tmp_path, capsys):
    bad = tmp_path / "acc.json"
    bad.write_text("[1, 2")
    assert translation_split.main([str(tmp_path / "never-read.mcap"), "--baselines", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("translation_split: error: ") and "acc.json" in err[0], err
