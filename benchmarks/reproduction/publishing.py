"""Publishing: the runs' curves copied to results/, and the tables, figures and verdicts made from them."""

from __future__ import annotations

import platform
import shutil
import subprocess
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reproduction.grid import ABLATION, ALGOS, LAST, REPO_ROOT, SWEEP, recipe_home
from reproduction.paper import CLAIMS, PAPER, SWEEP_CLAIMS
from reproduction.runner import _budget, _cpu_model, _finished, machine


def publish(runs: Path, results: Path) -> None:
    """Copy each run's curve, config and timing to ``results/`` and regenerate the report there.

    Finished runs go to ``results/runs``, which the report is made from; runs still training go to
    ``results/in_progress``, listed in the summary but in no table or verdict, so that no claim is
    judged on curves cut at different lengths.
    """
    import yaml

    shutil.rmtree(results / "in_progress", ignore_errors=True)  # a run that has finished since moves out
    counts = {"runs": 0, "in_progress": 0}
    for config in sorted(runs.glob("*/*/config.yaml")):
        run = config.parent
        if not (run / "evaluations.csv").exists():
            continue
        done = _finished(run, int(yaml.safe_load(config.read_text())["timesteps"]))
        part = "runs" if done else "in_progress"
        if not done:  # an earlier publish's copy of this run is stale (a resumed run's new budget)
            shutil.rmtree(results / "runs" / run.parent.name / run.name, ignore_errors=True)
        target = results / part / run.parent.name / run.name
        target.mkdir(parents=True, exist_ok=True)
        for name in ("config.yaml", "evaluations.csv", "timing.csv", "diagnostics.csv"):
            if (run / name).exists():
                shutil.copy2(run / name, target / name)
        counts[part] += 1
    print(f"published {counts['runs']} finished runs to {results / 'runs'}, {counts['in_progress']} in progress")
    if (runs / "commands.log").exists():
        merge_commands_log(runs / "commands.log", results / "commands.log")
    (results / "environment.md").write_text(environment())
    write_frames(runs, results)
    report(results)


def write_frames(runs: Path, results: Path) -> None:
    """``results/frames/<part>/<env>__<algo>.png``: frames of one greedy episode of the best run of
    each method on each MuJoCo task, among the comparison's runs here that kept their model
    (published runs keep only CSVs, so a part trained elsewhere keeps the frames published then).
    A method whose best published run was trained elsewhere keeps its frames too: a run here that
    returned less does not replace them."""
    from PIL import Image

    from sb3_ccfpg.experiment import analysis

    def final(run: analysis.Run) -> float:
        return float(run.curve[-LAST:].mean())

    for part in [runs / "main", *sorted(runs.glob("recipe_*"))]:
        # a run that has not reached its first evaluation has no curve to load: it is not finished either
        folders = sorted(c.parent for c in part.glob("MultiAgentHalfCheetah*/config.yaml"))
        found = [analysis.load_run(run) for run in folders if (run / "evaluations.csv").exists()]
        found = [r for r in found if _finished(r.path, int(r.config["timesteps"]))]
        published = {
            c.parent.name: c.parent for c in (results / "runs" / part.name).glob("MultiAgentHalfCheetah*/config.yaml")
        }
        everything = {name: analysis.load_run(path) for name, path in sorted(published.items())}
        everything.update({Path(r.path).name: r for r in found})  # a run here is its published copy, with its model
        best_of_all = {
            key: max(group, key=final) for key, group in analysis.grouped_runs([*everything.values()]).items()
        }
        for (env, label), run in sorted(analysis.best_runs(found, last=LAST).items()):
            if final(best_of_all.get((env, label), run)) > final(run):
                print(f"{part.name} {env} {label}: {run.path.name} is not the best published run; its frames stay")
                continue
            frames, episode_return = analysis.episode_frames(analysis.load_model(run), env, seed=0)
            out = results / "frames" / part.name / f"{env}__{label}.png"
            out.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(analysis.frame_strip(frames, count=len(frames))).save(out)
            print(f"{out}: {run.path.name}, greedy episode return {episode_return:.0f}")


