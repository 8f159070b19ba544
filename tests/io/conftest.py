"""Make this folder's helpers (logs_testdata, logs_rosbags) importable under pytest's importlib mode."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
