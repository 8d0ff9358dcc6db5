"""Verdicts from few seeds as the field now reports them (Agarwal et al., "Deep Reinforcement Learning at the
Edge of the Statistical Precipice", NeurIPS 2021), computed by their own package, `rliable
<https://github.com/google-research/rliable>`_.

- :func:`iqm_table`: per (env, algorithm), the interquartile mean (IQM) over seeds of each run's final return,
  with its stratified-bootstrap confidence interval.
- :func:`probability_of_improvement`: per (env, better, worse), the probability that a run of ``better`` ends
  above a run of ``worse``, with its confidence interval.
- :func:`iqm_markdown`, :func:`improvement_markdown`: both tables in Markdown, saying what the numbers are.

A run's final return is the mean of its last ``last`` evaluations
(:func:`sb3_ccfpg.experiment.analysis.final_return_per_run`) and runs are grouped by
:func:`sb3_ccfpg.experiment.analysis.grouped_runs`, as in the other tables. Each env is its own task:
the seeds of one (env, algorithm) are the runs of one task, so the stratified bootstrap resamples seeds within that
task and nothing is aggregated across envs (their returns are on different scales).

Seeds are few here. With fewer than 2 seeds in a group there is nothing to resample, so the bounds are NaN (the
point estimate is still given); with 2 or 3 seeds the percentile bootstrap's bounds are too narrow. Read the
intervals as a description of the seeds at hand, not as a test.

The pins (``rliable==1.2.0``, ``arch==7.2.0``) and the import below are tied together: rliable 1.2.0 needs the
``random_state`` keyword that arch dropped in 8.0 (hence ``arch<8``), and arch 7.2 decorates one method with
pandas' private ``deprecate_kwarg`` in its pandas-2 form, which pandas 3 rejects at import time.
"""

from __future__ import annotations

import inspect
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd

from sb3_ccfpg.experiment import analysis


def _import_arch_under_pandas_3() -> None:
    """Import :mod:`arch` (which rliable imports) even under pandas 3.

    arch 7.2, the last release rliable 1.2.0 accepts, calls ``deprecate_kwarg("type", "plot_type")`` while
    defining ``ARCHModelFixedResult.plot``; pandas 3 made the warning class the first argument, so the import
    fails with ``deprecate_kwarg() missing 1 required positional argument``. Supplying ``FutureWarning`` for the
    duration of that one import is what pandas 2 did implicitly; the original function is put back at once, so
    neither pandas nor anything imported later sees the change.
    """
    if "arch" in sys.modules:
        return
    from pandas.util import _decorators

    original = _decorators.deprecate_kwarg
    if next(iter(inspect.signature(original).parameters)) != "klass":  # pandas < 3: nothing to adapt
        import arch.bootstrap

        return

    def with_warning_class(*args: Any, **kwargs: Any) -> Any:
        if args and isinstance(args[0], str):
            args = (FutureWarning, *args)
        return original(*args, **kwargs)

    _decorators.deprecate_kwarg = with_warning_class
    try:
        import arch.bootstrap  # noqa: F401
    finally:
        _decorators.deprecate_kwarg = original


_import_arch_under_pandas_3()

from rliable import library, metrics  # noqa: E402

IQM_COLUMNS = ["env", "algo", "iqm", "low", "high", "seeds"]
IMPROVEMENT_COLUMNS = ["env", "better", "worse", "probability", "low", "high", "seeds_better", "seeds_worse"]


def iqm_table(
    runs: list[analysis.Run], last: int = 10, confidence: float = 0.95, reps: int = 50_000, seed: int = 0
) -> pd.DataFrame:
    """Per (env, algorithm): the interquartile mean over seeds of each run's final return, with its
    stratified-bootstrap confidence interval (``rliable.library.get_interval_estimates`` with
    ``rliable.metrics.aggregate_iqm``, one task per env).

    The IQM is rliable's ``scipy.stats.trim_mean(finals, 0.25)``: it drops ``floor(n / 4)`` seeds from each
    end of the ordered final returns and averages the rest. So with 1 to 3 seeds it drops nothing and *is* the
    mean (with 3 seeds, the mean of all three, not the median); with 4 to 7 it drops the lowest and the highest
    seed (with 4, the mean of the middle two, i.e. the median); with 8, the two lowest and two highest. Every
    bootstrap resample is trimmed the same way, so below 4 seeds the interval is that of the mean.

    :param runs: runs from :func:`sb3_ccfpg.experiment.analysis.find_runs`
    :param last: a run's final return is the mean of its last ``last`` evaluations
    :param confidence: coverage of the percentile interval, in (0, 1)
    :param reps: bootstrap resamples per group; rliable's default of 50,000 takes about 20 s per group, as each
        resample calls ``scipy.stats.trim_mean`` once
    :param seed: the bootstrap's seed; each group is resampled from this seed afresh, so a group's bounds do not
        depend on which other groups are in ``runs``
    :return: columns env, algo, iqm, low, high, seeds; ``low`` and ``high`` are NaN for a group of fewer than
        2 seeds. ``attrs`` holds ``last``, ``confidence``, ``reps`` and ``seed`` for :func:`iqm_markdown`.
    """
    _check(confidence, reps)
    rows = []
    for (env, label), group in analysis.grouped_runs(runs).items():
        scores = analysis.final_return_per_run(group, last)[:, None]  # (seeds, 1 task)
        if len(scores) < 2:
            rows.append((env, label, float(metrics.aggregate_iqm(scores)), math.nan, math.nan, len(scores)))
            continue
        point, low, high = _interval({label: scores}, _iqm, confidence, reps, seed)
        rows.append((env, label, point, low, high, len(scores)))
    table = pd.DataFrame(rows, columns=IQM_COLUMNS)
    table.attrs.update(last=last, confidence=confidence, reps=reps, seed=seed)
    return table


