"""The parameter space: which ``[filter]`` keys a study tunes, and over which ranges (pure, no Optuna import).

By default the measurement sigmas and process-noise densities of the sensors the logs actually have, each
log-uniform over [default / 30, default * 30] (:data:`SPAN`). Sigmas of a sensor whose messages carry their own
valid covariance are left out while ``use_message_covariance`` is true (the filter does not use them then).
``--params`` names keys explicitly, optionally with bounds: ``KEY``, ``KEY=LOW:HIGH`` (a float), ``KEY`` of a
boolean (true/false) or of ``kind`` (``ekf``/``ukf``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.estimator.settings import FilterSettings, settings_from_dict

SPAN = 30.0
"""Default bounds of a float key: log-uniform over [default / SPAN, default * SPAN]."""

TRACK_SIGMAS = ("track_speed_sigma_mps",)
IMU_SIGMAS = ("gyro_sigma_radps", "imu_yaw_sigma_deg")
TWIST_SIGMAS = ("wheel_odom_linear_sigma_mps", "wheel_odom_angular_sigma_radps")
PROCESS_DENSITIES = ("accel_noise_mps2_rthz", "yaw_accel_noise_radps2_rthz", "position_noise_m_rthz",
                     "yaw_noise_rad_rthz", "gyro_bias_noise_radps_rthz", "imu_yaw_offset_noise_rad_rthz")
TRACK_DENSITIES = ("rotation_slip_noise_rthz",)  # the slip factor k exists only for tracks
CATEGORIES = {"kind": ("ekf", "ukf")}  # filterpy-ekf is the slow reference: same models, nothing to tune


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One tuned key: ``kind`` "float" (``low``..``high``, ``log``), "bool" or "choice" (``choices``)."""

    key: str
    kind: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    choices: tuple[Any, ...] = ()

    def describe(self) -> str:
        if self.kind == "float":
            return f"{self.key} in [{self.low:.4g}, {self.high:.4g}]" + (" (log)" if self.log else "")
        return f"{self.key} in {{{', '.join(str(c).lower() for c in self.choices)}}}"


def default_keys(has_tracks: bool, has_twist: bool, covariance_roles: set[str],
                 use_message_covariance: bool = True) -> list[str]:
    """The documented noise keys that act on these logs (``covariance_roles``: roles whose messages carry a
    valid covariance of their own, e.g. {"imu"})."""
    keys: list[str] = []
    if has_tracks:
        keys += TRACK_SIGMAS
    if not (use_message_covariance and "imu" in covariance_roles):
        keys += IMU_SIGMAS
    if has_twist and not (use_message_covariance and "wheel_odom" in covariance_roles):
        keys += TWIST_SIGMAS
    keys += PROCESS_DENSITIES
    if has_tracks:
        keys += TRACK_DENSITIES
    return keys


def spec_for(key: str, start: FilterSettings, bounds: tuple[float, float] | None = None) -> ParamSpec:
    """The spec of one key, its default range around ``start``'s value (or ``bounds``)."""
    known = {f.name for f in fields(FilterSettings)}
    if key not in known:
        raise OmnifuseError(f"--params: unknown [filter] key {key!r} (see datasets/config/default.toml)")
    value = getattr(start, key)
    if key in CATEGORIES:
        if bounds is not None:
            raise OmnifuseError(f"--params: {key} takes no bounds (it is one of {', '.join(CATEGORIES[key])})")
        return ParamSpec(key, "choice", choices=CATEGORIES[key])
    if isinstance(value, bool):
        if bounds is not None:
            raise OmnifuseError(f"--params: {key} is true/false and takes no bounds")
        return ParamSpec(key, "bool", choices=(False, True))
    if not isinstance(value, float):
        raise OmnifuseError(f"--params: {key} cannot be tuned (a {type(value).__name__})")
    if bounds is None:
        if value <= 0:
            raise OmnifuseError(f"--params: {key} starts at {value}: give its range as {key}=LOW:HIGH")
        bounds = (value / SPAN, value * SPAN)
    low, high = bounds
    if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high):
        raise OmnifuseError(f"--params: {key}: need 0 <= LOW < HIGH, got {low}:{high}")
    return ParamSpec(key, "float", low, high, log=low > 0)


def parse_params(text: str, start: FilterSettings) -> list[ParamSpec]:
    """``--params`` text: comma-separated ``KEY`` or ``KEY=LOW:HIGH``."""
    specs: list[ParamSpec] = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        key, sep, rng = item.partition("=")
        bounds = None
        if sep:
            low, colon, high = rng.partition(":")
            try:
                bounds = (float(low), float(high))
            except ValueError:
                colon = ""
            if not colon:
                raise OmnifuseError(f"--params {item!r}: expected KEY or KEY=LOW:HIGH")
        specs.append(spec_for(key.strip(), start, bounds))
    if not specs:
        raise OmnifuseError("--params: no keys given")
    if len({s.key for s in specs}) != len(specs):
        raise OmnifuseError("--params: a key is given twice")
    return specs


def apply_values(start: FilterSettings, values: dict[str, Any], source: str = "trial") -> FilterSettings:
    """``start`` with ``values`` set, validated like a config file (a bad combination is an OmnifuseError)."""
    return settings_from_dict({**asdict(start), **values}, source)


def with_filter(config: Any, settings: FilterSettings) -> Any:
    """``config`` (an :class:`omnifuse.config.Config`) with other ``[filter]`` settings."""
    return replace(config, filter=settings)


def round_value(value: Any, digits: int = 4) -> Any:
    """A float rounded to ``digits`` significant digits (what the tuned TOML holds); others unchanged."""
    if isinstance(value, bool) or not isinstance(value, float) or value == 0 or not math.isfinite(value):
        return value
    return float(f"{value:.{digits}g}")
