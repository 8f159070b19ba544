"""Plot what the continuous-track model does: true paths (MuJoCo) beside the paths the commanded twists give
through the kinematic model, for a few library scenarios; and what the sensors see.

    PYTHONPATH=src python tools/plot_sim.py [-o docs/images/sim-paths.png] [--sensors docs/images/sim-sensors.png]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.geometry import yaw_from_quat  # noqa: E402
from omnifuse.sim.generator import ground_truth_in_odom, simulate  # noqa: E402
from omnifuse.sim.scenario import load_scenario  # noqa: E402

PANELS = ["square-magnetic.toml", "translate-directions.toml", "square-spinning.toml", "circle.toml",
          "circle-heading-hold.toml", "low-friction.toml"]


def commanded_path(times: np.ndarray, twist: np.ndarray, in_odom: bool = False) -> np.ndarray:
    """Integrate the commanded twist (the path if the kinematics held exactly)."""
    dt = np.diff(times, prepend=times[0])
    yaw = np.zeros_like(times) if in_odom else np.cumsum(twist[:, 2] * dt)
    vx = np.cos(yaw) * twist[:, 0] - np.sin(yaw) * twist[:, 1]
    vy = np.sin(yaw) * twist[:, 0] + np.cos(yaw) * twist[:, 1]
    return np.stack([np.cumsum(vx * dt), np.cumsum(vy * dt)], axis=1)


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=str(REPO / "docs" / "images" / "sim-paths.png"))
    parser.add_argument("--sensors", default=str(REPO / "docs" / "images" / "sim-sensors.png"))
    args = parser.parse_args()
    plot_sensors(plt, args.sensors)
    fig, axes = plt.subplots(2, len(PANELS) // 2, figsize=(4.2 * len(PANELS) // 2, 8.6))
    for ax, name in zip(axes.ravel(), PANELS, strict=True):
        sc = load_scenario(REPO / "datasets" / "scenarios" / name)
        rec = simulate(sc)
        pos, quat = ground_truth_in_odom(rec)
        cmd = commanded_path(rec.times_s, rec.twist_command, sc.control.command_frame == "odom")
        ax.plot(cmd[:, 0], cmd[:, 1], "--", color="0.5", label="commanded (kinematics)")
        ax.plot(pos[:, 0], pos[:, 1], color="C0", label="MuJoCo truth")
        for p in sc.patches:
            ax.add_patch(plt.Rectangle((p.x_m[0], p.y_m[0]), p.x_m[1] - p.x_m[0], p.y_m[1] - p.y_m[0],
                                       color="C1", alpha=0.2, label=f"friction {p.friction:g}"))
        yaw = np.unwrap([yaw_from_quat(q) for q in quat])
        ax.set_title(f"{sc.name}\nyaw {math.degrees(yaw[-1]):.0f} deg (commanded "
                     f"{math.degrees(np.sum(rec.twist_command[:, 2]) * rec.tick_s):.0f})", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m] (odom)")
    for ax in axes[:, 0]:
        ax.set_ylabel("y [m]")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(args.output, dpi=90)
    print(f"wrote {args.output}")
    return 0


def plot_sensors(plt, output: str) -> None:
    """IMU yaw through magnetic disturbances (square-magnetic); yaw rate: truth, gyro, tracks (rotate-in-place)."""
    from omnifuse.kinematics import forward, motor_rates_to_track_speeds
    from omnifuse.messages import Imu, JointState
    from omnifuse.sim.output import record_messages

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4))
    sc = load_scenario(REPO / "datasets" / "scenarios" / "square-magnetic.toml")
    rec = simulate(sc)
    _, quat = ground_truth_in_odom(rec)
    imu = [m for _, m, _ in record_messages(rec) if isinstance(m, Imu)]
    t_imu = np.array([(m.stamp_ns - imu[0].stamp_ns) * 1e-9 for m in imu])
    yaw_imu = np.unwrap([yaw_from_quat(m.orientation) for m in imu])
    ax1.plot(rec.times_s, np.degrees(np.unwrap([yaw_from_quat(q) for q in quat])), label="truth (odom)")
    ax1.plot(t_imu, np.degrees(yaw_imu - yaw_imu[0]), lw=0.8, label="IMU absolute yaw - its first reading")
    for d in sc.sensors.imu.magnetic_disturbances:
        ax1.axvspan(d.start_s, d.start_s + d.duration_s, color="C3", alpha=0.15)
    ax1.set(title="square-magnetic: IMU yaw (shaded: magnetic disturbances)", xlabel="t [s]", ylabel="yaw [deg]")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)

    sc = load_scenario(REPO / "datasets" / "scenarios" / "rotate-in-place.toml")
    rec = simulate(sc)
    msgs = record_messages(rec)
    imu = [m for _, m, _ in msgs if isinstance(m, Imu)]
    joints = [m for _, m, _ in msgs if isinstance(m, JointState)]
    t0 = imu[0].stamp_ns
    tracks = [forward(sc.vehicle, motor_rates_to_track_speeds(m.velocity, sc.vehicle)).omega for m in joints]
    ax2.plot(rec.times_s, rec.twist_command[:, 2], "--", color="0.5", label="commanded")
    ax2.plot([(m.stamp_ns - t0) * 1e-9 for m in joints], tracks, label="tracks (forward kinematics)")
    ax2.plot([(m.stamp_ns - t0) * 1e-9 for m in imu], [m.angular_velocity[2] for m in imu], lw=0.5, alpha=0.6,
             label="gyro z")
    ax2.plot(rec.times_s, rec.base_rate[:, 2], label="truth")
    ax2.set(title="rotate-in-place (45/135): the tracks over-read the yaw rate", xlabel="t [s]",
            ylabel="yaw rate [rad/s]")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(output, dpi=90)
    print(f"wrote {output}")


if __name__ == "__main__":
    raise SystemExit(main())
