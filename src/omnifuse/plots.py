"""PNG plots of an evaluation (matplotlib, Agg backend): trajectories overlaid, position and yaw error over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.metrics import Trajectory, apply_alignment, associate

ALIGNMENT_LABELS = {"none": "not aligned", "start": "rotated about the start", "se2": "SE(2)-aligned"}


def check_plot_format(path: str | Path) -> str:
    """The image format of a plot path from its extension (png, pdf, svg, ...); a clear error for any other."""
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        raise OmnifuseError("plots need matplotlib (pip install 'omnifuse[viz]')") from None
    formats = FigureCanvasBase.get_supported_filetypes()
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in formats:
        shown = f"extension .{ext}" if ext else "no extension"
        raise OmnifuseError(f"{path}: {shown}; a plot is written as one of .{', .'.join(sorted(formats))}")
    return ext


def plot_evaluation(estimate: Trajectory, truth: Trajectory, metrics: dict, path: str | Path,
                    title: str = "", align: str | bool = "none", truth_label: str = "ground truth",
                    fmt: str | None = None, shown_as: str | Path | None = None) -> Path:
    """Write a three-panel figure (PNG, or ``fmt``): x-y paths (reference, estimate as aligned), position error [m]
    with the reference's own noise (``metrics["reference_sigma_m"]``) and yaw error [deg] over time (a note instead
    where the reference has no orientation)."""
    try:
        import matplotlib
    except ImportError:
        raise OmnifuseError("plots need matplotlib (pip install 'omnifuse[viz]')") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    alignment = ("se2" if align else "none") if isinstance(align, bool) else align
    est, tru = associate(estimate, truth)
    est = apply_alignment(est, tru, alignment)
    t = (est.stamps_ns - truth.stamps_ns[0]) * 1e-9
    pos_err = np.hypot(est.x - tru.x, est.y - tru.y)
    yaw_err = np.degrees(np.angle(np.exp(1j * (est.yaw - tru.yaw))))
    gps = metrics.get("reference_type") == "navsatfix"

    fig = plt.figure(figsize=(12, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax_xy = fig.add_subplot(grid[:, 0])
    ax_pos = fig.add_subplot(grid[0, 1])
    ax_yaw = fig.add_subplot(grid[1, 1], sharex=ax_pos)

    if gps:  # fixes as dots: a GPS track is noisy samples, not a line to follow
        ax_xy.plot(truth.x, truth.y, ".", color="black", ms=2.5, label=truth_label)
    else:
        ax_xy.plot(truth.x, truth.y, color="black", lw=2.0, label=truth_label)
    ax_xy.plot(est.x, est.y, color="tab:orange", lw=1.3,
               label=f"estimate ({ALIGNMENT_LABELS.get(alignment, alignment)})")
    ax_xy.plot(truth.x[0], truth.y[0], "o", color="tab:green", ms=8, label="start")
    ax_xy.plot(truth.x[-1], truth.y[-1], "s", color="black", ms=7, label="reference end")
    ax_xy.plot(est.x[-1], est.y[-1], "s", color="tab:orange", ms=7, label="estimate end")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("east of the first fix [m]" if gps else "x in odom [m]")
    ax_xy.set_ylabel("north of the first fix [m]" if gps else "y in odom [m]")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend(loc="best", fontsize=9)

    ate = metrics.get("ate_rmse_m")
    ax_pos.plot(t, pos_err, color="tab:red", lw=1.2)
    if ate is not None:
        ax_pos.axhline(ate, color="tab:red", ls="--", lw=0.8, label=f"ATE RMSE {ate:.3f} m")
    sigma = metrics.get("reference_sigma_m")
    if sigma is not None:
        ax_pos.axhline(sigma, color="black", ls=":", lw=0.9, label=f"reference's own sigma {sigma:.3f} m")
    if ate is not None or sigma is not None:
        ax_pos.legend(loc="upper left", fontsize=9)
    ax_pos.set_ylabel("position error [m]")
    ax_pos.grid(True, alpha=0.3)

    yaw_rmse = metrics.get("yaw_rmse_deg")
    if np.any(np.isfinite(yaw_err)):
        ax_yaw.plot(t, yaw_err, color="tab:blue", lw=1.2)
    else:
        ax_yaw.text(0.5, 0.5, "position-only reference: no yaw error", transform=ax_yaw.transAxes,
                    ha="center", va="center", fontsize=10)
    ax_yaw.axhline(0.0, color="black", lw=0.6)
    if yaw_rmse is not None:
        ax_yaw.plot([], [], " ", label=f"yaw RMSE {yaw_rmse:.2f} deg")
        ax_yaw.legend(loc="upper left", fontsize=9, handlelength=0, handletextpad=0)
    ax_yaw.set_ylabel("yaw error [deg]")
    ax_yaw.set_xlabel("time since the start of the reference [s]")
    ax_yaw.grid(True, alpha=0.3)

    final = metrics.get("final_error_m")
    pct = metrics.get("final_error_percent")
    summary = f"final error {final:.3f} m" if final is not None else ""
    if pct is not None:
        summary += f" ({pct:.2f} % of {metrics.get('path_length_m', 0):.1f} m)"
    fig.suptitle(f"{title}   {summary}".strip(), fontsize=11)
    return save_figure(fig, path, fmt, shown_as)


def save_figure(fig: object, path: str | Path, fmt: str | None = None, shown_as: str | Path | None = None) -> Path:
    """Write a matplotlib figure (PNG, or ``fmt``) and close it; an unwritable path is one clear error naming
    ``shown_as`` (the user's name for a temporary ``path``)."""
    import matplotlib.pyplot as plt

    out = Path(path)
    try:
        fig.savefig(out, dpi=110, format=fmt)  # type: ignore[attr-defined]
    except OSError as exc:
        raise OmnifuseError(f"{shown_as or out}: cannot write the plot: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)  # type: ignore[arg-type]
    return out
