"""Filter settings: the ``[filter]`` table of the estimator config. Noise values carry their units in the name."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from omnifuse.errors import OmnifuseError


@dataclass(frozen=True, slots=True)
class FilterSettings:
    track_speed_sigma_mps: float = 0.01       # per-track speed noise [m/s]
    gyro_sigma_radps: float = 0.005           # gyro rate noise [rad/s]
    reorder_window_s: float = 0.05            # how long to hold measurements for late arrivals [s]


def settings_from_dict(raw: dict[str, Any], source: str) -> FilterSettings:
    known = {f.name: f for f in fields(FilterSettings)}
    bad = sorted(set(raw) - set(known))
    if bad:
        raise OmnifuseError(f"{source}: [filter]: unknown key(s) {', '.join(bad)}")
    values: dict[str, Any] = {}
    for key, value in raw.items():
        default = getattr(FilterSettings(), key)
        if isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise OmnifuseError(f"{source}: [filter]: key '{key}' must be a finite number, got {value!r}")
            value = float(value)
        values[key] = value
    return FilterSettings(**values)