def merge_commands_log(log: Path, published: Path) -> None:
    """Add the workers of ``log`` to the ``published`` log, keeping every worker already there.

    A fresh clone's runs folder logs only its own workers, so copying it over would drop the
    workers of every earlier machine and session. A line is kept as often as either log holds it
    (two workers started in the same second log the same line), in the order of its timestamp.
    """
    old = published.read_text().splitlines() if published.exists() else []
    new = log.read_text().splitlines()
    counts = Counter(old) | Counter(new)  # the larger count of each line
    lines = [line for line in sorted(counts, key=lambda line: (line[:19], line)) for _ in range(counts[line])]
    published.write_text("".join(f"{line}\n" for line in lines))


def report(results: Path) -> None:
    """The tables, figures and verdicts of ``results/``, from its committed CSVs alone."""
    from sb3_ccfpg.cli import main as ccfpg

    if not list((results / "runs" / "main").glob("*/config.yaml")):
        print("no finished run of the comparison yet: no report")
        return
    ccfpg(["compare", str(results / "runs" / "main"), "--out", str(results / "main")])
    write_verdicts([results / "runs" / "main"], CLAIMS, results / "main")
    write_reliable([results / "runs" / "main"], CLAIMS, results / "main")
    write_summary(results)
    sweeps = sorted((results / "runs").glob("message_dim_*"))
    for env in SWEEP:
        swept = [p for d in sweeps for p in d.glob(f"{env}__*__seed*")]
        algos = {p.name.split("__")[1] for p in swept}
        main_runs = [p for a in sorted(algos) for p in (results / "runs" / "main").glob(f"{env}__{a}__seed*")]
        if swept:  # with the comparison's runs, which have the preset's D
            ccfpg(["compare", *map(str, swept + main_runs), "--out", str(results / "message_dim" / env)])
            claims = [claim for claim in SWEEP_CLAIMS if claim[1] == env]
            write_verdicts(swept + main_runs, claims, results / "message_dim" / env)
    for part in sorted((results / "runs").glob("recipe_*")):
        out, found = results / part.name, recipe_runs(results, part)
        ccfpg(["compare", *map(str, found), "--out", str(out)])
        write_verdicts(found, CLAIMS, out)
        write_reliable(found, CLAIMS, out)
    write_recipe_verdicts(results)
    write_targets(results)
    report_ablation(results)


def recipe_runs(results: Path, part: Path) -> list[Path]:
    """The published runs of a recipe's comparison: its own, and, for the algorithms it has none
    of, those whose runs elsewhere serve it: with an earlier recipe that trains them alike
    (``recipe_home``: FACMAC's ``trainable`` runs for ``trainable_recompute``), or, for one that
    takes no recipe (FCMNet, trained with its authors' settings), the comparison's own."""
    from sb3_ccfpg import registry

    recipe, found = part.name.removeprefix("recipe_"), sorted(part.glob("*__*__seed*"))
    own = {p.name.split("__")[1] for p in found}
    for algo in (a for a in ALGOS if a not in own):
        home = f"recipe_{recipe_home(recipe, algo)}" if "recipe" in registry.get(algo).arguments else "main"
        if home != part.name:
            found += sorted((results / "runs" / home).glob(f"*__{algo}__seed*"))
    return found


#: bootstrap resamples of the rliable tables (its README's number for the probability of improvement)
RELIABLE_REPS = 2_000


