"""The targets of the issue on communication that learns, checked on the published runs of each recipe.

Each target names a task, the methods whose runs it reads, one column of
:func:`sb3_ccfpg.experiment.ablation.ablation_table` (final return, share of the return the messages
carry, ...), how the runs' values combine (the mean over seeds, or the worst run where the target
says "no run") and the bound. A target is judged only on three seeds or more, as the grid's verdicts
are, except that a single run past a "no run" bound already fails it.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

#: seeds a target needs before it is judged (the machine budget's)
SEEDS = 3


@dataclass(frozen=True)
class Target:
    """One measurable target: ``combine`` (``"mean"`` over seeds or ``"max"``, the worst run) of
    ``column`` over the runs of ``algos`` on ``env`` must be at least (``">="``) or below (``"<"``,
    ``"<="``) ``bound``."""

    text: str
    env: str
    algos: tuple[str, ...]
    column: str
    combine: str
    op: str
    bound: float
    share: bool = False  # the column is a fraction, shown as a percentage

    def holds(self, value: float) -> bool:
        return {">=": operator.ge, "<": operator.lt, "<=": operator.le}[self.op](value, self.bound)

    def format(self, value: float) -> str:
        if self.share:
            return f"{value:.0%}"
        return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.3g}"


TARGETS = [
    Target("no run above half its greedy action entries at the bounds after 20k steps", "MultiAgentHalfCheetah-2x3",
           ("ccfpg", "ccfpg-concat", "facmac"), "max_at_bounds_after", "max", "<=", 0.5, share=True),
    Target("CCFPG's final return at least 1,500", "MultiAgentHalfCheetah-2x3", ("ccfpg",), "final_return", "mean",
           ">=", 1500.0),
    Target("CCFPG's final return at least 500", "MultiAgentHalfCheetah-6x1", ("ccfpg",), "final_return", "mean",
           ">=", 500.0),
    Target("CCFPG's final return at least 25", "PredatorPrey-6", ("ccfpg",), "final_return", "mean", ">=", 25.0),
    Target("CCFPG's encoders move at least 50% of their initial norm", "PredatorPrey-6", ("ccfpg",),
           "encoder_moved", "mean", ">=", 0.5, share=True),
    Target("CCFPG's attention entropy ends below 0.8 ln 5", "PredatorPrey-6", ("ccfpg",),
           "final_attention_entropy", "mean", "<", 0.8 * math.log(5)),
    Target("zeroing CCFPG's messages costs at least 20% of its return", "PredatorPrey-6", ("ccfpg",),
           "messages_worth", "mean", ">=", 0.2, share=True),
]  # fmt: skip


def judge_target(target: Target, table: pd.DataFrame) -> dict[str, object]:
    """The target's value on the runs of ``table`` (rows of ``ablation_table`` with one arm per
    method, named ``algo``), the runs it rests on and its verdict: ``met``, ``not met``, ``too few
    seeds``, ``not run``, or ``no diagnostics`` (these methods' runs predate the column)."""
    ran = table[(table["env"] == target.env) & table["algo"].isin(target.algos)]
    rows = ran.dropna(subset=[target.column])
    values = rows[target.column].to_numpy(dtype=float)
    if not len(values):  # runs made before the diagnostics existed report none
        return {"value": np.nan, "runs": 0, "values": "", "verdict": "no diagnostics" if len(ran) else "not run"}
    value = float(values.max() if target.combine == "max" else values.mean())
    seeds = rows.groupby("algo")["seed"].nunique().min()
    if target.combine == "max" and not target.holds(value):
        verdict = "not met"  # one run past the bound is enough
    elif seeds < SEEDS or set(rows["algo"]) != set(target.algos):
        verdict = "too few seeds"
    else:
        verdict = "met" if target.holds(value) else "not met"
    return {"value": value, "runs": len(values), "values": ", ".join(map(target.format, values)), "verdict": verdict}


def targets_table(parts: dict[str, list[Path]]) -> pd.DataFrame:
    """One row per (target, part): each part (``paper``, a recipe) a list of run folders."""
    from sb3_ccfpg.experiment import ablation, analysis

    rows = []
    for name, folders in parts.items():
        by_algo: dict[str, list[analysis.Run]] = {}
        for run in map(analysis.load_run, folders):
            by_algo.setdefault(run.algo, []).append(run)
        table = ablation.ablation_table(by_algo) if by_algo else pd.DataFrame(columns=ablation.COLUMNS)
        table = table.rename(columns={"arm": "algo"})  # one arm per method
        for target in TARGETS:
            rows.append({"target": target.text, "env": target.env, "part": name, **judge_target(target, table)})
    return pd.DataFrame(rows)


def targets_markdown(table: pd.DataFrame) -> str:
    """The table with one column per part: each target's verdict, value and the runs it rests on."""
    parts = list(dict.fromkeys(table["part"]))
    lines = ["| target | env | " + " | ".join(parts) + " |", "|---|---|" + "---|" * len(parts)]
    for target in TARGETS:
        group = table[(table["target"] == target.text) & (table["env"] == target.env)]
        cells = []
        for part in parts:
            row = group[group["part"] == part].iloc[0]
            runs = f"{row.runs} run{'' if row.runs == 1 else 's'}"
            shown = "" if pd.isna(row.value) else f": {target.format(row.value)} ({runs}: {row['values']})"
            cells.append(f"{row.verdict}{shown}")
        lines.append(f"| {target.text} | {target.env} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
