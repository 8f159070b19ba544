"""How commands report: exactly one JSON object on stdout with ``--json``, readable text without it; warnings
as lines ``omnifuse: warning: ...`` on stderr (every command the same, docs/contract.md)."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from omnifuse.text import WARNING_PREFIX, printable, printable_lines, warn  # noqa: F401 (re-exported)


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist") and type(value).__module__ == "numpy":  # ndarray or numpy scalar, without
        return _plain(value.tolist())  # importing numpy at start-up (omnifuse --version stays fast)
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN or infinity
    return value


def to_json(result: dict[str, Any]) -> str:
    return json.dumps(_plain(result), indent=2, allow_nan=False)


def emit(result: dict[str, Any], as_json: bool, text: str) -> None:
    """Print ``result`` as one JSON object, or ``text`` for a person."""
    # Text can hold names from untrusted files: escaped, so that no name can drive the terminal (JSON escapes its own).
    sys.stdout.write((to_json(result) if as_json else printable_lines(text.rstrip("\n"))) + "\n")
    sys.stdout.flush()


def add_json_flag(parser: Any) -> None:
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
