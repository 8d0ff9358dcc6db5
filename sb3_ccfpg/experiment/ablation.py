"""What each training ingredient does: runs' final returns beside the diagnostics that explain them.

A run trained by ``ccfpg train`` writes ``diagnostics.csv`` beside its evaluation curve: at every
evaluation, the greedy return with every aggregated message set to zero and what the last update
logged under ``train/`` (the share of greedy action entries at the bounds, the mean |pre-tanh|,
the attention's entropy, how far the encoders and the aggregator have moved). This module turns
the runs of several arms (sets of settings) into one table per task.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sb3_ccfpg.experiment.analysis import Run

#: the columns of :func:`ablation_table`, in order
COLUMNS = [
    "env", "arm", "seed", "final_return", "final_return_messages_zeroed", "messages_worth", "max_at_bounds_after",
    "final_at_bounds", "final_pre_tanh_abs", "final_attention_entropy", "encoder_moved", "aggregator_moved",
]  # fmt: skip


def load_diagnostics(run: Run) -> pd.DataFrame:
    """The run's ``diagnostics.csv``, one row per evaluation (empty when it has none: runs made
    before it existed). A run resumed before ``--resume`` trimmed this file holds the rows of the
    abandoned steps after its checkpoint too, each made again later: the last row of a step wins."""
    path = Path(run.path) / "diagnostics.csv"
    if not path.exists():
        return pd.DataFrame(columns=["timesteps"])
    return pd.read_csv(path).drop_duplicates("timesteps", keep="last").reset_index(drop=True)


def ablation_table(arms: dict[str, list[Run]], last: int = 10, after: int = 20_000) -> pd.DataFrame:
    """One row per run: its final return (mean of its last ``last`` evaluations), the same with the
    messages zeroed, the share of the messages in it (``1 - zeroed / final`` where the final return
    is positive), the largest share of action entries at the bounds at or after ``after`` steps and
    the last one, and the last |pre-tanh|, attention entropy and relative weight moves.

    :param arms: runs by arm name
    :param last: evaluations that make a final return, as ``ccfpg compare``
    :param after: steps from which the saturation counts (a run may start saturated and leave)
    """
    rows = []
    for arm, runs in arms.items():
        for run in sorted(runs, key=lambda r: (r.env, r.seed)):
            rows.append({"env": run.env, "arm": arm, "seed": run.seed, **_run_row(run, last, after)})
    return pd.DataFrame(rows).reindex(columns=COLUMNS)


def _run_row(run: Run, last: int, after: int) -> dict[str, float]:
    diagnostics = load_diagnostics(run)
    final = float(run.curve[-last:].mean())
    row: dict[str, float] = {"final_return": final}

    def column(name: str) -> pd.Series:
        return diagnostics[name].dropna() if name in diagnostics else pd.Series(dtype=float)

    zeroed = column("return_messages_zeroed").tail(last)
    if len(zeroed):
        row["final_return_messages_zeroed"] = float(zeroed.mean())
        row["messages_worth"] = 1.0 - zeroed.mean() / final if final > 0 else np.nan
    late = column("actions_at_bounds")[diagnostics["timesteps"] >= after]
    if len(late):
        row["max_at_bounds_after"] = float(late.max())
    for name, key in [("actions_at_bounds", "final_at_bounds"), ("pre_tanh_abs", "final_pre_tanh_abs"),
                      ("attention_entropy", "final_attention_entropy"), ("encoder_moved", "encoder_moved"),
                      ("aggregator_moved", "aggregator_moved")]:  # fmt: skip
        values = column(name)
        if len(values):
            row[key] = float(values.iloc[-1])
    return row


def ablation_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per (env, arm): the mean over seeds of every column of :func:`ablation_table`, with the seeds'
    final returns listed."""
    numeric = [c for c in COLUMNS if c not in ("env", "arm", "seed")]
    grouped = table.groupby(["env", "arm"], sort=False)
    summary = grouped[numeric].mean()
    summary["seeds"] = grouped["seed"].count()
    summary["final_returns"] = grouped["final_return"].agg(lambda x: ", ".join(f"{v:.0f}" for v in x))
    return summary.reset_index()


def ablation_markdown(summary: pd.DataFrame, last: int = 10, after: int = 20_000) -> str:
    """The summary as a markdown table per env, with what each column means."""
    lines = [
        f"Per arm, means over seeds: final return (mean of each run's last {last} evaluations of 10 greedy",
        "episodes) and each seed's; the same with every aggregated message set to 0 (m_agg = 0) and the",
        "share of the return that the messages carry (1 - zeroed / final, where the final return is",
        f"positive); the largest share of greedy action entries at the bounds (|a| > 0.99) at or after {after:,}",
        "steps and the last one; the last mean |pre-tanh|, attention entropy over senders, and the encoders'",
        "and aggregator's ||theta - theta_0|| / ||theta_0||. Action statistics: on the replay batch of the",
        "last update before each evaluation.",
    ]
    for env, part in summary.groupby("env", sort=False):
        lines += ["", f"### {env}", "",
                  "| arm | final return | seeds | m_agg = 0 | messages' share | max at bounds after | at bounds "
                  "| abs pre-tanh | attention entropy | encoders moved | aggregator moved |",
                  "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
        for row in part.itertuples():
            lines.append(
                f"| {row.arm} | {row.final_return:.1f} | {row.final_returns} "
                f"| {_num(row.final_return_messages_zeroed)} "
                f"| {_pct(row.messages_worth)} | {_pct(row.max_at_bounds_after)} | {_pct(row.final_at_bounds)} "
                f"| {_num(row.final_pre_tanh_abs, 2)} | {_num(row.final_attention_entropy, 3)} "
                f"| {_pct(row.encoder_moved)} | {_pct(row.aggregator_moved)} |"
            )
    return "\n".join(lines) + "\n"


def _num(value: float, digits: int = 1) -> str:
    return "—" if pd.isna(value) else f"{value:.{digits}f}"


def _pct(value: float) -> str:
    return "—" if pd.isna(value) else f"{value:.0%}"
