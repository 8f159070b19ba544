"""Regenerate the shipped sample datasets (``datasets/samples/*.mcap``) from the scenario library.

    PYTHONPATH=src python tools/make_datasets.py            # rewrite datasets/samples/
    PYTHONPATH=src python tools/make_datasets.py --check    # regenerate into a temp dir, compare contents

Every run is seeded by its scenario file, so every message, metadata record and attachment is reproducible
with the same MuJoCo build (mujoco 4.0.1 wheels); only the attachment's create_time (wall clock, set by the
MCAP writer) differs between runs, so ``--check`` compares contents, not file bytes.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

import omnifuse.estimator  # noqa: E402, F401  (config <-> estimator import order)
from omnifuse.sim.output import write_log  # noqa: E402
from omnifuse.sim.scenario import load_scenario  # noqa: E402

SAMPLES = REPO / "datasets" / "samples"
# (scenario, sample file): a square with magnetic disturbances, rotation while translating, a straight run
DATASETS = [
    ("square-magnetic.toml", "square-magnetic.mcap"),
    ("circle.toml", "circle.mcap"),
    ("translate-x.toml", "translate-x.mcap"),
]


def _sha(path: Path) -> str:
    """Digest of everything recorded (messages with their times, metadata, attachment data), not file bytes."""
    from mcap.reader import make_reader

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            digest.update(f"{channel.topic} {message.log_time} {message.publish_time}".encode())
            digest.update(message.data)
        for record in reader.iter_metadata():
            digest.update(repr((record.name, sorted(record.metadata.items()))).encode())
        for attachment in reader.iter_attachments():
            digest.update(attachment.name.encode() + attachment.media_type.encode() + attachment.data)
    return digest.hexdigest()


def generate(out_dir: Path) -> list[tuple[str, int, str]]:
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    os.chdir(REPO)   # scenario paths recorded in the metadata are then repository-relative
    for scenario_file, name in DATASETS:
        scenario = load_scenario(Path("datasets") / "scenarios" / scenario_file)
        target = out_dir / name
        partial = target.with_name(name + ".part")
        summary = write_log(scenario, partial)
        partial.replace(target)
        rows.append((name, target.stat().st_size, _sha(target)))
        print(f"{name:<24} {summary['duration_s']:5.0f} s {summary['messages']:6d} msgs "
              f"{target.stat().st_size / 1e6:5.2f} MB  content sha256 {rows[-1][2][:16]}", file=sys.stderr)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="regenerate into a temp dir and compare the contents "
                        "with the shipped files")
    args = parser.parse_args()
    if not args.check:
        rows = generate(SAMPLES)
        print(f"total {sum(r[1] for r in rows) / 1e6:.2f} MB in {SAMPLES}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        rows = generate(Path(tmp))
    bad = [name for name, _, sha in rows if not (SAMPLES / name).exists() or _sha(SAMPLES / name) != sha]
    print("identical" if not bad else f"differ: {', '.join(bad)}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
