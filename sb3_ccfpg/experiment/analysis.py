"""From run folders to the paper's figures and tables (used by ``ccfpg compare`` and the notebooks).

- :func:`learning_curves`: per (env, algorithm) and evaluation step, the mean over seeds of each
  evaluation's mean greedy return, with the min-max band across seeds (Figure 2).
- :func:`final_returns`: per run, the mean of its last evaluations; per (env, algorithm), the
  mean ± standard error over seeds (Tables 2 and 3).
- :func:`bootstrap`: the bootstrap mean over seeds of those final returns with its confidence
  bounds (Table 4). Seeds are the resampled unit: episodes within one run are not independent
  evidence about the algorithm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml


@dataclass
class Run:
    """One training run: its task, algorithm, seed and evaluation curve."""

    path: Path
    env: str
    algo: str
    seed: int
    timesteps: np.ndarray  # (E,)
    returns: np.ndarray  # (E, episodes)
    config: dict

    @property
    def curve(self) -> np.ndarray:
        """Mean greedy return of each evaluation."""
        return self.returns.mean(axis=1)


class NoEvaluationsYet(ValueError):
    """A run folder before its first evaluation."""


def load_run(path: str | Path) -> Run:
    """A run folder made by ``ccfpg train`` (or one holding only its ``config.yaml`` and
    ``evaluations.csv``, as ``results/`` publishes them: the curve is then each evaluation's mean).

    :raises ValueError: when it is not a run folder or holds no evaluation yet
    """
    path = Path(path)
    config_file = path / "config.yaml"
    if not config_file.exists():
        raise ValueError(f"{path} is not a run folder (no config.yaml); expected a folder made by ccfpg train")
    try:
        config = yaml.safe_load(config_file.read_text())
        env, algo, seed = config["env"], config["algo"], int(config["seed"])
    except (yaml.YAMLError, TypeError, KeyError, ValueError) as error:
        raise ValueError(f"{config_file} is not a run config with env, algo and seed ({error!r})") from None
    if (path / "evaluations.npz").exists():
        data = np.load(path / "evaluations.npz")
        timesteps, returns = data["timesteps"], data["results"]
    elif (path / "evaluations.csv").exists():  # a published run: the curve without its episodes
        table = pd.read_csv(path / "evaluations.csv")
        timesteps, returns = table["timesteps"].to_numpy(), table[["mean"]].to_numpy()
    else:
        raise NoEvaluationsYet(f"{path} has no evaluations yet; the first comes after the first evaluation interval")
    if len(timesteps) == 0:
        raise NoEvaluationsYet(f"{path} has no evaluations yet")
    return Run(path, env, algo, seed, timesteps, returns, config)


def find_runs(paths: list[str | Path], skipped: list[str] | None = None) -> list[Run]:
    """Every run in ``paths``: run folders themselves, or folders holding run folders. Of the
    latter, a run still before its first evaluation (one training beside the others) is left
    out, and said in ``skipped`` where given.

    :raises ValueError: when no run is found, or a run folder named in ``paths`` holds no evaluations
    """
    named: list[Path] = []
    nested: list[Path] = []
    for path in map(Path, paths):
        if (path / "config.yaml").exists():
            named.append(path)
        elif path.is_dir():
            nested += sorted(p.parent for p in path.glob("*/config.yaml"))
    if not named and not nested:
        where = [str(p) for p in paths]
        raise ValueError(f"no runs in {where}; expected folders made by ccfpg train{_models_only(paths)}")
    found = [load_run(folder) for folder in named]
    for folder in nested:
        try:
            found.append(load_run(folder))
        except NoEvaluationsYet as error:
            if skipped is not None:
                skipped.append(str(error))
    if not found:
        raise ValueError(f"no run in {[str(p) for p in paths]} has evaluations yet{_models_only(paths)}")
    return found


def _models_only(paths: list[str | Path]) -> str:
    """What to say of folders that hold a model but no run config, such as ``make demo``'s: they
    are not runs (their training is not recorded), but ``ccfpg evaluate`` reads their model."""
    folders = [
        folder
        for path in map(Path, paths)
        for folder in ([path] if (path / "model.zip").exists() else sorted(p.parent for p in path.glob("*/model.zip")))
        if not (folder / "config.yaml").exists()
    ]
    if not folders:
        return ""
    return (
        f" ({', '.join(map(str, folders))} holds a model but no config.yaml, as make demo writes it: not a run, but"
        f" `ccfpg evaluate {folders[0]}` evaluates it; `ccfpg train --env PredatorPrey-6 --timesteps 4000` makes a run)"
    )


def learning_curves(runs: list[Run]) -> pd.DataFrame:
    """Columns: env, algo, timesteps, mean, min, max (across seeds), seeds."""
    rows = []
    for (env, algo), group in grouped_runs(runs).items():
        steps = sorted(set.intersection(*(set(r.timesteps.tolist()) for r in group)))
        for t in steps:
            values = np.array([r.curve[list(r.timesteps).index(t)] for r in group])
            rows.append((env, algo, t, values.mean(), values.min(), values.max(), len(group)))
    return pd.DataFrame(rows, columns=["env", "algo", "timesteps", "mean", "min", "max", "seeds"])


def final_returns(runs: list[Run], last: int = 10) -> pd.DataFrame:
    """Per (env, algo): mean ± standard error over seeds of each run's last ``last`` evaluations.

    ``timesteps`` is where the group's runs end (``low-high`` when they end at different steps).
    """
    rows = []
    for (env, algo), group in grouped_runs(runs).items():
        finals = final_return_per_run(group, last)
        se = finals.std(ddof=1) / np.sqrt(len(finals)) if len(finals) > 1 else float("nan")
        ends = sorted({int(r.timesteps[-1]) for r in group})
        steps = str(ends[0]) if len(ends) == 1 else f"{ends[0]}-{ends[-1]}"
        rows.append((env, algo, finals.mean(), se, len(finals), steps))
    return pd.DataFrame(rows, columns=["env", "algo", "mean", "standard_error", "seeds", "timesteps"])


def final_return_per_run(group: list[Run], last: int) -> np.ndarray:
    """Each run's final return: the mean of its last ``last`` evaluations, in the group's order."""
    if last < 1:
        raise ValueError(f"last must be >= 1, got {last}")
    return np.array([r.curve[-last:].mean() for r in group])


def short_runs(runs: list[Run], last: int) -> list[Run]:
    """The runs with fewer than ``last`` evaluations: their final return averages all they have."""
    return [r for r in runs if len(r.curve) < last]


def bootstrap(runs: list[Run], last: int = 10, confidence: float = 0.95, samples: int = 10_000, seed: int = 0):
    """Per (env, algo): bootstrap mean over seeds of the final returns, with its bounds."""
    rng = np.random.default_rng(seed)
    rows = []
    for (env, algo), group in grouped_runs(runs).items():
        finals = final_return_per_run(group, last)
        means = rng.choice(finals, size=(samples, len(finals)), replace=True).mean(axis=1)
        tail = (1 - confidence) / 2 * 100
        rows.append(
            (env, algo, means.mean(), np.percentile(means, tail), np.percentile(means, 100 - tail), len(finals))
        )
    return pd.DataFrame(rows, columns=["env", "algo", "mean", "low", "high", "seeds"])


def plot_learning_curves(curves: pd.DataFrame, out_dir: str | Path) -> list[Path]:
    """One PNG per env: each algorithm's mean curve with its min-max band across seeds."""
    # A Figure of its own, not pyplot's: it renders to a file under any backend (and without a display),
    # is never shown by a notebook twice, and leaves the caller's backend as the caller chose it.
    from matplotlib.figure import Figure

    written = []
    for env, frame in curves.groupby("env"):
        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        for algo, part in frame.groupby("algo"):
            seeds = int(part["seeds"].iloc[0])
            ax.plot(part["timesteps"], part["mean"], label=f"{algo} ({seeds} seed{'s' if seeds != 1 else ''})")
            ax.fill_between(part["timesteps"], part["min"], part["max"], alpha=0.2)
        ax.set(xlabel="env steps", ylabel="mean greedy return", title=env)
        ax.legend()
        fig.tight_layout()
        path = Path(out_dir) / f"curves_{env}.png"
        fig.savefig(path, dpi=120)
        written.append(path)
    return written


def write_report(runs: list[Run], out_dir: str | Path, last: int = 10) -> list[Path]:
    """Curves (PNG, CSV), the final-return table and the bootstrap table (CSV, Markdown)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    curves = learning_curves(runs)
    curves.to_csv(out / "curves.csv", index=False)
    written = [out / "curves.csv", *plot_learning_curves(curves, out)]
    finals, boot = final_returns(runs, last), bootstrap(runs, last)
    finals.to_csv(out / "final_returns.csv", index=False)
    boot.to_csv(out / "bootstrap.csv", index=False)
    (out / "final_returns.md").write_text(_markdown_final(finals, last) + _markdown_short(runs, last))
    (out / "bootstrap.md").write_text(_markdown_bootstrap(boot))
    return [*written, out / "final_returns.csv", out / "final_returns.md", out / "bootstrap.csv", out / "bootstrap.md"]


def _message_dim(run: Run) -> int | None:
    """The run's D, for algorithms that send messages (``None`` for the others)."""
    from sb3_ccfpg import registry

    d = (run.config.get("hyperparameters") or {}).get("message_dim")
    lacks = run.algo in registry.names() and "message_dim" in registry.get(run.algo).absent
    return None if lacks or d is None else int(d)


def _variant(run: Run) -> str:
    """The settings a run was given beyond its preset (``--set``, ``--config``), but D, as text."""
    settings = {k: v for k, v in (run.config.get("settings") or {}).items() if k != "message_dim"}
    return ", ".join(f"{k}={v}" for k, v in sorted(settings.items()))


def _label(run: Run, dims: set, variants: set) -> str:
    """The algorithm's name, with D and the run's own settings where its (env, algorithm)'s runs differ in them."""
    parts = [f"D={_message_dim(run)}"] if len(dims) > 1 else []
    parts += [_variant(run)] if len(variants) > 1 and _variant(run) else []
    return f"{run.algo} ({', '.join(parts)})" if parts else run.algo


def grouped_runs(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    """Runs by (env, algorithm); an algorithm run with several message dimensions is split by D, and
    one run with different settings (``--set``) by those."""
    dims: dict[tuple[str, str], set] = {}
    variants: dict[tuple[str, str], set] = {}
    for run in runs:
        dims.setdefault((run.env, run.algo), set()).add(_message_dim(run))
        variants.setdefault((run.env, run.algo), set()).add(_variant(run))
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in sorted(runs, key=lambda r: (r.env, r.algo, _message_dim(r) or 0, _variant(r), r.seed)):
        label = _label(run, dims[(run.env, run.algo)], variants[(run.env, run.algo)])
        group = groups.setdefault((run.env, label), [])
        if any(other.seed == run.seed for other in group):
            raise ValueError(
                f"two runs of {run.env} {label} with seed {run.seed} ({run.path}); compare them separately"
            )
        group.append(run)
    return groups


def _markdown_final(finals: pd.DataFrame, last: int) -> str:
    lines = [
        f"Mean ± standard error over seeds of each run's last {last} evaluations (greedy returns).",
        "",
        "| env | algorithm | return | seeds | steps |",
        "|---|---|---:|---:|---:|",
    ]
    for row in finals.itertuples():
        lines.append(
            f"| {row.env} | {row.algo} | {row.mean:.2f} ± {_error(row.standard_error)} "
            f"| {row.seeds} | {row.timesteps} |"
        )
    return "\n".join(lines) + "\n"


def _markdown_short(runs: list[Run], last: int) -> str:
    """A line naming the runs whose final return rests on fewer evaluations than the table says."""
    short = short_runs(runs, last)
    if not short:
        return ""
    named = ", ".join(f"{r.path.name} ({len(r.curve)})" for r in short)
    return f"\nFewer than {last} evaluations, so averaged over all they have: {named}.\n"


def _markdown_bootstrap(boot: pd.DataFrame) -> str:
    lines = [
        "Bootstrap mean over seeds (95% bounds).",
        "",
        "| env | algorithm | mean (low, high) | seeds |",
        "|---|---|---:|---:|",
    ]
    for row in boot.itertuples():
        lines.append(f"| {row.env} | {row.algo} | {row.mean:.1f} ({row.low:.1f}, {row.high:.1f}) | {row.seeds} |")
    return "\n".join(lines) + "\n"


def message_dim_table(runs: list[Run], last: int = 10) -> pd.DataFrame:
    """Final returns by message dimension D (section 5.3, Figures 7/8): one row per env, algo, D."""
    rows = []
    for run in runs:
        d = _message_dim(run)
        if d is not None:
            rows.append((run.env, run.algo, d, run.seed, run.curve[-last:].mean()))
    frame = pd.DataFrame(rows, columns=["env", "algo", "message_dim", "seed", "final"])
    return frame.groupby(["env", "algo", "message_dim"], as_index=False)["final"].agg(["mean", "std", "count"])


def episode_with_attention(model, env_id: str, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray, float]:
    """One greedy episode: its rendered frames, the attention weights of every step and its return.

    :return: frames, ``alpha`` ``(T, receivers, senders)`` averaged over the D' weights, return
    """
    import torch as th

    import ccfpg_envs

    view = ccfpg_envs.make(env_id, render_mode="rgb_array")
    obs, _ = view.reset(seed=seed)
    frames, weights, total = [view.render()], [], 0.0
    state, start, done = None, True, False
    policy = model.policy
    recurrent = hasattr(policy, "initial_state")
    while not done:
        batch = {k: v[None] for k, v in obs.items()}
        with th.no_grad():
            comm = policy.communicate(batch, state=state) if recurrent else policy.communicate(batch)
        if comm.alpha is not None:
            weights.append(comm.alpha[0].mean(dim=-1).numpy())
        action, state = model.predict(obs, state=state, episode_start=[start], deterministic=True)
        obs, reward, terminated, truncated, _ = view.step(action)
        frames.append(view.render())
        total, start, done = total + reward, False, terminated or truncated
    return frames, np.array(weights), total


def plot_attention(alpha: np.ndarray, steps: list[int], path: str | Path | None = None):
    """Heat maps of who listens to whom (rows: receivers, columns: senders) at the given steps."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(steps), figsize=(3 * len(steps), 3), squeeze=False)
    for ax, t in zip(axes[0], steps):
        ax.imshow(alpha[t], vmin=0, vmax=1, cmap="viridis")
        ax.set(title=f"step {t}", xlabel="sender", ylabel="receiver")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def plot_message_dims(table: pd.DataFrame):
    """Final return against message dimension D, one line per (env, algorithm) (Figures 7/8)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for (env, algo), part in table.groupby(["env", "algo"]):
        ax.errorbar(part["message_dim"], part["mean"], yerr=part["std"], marker="o", label=f"{env} {algo}")
    ax.set(xlabel="message dimension D", ylabel="final return")
    ax.legend()
    return fig


def frame_strip(frames: list[np.ndarray], count: int = 5) -> np.ndarray:
    """``count`` evenly spaced frames side by side."""
    picks = np.linspace(0, len(frames) - 1, num=min(count, len(frames))).round().astype(int)
    return np.concatenate([frames[i] for i in picks], axis=1)


def episode_frames(model, env_id: str, seed: int = 0, count: int = 6) -> tuple[list[np.ndarray], float]:
    """``count`` frames of one greedy episode, evenly spaced over its steps, and its return.

    Only those steps are rendered (a MuJoCo frame costs far more than a step), so a 1000-step
    HalfCheetah episode takes seconds, not minutes.
    """
    import ccfpg_envs

    view = ccfpg_envs.make(env_id, render_mode="rgb_array")
    try:
        obs, _ = view.reset(seed=seed)
        length = view.get_wrapper_attr("max_episode_steps") or 1000
        at = set(np.linspace(0, length, num=count).round().astype(int).tolist())
        frames, total, state, start, t, done = [view.render()] if 0 in at else [], 0.0, None, True, 0, False
        while not done:
            action, state = model.predict(obs, state=state, episode_start=[start], deterministic=True)
            obs, reward, terminated, truncated, _ = view.step(action)
            t, total, start, done = t + 1, total + float(reward), False, terminated or truncated
            if t in at or (done and len(frames) < count):
                frames.append(view.render())
        return frames, total
    finally:
        view.close()


def best_runs(runs: list[Run], last: int = 10) -> dict[tuple[str, str], Run]:
    """Per (env, algorithm label): the run with the highest final return among those that kept
    their ``model.zip`` (published runs keep only their CSVs)."""
    best: dict[tuple[str, str], Run] = {}
    for key, group in grouped_runs(runs).items():
        with_model = [r for r in group if (Path(r.path) / "model.zip").exists()]
        if with_model:
            best[key] = max(with_model, key=lambda r: float(r.curve[-last:].mean()))
    return best


def load_model(run: Run):
    """The trained model of a run folder, with the class it was saved by (any registered algorithm's)."""
    from sb3_ccfpg import registry

    return registry.load(Path(run.path) / "model.zip")


@dataclass(frozen=True)
class Claim:
    """ "On ``env``, ``better`` beats ``worse``" by a metric of each run: ``final`` (the mean of its
    last evaluations) or ``auc`` (the mean of all its evaluations: who learns faster)."""

    text: str
    env: str
    better: str
    worse: str
    metric: str = "final"
    until: int | None = None  #: ``auc`` over the evaluations up to this step only


def judge(runs: list[Run], claims: list[Claim], last: int = 10, confidence: float = 0.95, samples: int = 10_000,
          seed: int = 0, min_seeds: int = 3) -> pd.DataFrame:  # fmt: skip
    """Per claim: each algorithm's bootstrap mean over seeds with its bounds (as Table 4), the
    difference of the means, and a verdict. ``supports``: the better one's bounds lie wholly above
    the worse one's; ``contradicts``: wholly below; ``cannot tell``: the bounds overlap;
    ``too few seeds``: below ``min_seeds`` a side (the bootstrap of two seeds is their range);
    ``not run``: a side has no runs; ``mixed lengths``: the two sides' runs end at different steps. Runs of a
    message-dimension sweep are left out (their labels carry D)."""
    rng = np.random.default_rng(seed)
    groups = grouped_runs(runs)
    rows = []
    for claim in claims:
        a, b = groups.get((claim.env, claim.better)), groups.get((claim.env, claim.worse))
        row = {"claim": claim.text, "env": claim.env, "metric": claim.metric, "seeds_better": len(a or []),
               "seeds_worse": len(b or []), "verdict": "not run"}  # fmt: skip
        if a and b:
            x, y = _metric(a, claim.metric, last, claim.until), _metric(b, claim.metric, last, claim.until)
            row["better_mean"], row["worse_mean"] = x.mean(), y.mean()
            row["difference"] = x.mean() - y.mean()
            row["verdict"] = _verdict(a, b, x, y, rng, confidence, samples, row, min_seeds)
        rows.append(row)
    columns = ["claim", "env", "metric", "difference", "better_mean", "better_low", "better_high", "worse_mean",
               "worse_low", "worse_high", "seeds_better", "seeds_worse", "verdict"]  # fmt: skip
    return pd.DataFrame(rows).reindex(columns=columns)


def _verdict(a: list[Run], b: list[Run], x: np.ndarray, y: np.ndarray, rng: np.random.Generator,
             confidence: float, samples: int, row: dict, min_seeds: int) -> str:  # fmt: skip
    if {int(r.timesteps[-1]) for r in a} != {int(r.timesteps[-1]) for r in b}:
        return "mixed lengths"
    if min(len(x), len(y)) < min_seeds:
        return "too few seeds"
    tail = (1 - confidence) / 2 * 100
    for name, values in (("better", x), ("worse", y)):
        means = rng.choice(values, (samples, len(values))).mean(axis=1)
        row[f"{name}_low"], row[f"{name}_high"] = np.percentile(means, tail), np.percentile(means, 100 - tail)
    if row["better_low"] > row["worse_high"]:
        return "supports"
    return "contradicts" if row["better_high"] < row["worse_low"] else "cannot tell"


def _metric(group: list[Run], metric: str, last: int, until: int | None = None) -> np.ndarray:
    if metric == "final":
        return final_return_per_run(group, last)
    if metric == "auc":
        return np.array([r.curve[r.timesteps <= (until or r.timesteps[-1])].mean() for r in group])
    raise ValueError(f"metric must be 'final' or 'auc', got {metric!r}")


def verdicts_markdown(table: pd.DataFrame, confidence: float = 0.95, last: int = 10) -> str:
    """The verdicts of :func:`judge` as a Markdown table, with what they mean."""
    lines = [
        f"Each side's bootstrap mean over seeds with {confidence:.0%} bounds; a claim is supported when the bounds",
        "do not overlap in its favour, contradicted when they do not overlap against it. `final` is each run's mean",
        f"of its last {last} evaluations, `auc` the mean of all its evaluations (who learns faster). With a handful",
        "of seeds the percentile bootstrap's bounds are too narrow: a verdict from 3 seeds is a hint, not a test;",
        "below 3 seeds a side there is none.",
        "",
        "| claim | env | metric | better (bounds) | worse (bounds) | seeds | verdict |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for row in table.itertuples():
        better = "—" if np.isnan(row.better_mean) else f"{row.better_mean:.1f}"
        worse = "—" if np.isnan(row.worse_mean) else f"{row.worse_mean:.1f}"
        if not np.isnan(row.better_low):
            better += f" ({row.better_low:.1f}, {row.better_high:.1f})"
            worse += f" ({row.worse_low:.1f}, {row.worse_high:.1f})"
        lines.append(f"| {row.claim} | {row.env} | {row.metric} | {better} | {worse} | "
                     f"{row.seeds_better} vs {row.seeds_worse} | {row.verdict} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _error(standard_error: float) -> str:
    """A standard error as the tables print it: none with a single seed."""
    return "—" if np.isnan(standard_error) else f"{standard_error:.2f}"
