"""What a search leaves behind: the best parameters as YAML, the trials as CSV, and three plots.

The plots are matplotlib ``Figure`` objects outside pyplot: they render to PNG with or without a
display, and importing this module leaves its importer's backend (a notebook's inline one) alone.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
import pandas as pd
import yaml
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from optuna.trial import TrialState


def best_trial(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The completed trial of highest value (``None`` while no trial has completed)."""
    complete = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if not math.isnan(t.value)]
    return max(complete, key=lambda t: t.value) if complete else None


def trials_table(study: optuna.Study) -> pd.DataFrame:
    """One row per trial: number, state, value, last evaluated step and return, duration, params."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        step = t.last_step
        rows.append({
            "number": t.number,
            "state": t.state.name,
            "value": t.value,
            "last_step": step,
            "last_return": t.intermediate_values.get(step) if step is not None else None,
            "duration_s": t.duration.total_seconds() if t.duration else None,
            **{f"params_{k}": v for k, v in t.params.items()},
        })  # fmt: skip
    return pd.DataFrame(rows)


def write_outputs(study: optuna.Study, fixed: dict[str, Any], out: Path, env: str, algo: str) -> list[Path]:
    """``best.yaml``, ``trials.csv`` and the plots in ``out``; each file replaced whole, so that
    workers finishing together never leave a half-written one."""
    out.mkdir(parents=True, exist_ok=True)
    table = trials_table(study)
    written = [_atomic(out / "trials.csv", lambda p: table.to_csv(p, index=False))]
    best = best_trial(study)
    if best is not None:
        written.append(_atomic(out / "best.yaml", lambda p: p.write_text(best_yaml(best, fixed, study, env, algo))))
    written.append(_atomic(out / "history.png", lambda p: plot_history(table, p)))
    importances = param_importances(study)
    written.append(_atomic(out / "importances.png", lambda p: plot_importances(importances, p)))
    if "params_message_dim" in table:
        written.append(_atomic(out / "message_dim.png", lambda p: plot_message_dim(table, p)))
    return written


def best_yaml(best: optuna.trial.FrozenTrial, fixed: dict[str, Any], study: optuna.Study, env: str, algo: str) -> str:
    """The best trial's parameters and the fixed ones, with a header saying how to use them
    (``ccfpg train --algo`` fixes the algorithm's own arguments, Python names them)."""
    from sb3_ccfpg import registry

    header = (
        f"# best of study {study.study_name}: {algo} on {env}, value {best.value:.4g} (trial {best.number})\n"
        f"# ccfpg train --env {env} --algo {algo} --config best.yaml\n"
        f"# params = yaml.safe_load(open('best.yaml')); {registry.get(algo).constructor()}\n"
    )
    return header + yaml.safe_dump({**fixed, **best.params}, sort_keys=False)


def param_importances(study: optuna.Study) -> dict[str, float] | str:
    """PED-ANOVA importances (needs no scikit-learn), or why they cannot be computed yet."""
    values = {t.value for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}
    if len(values) < 2:
        return f"importances need completed trials of different values; the study has {len(values)} distinct"
    evaluator = optuna.importance.PedAnovaImportanceEvaluator()
    with warnings.catch_warnings():
        # "Parameter importances will be equal": every trial ties, which is no finding to plot
        warnings.filterwarnings("error", message=".*importances will be equal", category=UserWarning)
        try:
            return optuna.importance.get_param_importances(study, evaluator=evaluator)
        except (ValueError, RuntimeError, UserWarning) as error:
            return f"importances not computable yet: {str(error).splitlines()[0]}"


def _trials_scatter(table: pd.DataFrame, x: str, title: str) -> tuple[Figure, Axes, pd.DataFrame]:
    """Completed trials by value, pruned ones (hollow) by the last return they reported."""
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    done, pruned = table[table.state == "COMPLETE"], table[table.state == "PRUNED"]
    ax.scatter(done[x], done.value, color="C0", label="completed (value)")
    if len(pruned):
        ax.scatter(pruned[x], pruned.last_return, facecolors="none", edgecolors="C1", label="pruned (last return)")
    ax.set_ylabel("mean greedy return")
    ax.set_title(title)
    return fig, ax, done


def plot_history(table: pd.DataFrame, path: Path) -> None:
    """Value per trial, with the best so far."""
    fig, ax, done = _trials_scatter(table, "number", "optimization history")
    if len(done):
        ax.step(done.number, done.value.cummax(), where="post", color="C0", alpha=0.5, label="best so far")
    ax.set_xlabel("trial")
    ax.legend(fontsize="small")
    _save(fig, path)


def plot_importances(importances: dict[str, float] | str, path: Path) -> None:
    """Bars per parameter; while there are none to draw, the figure says why."""
    if isinstance(importances, str):
        fig = Figure(figsize=(6, 1.5))
        ax = fig.subplots()
        ax.text(0.5, 0.5, importances, ha="center", va="center", wrap=True)
        ax.set_axis_off()
        _save(fig, path)
        return
    fig = Figure(figsize=(6, 0.5 + 0.5 * len(importances)))
    ax = fig.subplots()
    names = list(importances)[::-1]
    ax.barh(names, [importances[n] for n in names], color="C0")
    ax.set_xlabel("importance (PED-ANOVA)")
    ax.set_title("parameter importances")
    _save(fig, path)


def plot_message_dim(table: pd.DataFrame, path: Path) -> None:
    """D against return, with the mean of the completed trials per D."""
    fig, ax, done = _trials_scatter(table, "params_message_dim", "message dimension vs return")
    if len(done):
        means = done.groupby("params_message_dim").value.mean()
        ax.plot(means.index, means.values, color="C0", alpha=0.5, label="mean of completed")
    ax.set_xlabel("message dimension D")
    ax.legend(fontsize="small")
    _save(fig, path)


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")


def _atomic(path: Path, write: Callable[[Path], Any]) -> Path:
    temporary = path.with_name(f".{path.name}.{os.getpid()}")
    write(temporary)
    temporary.replace(path)
    return path
