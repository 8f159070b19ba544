"""Generate every (scenario, seed) log of a dataset manifest, in parallel, skipping complete outputs.

    PYTHONPATH=src python tools/make_accuracy_logs.py --out runs/accuracy [--workers 2]
        [--manifest datasets/scenarios/accuracy/manifest.toml] [--only hinged-square-stops] [--split heldout]

Logs are ``OUT/<scenario stem>__seed<N>.mcap`` (written as ``.part`` and renamed when complete, so an
interrupted run resumes where it stopped); ``OUT/manifest.json`` lists every run with its status and summary,
plus ``split`` (tuning or heldout). Progress goes to stderr; the exit status is 1 if any run failed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.sim.manifest import load_manifest, log_name  # noqa: E402
from omnifuse.sim.sweep import MANIFEST, RunSpec, run_sweep  # noqa: E402

DEFAULT_MANIFEST = REPO / "datasets" / "scenarios" / "accuracy" / "manifest.toml"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--manifest", default=str(DEFAULT_MANIFEST), help="dataset manifest (TOML)")
    parser.add_argument("--workers", type=int, default=None, help="local processes (default: the CPU count)")
    parser.add_argument("--only", action="append", default=[], help="scenario stem to generate (repeatable)")
    parser.add_argument("--split", choices=("tuning", "heldout"), help="only the tuning or the held-out seeds")
    args = parser.parse_args(argv)
    try:
        datasets = load_manifest(args.manifest)
        known = {d.name for d in datasets}
        missing = sorted(set(args.only) - known)
        if missing:
            raise OmnifuseError(f"{args.manifest}: no scenario named {', '.join(missing)} "
                                f"(known: {', '.join(sorted(known))})")
        out = Path(args.out).resolve()
        runs, splits = [], {}
        for dataset in datasets:
            if args.only and dataset.name not in args.only:
                continue
            for seed, split in dataset.runs():
                if args.split and split != args.split:
                    continue
                name = log_name(dataset, seed)[: -len(".mcap")]
                runs.append(RunSpec(name=name, scenario=str(dataset.scenario), seed=seed, overrides=(),
                                    output=str(out / f"{name}.mcap")))
                splits[name] = split
        print(f"make_accuracy_logs: {len(runs)} runs into {out}", file=sys.stderr, flush=True)
        manifest = run_sweep(runs, out, workers=args.workers)
    except OmnifuseError as exc:
        print(f"make_accuracy_logs: {exc}", file=sys.stderr)
        return 2
    for run in manifest["runs"]:
        run["split"] = splits[run["name"]]
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str) + "\n", encoding="utf-8")
    counts = manifest["counts"]
    print(f"make_accuracy_logs: {counts['ok']} written, {counts['skipped']} complete already, "
          f"{counts['failed']} failed in {manifest['wall_s']:.0f} s", file=sys.stderr)
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
