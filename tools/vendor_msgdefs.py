"""Regenerate the vendored ROS 2 message definitions in ``src/omnifuse/data/ros2msg/`` from rosbags.

    python tools/vendor_msgdefs.py            # write them
    python tools/vendor_msgdefs.py --check    # exit 1 if a vendored file differs from rosbags' text

The core install reads these files instead of depending on rosbags (17 MB with its dependencies) for a few KB
of schema text; rosbags stays a test dependency, and tests/io/test_ros2_types.py compares the two.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.io.ros2_types import VENDORED_TYPES, msgdef_path  # noqa: E402


def generate(ros_type: str) -> str:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(ros_type, ros_version=2)[0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args()
    stale = 0
    for ros_type in VENDORED_TYPES:
        path = msgdef_path(ros_type)
        text = generate(ros_type)
        if args.check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                print(f"{path}: differs from rosbags' definition of {ros_type}", file=sys.stderr)
                stale += 1
        else:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(REPO)} ({len(text)} bytes)", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
