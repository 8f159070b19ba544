"""Plot what the continuous-track model does: true paths (MuJoCo) beside the paths the commanded twists give
through the kinematic model, for a few library scenarios.

    PYTHONPATH=src python tools/plot_sim.py [-o docs/sim-paths.png]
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

PANELS = ["square-magnetic.toml", "translate-directions.toml", "circle.toml", "circle-heading-hold.toml",
          "low-friction.toml"]


def commanded_path(times: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Integrate the commanded body twist (the path if the kinematics held exactly)."""
    dt = np.diff(times, prepend=times[0])
    yaw = np.cumsum(twist[:, 2] * dt)
    vx = np.cos(yaw) * twist[:, 0] - np.sin(yaw) * twist[:, 1]
    vy = np.sin(yaw) * twist[:, 0] + np.cos(yaw) * twist[:, 1]
    return np.stack([np.cumsum(vx * dt), np.cumsum(vy * dt)], axis=1)


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=str(REPO / "docs" / "sim-paths.png"))
    args = parser.parse_args()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 4.4))
    for ax, name in zip(axes, PANELS, strict=True):
        sc = load_scenario(REPO / "datasets" / "scenarios" / name)
        rec = simulate(sc)
        pos, quat = ground_truth_in_odom(rec)
        cmd = commanded_path(rec.times_s, rec.twist_command)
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
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(args.output, dpi=90)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