def write_reliable(runs: list[Path], claims: list[tuple], out: Path) -> None:
    """``reliable.md`` and ``.csv`` in ``out``: the IQM of each method's final returns with its
    stratified-bootstrap interval, and for each claim on final returns the probability of
    improvement with its interval, its verdict beside the paper-style bootstrap's of
    ``verdicts.csv`` (which must exist) and whether the two agree."""
    import pandas as pd

    from sb3_ccfpg.experiment import analysis, reliable

    found = analysis.find_runs(runs)
    iqm = reliable.iqm_table(found, last=LAST, reps=RELIABLE_REPS)
    finals = [c for c in claims if (c[4] if len(c) > 4 else "final") == "final"]
    pairs = [(env, better, worse) for _, env, better, worse, *_ in finals]
    labels = set(analysis.grouped_runs(found))
    known = [p for p in pairs if (p[0], p[1]) in labels and (p[0], p[2]) in labels]
    improvement = reliable.probability_of_improvement(found, known, last=LAST, reps=RELIABLE_REPS)
    bootstrap = pd.read_csv(out / "verdicts.csv").set_index("claim")
    rows = []
    for (text, env, better, worse, *_), pair in zip(finals, pairs):
        match = improvement[(improvement.env == env) & (improvement.better == better) & (improvement.worse == worse)]
        row = {"claim": text, "env": env, "bootstrap": bootstrap.loc[text, "verdict"]}
        if pair in known and len(match):
            m = match.iloc[0]
            row.update(probability=m.probability, low=m.low, high=m.high, seeds=min(m.seeds_better, m.seeds_worse))
            row["improvement"] = _improvement_verdict(m.low, m.high, row["seeds"])
            row["agree"] = row["improvement"] == row["bootstrap"]
        else:
            row["improvement"] = "not run"
        rows.append(row)
    table = pd.DataFrame(rows)
    if "seeds" in table:
        table["seeds"] = table["seeds"].astype("Int64")  # integers, blank where a claim's runs are missing
    iqm.to_csv(out / "iqm.csv", index=False)
    table.to_csv(out / "reliable.csv", index=False)
    lines = [
        "Generated by `python benchmarks/reproduce.py --publish`; do not edit.",
        "",
        "## Interquartile mean of the final returns (rliable, stratified bootstrap)",
        "",
        reliable.iqm_markdown(iqm),
        "## The claims: probability of improvement (rliable) beside the paper-style bootstrap",
        "",
        f"P(a run of the better method ends above a run of the other), with its 95% interval ({RELIABLE_REPS:,}",
        "bootstrap resamples). Its verdict: 'supports' when the interval lies above 0.5, 'contradicts' when below,",
        "'cannot tell' when it holds 0.5, 'too few seeds' below 3 a side; the bootstrap's is `verdicts.md`'s.",
        "",
        "| claim | env | P(better > worse) | 95% interval | improvement's verdict | bootstrap's verdict | agree |",
        "|---|---|---:|---|---|---|---|",
    ]
    for row in rows:
        p = f"{row['probability']:.2f}" if "probability" in row else "—"
        bounds = f"({row['low']:.2f}, {row['high']:.2f})" if "low" in row and not np.isnan(row["low"]) else "—"
        lines.append(f"| {row['claim']} | {row['env']} | {p} | {bounds} | {row['improvement']} | {row['bootstrap']} "
                     f"| {_yes_no(row.get('agree'))} |")  # fmt: skip
    (out / "reliable.md").write_text("\n".join(lines) + "\n")


def _yes_no(agree: bool | None) -> str:
    return "—" if agree is None else "yes" if agree else "no"


def _improvement_verdict(low: float, high: float, seeds: int) -> str:
    if seeds < 3:
        return "too few seeds"
    if low > 0.5:
        return "supports"
    return "contradicts" if high < 0.5 else "cannot tell"


