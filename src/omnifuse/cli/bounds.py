"""Bounded numbers for command-line flags: out of range is a one-line usage error, not an internal error later.

    parser.add_argument("--rate", type=number("--rate", 0.0, 1e6), ...)
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number(flag: str, lo: float, hi: float, *, integer: bool = False,
           zero: bool = False) -> Callable[[str], float | int]:
    """An argparse ``type`` accepting ``lo <= value <= hi`` (finite); with ``zero`` also exactly 0."""
    kind = "an integer" if integer else "a number"

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} takes {kind}, got {text!r}") from None
        if zero and value == 0:
            return value
        if not (math.isfinite(value) and lo <= value <= hi):
            also = " (or 0)" if zero else ""
            span = f"{int(lo)} to {int(hi)}" if integer else f"{lo:g} to {hi:g}"
            raise argparse.ArgumentTypeError(f"{flag} must be {kind} from {span}{also}, got {text}")
        return value

    return parse
