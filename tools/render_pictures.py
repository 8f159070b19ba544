"""Render the pictures of the README and docs/ into docs/images/, from the shipped samples, with omnifuse itself.

    PYTHONPATH=src python tools/render_pictures.py                  # every picture (5-8 minutes on 2 cores)
    PYTHONPATH=src python tools/render_pictures.py --only rerun-view  # one of them (repeatable); --list names them

Every picture is made by the commands a user runs (omnifuse replay / evaluate / simulate paper, tools/accuracy.py,
tools/plot_sim.py), called as subprocesses of this interpreter with this checkout's ``src`` first on PYTHONPATH.
The Rerun view is a screenshot of Rerun's web viewer in headless Chromium (``omnifuse.viz.web_view``; needs
``chromium`` on PATH: ``apt-get install chromium``). Images are quantised to 256 colours (Pillow) to stay small.
The matplotlib figures are deterministic; the screenshot may differ in a few pixels between runs. Progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.plots import save_figure  # noqa: E402

IMAGES = REPO / "docs" / "images"
SAMPLE = REPO / "datasets" / "samples" / "square-magnetic.mcap"
MAX_BYTES = 400_000


def progress(message: str) -> None:
    print(f"render_pictures: {message}", file=sys.stderr, flush=True)


class Work:
    """A scratch directory and the outputs shared between pictures (one replay serves two of them)."""

    def __init__(self, scratch: Path) -> None:
        self.scratch = scratch
        self._replay: tuple[Path, Path] | None = None
        self._accuracy: dict | None = None

    def run(self, *args: str, capture: bool = False) -> str:
        """Run ``omnifuse ARGS`` or, when the first argument is a script or ``-m``, ``python ARGS``, with this
        checkout's src first on PYTHONPATH; returns its stdout when ``capture``."""
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO / "src"),
                                                                         os.environ.get("PYTHONPATH")])),
                   MPLBACKEND="Agg", RERUN_ANALYTICS="0", CI=os.environ.get("CI", "1"))
        python = args[0].endswith(".py") or args[0] == "-m"
        command = [sys.executable, *(args if python else ("-m", "omnifuse", *args))]
        shown = " ".join(["python" if python else "omnifuse", *args])
        progress(f"$ {shown}")
        result = subprocess.run(command, cwd=REPO, env=env, stdout=subprocess.PIPE if capture else subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        if result.returncode != 0:
            tail = result.stderr.strip().splitlines()[-1:] or ["(no message)"]
            raise OmnifuseError(f"{shown} failed ({result.returncode}): {tail[0]}")
        return result.stdout if capture else ""

    def replay(self) -> tuple[Path, Path]:
        """``omnifuse replay`` of the square sample, once: (estimate MCAP, Rerun recording)."""
        if self._replay is None:
            estimate, recording = self.scratch / f"{SAMPLE.stem}-estimate.mcap", self.scratch / f"{SAMPLE.stem}.rrd"
            self.run("replay", str(SAMPLE.relative_to(REPO)), "-o", str(estimate), "--rrd", str(recording))
            self._replay = (estimate, recording)
        return self._replay

    def accuracy(self) -> dict:
        """``tools/accuracy.py --only synthetic samples real --json``, once, drawing its paths figure on the way (the
        MuJoCo accuracy suite's 52 logs would take half an hour to generate: its table is in docs/estimator.md)."""
        if self._accuracy is None:
            out = self.run("tools/accuracy.py", "--only", "synthetic", "samples", "real", "--json", "--plot",
                           str(IMAGES / "accuracy-paths.png"), capture=True)
            self._accuracy = json.loads(out)
        return self._accuracy


# ----------------------------------------------------------------------------------------------------------------
def render_evaluate(work: Work) -> list[Path]:
    estimate, _ = work.replay()
    out = IMAGES / "evaluate-square-magnetic.png"
    work.run("evaluate", str(estimate), "--plot", str(out), "--force")
    return [out]


def render_rerun_view(work: Work) -> list[Path]:
    from omnifuse.viz.drawn import blank_regions
    from omnifuse.viz.web_view import screenshot_recording

    _, recording = work.replay()
    progress("Rerun web viewer in headless Chromium (about a minute or two with SwiftShader) ...")
    shot = screenshot_recording(recording, width=1600, height=1000)
    progress(f"screenshot after {shot.seconds:.0f} s, {shot.captures} captures"
             + ("" if shot.settled else " (the view had not stopped changing)"))
    blank = blank_regions(shot.rgb)
    if blank:
        raise OmnifuseError(f"the Rerun view is blank in: {', '.join(blank)} (see {work.scratch})")
    out = IMAGES / "rerun-view-square-magnetic.png"
    out.write_bytes(shot.png)
    return [out]


def _case_label(row: dict) -> str:
    return f"{row['id']}\n{row.get('roller_set', '')}"


def render_paper_table5(work: Work) -> list[Path]:
    """Table 5 (and 6 when present): e = |RS - RK| / |RK| per case for the paper's ADAMS model and omnifuse's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    result = json.loads(work.run("simulate", "paper", "--json", capture=True))
    rows = result.get("table5", [])
    if not rows:
        raise OmnifuseError("omnifuse simulate paper --json: no table5")
    series = [("paper (ADAMS), recomputed", "paper_e_percent", "0.35"),
              ("omnifuse beam model", "e_percent", "tab:blue"),
              ("omnifuse continuous-track model", "continuous_e_percent", "tab:orange")]
    series = [s for s in series if any(isinstance(r.get(s[1]), int | float) for r in rows)]
    table6 = [r for r in result.get("table6", []) if "mass_kg" in r]
    fig, axes = plt.subplots(1, 2 if table6 else 1, figsize=(12, 4.2), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]} if table6 else None)
    ax = axes[0][0]
    width = 0.8 / len(series)
    for k, (label, key, color) in enumerate(series):
        xs = [i + (k - (len(series) - 1) / 2) * width for i in range(len(rows))]
        values = [r.get(key) if isinstance(r.get(key), int | float) else math.nan for r in rows]
        known = [v for v in values if math.isfinite(v)]
        ax.bar(xs, values, width, label=f"{label}: mean {sum(known) / len(known):.2f} %", color=color)
    ax.set_xticks(range(len(rows)), [_case_label(r) for r in rows], fontsize=8)
    ax.set_xlabel("Table 5 case and roller set (delta, deg)")
    ax.set_ylabel("e = |RS - RK| / |RK| [%]")
    ax.set_title("Table 5: point R after 1 s, simulation against the kinematics", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    if table6:
        ax6 = axes[0][1]
        masses = [r["mass_kg"] for r in table6]
        ax6.plot(masses, [r.get("paper_e_percent", math.nan) for r in table6], "o-", color="0.35",
                 label="paper (ADAMS)")
        ax6.plot(masses, [r.get("e_percent", math.nan) for r in table6], "s-", color="tab:blue", label="omnifuse beam")
        ax6.set_xlabel("vehicle mass [kg]")
        ax6.set_ylabel("e [%]")
        ax6.set_title("Table 6: mass (case 1)", fontsize=10)
        ax6.set_ylim(bottom=0)
        ax6.grid(alpha=0.3)
        ax6.legend(fontsize=8)
    fig.suptitle("omnifuse simulate paper --json", fontsize=9, color="0.3")
    fig.tight_layout()
    out = save_figure(fig, IMAGES / "paper-table5.png")
    return [out]


def render_paper_figure16(work: Work) -> list[Path]:
    """Figure 16 as ``omnifuse.sim.paper_plot`` draws it (``omnifuse simulate paper --plot``)."""
    out = IMAGES / "paper-figure16.png"
    work.run("simulate", "paper", "--plot", str(out))
    return [out]


ACCURACY_METRICS = (("ate_rmse_m", "ATE RMSE [m]"), ("final_error_percent", "final error [% of path]"),
                    ("yaw_rmse_deg", "yaw RMSE [deg]"))
METHOD_COLORS = {"ekf": "tab:blue", "encoders": "0.55", "encoders+imu_yaw": "tab:orange", "encoders+gyro": "tab:green"}


def render_accuracy(work: Work) -> list[Path]:
    """The accuracy table as bars: per dataset, the EKF beside every baseline tools/accuracy.py reports."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # tools/accuracy.py --json: datasets -> {group, methods: {method: metrics}, targets}
    raw = work.accuracy().get("datasets", {})
    groups = {k: v.get("group", "") for k, v in raw.items() if isinstance(v, dict)}
    datasets: dict[str, dict] = {k: v["methods"] for k, v in raw.items()
                                 if isinstance(v, dict) and isinstance(v.get("methods"), dict)}
    if not datasets:
        raise OmnifuseError("tools/accuracy.py --json: no datasets")
    methods: list[str] = []
    for result in datasets.values():
        for method, values in result.items():
            if isinstance(values, dict) and method not in methods:
                methods.append(method)
    methods.sort(key=lambda m: m != "ekf")  # the EKF first, the baselines in the tool's order
    # a log without a trajectory reference (the Jackal: an end point only) has no bars to draw
    names = [n for n in datasets if any(isinstance(m, dict) and m.get("ate_rmse_m") for m in datasets[n].values())]
    fig, axes = plt.subplots(1, len(ACCURACY_METRICS), figsize=(13, 0.42 * len(names) * len(methods) / 4 + 1.8),
                             sharey=True)
    height = 0.8 / len(methods)
    cycle = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"][4:])
    colors = {m: METHOD_COLORS.get(m) or next(cycle, "black") for m in methods}
    for ax, (key, label) in zip(axes, ACCURACY_METRICS, strict=True):
        for k, method in enumerate(methods):
            ys = [i + (k - (len(methods) - 1) / 2) * height for i in range(len(names))]
            values = []
            for name in names:
                value = datasets[name].get(method, {}).get(key) if isinstance(datasets[name].get(method), dict) \
                    else None
                ok = isinstance(value, int | float) and math.isfinite(value) and value > 0
                values.append(value if ok else math.nan)
            ax.barh(ys, values, height, color=colors[method], label=method)
        ax.set_xscale("log")
        ax.set_xlabel(label + " (log)")
        ax.grid(axis="x", alpha=0.3, which="both")
    kinds = {"samples": "MuJoCo sample", "real": "real log", "synthetic": "synthetic"}
    labels = [f"{kinds.get(groups.get(n, ''), groups.get(n, ''))} {n.removesuffix('.mcap')}".strip() for n in names]
    axes[0].set_yticks(range(len(names)), labels, fontsize=8)
    axes[0].invert_yaxis()  # the datasets top to bottom in the tool's order
    handles, legend_labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, legend_labels, loc="lower center", ncol=len(methods), fontsize=9, frameon=False)
    fig.suptitle("python tools/accuracy.py --only synthetic samples real --json: the EKF beside dead-reckoning "
                 "baselines (shorter is better)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return [save_figure(fig, IMAGES / "accuracy.png"), IMAGES / "accuracy-paths.png"]


def render_sim(work: Work) -> list[Path]:
    paths, sensors = IMAGES / "sim-paths.png", IMAGES / "sim-sensors.png"
    work.run("tools/plot_sim.py", "-o", str(paths), "--sensors", str(sensors))
    return [paths, sensors]


PICTURES: dict[str, tuple[str, Callable[[Work], list[Path]]]] = {
    "evaluate": ("omnifuse evaluate --plot of a replay of the square sample", render_evaluate),
    "rerun-view": ("the Rerun view of that replay (web viewer, headless Chromium)", render_rerun_view),
    "paper-table5": ("the paper's Tables 5 and 6 beside omnifuse's models", render_paper_table5),
    "paper-figure16": ("the paper's Figure 16: RK - RS over time for cases 2 and 4", render_paper_figure16),
    "accuracy": ("the accuracy table (EKF beside the baselines) and every dataset's paths", render_accuracy),
    "sim": ("MuJoCo paths beside the commanded kinematics, and what the sensors see", render_sim),
}


# ----------------------------------------------------------------------------------------------------------------
def shrink(path: Path) -> int:
    """Quantise a PNG to 256 colours in place (deterministic: median cut, no dithering); returns its size."""
    from PIL import Image

    with Image.open(path) as image:
        small = image.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                                              dither=Image.Dither.NONE)
    small.save(path, optimize=True)
    return path.stat().st_size


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", action="append", choices=list(PICTURES), metavar="NAME",
                        help=f"render only this picture (repeatable): {', '.join(PICTURES)}")
    parser.add_argument("--list", action="store_true", help="name the pictures and exit")
    args = parser.parse_args(argv)
    if args.list:
        for name, (what, _) in PICTURES.items():
            print(f"{name:15s} {what}")
        return 0
    IMAGES.mkdir(parents=True, exist_ok=True)
    failed = []
    with tempfile.TemporaryDirectory(prefix="omnifuse-pictures-") as scratch:
        work = Work(Path(scratch))
        for name in args.only or list(PICTURES):
            start = time.monotonic()
            progress(f"{name}: {PICTURES[name][0]}")
            try:
                for out in PICTURES[name][1](work):
                    size = shrink(out)
                    progress(f"wrote {out.relative_to(REPO)} ({size // 1000} KB)"
                             + (f": larger than {MAX_BYTES // 1000} KB" if size > MAX_BYTES else ""))
            except OmnifuseError as exc:
                print(f"render_pictures: error: {name}: {exc}", file=sys.stderr)
                failed.append(name)
            progress(f"{name}: {time.monotonic() - start:.0f} s")
    if failed:
        print(f"render_pictures: error: not rendered: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
