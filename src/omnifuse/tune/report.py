"""The tuned config file (TOML ``omnifuse replay --config`` reads, its provenance as comments) and the report."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from omnifuse.config import Topics
from omnifuse.errors import OmnifuseError
from omnifuse.estimator.settings import FilterSettings

MARKER = "# omnifuse tune"
"""First line of every file tune writes: only such a file is replaced without asking."""


def check_output(path: str) -> None:
    """Refuse to replace a file that ``omnifuse tune`` did not write (a user's own config)."""
    p = Path(path)
    if p.is_dir():
        raise OmnifuseError(f"{path}: is a directory")
    if p.exists():
        try:
            first = p.read_text(encoding="utf-8", errors="replace").split("\n", 1)[0]
        except OSError as exc:
            raise OmnifuseError(f"{path}: cannot read: {exc.strerror or exc}") from None
        if not first.startswith(MARKER):
            raise OmnifuseError(f"{path} exists and was not written by omnifuse tune; remove it or give another -o")


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else "nan"
    if isinstance(value, int):
        return repr(value)
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def tuned_toml(topics: Topics, start: FilterSettings, tuned: dict[str, Any], provenance: list[str]) -> str:
    """A config with the topics that differ from the defaults, the start config's own ``[filter]`` values and the
    tuned keys (each with its start value as a comment); ``provenance`` lines become comments at the top."""
    lines = [f"{MARKER}: a [filter] fitted to logs; omnifuse replay/live --config this file"]
    lines += [f"# {line}" for line in provenance]
    default_topics = Topics()
    changed = [(f.name, getattr(topics, f.name)) for f in fields(Topics)
               if getattr(topics, f.name) != getattr(default_topics, f.name)]
    if changed:
        lines += ["", "[topics]"] + [f"{k} = {_toml(v)}" for k, v in changed]
    lines += ["", "[filter]"]
    defaults = asdict(FilterSettings())
    for key, value in asdict(start).items():
        if key in tuned:
            lines.append(f"{key} = {_toml(tuned[key])}  # tuned (start {_toml(value)})")
        elif value != defaults[key]:
            lines.append(f"{key} = {_toml(value)}  # from the start config")
    return "\n".join(lines) + "\n"


def write_text_atomic(path: str, text: str) -> None:
    tmp = f"{path}.part"
    try:
        Path(tmp).write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise OmnifuseError(f"{path}: cannot write: {exc.strerror or exc}") from None


def change_text(before: float, after: float) -> str:
    if before == 0 or not math.isfinite(before):
        return ""
    return f" ({100.0 * (after - before) / abs(before):+.1f} %)"


def compare(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """Before/after figures of one set of logs and whether tuning made the objective worse there."""
    return {"logs": [f["log"] for f in before["figures"]], "before": before, "after": after,
            "worse": after["value"] > before["value"]}


def summary_text(result: dict[str, Any]) -> str:
    """The report for a person."""
    study = result["study"]
    out = [f"tuned {len(result['params'])} keys on {len(result['fit']['logs'])} log(s): objective "
           f"{result['objective']}, {study['finished']} trials ({study['failed']} failed, {study['ran_now']} in this "
           f"run on {study['executor']}), best #{result['best_trial']}"]

    def block(label: str, cmp: dict[str, Any]) -> None:
        b, a = cmp["before"], cmp["after"]
        out.append(f"{label} ({len(cmp['logs'])}): {result['objective']} {b['value']:.6g} (start config) -> "
                   f"{a['value']:.6g} (tuned){change_text(b['value'], a['value'])}")
        for fb, fa in zip(b["figures"], a["figures"], strict=True):
            bits = []
            if "ate_rmse_m" in fb:
                bits.append(f"ATE {fb['ate_rmse_m']:.4f} -> {fa['ate_rmse_m']:.4f} m, yaw RMSE "
                            f"{fb['yaw_rmse_deg']:.3f} -> {fa['yaw_rmse_deg']:.3f} deg")
            nb = {s: v["mean"] / v["dof"] for s, v in fb["nis"].items() if v["mean"] is not None}
            na = {s: v["mean"] / v["dof"] for s, v in fa["nis"].items() if v["mean"] is not None}
            if nb:
                bits.append("mean NIS/dof " + ", ".join(f"{s} {nb[s]:.3g} -> {na.get(s, float('nan')):.3g}"
                                                        for s in nb))
            out.append(f"  {fb['log']}: " + "; ".join(bits))

    block("fit logs", result["fit"])
    if result.get("holdout"):
        block("held-out logs", result["holdout"])
        if result["overfits"]:
            out.append("OVERFITS: on the held-out logs the tuned config is worse than the start config; "
                       "do not use it (more or more varied logs, fewer --params)")
        else:
            out.append("held-out logs: the tuned config is no worse than the start config there")
    else:
        out.append("no held-out logs (--holdout K): the figures above are on the logs it was fitted to")
    for key, value in result["params"].items():
        out.append(f"  {key} = {value:.4g} (start {result['start_values'][key]:.4g})" if isinstance(value, float)
                   else f"  {key} = {value} (start {result['start_values'][key]})")
    if result.get("importances"):
        out.append("importances: " + ", ".join(f"{k} {v:.2f}" for k, v in result["importances"].items()))
    out.append(f"wrote {result['output']} (study {study['name']!r} in {study['storage']})")
    if result.get("plot"):
        out.append(f"wrote {result['plot']}")
    return "\n".join(out)
