"""The study's plot: objective per trial with the best so far, and the parameters' importances (matplotlib)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError


def importances(study: Any, seed: int) -> dict[str, float]:
    """fANOVA importances (Optuna's, seeded; its random forest needs scikit-learn, else Optuna's PED-ANOVA);
    empty when the study has too few complete trials to say."""
    import optuna

    try:
        import sklearn  # noqa: F401

        evaluator: Any = optuna.importance.FanovaImportanceEvaluator(seed=seed)
    except ImportError:
        evaluator = optuna.importance.PedAnovaImportanceEvaluator()
    try:
        return {k: float(v) for k, v in optuna.importance.get_param_importances(study, evaluator=evaluator).items()}
    except (ValueError, RuntimeError, ZeroDivisionError):
        return {}


def plot_study(study: Any, imp: dict[str, float], path: str | Path, title: str, start_value: float | None) -> Path:
    """Write the PNG: left the objective of every complete trial and the running best, right the importances."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise OmnifuseError("--plot needs matplotlib: pip install 'omnifuse[viz]'") from None
    from optuna.trial import TrialState

    from omnifuse.plots import save_figure

    trials = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE and t.value is not None]
    failed = [t.number for t in study.get_trials(deepcopy=False) if t.state == TrialState.FAIL]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.6, 1]})
    numbers = [t.number for t in trials]
    values = [t.value for t in trials]
    ax.plot(numbers, values, "o", ms=4, color="tab:blue", alpha=0.7, label="trial")
    best, running = math.inf, []
    for v in values:
        best = min(best, v)
        running.append(best)
    ax.step(numbers, running, where="post", color="tab:red", label="best so far")
    if start_value is not None:
        ax.axhline(start_value, color="0.4", ls="--", lw=1, label="start config")
    for n in failed:
        ax.axvline(n, color="tab:orange", lw=0.6, alpha=0.5)
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (lower is better)")
    positive = all(v > 0 for v in values) and (start_value is None or start_value > 0)
    if positive and values and max(values) / max(min(values), 1e-300) > 20:
        ax.set_yscale("log")
    ax.set_title(title + (f" ({len(failed)} failed: orange)" if failed else ""), fontsize=9)
    ax.legend(fontsize=8)
    if imp:
        keys = list(imp)[::-1]
        bx.barh(keys, [imp[k] for k in keys], color="tab:green")
        bx.set_xlabel("importance (fANOVA)")
        bx.tick_params(axis="y", labelsize=7)
    else:
        bx.text(0.5, 0.5, "too few trials for importances", ha="center", va="center")
        bx.set_axis_off()
    fig.tight_layout()
    return save_figure(fig, path)