def probability_of_improvement(
    runs: list[analysis.Run],
    pairs: list[tuple[str, str, str]],
    last: int = 10,
    confidence: float = 0.95,
    reps: int = 2_000,
    seed: int = 0,
) -> pd.DataFrame:
    """Per (env, better, worse): the probability that a run of ``better`` ends above a run of ``worse`` on that
    env, ``P(X > Y) + P(X = Y) / 2`` over all pairs of their seeds' final returns
    (``rliable.metrics.probability_of_improvement``: the Mann-Whitney U statistic over ``n_better * n_worse``),
    with its confidence interval from resampling each side's seeds independently (rliable's
    ``StratifiedIndependentBootstrap``).

    0.5 is no difference, 1 means every run of ``better`` beat every run of ``worse``. Agarwal et al. call an
    improvement meaningful when the interval lies wholly above 0.5.

    :param runs: runs from :func:`sb3_ccfpg.experiment.analysis.find_runs`
    :param pairs: ``(env, better, worse)``, the labels as :func:`iqm_table` prints them (the algorithm's name, with
        its D or settings where its runs differ in them)
    :param last: a run's final return is the mean of its last ``last`` evaluations
    :param confidence: coverage of the percentile interval, in (0, 1)
    :param reps: bootstrap resamples per pair; 2,000 as in rliable's own example, since each resample runs a
        Mann-Whitney U test (about 2 ms: 50,000 take a minute and a half per pair)
    :param seed: the bootstrap's seed; each pair is resampled from this seed afresh
    :return: columns env, better, worse, probability, low, high, seeds_better, seeds_worse; ``low`` and ``high``
        are NaN where either side has fewer than 2 seeds. ``attrs`` as in :func:`iqm_table`.
    :raises ValueError: when a pair names an (env, label) with no runs; a misspelt label should not read as a
        missing result
    """
    _check(confidence, reps)
    groups = analysis.grouped_runs(runs)
    rows = []
    for env, better, worse in pairs:
        x, y = (_finals(groups, env, label, last) for label in (better, worse))
        probability = float(metrics.probability_of_improvement(x, y))
        low = high = math.nan
        if min(len(x), len(y)) >= 2:
            pair = {f"{better} > {worse}": [x, y]}
            _, low, high = _interval(pair, metrics.probability_of_improvement, confidence, reps, seed)
        rows.append((env, better, worse, probability, low, high, len(x), len(y)))
    table = pd.DataFrame(rows, columns=IMPROVEMENT_COLUMNS)
    table.attrs.update(last=last, confidence=confidence, reps=reps, seed=seed)
    return table


def iqm_markdown(
    table: pd.DataFrame, last: int | None = None, confidence: float | None = None, reps: int | None = None
) -> str:
    """The table of :func:`iqm_table` in Markdown, with what its numbers are.

    :param table: from :func:`iqm_table`
    :param last: confidence: reps: what the table was computed with; taken from ``table.attrs`` when not given
        (pass them for a table read back from CSV, which keeps no attrs)
    """
    last, confidence, reps = _settings(table, last, confidence, reps)
    lines = [
        f"Interquartile mean (IQM: the 25% trimmed mean) over seeds of each run's mean of its last {last} evaluations,",
        f"with {confidence:.0%} stratified-bootstrap confidence intervals ({reps:,} resamples; rliable, Agarwal et al.",
        "2021). Below 4 seeds the IQM trims nothing and is the mean; below 2 seeds there is no interval (—).",
        "",
        "| env | algorithm | IQM (low, high) | seeds |",
        "|---|---|---:|---:|",
    ]
    for row in table.itertuples():
        iqm = f"{_number(row.iqm)} {_bounds(row.low, row.high, _number)}"
        lines.append(f"| {row.env} | {row.algo} | {iqm} | {row.seeds} |")
    return "\n".join(lines) + "\n"


