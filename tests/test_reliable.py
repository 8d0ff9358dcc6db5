"""``sb3_ccfpg.experiment.reliable``: IQM and probability of improvement, with rliable's stratified-bootstrap
intervals."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import yaml

from sb3_ccfpg.experiment import analysis, reliable

REPS = 200  # enough for the bounds' order, few enough for a fast file (rliable resamples in a Python loop)


def write_run(root: Path, env: str, algo: str, seed: int, curve: list[float]) -> Path:
    """A run folder as ``results/`` publishes it: config.yaml and evaluations.csv (one row per evaluation)."""
    folder = root / f"{env}__{algo}__seed{seed}"
    folder.mkdir(parents=True)
    config = {"env": env, "algo": algo, "seed": seed, "settings": {}}
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    rows = [f"{(i + 1) * 1000},{v},0,{v},{v},10" for i, v in enumerate(curve)]
    (folder / "evaluations.csv").write_text("\n".join(["timesteps,mean,std,min,max,episodes", *rows]) + "\n")
    return folder


def make_runs(root: Path, finals: dict[tuple[str, str], list[float]], evaluations: int = 3) -> list[analysis.Run]:
    """Runs whose final return (the mean of their last ``evaluations`` evaluations) is the given value each; an
    earlier, much lower evaluation checks that only the last ones count."""
    for (env, algo), values in finals.items():
        for seed, value in enumerate(values):
            write_run(root, env, algo, seed, [-1000.0] + [value] * evaluations)
    return analysis.find_runs([root])


def row(table: pd.DataFrame, **where: str) -> pd.Series:
    mask = np.logical_and.reduce([table[k] == v for k, v in where.items()])
    (index,) = np.flatnonzero(mask)
    return table.iloc[index]


def test_rliable_does_the_computing_and_its_import_leaves_pandas_alone():
    import arch
    import pandas.util._decorators
    import rliable.library
    import rliable.metrics

    assert reliable.library is rliable.library and reliable.metrics is rliable.metrics
    assert int(arch.__version__.split(".")[0]) < 8  # rliable 1.2.0 passes random_state, which arch 8 removed
    # the pandas 3 shim for arch's import is undone: pandas' own function is back
    assert pandas.util._decorators.deprecate_kwarg.__module__ == "pandas.util._decorators"
    assert pandas.util._decorators.deprecate_kwarg.__name__ == "deprecate_kwarg"


def test_iqm_of_eight_seeds_is_the_25_percent_trimmed_mean_of_their_final_returns(tmp_path):
    values = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 100.0, -50.0]  # outliers that the trimming drops
    table = reliable.iqm_table(make_runs(tmp_path, {("E", "a"): values}), last=3, reps=REPS)
    got = row(table, env="E", algo="a")
    assert got.iqm == pytest.approx(scipy.stats.trim_mean(values, 0.25)) == pytest.approx(2.5)
    assert got.iqm != pytest.approx(np.mean(values))
    assert got.seeds == 8
    assert list(table.columns) == ["env", "algo", "iqm", "low", "high", "seeds"]


def test_iqm_of_three_seeds_trims_nothing_it_is_the_mean(tmp_path):
    values = [0.0, 1.0, 10.0]
    table = reliable.iqm_table(make_runs(tmp_path, {("E", "a"): values}), last=3, reps=REPS)
    assert scipy.stats.trim_mean(values, 0.25) == pytest.approx(np.mean(values))  # floor(3 / 4) = 0 cut a side
    assert row(table, algo="a").iqm == pytest.approx(np.mean(values)) != pytest.approx(np.median(values))


def test_interval_contains_the_estimate_and_narrows_with_more_seeds(tmp_path):
    rng = np.random.default_rng(1)
    groups = {("E", "few"): rng.normal(0, 10, size=4).tolist(), ("E", "many"): rng.normal(0, 10, size=40).tolist()}
    table = reliable.iqm_table(make_runs(tmp_path, groups), last=3, reps=REPS)
    for _, r in table.iterrows():
        assert r.low <= r.iqm <= r.high and r.low < r.high
    few, many = row(table, algo="few"), row(table, algo="many")
    assert many.high - many.low < 0.7 * (few.high - few.low)


def test_lower_confidence_gives_a_narrower_interval(tmp_path):
    runs = make_runs(tmp_path, {("E", "a"): np.random.default_rng(2).normal(0, 1, size=10).tolist()})
    wide, narrow = (row(reliable.iqm_table(runs, confidence=c, reps=REPS), algo="a") for c in (0.95, 0.5))
    assert wide.low < narrow.low < narrow.high < wide.high


def test_fewer_than_two_seeds_give_nan_bounds_not_an_error(tmp_path):
    runs = make_runs(tmp_path, {("E", "one"): [7.0], ("E", "two"): [1.0, 2.0]})
    table = reliable.iqm_table(runs, last=3, reps=REPS)
    one = row(table, algo="one")
    assert one.iqm == 7.0 and one.seeds == 1 and math.isnan(one.low) and math.isnan(one.high)
    assert not math.isnan(row(table, algo="two").low)
    improvement = reliable.probability_of_improvement(runs, [("E", "one", "two")], last=3, reps=REPS)
    only = improvement.iloc[0]
    assert only.probability == 1.0 and math.isnan(only.low) and math.isnan(only.high)
    assert (only.seeds_better, only.seeds_worse) == (1, 2)
    assert "| E | one | 7.00 (—) | 1 |" in reliable.iqm_markdown(table)
    assert "| E | one | two | 1.00 (—) | 1 vs 2 |" in reliable.improvement_markdown(improvement)


def test_probability_of_improvement_of_separated_and_identical_groups(tmp_path):
    finals = {("E", "high"): [10.0, 11.0, 12.0, 13.0], ("E", "low"): [1.0, 2.0, 3.0], ("E", "same"): [3.0, 1.0, 2.0]}
    pairs = [("E", "high", "low"), ("E", "low", "high"), ("E", "low", "same")]
    table = reliable.probability_of_improvement(make_runs(tmp_path, finals), pairs, last=3, reps=REPS)
    assert list(table.columns) == [
        "env", "better", "worse", "probability", "low", "high", "seeds_better", "seeds_worse"
    ]  # fmt: skip
    high_low, low_high, same = (table.iloc[i] for i in range(3))
    # every resample of fully separated groups stays separated: the bounds are the point
    assert (high_low.probability, high_low.low, high_low.high) == (1.0, 1.0, 1.0)
    assert (low_high.probability, low_high.low, low_high.high) == (0.0, 0.0, 0.0)
    assert same.probability == 0.5 and same.low < 0.5 < same.high  # the same returns, from other seeds
    assert (high_low.seeds_better, high_low.seeds_worse) == (4, 3)


def test_probability_of_improvement_is_the_pairwise_count_with_ties_as_half(tmp_path):
    x, y = [1.0, 2.0, 3.0], [2.0, 2.0, 0.0, 2.5]
    runs = make_runs(tmp_path, {("E", "x"): x, ("E", "y"): y})
    got = reliable.probability_of_improvement(runs, [("E", "x", "y"), ("E", "y", "x")], last=3, reps=REPS)
    wins = sum((a > b) + 0.5 * (a == b) for a in x for b in y)  # 1 + (2 x 0.5 + 1) + 4 = 7
    assert got.probability.iloc[0] == pytest.approx(wins / 12) == pytest.approx(7 / 12)
    assert got.probability.iloc[0] + got.probability.iloc[1] == pytest.approx(1.0)
    assert got.low.iloc[0] <= got.probability.iloc[0] <= got.high.iloc[0]
    x2 = [1.0, 2.0, 2.5]  # its best now ties 2.5 instead of beating it
    runs = make_runs(tmp_path / "second", {("E", "x"): x2, ("E", "y"): y})
    got = reliable.probability_of_improvement(runs, [("E", "x", "y")], last=3, reps=REPS)
    assert got.probability.iloc[0] == pytest.approx(sum((a > b) + 0.5 * (a == b) for a in x2 for b in y) / 12)
    assert got.probability.iloc[0] == pytest.approx(6.5 / 12)


def test_results_are_deterministic_for_a_seed_and_leave_numpys_global_stream_alone(tmp_path):
    rng = np.random.default_rng(3)
    finals = {("E", "a"): rng.normal(0, 1, 6).tolist(), ("E", "b"): rng.normal(0.5, 1, 5).tolist()}
    runs = make_runs(tmp_path, finals)
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = reliable.iqm_table(runs, reps=REPS, seed=0)
    assert np.array_equal(np.random.get_state()[1], before)
    pd.testing.assert_frame_equal(first, reliable.iqm_table(runs, reps=REPS, seed=0))
    assert not first[["low", "high"]].equals(reliable.iqm_table(runs, reps=REPS, seed=1)[["low", "high"]])
    pairs = [("E", "b", "a")]
    improvement = reliable.probability_of_improvement(runs, pairs, reps=REPS, seed=0)
    pd.testing.assert_frame_equal(improvement, reliable.probability_of_improvement(runs, pairs, reps=REPS, seed=0))


def test_a_groups_bounds_do_not_depend_on_the_other_groups(tmp_path):
    values = np.random.default_rng(4).normal(0, 1, 6).tolist()
    alone = reliable.iqm_table(make_runs(tmp_path / "alone", {("E", "a"): values}), reps=REPS)
    with_others = reliable.iqm_table(
        make_runs(tmp_path / "more", {("D", "z"): [1.0, 2.0, 3.0], ("E", "a"): values}), reps=REPS
    )
    assert row(alone, algo="a")[["iqm", "low", "high"]].equals(row(with_others, algo="a")[["iqm", "low", "high"]])


def test_markdown_says_what_the_numbers_are(tmp_path):
    runs = make_runs(tmp_path, {("E", "a"): [1234.5, 1300.0, 1100.0], ("E", "b"): [0.125, 0.5, 0.25]})
    table = reliable.iqm_table(runs, last=3, confidence=0.9, reps=REPS)
    text = reliable.iqm_markdown(table)
    assert "last 3 evaluations" in text and "90%" in text and "200 resamples" in text
    assert "| E | a | 1212 (" in text and "| E | b | 0.29 (" in text  # no exponents, sensible figures
    improvement = reliable.probability_of_improvement(runs, [("E", "a", "b")], last=3, reps=REPS)
    text = reliable.improvement_markdown(improvement)
    assert "| E | a | b | 1.00 (1.00, 1.00) | 3 vs 3 |" in text and "200 resamples" in text
    read_back = pd.read_csv(io.StringIO(table.to_csv(index=False)))
    with pytest.raises(ValueError, match="reps"):
        reliable.iqm_markdown(read_back)
    assert "1,000 resamples" in reliable.iqm_markdown(read_back, last=3, confidence=0.9, reps=1000)


def test_bad_arguments_and_unknown_labels_are_errors(tmp_path):
    runs = make_runs(tmp_path, {("E", "a"): [1.0, 2.0], ("E", "b"): [0.0, 1.0]})
    with pytest.raises(ValueError, match=r"no runs of 'c' on 'E'; its labels are \['a', 'b'\]"):
        reliable.probability_of_improvement(runs, [("E", "c", "a")], reps=REPS)
    with pytest.raises(ValueError, match="no runs on 'F'"):
        reliable.probability_of_improvement(runs, [("F", "a", "b")], reps=REPS)
    with pytest.raises(ValueError, match="confidence"):
        reliable.iqm_table(runs, confidence=95)
    with pytest.raises(ValueError, match="reps"):
        reliable.iqm_table(runs, reps=0)
