"""Filter settings: the ``[filter]`` table of the estimator config. Noise values carry their units in the name.

Units: ``_mps`` m/s, ``_radps`` rad/s, ``_deg`` degrees (only where a human types an angle), ``_s`` seconds,
``_hz`` hertz. Process noise is given as a white-noise density: ``_rthz`` = per square root of hertz, so that
the variance of a random-walk state grows by ``density**2 * dt`` (e.g. ``accel_noise_mps2_rthz`` [m/s^2/sqrt(Hz)]
makes Var(v_x) grow by ``accel_noise_mps2_rthz**2 * dt`` [(m/s)^2]). Gates are Mahalanobis distances (the
square root of the normalised innovation squared, in "sigmas"); 0 turns a gate off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.tomlfile import Field, check_table, check_unknown, dataclass_fields

FILTER_KINDS = ("ekf", "ukf", "filterpy-ekf")
BACKENDS = ("auto", "numba", "numpy")


@dataclass(frozen=True, slots=True)
class FilterSettings:
    """The ``[filter]`` table; every field is a TOML key (see datasets/config/default.toml, docs/estimator.md)."""

    kind: str = "ekf"                          # "ekf" (fast path), "ukf" (filterpy's UnscentedKalmanFilter),
    #                                            "filterpy-ekf" (the reference: filterpy's EKF, slow)
    backend: str = "auto"                      # EKF kernels: "auto" (numba if installed; omnifuse.replay uses
    #                                            numpy for a log under 8k messages), "numba", "numpy"
    # measurement noise (used when a message carries no usable covariance, or use_message_covariance = false)
    track_speed_sigma_mps: float = 0.003       # per-track speed noise [m/s]
    gyro_sigma_radps: float = 0.005            # gyro z rate noise [rad/s]
    imu_yaw_sigma_deg: float = 1.0             # IMU absolute yaw noise [deg]
    wheel_odom_linear_sigma_mps: float = 0.02  # twist source v_x, v_y noise [m/s]
    wheel_odom_angular_sigma_radps: float = 0.02  # twist source omega noise [rad/s]
    use_message_covariance: bool = True        # take a message's own (valid) covariance over the values above
    # adaptive encoder noise (slip)
    track_residual_gain: float = 1.0           # adds gain * (tracks' least-squares residual)^2 / (N - 3) [(m/s)^2]
    slip_noise_mps_per_radps: float = 0.05     # adds (this * |omega_tracks - omega_gyro|)^2 [(m/s)^2] per track
    twist_disagreement_gain: float = 1.0       # a twist source's omega variance += (this * |omega_twist -
    #                                            (gyro - b_g) / k|)^2: it never overrides a healthy gyro
    track_rotation_sigma_fraction: float = 1.0  # the tracks' commanded yaw rate is uncertain by this fraction of
    #                                             itself (beyond k): R += (f omega_tracks)^2 a a^T, a = A[:, 2]
    #                                             (the rotation column: translation stays the least squares')
    # zero-velocity update: every track slower than the threshold -> the body is at rest
    zero_velocity_threshold_mps: float = 0.001  # 0 = off
    zero_velocity_sigma_mps: float = 0.001     # v_x, v_y noise of the at-rest measurement [m/s]
    zero_velocity_sigma_radps: float = 0.0005  # omega noise of the at-rest measurement [rad/s]
    zero_velocity_gate_mahalanobis: float = 4.0  # a body moved with its tracks still (pushed) rejects it
    # zero-rotation update: the tracks command no yaw rate -> the body does not yaw
    zero_rotation_threshold_radps: float = 0.002  # |tracks' yaw rate| below this; 0 = off
    zero_rotation_sigma_radps: float = 0.001   # floor of that measurement's omega sigma, which the evidence sets
    #                                            (sensors/at_rest.py): never trusted beyond this [rad/s]
    zero_rotation_gate_mahalanobis: float = 4.0  # a rotation the gyro sees (a push) rejects it
    # yaw-rate evidence (sensors/yaw_evidence.py): how good the tracks' yaw rate is, from its disagreement with
    # the gyro; sets the zero-rotation update's sigma (at least zero_rotation_sigma_radps)
    yaw_evidence_tau_s: float = 10.0           # window (time constant) of the disagreement's statistics [s]
    yaw_evidence_correlation_s: float = 10.0   # a persistent disagreement (creep) is worth one sample per this [s]
    yaw_evidence_unknown_sigma_radps: float = 0.005  # zero-rotation sigma until the window has filled [rad/s]
    # process noise densities
    accel_noise_mps2_rthz: float = 1.0         # v_x, v_y random walk
    yaw_accel_noise_radps2_rthz: float = 2.0   # omega random walk (measured from the gyro: the density while
    #                                            no gyro reading is fresh)
    # the omega walk's density measured from the gyro's rate changes (sensors/omega_walk.py), within [min, max]
    yaw_accel_noise_from_gyro: bool = True
    yaw_accel_noise_min_radps2_rthz: float = 0.05
    yaw_accel_noise_max_radps2_rthz: float = 10.0
    yaw_accel_noise_window_s: float = 1.0      # window of the rate changes' statistics [s]
    position_noise_m_rthz: float = 0.001       # x, y (keeps P well conditioned at rest)
    yaw_noise_rad_rthz: float = 0.0005         # yaw, while the tracks command rotation (none while they command none)
    gyro_bias_noise_radps_rthz: float = 0.0002  # gyro z bias random walk (the prior, until rests measure it)
    gyro_bias_walk_from_rests: bool = True     # measure the walk from the bias change between rests (imu.py)
    # the measured walk is kept at least this; a floor chosen above the prior is an error, the default one
    # follows a prior below it
    gyro_bias_noise_min_radps_rthz: float = 1e-5
    rotation_slip_noise_rthz: float = 0.01     # rotation-slip factor k random walk [1/sqrt(s)]
    imu_yaw_offset_noise_rad_rthz: float = 0.001   # random walk of the IMU world frame's yaw against odom
    imu_yaw_drift_noise_radps_rthz: float = 0.0    # random walk of its drift rate
    # initial state
    initial_twist_sigma_mps: float = 0.05      # v_x, v_y [m/s] (the vehicle starts near rest)
    initial_omega_sigma_radps: float = 0.05    # omega [rad/s]
    initial_gyro_bias_sigma_radps: float = 0.01  # gyro z bias [rad/s] (the prior: a MEMS gyro's bias)
    initial_rotation_slip: float = 1.0         # k: achieved / commanded yaw rate (1 = kinematic model)
    initial_rotation_slip_sigma: float = 0.3   # its standard deviation
    initial_imu_yaw_drift_sigma_radps: float = 1e-5  # IMU yaw drift rate d_psi (1e-5: practically none; a
    #                                                  drifting IMU fusion: ~3e-4 = 1 deg/min, see docs)
    rotation_slip_min: float = 0.05            # k is kept inside [min, max]
    rotation_slip_max: float = 1.5
    # Mahalanobis gates [sigmas]; 0 = off
    tracks_gate_mahalanobis: float = 0.0
    gyro_gate_mahalanobis: float = 8.0
    imu_yaw_gate_mahalanobis: float = 4.0
    wheel_odom_gate_mahalanobis: float = 0.0
    imu_yaw_realign_s: float = 30.0            # IMU yaw consistent but level-gated this long: re-anchor it; 0 = never
    # IMU absolute yaw arbitration (sensors/imu.py): a long-term reference checked against the gyro
    imu_yaw_window_s: float = 5.0              # window of the innovation's slope (consistency test) [s]
    imu_yaw_max_rate_deg_per_s: float = 0.1    # slope allowed beyond 3 sigma of the gyro bias [deg/s]; 0 = off
    imu_yaw_correlation_s: float = 10.0        # the yaw's error is correlated over this: one sample's
    #                                            information per this many seconds, whatever the rate; 0 = white
    # sensor health (summary()["health"], diagnostics health/<sensor>)
    health_faulted_s: float = 10.0             # rejected (or disturbed) this long without a break: "faulted"
    health_noise_factor: float = 5.0           # noise inflated by disagreement beyond this factor: "disturbed"
    # time
    reorder_window_s: float = 0.05             # how long to hold measurements for late arrivals [s]
    time_jump_s: float = 1.0                   # older than the last applied stamp by more: a backward time jump [s]
    max_predict_step_s: float = 0.05           # longer predictions are split into steps of at most this [s]
    estimate_rate_hz: float = 0.0              # 0: an estimate per velocity measurement (joint_states, or
    #                                            wheel_odom without tracks); > 0: on a fixed grid of measurement time
    max_estimate_gap_s: float = 0.1            # (rate 0) while the velocity source is silent, estimates at least
    #                                            this often, after other sensors' measurements
    # input checks
    quaternion_norm_tolerance: float = 0.01    # |norm - 1| above this: the quaternion is rejected
    gravity_warning_deg: float = 15.0          # warn when gravity at rest is further than this from base_link +z

    @property
    def imu_yaw_sigma_rad(self) -> float:
        return math.radians(self.imu_yaw_sigma_deg)


# Bounds beyond the types: every number is finite and at least 0; these are positive, or bounded because a
# larger (or smaller) value would hang a replay or exhaust memory (a grid of 1e7 estimates per second, a
# reorder window holding hours of messages, a prediction split into millions of steps) or overflow the
# nanosecond arithmetic of time stamps. The generic ceiling keeps squared noise values finite.
MAX_NUMBER = 1e6
_POSITIVE = ("track_speed_sigma_mps", "gyro_sigma_radps", "imu_yaw_sigma_deg", "wheel_odom_linear_sigma_mps",
             "wheel_odom_angular_sigma_radps", "initial_twist_sigma_mps", "initial_omega_sigma_radps",
             "initial_gyro_bias_sigma_radps", "initial_rotation_slip", "rotation_slip_min",
             "initial_imu_yaw_drift_sigma_radps",
             "zero_rotation_sigma_radps")  # 0 would let evidence V = 0 give R = 0 and collapse P_omega
_BOUNDS: dict[str, Field] = {
    "kind": Field(str, choices=FILTER_KINDS),
    "backend": Field(str, choices=BACKENDS),
    **{key: Field(float, minimum=0.0, maximum=MAX_NUMBER, positive=True) for key in _POSITIVE},
    "initial_rotation_slip": Field(float, minimum=0.0, maximum=10.0, positive=True),
    "rotation_slip_min": Field(float, minimum=0.0, maximum=10.0, positive=True),
    "rotation_slip_max": Field(float, minimum=0.0, maximum=10.0),
    "estimate_rate_hz": Field(float, minimum=0.0, maximum=1000.0),
    "reorder_window_s": Field(float, minimum=0.0, maximum=10.0),
    "time_jump_s": Field(float, minimum=0.0, maximum=3600.0, positive=True),
    "max_predict_step_s": Field(float, minimum=1e-4, maximum=1.0, positive=True),
    "max_estimate_gap_s": Field(float, minimum=0.0, maximum=3600.0),
    "imu_yaw_realign_s": Field(float, minimum=0.0, maximum=86400.0),
    "imu_yaw_window_s": Field(float, minimum=0.5, maximum=3600.0),
    "imu_yaw_max_rate_deg_per_s": Field(float, minimum=0.0, maximum=360.0),
    "imu_yaw_correlation_s": Field(float, minimum=0.0, maximum=3600.0),
    # the floor anchors the walk's log grid (its square divides): 1e-6 is far below any vehicle's motion
    "yaw_accel_noise_min_radps2_rthz": Field(float, minimum=1e-6, maximum=MAX_NUMBER),
    "yaw_accel_noise_window_s": Field(float, minimum=0.01, maximum=3600.0, positive=True),
    "yaw_evidence_tau_s": Field(float, minimum=0.01, maximum=3600.0, positive=True),
    "yaw_evidence_correlation_s": Field(float, minimum=0.0, maximum=3600.0),
    "yaw_evidence_unknown_sigma_radps": Field(float, minimum=0.0, maximum=10.0),
    "twist_disagreement_gain": Field(float, minimum=0.0, maximum=1000.0),
    "health_faulted_s": Field(float, minimum=0.0, maximum=86400.0, positive=True),
    "health_noise_factor": Field(float, minimum=1.0, maximum=MAX_NUMBER),
    "quaternion_norm_tolerance": Field(float, minimum=0.0, maximum=1.0, positive=True),
    "gravity_warning_deg": Field(float, minimum=0.0, maximum=180.0),
}
FIELDS: dict[str, Field] = dataclass_fields(FilterSettings, _BOUNDS, minimum=0.0, maximum=MAX_NUMBER)
RETIRED: dict[str, str] = {
    key: "the zero-rotation update's sigma now comes from evidence: yaw_evidence_tau_s, "
         "yaw_evidence_correlation_s, yaw_evidence_unknown_sigma_radps (docs/estimator.md)"
    for key in ("creep_tau_s", "creep_gain", "creep_unknown_sigma_radps")
}
"""Keys of earlier releases: a config that still has one gets an error that says what replaced it."""


def settings_from_dict(raw: dict[str, Any], source: str) -> FilterSettings:
    """Validate a parsed ``[filter]`` table against :data:`FIELDS`; errors name the file and the key."""
    where = f"{source}: [filter]"
    retired = sorted(set(raw) & set(RETIRED))
    if retired:
        raise OmnifuseError(f"{where}: {retired[0]} is retired ({RETIRED[retired[0]]})")
    check_unknown(raw, FIELDS, where)
    settings = FilterSettings(**check_table(raw, FIELDS, where))
    if settings.rotation_slip_max <= settings.rotation_slip_min:
        raise OmnifuseError(f"{where}: rotation_slip_max must be above rotation_slip_min")
    # a floor chosen above the prior is a contradiction; the DEFAULT floor under a lowered prior follows the
    # prior (BiasWalk keeps the floor at most the prior), so a prior alone may go below 1e-5 (the tuner's range
    # does, with every other key at its default)
    floor = settings.gyro_bias_noise_min_radps_rthz
    if floor != FilterSettings().gyro_bias_noise_min_radps_rthz and floor > settings.gyro_bias_noise_radps_rthz:
        raise OmnifuseError(f"{where}: gyro_bias_noise_min_radps_rthz ({settings.gyro_bias_noise_min_radps_rthz:g}) "
                            f"must not be above gyro_bias_noise_radps_rthz ({settings.gyro_bias_noise_radps_rthz:g})")
    if settings.yaw_accel_noise_max_radps2_rthz < settings.yaw_accel_noise_min_radps2_rthz:
        raise OmnifuseError(f"{where}: yaw_accel_noise_max_radps2_rthz must not be below "
                            f"yaw_accel_noise_min_radps2_rthz")
    return settings
