"""A picture of the paper experiment's error over time (the paper's Figure 16, for any Table 5 cases)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from omnifuse.errors import OmnifuseError
from omnifuse.plots import save_figure
from omnifuse.sim.paper import paper_cases
from omnifuse.sim.paper_model import PaperModelParams
from omnifuse.sim.paper_studies import error_trace


def plot_error_traces(
    path: str | Path, case_ids: Sequence[int] = (2, 4), params: PaperModelParams | None = None,
    fmt: str | None = None, shown_as: str | Path | None = None,
) -> Path:
    """Write a PNG (or ``fmt``) of Delta e_x and Delta e_y (RK - RS, mm) against time for the Table 5 cases
    ``case_ids``; an unwritable ``path`` is one error naming ``shown_as`` (the user's name for a temporary path).

    Case 2 (delta 45/135, q_dot 100/0 mm/s) is the one the paper's Figure 16 shows; case 4 is its worst.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = {c.id: c for c in paper_cases()}
    unknown = [i for i in case_ids if i not in cases]
    if unknown:
        raise OmnifuseError(f"paper plot: no Table 5 case {', '.join(map(str, unknown))} (cases are 1-9)")
    fig, axes = plt.subplots(1, len(case_ids), figsize=(5.5 * len(case_ids), 3.8), squeeze=False)
    for ax, case_id in zip(axes[0], case_ids, strict=True):
        case = cases[case_id]
        trace = error_trace(case, params)
        t = [s[0] for s in trace]
        ax.plot(t, [s[1] for s in trace], label=r"$\Delta e_x$")
        ax.plot(t, [s[2] for s in trace], label=r"$\Delta e_y$")
        ax.set_title(
            f"case {case.id}: $\\delta$ {case.roller_set}, $\\dot q$ {case.qdot1:g}/{case.qdot2:g} mm/s", fontsize=10
        )
        ax.set_xlabel("time from the start of the motion [s]")
        ax.set_ylabel("RK - RS [mm]")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("MuJoCo beam model: point R's position error against the kinematics (cf. paper Figure 16)")
    fig.tight_layout()
    return save_figure(fig, path, fmt=fmt, shown_as=shown_as)
