"""``omnifuse simulate``: MuJoCo datasets (one scenario, a sweep of many) and the paper's experiment.

    omnifuse simulate SCENARIO.toml -o OUT.mcap [--seed N] [--json]
    omnifuse simulate --sweep SWEEP.toml --out DIR [--workers N] [--scheduler ADDRESS] [--json]
    omnifuse simulate paper [--json] [--transient | --timestep-study | --sensitivity] [--plot OUT.png [--force]]
                            [--timestep S] [--drive actuator|equality] [--kp N/m] [--kv Ns/m] [--ramp S]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from omnifuse.cli.bounds import number
from omnifuse.cli.output import add_json_flag, emit
from omnifuse.errors import OmnifuseError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate", help="generate MuJoCo datasets (MCAP with ground truth), sweeps, the paper's experiment",
        description="Simulate a scenario (datasets/scenarios/*.toml) with the continuous-track MuJoCo model and "
        "write an MCAP log (/joint_states, /imu, /ground_truth/odom, vehicle.toml attachment, the scenario as "
        "metadata); or run a sweep of scenarios x seeds x parameters in parallel; or 'paper': the paper's "
        "beam experiment (Tables 5-6).",
    )
    parser.add_argument("scenario", nargs="?", metavar="SCENARIO.toml|paper",
                        help="scenario file, or 'paper' for the paper's Tables 5-6 experiment")
    parser.add_argument("-o", "--output", metavar="OUT.mcap", help="the log to write (single scenario)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing -o file (or 'paper' --plot file)")
    parser.add_argument("--seed", type=number("--seed", 0, 2**32 - 1, integer=True),
                        help="replace the scenario's seed (0 to 2^32-1)")
    parser.add_argument("--sweep", metavar="SWEEP.toml", help="run a sweep file instead of one scenario")
    parser.add_argument("--out", metavar="DIR", help="output directory of a sweep")
    parser.add_argument("--workers", type=int, help="local worker processes of a sweep (default: CPU count)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the sweep on the Dask distributed cluster at ADDRESS (tcp://host:8786)")
    paper = parser.add_argument_group("the paper experiment ('simulate paper')")
    paper.add_argument("--transient", action="store_true", help="where the error arises (per case, over time)")
    paper.add_argument("--timestep-study", action="store_true", help="rerun Table 5 at 0.5, 1, 2, 3, 5 ms")
    paper.add_argument("--sensitivity", action="store_true", help="Tables 5-6 under variants of the settings")
    paper.add_argument("--plot", metavar="OUT.png", help="also write Figure 16's error curves for cases 2 and 4")
    paper.add_argument("--timestep", type=number("--timestep", 1e-5, 0.01), metavar="S",
                       help="MuJoCo step [s] (default 0.001, 1e-05 to 0.01)")
    paper.add_argument("--drive", choices=("actuator", "equality"), help="how q_n is driven (default actuator)")
    paper.add_argument("--kp", type=number("--kp", 1e-6, 1e12), metavar="N/m",
                       help="drive position gain [N/m] (positive)")
    paper.add_argument("--kv", type=number("--kv", 0.0, 1e12), metavar="Ns/m", help="drive velocity gain [N s/m]")
    paper.add_argument("--ramp", type=number("--ramp", 0.0, 10.0), metavar="S",
                       help="track speed ramp at the start [s] (paper: 0; at most 10)")
    add_json_flag(parser)
    parser.set_defaults(run=run)


_PAPER_OPTIONS = ("transient", "timestep_study", "sensitivity", "plot", "timestep", "drive", "kp", "kv", "ramp")


def run(args: argparse.Namespace) -> int:
    if args.sweep:
        if args.scenario:
            raise OmnifuseError("give either a scenario or --sweep, not both")
        if args.seed is not None or args.output:
            raise OmnifuseError("--seed and -o belong to a single scenario; a sweep takes its seeds from the sweep "
                                "file and writes into --out DIR")
        return _run_sweep(args)
    if args.out or args.workers is not None or args.scheduler:
        raise OmnifuseError("--out, --workers and --scheduler belong to --sweep SWEEP.toml")
    if args.scenario is None:
        raise OmnifuseError("simulate needs a SCENARIO.toml, 'paper', or --sweep SWEEP.toml (see --help)")
    if args.scenario == "paper" and not Path("paper").exists():
        return _run_paper(args)
    used = [name for name in _PAPER_OPTIONS if getattr(args, name) not in (None, False)]
    if used:
        raise OmnifuseError(f"--{used[0].replace('_', '-')} belongs to 'simulate paper'")
    return _run_scenario(args)


def _progress(label: str) -> Any:
    state = {"next": 0.0, "start": time.perf_counter()}

    def report(done: float, total: float) -> None:
        fraction = done / total if total > 0 else 1.0
        if fraction + 1e-9 >= state["next"]:
            wall = time.perf_counter() - state["start"]
            print(f"simulate: {label}: {done:7.1f}/{total:.1f} s simulated ({100 * fraction:3.0f}%, "
                  f"{wall:.1f} s wall)", file=sys.stderr, flush=True)
            state["next"] = fraction + 0.1 if fraction < 1 else 2.0

    return report


def _run_scenario(args: argparse.Namespace) -> int:
    from omnifuse.io.outputs import OutputFile, check_output
    from omnifuse.sim.output import write_log
    from omnifuse.sim.scenario import load_scenario

    if args.output is None:
        raise OmnifuseError("simulate SCENARIO.toml needs -o OUT.mcap")
    check_output(args.output, option="-o", inputs=[args.scenario], force=args.force)  # before the scenario loads
    scenario = load_scenario(args.scenario, seed=args.seed)
    output = Path(args.output)
    with OutputFile(output, option="-o", inputs=[args.scenario], force=args.force) as out:
        summary = write_log(scenario, out.path, progress=_progress(scenario.name))
    summary["output"] = str(output)
    pose = summary["final_pose"]
    text = (f"wrote {output}: {summary['messages']} messages, {summary['duration_s']:.1f} s simulated at "
            f"{summary['realtime_factor']:.0f}x real time\n"
            f"final pose (odom): x {pose['x']:.3f} m, y {pose['y']:.3f} m, yaw {pose['yaw']:.3f} rad; "
            f"path {summary['path_length_m']:.2f} m")
    emit(summary, args.json, text)
    return 0


def _run_sweep(args: argparse.Namespace) -> int:
    from omnifuse.sim.sweep import load_sweep, run_sweep

    if not args.out:
        raise OmnifuseError("--sweep needs --out DIR")
    if args.workers is not None and args.workers < 1:
        raise OmnifuseError(f"--workers must be at least 1, got {args.workers}")
    runs = load_sweep(args.sweep, args.out)
    print(f"sweep: {len(runs)} runs into {args.out}", file=sys.stderr, flush=True)
    manifest = run_sweep(runs, args.out, workers=args.workers, scheduler=args.scheduler)
    c = manifest["counts"]
    failed = [r for r in manifest["runs"] if r["status"] == "failed"]
    text = (f"sweep: {c['ok']} written, {c['skipped']} already complete, {c['failed']} failed "
            f"({manifest['wall_s']:.1f} s); manifest {Path(args.out) / 'manifest.json'}")
    text += "".join(f"\n  failed: {r['name']}: {r['error']}" for r in failed)
    emit(manifest, args.json, text)
    return 1 if failed else 0


def _run_paper(args: argparse.Namespace) -> int:
    """The paper's experiment (Tables 5-6) or one of its studies, with the model options applied."""
    import dataclasses

    try:
        from omnifuse.sim import paper_studies as studies
        from omnifuse.sim.paper import run_paper_experiment
        from omnifuse.sim.paper_model import PaperModelParams
        from omnifuse.sim.paper_report import format_paper_report
    except ImportError as exc:
        raise OmnifuseError(f"the paper experiment is not available in this build ({exc})") from None

    def progress(*values: Any) -> None:
        print("simulate paper: " + " ".join(str(v) for v in values), file=sys.stderr, flush=True)

    from omnifuse.io.outputs import Outputs

    changes = {"timestep_s": args.timestep, "drive": args.drive, "slide_kp": args.kp, "slide_kv": args.kv,
               "speed_ramp_s": args.ramp}
    params = dataclasses.replace(PaperModelParams(), **{k: v for k, v in changes.items() if v is not None})
    outputs = Outputs()  # the plot is checked before anything runs and renamed into place only when complete
    plot_path, plot_format = None, None
    if args.plot is not None:
        from omnifuse.plots import check_plot_format

        plot_format = check_plot_format(args.plot)
        plot_path = outputs.add(args.plot, option="--plot", force=args.force)
    with outputs:
        if plot_path is not None:
            from omnifuse.sim.paper_plot import plot_error_traces

            plot_error_traces(plot_path, params=params, fmt=plot_format, shown_as=args.plot)
        if args.sensitivity:
            result = studies.run_sensitivity_study(progress=progress, params=params)
            text = studies.format_sensitivity_study(result)
        elif args.transient:
            rows = studies.transient_study(params)
            result, text = {"transient": rows}, studies.format_transient_study(rows)
        elif args.timestep_study:
            result = studies.run_timestep_study(progress=progress, params=params)
            text = studies.format_timestep_study(result)
        else:
            result = run_paper_experiment(progress=progress, params=params)
            text = format_paper_report(result)
    if args.plot is not None:
        progress(f"wrote {args.plot}")  # only once it is in place
    emit(result, args.json, text)
    return 0
