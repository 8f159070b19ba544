"""Can the accelerometer observe the tracks' lateral slip while turning? Signal against error, per window length.

    PYTHONPATH=src python tools/slip_observability.py LOG.mcap ...            # MuJoCo logs with /ground_truth/odom
    PYTHONPATH=src python tools/slip_observability.py --twist datasets/real/jackal-rl-test2.mcap \
        --vehicle datasets/vehicles/jackal.toml --topic imu=/imu/data

In base_link the planar specific force is ``a = dv/dt + omega x v + g_b`` (g_b: gravity through the tilt). A
model that takes v from the tracks' forward kinematics (``kinematics.forward``) and omega from the gyro predicts
``a`` up to the slip delta_v = v_true - v_tracks, which shows only as ``S = d(delta_v)/dt + omega x delta_v``.
Over windows of T seconds (non-overlapping; those where the truth turns at a mean |omega| of at least
``--min-rate``), RMS over windows of the window mean [m/s^2] of:

- ``slip``: S (from the truth), the signal, and its steady part omega x delta_v alone; ``|omega|`` and
  ``|dv|``: the mean yaw rate [rad/s] and slip speed [m/s];
- ``accel``: the accelerometer's error a_meas - a_true (a_true from the truth's twist and orientation), with the
  bias known (its mean over the samples at rest removed; the header gives the bias itself). A window's mean of
  a_true is exact (d v/dt averages to the change of v over the window), so this is the sensor's noise plus
  what its sampling makes of the body's vibration (roller contacts, rocking): the header gives that vibration
  per sample, the accelerometer minus a model with the truth's twist smoothed over 0.2 s;
- ``tilt``: the gravity leak of the IMU orientation's tilt error, g_b(IMU orientation) - g_b(truth);
- ``snr``: slip / sqrt(accel^2 + tilt^2).

``--twist`` (a log without tracks or truth, e.g. the Jackal): the residual a_meas - (d v_odom/dt + omega_gyro x
v_odom + g_b(IMU orientation)) - bias (the mean residual while the wheels stand still), along x and y of
base_link, in windows where the robot drives straight (|omega| < 0.05 rad/s: the error floor) and where it
turns (the floor plus any slip signal), and the lateral slip v_y = -r_x / omega that the turning residual would
imply.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tools"))

from accuracy import load_mcap  # noqa: E402

from omnifuse.config import Config  # noqa: E402
from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.estimator.inputs import JointDecoder  # noqa: E402
from omnifuse.geometry import quat_from_rpy  # noqa: E402
from omnifuse.kinematics import forward  # noqa: E402
from omnifuse.messages import ROLE_GROUND_TRUTH, ROLE_IMU, ROLE_JOINT_STATES, ROLE_WHEEL_ODOM  # noqa: E402

G = 9.80665
WINDOWS_S = (1.0, 2.0, 5.0, 10.0)


def matrices(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) quaternions (x, y, z, w)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1)], axis=1)


def gravity_body(R_wb: np.ndarray) -> np.ndarray:
    """Specific force of gravity in the body frame, (n, 3): R^T (0, 0, g)."""
    return G * R_wb[:, 2, :]


def cross_planar(omega: np.ndarray, v: np.ndarray) -> np.ndarray:
    """omega x v for a yaw rate (n,) and planar velocities (n, 2)."""
    return np.column_stack([-omega * v[:, 1], omega * v[:, 0]])


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples, per column."""
    if n <= 1:
        return x
    kernel = np.ones(n) / n
    pad = np.pad(x, ((n // 2, n - 1 - n // 2), (0, 0)), mode="edge")
    return np.column_stack([np.convolve(pad[:, i], kernel, mode="valid") for i in range(x.shape[1])])


def window_rms(t: np.ndarray, values: dict[str, np.ndarray], keep: np.ndarray, length_s: float
               ) -> tuple[int, dict[str, float]]:
    """RMS over non-overlapping windows (where ``keep`` holds for the window's mean) of each window mean's norm."""
    edges = np.arange(t[0], t[-1], length_s)
    idx = np.searchsorted(t, edges)
    sums: dict[str, list[float]] = {k: [] for k in values}
    count = 0
    for a, b in itertools.pairwise(idx):
        if b - a < 2 or not keep[a:b].mean() > 0.5:
            continue
        count += 1
        for k, v in values.items():
            m = v[a:b].mean(axis=0)
            sums[k].append(float(np.linalg.norm(m)) if np.ndim(m) else abs(float(m)))
    return count, {k: math.sqrt(np.mean(np.square(s))) if s else math.nan for k, s in sums.items()}


def mount(vehicle) -> np.ndarray:  # type: ignore[no-untyped-def]
    """R_bi: the IMU's axes in base_link."""
    rpy = vehicle.imu.rotation_rpy_deg if vehicle.imu is not None else (0.0, 0.0, 0.0)
    return matrices(np.array([quat_from_rpy(*map(math.radians, rpy))]))[0]


def imu_arrays(messages, R_bi: np.ndarray):  # type: ignore[no-untyped-def]
    imu = [m for r, m in messages if r == ROLE_IMU]
    t = np.array([m.stamp_ns for m in imu], dtype=np.int64)
    acc = np.array([m.linear_acceleration for m in imu]) @ R_bi.T
    gyro = (np.array([m.angular_velocity for m in imu]) @ R_bi.T)[:, 2]
    R_wb = matrices(np.array([m.orientation for m in imu])) @ R_bi.T
    return t, acc, gyro, R_wb


def tracked(path: str, min_rate: float) -> tuple[str, dict[float, dict[str, float]]]:
    """One log with tracks and a truth: a header line and, per window length [s], the RMS figures of the
    module docstring (NaN where no window turns), with ``windows`` (their count) and ``snr``."""
    vehicle, messages = load_mcap(path, Config())
    if not vehicle.tracks:
        raise OmnifuseError(f"{path}: no tracks (use --twist)")
    R_bi = mount(vehicle)
    gt = sorted((m for r, m in messages if r == ROLE_GROUND_TRUTH), key=lambda m: m.stamp_ns)
    t = np.array([m.stamp_ns for m in gt], dtype=np.int64)
    ts = (t - t[0]) * 1e-9
    v = np.array([m.linear for m in gt])           # base_link (the child frame)
    w = np.array([m.angular for m in gt])
    R_true = matrices(np.array([m.orientation for m in gt]))
    dt = float(np.median(np.diff(ts)))

    def specific_force(vel: np.ndarray, rate: np.ndarray) -> np.ndarray:
        return np.gradient(vel, ts, axis=0) + np.cross(rate, vel) + gravity_body(R_true)

    a_true = specific_force(v, w)
    n_smooth = max(1, round(0.2 / dt))
    a_smooth = specific_force(smooth(v, n_smooth), smooth(w, n_smooth))  # for the per-sample vibration only
    ti, acc, _, R_imu = imu_arrays(messages, R_bi)
    acc_g = np.column_stack([np.interp(t, ti, acc[:, i]) for i in range(3)])
    g_imu = np.column_stack([np.interp(t, ti, gravity_body(R_imu)[:, i]) for i in range(3)])
    joints = JointDecoder(vehicle)
    ft, fv = [], []
    for role, msg in messages:
        if role == ROLE_JOINT_STATES:
            speeds, _ = joints.track_speeds(msg)
            if speeds is not None:
                ft.append(msg.stamp_ns)
                fv.append(forward(vehicle, speeds).twist[:2])
    order = np.argsort(ft)
    ft_a, fv_a = np.array(ft, dtype=np.int64)[order], np.array(fv)[order]
    v_fk = np.column_stack([np.interp(t, ft_a, fv_a[:, i]) for i in range(2)])
    dv = v[:, :2] - v_fk
    slip = np.gradient(dv, ts, axis=0) + cross_planar(w[:, 2], dv)
    error = acc_g - a_true
    rest = (np.linalg.norm(v, axis=1) < 1e-3) & (np.abs(w[:, 2]) < 1e-3)
    bias = error[rest].mean(axis=0) if rest.sum() > 50 else error.mean(axis=0)
    values = {"slip": slip, "wxdv": cross_planar(w[:, 2], dv), "|dv|": np.linalg.norm(dv, axis=1),
              "|w|": np.abs(w[:, 2]), "accel": (error - bias)[:, :2], "tilt": (g_imu - gravity_body(R_true))[:, :2]}
    keep = np.abs(w[:, 2]) >= min_rate
    per_sample = (acc_g - a_smooth - bias)[keep, :2].std(axis=0)
    header = (f"{Path(path).stem}: vibration per sample while turning (x, y) {per_sample.round(3).tolist()} "
              f"m/s^2; bias {np.linalg.norm(bias[:2]):.4f} m/s^2 (x, y: {bias[0]:+.4f} {bias[1]:+.4f}, "
              f"{'at rest' if rest.sum() > 50 else 'whole log'}), turning {keep.mean() * 100:.0f} % of the log")
    table = {}
    for length in WINDOWS_S:
        n, r = window_rms(ts, values, keep, length)
        noise = math.sqrt(r["accel"] ** 2 + r["tilt"] ** 2)
        table[length] = {**r, "windows": float(n), "snr": r["slip"] / noise if noise > 0 else math.nan}
    return header, table


def tracked_rows(path: str, min_rate: float) -> list[str]:
    header, table = tracked(path, min_rate)
    rows = [header]
    for length, r in table.items():
        rows.append(f"  T {length:4.1f} s  windows {int(r['windows']):3d}  slip {r['slip']:.4f} (omega x dv "
                    f"{r['wxdv']:.4f}; |omega| {r['|w|']:.2f} rad/s, |dv| {r['|dv|']:.4f} m/s)  "
                    f"accel {r['accel']:.4f}  tilt {r['tilt']:.4f}  snr {r['snr']:5.2f}")
    return rows


def twist_log(path: str, topics: tuple[str, ...], vehicle_path: str | None) -> list[str]:
    """The residual table of a log whose velocity is a twist source (module docstring)."""
    vehicle, messages = load_mcap(path, Config(), vehicle_path, topics=topics, need_truth=False)
    R_bi = mount(vehicle)
    odom = sorted((m for r, m in messages if r == ROLE_WHEEL_ODOM), key=lambda m: m.stamp_ns)
    if not odom:
        raise OmnifuseError(f"{path}: no twist source (wheel odometry) to predict the acceleration from")
    ti, acc, gyro, R_imu = imu_arrays(messages, R_bi)
    ts = (ti - ti[0]) * 1e-9
    to = np.array([m.stamp_ns for m in odom], dtype=np.int64)
    vo = np.array([m.linear[:2] for m in odom])
    v = np.column_stack([np.interp(ti, to, vo[:, i]) for i in range(2)])
    wheel_rate = np.interp(ti, to, np.array([m.angular[2] for m in odom]))
    still = (np.linalg.norm(v, axis=1) < 1e-3) & (np.abs(wheel_rate) < 1e-3)
    b_g = float(gyro[still].mean()) if still.sum() > 20 else 0.0
    omega = gyro - b_g
    predicted = np.gradient(v, ts, axis=0) + cross_planar(omega, v) + gravity_body(R_imu)[:, :2]
    residual = acc[:, :2] - predicted
    bias = residual[still].mean(axis=0) if still.sum() > 20 else np.zeros(2)
    r = residual - bias
    if still.sum() > 20:
        rest = (f"accel bias (at rest, {still.sum()} samples) {bias[0]:+.4f} {bias[1]:+.4f} m/s^2, noise at rest "
                f"{r[still].std(axis=0).round(4).tolist()} m/s^2; gyro bias {b_g:+.5f} rad/s")
    else:
        rest = "no rest: neither the accelerometer's nor the gyro's bias is removed"
    rows = [f"{Path(path).stem}: {rest}"]
    straight = (np.abs(omega) < 0.05) & ~still
    turning = np.abs(omega) >= 0.1
    for length in WINDOWS_S:
        parts = {"x": r[:, 0], "y": r[:, 1]}
        ns, rs = window_rms(ts, parts, straight, length)
        nt, rt = window_rms(ts, {**parts, "w": omega, "cw": cross_planar(omega, v)}, turning, length)
        implied = rt["x"] / rt["w"] if rt["w"] else math.nan
        rows.append(f"  T {length:4.1f} s  straight: windows {ns:3d} residual x {rs['x']:.3f} y {rs['y']:.3f}   "
                    f"turning: windows {nt:3d} residual x {rt['x']:.3f} y {rt['y']:.3f} (omega x v {rt['cw']:.3f}, "
                    f"|omega| {rt['w']:.2f} rad/s; a lateral slip v_y = residual x / omega: {implied:.2f} m/s)")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("logs", nargs="+", help="MCAP logs")
    parser.add_argument("--twist", action="store_true", help="logs with a twist source and no truth (the Jackal)")
    parser.add_argument("--topic", action="append", default=[], help="ROLE=TOPIC override (as omnifuse replay)")
    parser.add_argument("--vehicle", help="vehicle description (a log without one attached)")
    parser.add_argument("--min-rate", type=float, default=0.1, help="turning: mean |omega| at least this [rad/s]")
    args = parser.parse_args(argv)
    try:
        for path in args.logs:
            rows = twist_log(path, tuple(args.topic), args.vehicle) if args.twist else tracked_rows(path, args.min_rate)
            print("\n".join(rows), flush=True)
    except OmnifuseError as exc:
        print(f"slip_observability: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