def improvement_markdown(
    table: pd.DataFrame, last: int | None = None, confidence: float | None = None, reps: int | None = None
) -> str:
    """The table of :func:`probability_of_improvement` in Markdown, with what its numbers are.

    :param table: from :func:`probability_of_improvement`
    :param last: confidence: reps: as in :func:`iqm_markdown`
    """
    last, confidence, reps = _settings(table, last, confidence, reps)
    lines = [
        "Probability of improvement: the chance that a run of `better` ends above a run of `worse`, P(X > Y) +",
        f"P(X = Y) / 2 over their seeds' means of the last {last} evaluations; 0.5 is no difference. With",
        f"{confidence:.0%} stratified-bootstrap confidence intervals ({reps:,} resamples; rliable, Agarwal et al.",
        "2021): an improvement is meaningful when the interval lies wholly above 0.5. Below 2 seeds a side there is",
        "no interval (—).",
        "",
        "| env | better | worse | P(better > worse) (low, high) | seeds |",
        "|---|---|---|---:|---:|",
    ]
    for row in table.itertuples():
        probability = f"{_probability(row.probability)} {_bounds(row.low, row.high, _probability)}"
        lines.append(
            f"| {row.env} | {row.better} | {row.worse} | {probability} | {row.seeds_better} vs {row.seeds_worse} |"
        )
    return "\n".join(lines) + "\n"


def _iqm(scores: np.ndarray) -> np.ndarray:
    # rliable's get_interval_estimates wants a 1-D array of estimates from its func
    return np.array([metrics.aggregate_iqm(scores)])


def _interval(
    scores: dict[str, np.ndarray] | dict[str, list[np.ndarray]],
    func: Callable[..., Any],
    confidence: float,
    reps: int,
    seed: int,
) -> tuple[float, float, float]:
    """rliable's point estimate and percentile interval of the one entry in ``scores``."""
    (key,) = scores
    with _global_numpy_seed(seed):
        # random_state stays None: rliable's resampling never reads it (see _global_numpy_seed), and arch 7.2
        # warns that a RandomState there is deprecated and rejects a Generator.
        points, intervals = library.get_interval_estimates(scores, func, reps=reps, confidence_interval_size=confidence)
    low, high = np.asarray(intervals[key], dtype=float).ravel()
    return float(np.asarray(points[key]).ravel()[0]), float(low), float(high)


@contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """Seed numpy's global legacy generator for the duration, then give the caller's stream back.

    rliable 1.2.0 draws its stratified resamples with ``np.random.choice`` in ``update_indices``, not with the
    bootstrap's own generator, so its ``random_state`` argument does not make results reproducible: only the
    global generator does.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _finals(groups: dict[tuple[str, str], list[analysis.Run]], env: str, label: str, last: int) -> np.ndarray:
    """The final returns of one (env, label) as rliable's ``(runs, tasks)`` matrix of one task."""
    group = groups.get((env, label))
    if not group:
        known = sorted(lab for e, lab in groups if e == env)
        if known:
            raise ValueError(f"no runs of {label!r} on {env!r}; its labels are {known}")
        raise ValueError(f"no runs on {env!r}; the envs are {sorted({e for e, _ in groups})}")
    return analysis.final_return_per_run(group, last)[:, None]


def _check(confidence: float, reps: int) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")


def _settings(
    table: pd.DataFrame, last: int | None, confidence: float | None, reps: int | None
) -> tuple[int, float, int]:
    """What a table was computed with, for its header: the arguments given, else the table's attrs."""
    given = {"last": last, "confidence": confidence, "reps": reps}
    values = {name: table.attrs.get(name) if value is None else value for name, value in given.items()}
    missing = [name for name, value in values.items() if value is None]
    if missing:
        raise ValueError(f"the table does not say its {', '.join(missing)} (read back from CSV?); pass them")
    return int(values["last"]), float(values["confidence"]), int(values["reps"])


def _number(value: float) -> str:
    """A return to about four significant figures but never in exponent form: returns run from below 1 to
    thousands across these envs."""
    if math.isnan(value):
        return "—"
    decimals = 0 if abs(value) >= 1000 else 1 if abs(value) >= 100 else 2
    return f"{value:.{decimals}f}"


def _probability(value: float) -> str:
    return "—" if math.isnan(value) else f"{value:.2f}"


def _bounds(low: float, high: float, form: Callable[[float], str]) -> str:
    return "(—)" if math.isnan(low) else f"({form(low)}, {form(high)})"