def write_recipe_verdicts(results: Path) -> None:
    """``results/recipes.md``: each claim's verdict with the paper's settings and with each recipe."""
    import pandas as pd

    parts = {"paper": results / "main"} | {p.name.removeprefix("recipe_"): p for p in sorted(results.glob("recipe_*"))}
    verdicts = {name: pd.read_csv(p / "verdicts.csv").set_index("claim") for name, p in parts.items()
                if (p / "verdicts.csv").exists()}  # fmt: skip
    if len(verdicts) < 2:
        return
    lines = ["Generated by `python benchmarks/reproduce.py --publish`; do not edit.", "",
             "Each claim's verdict (bootstrap bounds of the mean over seeds, as `verdicts.md`) with the paper's "
             "settings and with each recipe, every method trained with the same recipe.", "",
             "| claim | env | " + " | ".join(verdicts) + " |", "|---|---|" + "---|" * len(verdicts)]  # fmt: skip
    for claim, row in verdicts["paper"].iterrows():
        cells = []
        for table in verdicts.values():
            if claim not in table.index:
                cells.append("—")
                continue
            r = table.loc[claim]
            means = f" ({r.better_mean:.1f} vs {r.worse_mean:.1f})" if pd.notna(r.better_mean) else ""
            cells.append(f"{r.verdict}{means}")
        lines.append(f"| {claim} | {row.env} | " + " | ".join(cells) + " |")
    (results / "recipes.md").write_text("\n".join(lines) + "\n")


def write_targets(results: Path) -> None:
    """``results/targets.md`` and ``.csv``: the targets of the issue on communication that learns,
    judged on the comparison's runs with the paper's settings and with each recipe."""
    from reproduction import targets

    parts = {"paper": sorted((results / "runs" / "main").glob("*__*__seed*"))}
    for part in sorted((results / "runs").glob("recipe_*")):
        parts[part.name.removeprefix("recipe_")] = recipe_runs(results, part)
    table = targets.targets_table(parts)
    table.to_csv(results / "targets.csv", index=False)
    (results / "targets.md").write_text(
        "Generated by `python benchmarks/reproduce.py --publish`; do not edit.\n\n"
        "Each target of the issue on communication that learns, on the finished runs of the comparison with the "
        f"paper's settings and with each recipe: the mean over seeds of each run's value (the worst run for "
        f'"no run ..."), judged on {targets.SEEDS} seeds or more. Final return: the mean of a run\'s last {LAST} '
        'evaluations; the diagnostics as in `ablation/ablation.md` ("no diagnostics": the runs were made '
        'before the diagnostics existed; "not run": there is no run of these methods).\n\n'
        + targets.targets_markdown(table)
    )


#: the ablation's saturation counts from this step on (the issue's: none above half after 20k steps)
ABLATION_AFTER = 20_000


def report_ablation(results: Path) -> None:
    """``results/ablation/``: the arms' curves (``ccfpg compare``) and the table of final returns
    beside the diagnostics, from ``results/runs/ablation_<arm>``."""
    from sb3_ccfpg.cli import main as ccfpg
    from sb3_ccfpg.experiment import ablation, analysis

    folders = {arm: results / "runs" / f"ablation_{arm}" for arm in ABLATION}
    arms = {arm: analysis.find_runs([folder]) for arm, folder in folders.items() if list(folder.glob("*/config.yaml"))}
    if not arms:
        return
    out = results / "ablation"
    ccfpg(["compare", *(str(folders[arm]) for arm in arms), "--out", str(out)])
    table = ablation.ablation_table(arms, last=LAST, after=ABLATION_AFTER)
    table.to_csv(out / "ablation.csv", index=False)
    summary = ablation.ablation_summary(table)
    text = ablation.ablation_markdown(summary, last=LAST, after=ABLATION_AFTER)
    (out / "ablation.md").write_text(
        "Generated by `python benchmarks/reproduce.py --publish` from `results/runs/ablation_*`; do not edit.\n\n"
        + "Arms (`ABLATION` in `benchmarks/reproduction/grid.py`): "
        + "; ".join(f"`{arm}` {_settings_text(ABLATION[arm])}" for arm in arms)
        + ".\n\n"
        + text
    )
    print(text)


