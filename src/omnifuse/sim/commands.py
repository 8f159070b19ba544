"""Commanded body twists over time: each command ramps smoothly (smoothstep) from the twist reached when it
starts to its own twist, then holds it. Pure functions of the commands and the times."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from omnifuse.sim.scenario import Command


def smoothstep(u: np.ndarray) -> np.ndarray:
    """3u^2 - 2u^3 on [0, 1] (zero slope at both ends), clamped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def twist_profile(commands: Sequence[Command], times_s: np.ndarray) -> np.ndarray:
    """The commanded (v_x, v_y, omega) at each time [s] (shape (n, 3)); zero before the first command."""
    times_s = np.asarray(times_s, dtype=float)
    out = np.zeros((times_s.size, 3))
    current = np.zeros(3)      # twist reached at the start of the command being applied
    for k, cmd in enumerate(commands):
        end = commands[k + 1].at_s if k + 1 < len(commands) else np.inf
        mask = (times_s >= cmd.at_s) & (times_s < end)
        target = np.asarray(cmd.twist, dtype=float)
        if cmd.ramp_s > 0:
            w = smoothstep((times_s[mask] - cmd.at_s) / cmd.ramp_s)[:, None]
        else:
            w = np.ones((int(mask.sum()), 1))
        out[mask] = current + (target - current) * w
        if np.isfinite(end):   # the next command starts from wherever this one got to
            u = (end - cmd.at_s) / cmd.ramp_s if cmd.ramp_s > 0 else 1.0
            current = current + (target - current) * float(smoothstep(np.array(u)))
    return out