def _settings_text(settings: dict) -> str:
    from sb3_ccfpg.ccfpg import presets

    if set(settings) == {"recipe"}:  # a recipe: what it sets
        return f"(recipe {settings['recipe']}: {_settings_text(presets.recipe(settings['recipe']))})"
    return ", ".join(f"{k}={v}" for k, v in settings.items()) or "(the paper's settings)"


def write_summary(results: Path) -> None:
    """``results/summary.md``: our final returns beside the paper's, and the wall-clock of the runs."""
    import pandas as pd

    finals = pd.read_csv(results / "main" / "final_returns.csv")
    boot = pd.read_csv(results / "main" / "bootstrap.csv").set_index(["env", "algo"])
    lines = [
        "Generated by `python benchmarks/reproduce.py --publish` from `results/runs/`; do not edit.",
        "",
        "## Final return: ours (this budget) beside the paper's (3M steps predator-prey, 1.5M HalfCheetah, 9 seeds)",
        "",
        "| env | algorithm | ours: mean ± s.e. | seeds | steps | ours: bootstrap mean (95%) | paper: mean ± s.e. "
        "| paper: bootstrap mean |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for row in finals.itertuples():
        b = boot.loc[(row.env, row.algo)]
        paper = PAPER.get((row.env, row.algo))
        theirs = f"{paper[0]:.1f} ± {paper[1]:.1f} | {paper[2]}" if paper else "— | —"
        ours = f"{row.mean:.1f} ± {row.standard_error:.1f}" if row.seeds > 1 else f"{row.mean:.1f} ± —"
        bounds = f"{b['mean']:.1f} ({b['low']:.1f}, {b['high']:.1f})" if row.seeds > 1 else "—"
        lines.append(f"| {row.env} | {row.algo} | {ours} | {row.seeds} | {row.timesteps} | {bounds} | {theirs} |")
    lines += [
        "",
        f"Ours: each run's mean over its last {LAST} evaluations ({LAST * 10} greedy episodes); the paper's Tables 2/3",
        "average its last 1000 episodes (100 evaluations), which at our budget would be most of a run. Ours has",
        "95% bootstrap bounds everywhere; the paper's Table 4 gives 95% on predator-prey and 90% on HalfCheetah,",
        "and its bootstrap means (e.g. 140 for FACMAC on PredatorPrey-6, against 211.6 in Table 2) are computed",
        "over something the paper does not define further: they are shown for reference, not for comparison.",
        "",
        "## Wall-clock (training with its evaluations and checkpoints)",
        "",
    ]
    lines += [
        "| env | algorithm | runs | steps per run | runs timed whole | minutes per run | env steps/s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for (env, algo), timings in sorted(_timings(results / "runs" / "main").items()):
        whole = [t.seconds for t in timings if t.whole]
        minutes = f"{np.mean(whole) / 60:.1f}" if whole else "—"
        rate = sum(t.steps for t in timings) / sum(t.seconds for t in timings)
        lines.append(f"| {env} | {algo} | {len(timings)} | {int(np.mean([t.budget for t in timings])):,} | "
                     f"{len(whole)} | {minutes} | {rate:.0f} |")  # fmt: skip
    lines += [
        "",
        "Minutes per run: the mean over the runs timed whole, whose `timing.csv` covers every step from 0",
        "to the end (a call cut short and continued counts in full: its checkpoint's steps are trained",
        "again). Env steps/s: all the steps trained over all the time of every timed call, retrained",
        "steps included. A worker killed outright used to leave no row for its call; such runs are not",
        "timed whole.",
    ]
    lines += _in_progress(results / "in_progress")
    (results / "summary.md").write_text("\n".join(lines) + "\n")


PACKAGES = ("sb3-ccfpg", "torch", "stable-baselines3", "gymnasium", "gymnasium-robotics", "mujoco", "pettingzoo",
            "numpy", "optuna")  # fmt: skip


def environment() -> str:
    """Versions and machine of the publishing call (``timing.csv`` names the machine of each run,
    ``commands.log`` the code and versions of each worker)."""
    lines = ["Generated by `python benchmarks/reproduce.py --publish`.", "", f"- machine: {machine()}",
             f"- cpu: {_cpu_model()}", f"- python: {platform.python_version()} ({platform.platform()})",
             f"- code: {code_version()}"]  # fmt: skip
    lines += [f"- {name}: {version}" for name, version in package_versions().items()]
    return "\n".join(lines) + "\n"


def package_versions() -> dict[str, str]:
    import importlib.metadata as metadata

    return {name: metadata.version(name) for name in PACKAGES}


def versions() -> str:
    """The packages' versions in one line, for ``commands.log``."""
    return ", ".join(f"{name} {version}" for name, version in package_versions().items())


def code_version() -> str:
    """The project's git commit, marked when tracked files other than the published data differ
    from it; workers on other machines may run other commits, so each one records its own."""
    root = REPO_ROOT

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=30).stdout.strip()

    try:
        commit = git("rev-parse", "--short=10", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results*")  # data
    except (OSError, subprocess.SubprocessError):
        return "commit unknown (no git)"
    if not commit:
        return "commit unknown (not a git checkout)"
    return f"commit {commit}" + (" with uncommitted changes" if changed else "")


def _in_progress(folder: Path) -> list[str]:
    import yaml

    from sb3_ccfpg.experiment import analysis

    lines = ["", "## Still training (in no table above)", "", "| run | steps done | of |", "|---|---:|---:|"]
    for config in sorted(folder.glob("*/*/config.yaml")):
        run = analysis.load_run(config.parent)
        total = int(yaml.safe_load(config.read_text())["timesteps"])
        lines.append(f"| {config.parent.parent.name}/{config.parent.name} | {int(run.timesteps[-1]):,} | {total:,} |")
    return lines if len(lines) > 5 else []


@dataclass(frozen=True)
class RunTiming:
    """What a run's ``timing.csv`` says: steps trained and seconds over all its recorded calls,
    its budget, and whether those calls cover every step from 0 to the budget."""

    budget: int
    steps: int
    seconds: float
    whole: bool


def _timings(folder: Path) -> dict[tuple[str, str], list[RunTiming]]:
    """Per (env, algo): the timing of each run."""
    import pandas as pd

    found: dict[tuple[str, str], list[RunTiming]] = {}
    for path in sorted(folder.glob("*/timing.csv")):
        env, algo, _ = path.parent.name.split("__")
        table = pd.read_csv(path).sort_values("from_step")
        budget = _budget(path.parent) or int(table.to_step.max())
        timing = RunTiming(budget, int((table.to_step - table.from_step).sum()), float(table.seconds.sum()),
                           _covers(table.from_step.tolist(), table.to_step.tolist(), budget))  # fmt: skip
        found.setdefault((env, algo), []).append(timing)
    return found


def _covers(starts: list[int], ends: list[int], budget: int) -> bool:
    """Whether the calls ``[start, end)``, sorted by start, leave no step of ``[0, budget)`` untimed."""
    reached = 0
    for start, end in zip(starts, ends):
        if start > reached:
            return False
        reached = max(reached, end)
    return reached >= budget


def write_verdicts(runs: list[Path], claims: list[tuple], out: Path) -> None:
    """``verdicts.md`` and ``.csv`` in ``out``: each claim judged on the published ``runs``."""
    from sb3_ccfpg.experiment import analysis

    table = analysis.judge(analysis.find_runs(runs), [analysis.Claim(*claim) for claim in claims], last=LAST)
    table.to_csv(out / "verdicts.csv", index=False)
    (out / "verdicts.md").write_text(analysis.verdicts_markdown(table, last=LAST))
    print(analysis.verdicts_markdown(table, last=LAST))
