"""Optuna search over the message dimension D and the learning rates of a registered algorithm.

    python tuning/search.py --env MultiAgentHalfCheetah-6x1 --algo ccfpg --n-trials 40 --timesteps 200000
    python tuning/search.py ... --storage postgresql://user@host/db --study-name hc6x1-ccfpg   # on each machine

Each trial trains its seeds side by side under the paper's protocol: every ``--eval-every`` env
steps, ``--eval-episodes`` greedy episodes in a separate env; the mean over seeds is reported to
Optuna (any report but the last may prune the trial), and the trial's value is the mean of its last ``--last``
evaluations. ``--n-trials`` is the study's total: a worker joining a study (another machine, or
the same command run again after a stop) runs trials until the study has that many finished,
waiting out the others' last trials when none is left to start. Without ``--storage`` the study
lives in ``<out-dir>/optuna.db`` (SQLite).

At the end: ``<out-dir>/<study>/best.yaml`` (for ``ccfpg train --config`` and
``CCFPG(..., **params)``), ``trials.csv``, and ``history.png``, ``importances.png`` and,
where D was searched, ``message_dim.png``. Bad input ends with a one-line message and exit code 2, nothing written.

``--algo`` is any algorithm of ``sb3_ccfpg.registry`` (``ccfpg``, ``ccfpg-concat``, ``facmac``, ``g2anet``, ``fcmnet``);
the studies' storage is the library's (``sb3_ccfpg.experiment.studies``), shared with ``benchmarks/reproduce.py``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import TrialState

from sb3_ccfpg import registry
from sb3_ccfpg.experiment import studies

if __package__:  # imported as tuning.search (the tests, python -m tuning.search)
    from tuning import report
    from tuning import space as search_space
else:  # python tuning/search.py: this file's folder is first on sys.path, so its siblings import by name
    import report
    import space as search_space

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
POSITIVE = ("n_trials", "timesteps", "eval_every", "eval_episodes", "seeds", "last", "heartbeat")
MAX_FAILURES_IN_A_ROW = 3
#: what a trial may raise for its own settings (a NaN loss, a value of the wrong type): it fails, alone
FAILURES = (FloatingPointError, ValueError, TypeError)


class UsageError(Exception):
    """Bad input: one line, exit code 2."""


@dataclass(frozen=True)
class Task:
    """What every trial of a study trains and how it is scored."""

    env: str
    algo: str
    timesteps: int
    eval_every: int
    eval_episodes: int
    seeds: int
    last: int
    fixed: dict[str, Any]
    space: dict[str, search_space.Param]

    def attrs(self) -> dict[str, Any]:
        """The settings a joining worker must share (stored with the study)."""
        return {
            "env": self.env,
            "algo": self.algo,
            "timesteps": self.timesteps,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "seeds": self.seeds,
            "last": self.last,
            "fixed": self.fixed,
            "space": {name: param.to_dict() for name, param in self.space.items()},
        }


def train_and_score(trial: optuna.Trial, task: Task) -> float:
    """Train the trial's seeds in lockstep, report each evaluation, return the final return.

    Each seed's run is the one ``ccfpg train --seed k`` trains with the same settings, evaluated
    as it is (the paper's callback, at the step, before that step's update), so a trial's curve
    is that run's: its models learn in turns between evaluations, each with its own random
    generators saved and restored around its turn (they are process-wide, and a model's seed
    sets them once, when it is made). Learning rates are constants here (the space and YAML give
    no schedules), so the turns' progress counter changes nothing.
    """
    import tempfile

    from sb3_ccfpg import PaperEvaluation
    from sb3_ccfpg.experiment import runs

    params = search_space.suggest(trial, task.space)
    algorithm = registry.get(task.algo)
    settings = {**task.fixed, **params}
    curve: list[list[float]] = []
    trial.set_user_attr("curve", curve)  # a retried trial starts with its predecessor's
    steps = range(task.eval_every, task.timesteps + 1, task.eval_every)
    with tempfile.TemporaryDirectory(prefix="ccfpg-trial-") as scratch:
        models, generators, evaluations = [], [], []
        for seed in range(task.seeds):
            models.append(algorithm.make(task.env, seed=seed, verbose=0, **settings))
            generators.append(_generators())  # as its construction left them, as in a run of its own
            evaluations.append(PaperEvaluation(runs.evaluation_env(task.env, seed), Path(scratch) / str(seed),
                                               every_steps=task.eval_every, n_episodes=task.eval_episodes))  # fmt: skip
        for step in steps:
            for seed, model in enumerate(models):  # an on-policy model learns whole rollouts: maybe past ``step``
                if step > model.num_timesteps:
                    _set_generators(generators[seed])
                    model.learn(step - model.num_timesteps, callback=evaluations[seed], reset_num_timesteps=False)
                    generators[seed] = _generators()
            value = float(np.mean([_evaluation_at(e, step) for e in evaluations]))
            curve.append([step, value])
            trial.set_user_attr("curve", curve)
            trial.report(value, step)
            # After the last evaluation there is no budget left to save: the trial has its value and completes.
            if step < steps[-1] and trial.should_prune():
                raise optuna.TrialPruned(f"pruned at step {step} (mean greedy return {value:.2f})")
    return float(np.mean([v for _, v in curve[-task.last :]]))


def _generators() -> tuple[Any, ...]:
    """The process-wide random generators' states (Python's, NumPy's, torch's)."""
    import random

    import torch as th

    return random.getstate(), np.random.get_state(), th.get_rng_state()


def _set_generators(states: tuple[Any, ...]) -> None:
    import random

    import torch as th

    random.setstate(states[0])
    np.random.set_state(states[1])
    th.set_rng_state(states[2])


def _evaluation_at(evaluation: Any, step: int) -> float:
    """The mean greedy return the paper's callback recorded at ``step``."""
    results = dict(zip(evaluation.evaluations_timesteps, evaluation.evaluations_results))
    return float(np.mean(results[step]))


def count(study: optuna.Study, *states: TrialState) -> int:
    """Trials of ``study`` in any of ``states``, whichever worker ran them."""
    return len(study.get_trials(deepcopy=False, states=states))


def describe(trial: optuna.trial.FrozenTrial) -> str:
    """The live line of a finished trial: number, outcome, parameters, seconds."""
    params = " ".join(f"{k}={_short(v)}" for k, v in trial.params.items())
    seconds = trial.duration.total_seconds() if trial.duration else float("nan")
    if trial.state == TrialState.COMPLETE:
        outcome = f"value {trial.value:.3f}"
    elif trial.state == TrialState.PRUNED:
        step = trial.last_step
        outcome = f"pruned at step {step} (return {trial.intermediate_values[step]:.3f})" if step else "pruned"
    else:
        outcome = f"{trial.state.name.lower()}: {trial.user_attrs.get('error', 'see the log above')}"
    return f"trial {trial.number:>3}  {outcome}  | {params} | {seconds:.0f} s"


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def run_worker(study: optuna.Study, task: Task, n_trials: int, poll_seconds: float) -> None:
    """Run trials until the study has ``n_trials`` finished ones.

    A worker with no trial left to start waits while others run the last ones: one of those may
    belong to a killed worker, and is then failed by its missing heartbeat and queued again, for
    whichever worker looks first.
    """
    from tqdm import tqdm

    bar = tqdm(total=n_trials, initial=min(count(study, *FINISHED), n_trials), desc="trials", unit="trial",
               file=sys.stderr, dynamic_ncols=True, disable=not sys.stderr.isatty())  # fmt: skip
    mine: list[optuna.trial.FrozenTrial] = []

    def on_trial_end(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        mine.append(trial)
        tqdm.write(describe(trial))

    def objective(trial: optuna.Trial) -> float:
        try:
            return train_and_score(trial, task)
        except FAILURES as error:  # a diverged or impossible setting: the trial fails, the search goes on
            trial.set_user_attr("error", str(error).splitlines()[0])
            raise

    try:
        while True:
            optuna.storages.fail_stale_trials(study)  # a killed worker's trial: failed, and queued again
            finished, running = count(study, *FINISHED), count(study, TrialState.RUNNING)
            if finished >= n_trials:
                break
            if finished + running >= n_trials and not count(study, TrialState.WAITING):
                time.sleep(poll_seconds)
                continue
            study.optimize(objective, n_trials=1, catch=FAILURES, callbacks=[on_trial_end])
            _stop_after_repeated_failures(mine)
            bar.n = min(count(study, *FINISHED), n_trials)
            bar.refresh()
    finally:
        bar.close()


def _stop_after_repeated_failures(mine: list[optuna.trial.FrozenTrial]) -> None:
    recent = mine[-MAX_FAILURES_IN_A_ROW:]
    if len(recent) == MAX_FAILURES_IN_A_ROW and all("error" in t.user_attrs for t in recent):
        raise SystemExit(f"{len(recent)} trials in a row failed (last: {recent[-1].user_attrs['error']}); stopping")


def make_task(args: argparse.Namespace) -> Task:
    """Every argument checked, nothing written yet."""
    import ccfpg_envs
    from sb3_ccfpg import eval_interval, preset_for
    from sb3_ccfpg.experiment import runs

    if args.env not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {args.env!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    if args.algo not in registry.names():
        raise UsageError(f"unknown algo {args.algo!r}; expected one of {list(registry.names())}")
    for name, low in [*((n, 1) for n in POSITIVE), ("startup_trials", 0), ("prune_after", 0)]:
        value = getattr(args, name)
        if value is not None and value < low:
            raise UsageError(f"--{name.replace('_', '-')} must be >= {low}, got {value}")
    eval_every = args.eval_every or eval_interval(args.env)
    if args.timesteps < eval_every or args.timesteps % eval_every:
        raise UsageError(f"--timesteps {args.timesteps} must be a multiple of the evaluation interval ({eval_every})")
    if args.last > args.timesteps // eval_every:
        raise UsageError(f"--last {args.last} exceeds the {args.timesteps // eval_every} evaluations of a trial")
    try:
        fixed = runs.parse_overrides(args.set)
        if args.config:
            fixed = {**runs.read_yaml(Path(args.config), "--config"), **fixed}
        runs.check_settings(args.algo, fixed)
        overrides = runs.read_yaml(Path(args.space), "--space") if args.space else {}
    except runs.UsageError as error:
        raise UsageError(str(error)) from None
    # batch sizes count episodes where an off-policy algorithm trains the recurrent setup on whole episodes
    recurrent = (
        registry.get(args.algo).off_policy and fixed.get("policy", preset_for(args.env)["policy"]) == "RecurrentPolicy"
    )
    tune = [name for name in (args.tune or "").split(",") if name]
    missing = sorted(set(tune) - registry.get(args.algo).arguments)
    if missing:
        raise UsageError(f"--tune {','.join(missing)}: {args.algo} has no such parameter")
    try:
        space = search_space.build(args.algo, recurrent, tune, overrides, fixed)
        runs.algorithm_kwargs(args.algo, dict.fromkeys(space))
    except (ValueError, runs.UsageError) as error:
        raise UsageError(str(error)) from None
    if not space:
        raise UsageError("nothing to search: every parameter is fixed or dropped; check --set and --space")
    try:  # what only the constructor refuses (a policy or device name...) fails now, not in every trial
        registry.get(args.algo).make(args.env, seed=0, **fixed)
    except (TypeError, ValueError, RuntimeError, AssertionError) as error:
        raise UsageError(str(error).splitlines()[0]) from None
    return Task(
        args.env, args.algo, args.timesteps, eval_every, args.eval_episodes, args.seeds, args.last, fixed, space
    )


def make_pruner(args: argparse.Namespace, task: Task) -> optuna.pruners.BasePruner:
    """``--pruner``: nothing is pruned before ``--prune-after`` steps (default a quarter of the budget)."""
    prune_after = args.prune_after if args.prune_after is not None else task.timesteps // 4
    if args.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=args.startup_trials, n_warmup_steps=prune_after)
    if args.pruner == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=max(prune_after, task.eval_every))
    return optuna.pruners.NopPruner()


def make_sampler(args: argparse.Namespace, study_has_trials: bool) -> optuna.samplers.BaseSampler:
    """TPE seeded by ``--sampler-seed``. A worker joining a study that has trials, or any worker of
    a shared ``--storage``, adds its process id, so that concurrent workers do not draw the same
    random start-up points; one worker alone on a fresh embedded study is reproducible."""
    salt = os.getpid() if study_has_trials or args.storage else 0
    return optuna.samplers.TPESampler(seed=(args.sampler_seed + salt) % 2**32, constant_liar=True)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True)
    p.add_argument("--algo", default="ccfpg", help=f"one of {', '.join(registry.names())}")
    p.add_argument("--n-trials", type=int, default=40, help="the study's total number of trials")
    p.add_argument("--timesteps", type=int, default=200_000, help="env steps per trial (and seed)")
    p.add_argument("--eval-every", type=int, help="env steps between evaluations (default: the paper's)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--last", type=int, default=10, help="evaluations averaged into a trial's value")
    p.add_argument("--seeds", type=int, default=1, help="training seeds per trial (0..N-1), averaged")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fixed hyperparameter")
    p.add_argument("--config", help="a YAML of fixed hyperparameters")
    p.add_argument("--tune", help=f"also search these, comma-separated: {', '.join(search_space.OPTIONAL)}")
    p.add_argument("--space", help="a YAML that edits the search space (see tuning/space.py)")
    p.add_argument("--pruner", choices=("median", "halving", "none"), default="median")
    p.add_argument("--startup-trials", type=int, default=5, help="trials the median pruner never prunes")
    p.add_argument("--prune-after", type=int, help="env steps before any pruning (default: a quarter of the budget)")
    p.add_argument("--sampler-seed", type=int, default=0)
    p.add_argument("--storage", help="an Optuna RDB URL shared by workers (default: SQLite in --out-dir)")
    p.add_argument("--study-name", help="default: <env>__<algo>")
    p.add_argument("--out-dir", default="runs/tuning")
    p.add_argument("--heartbeat", type=int, default=60, help="seconds; a silent trial is failed after twice this")
    return p


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # one line per trial is ours, failures included
    # Heartbeats have been "experimental" since Optuna 2.8; the warning would repeat on every trial.
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    try:
        task = make_task(args)
        name = args.study_name or f"{task.env}__{task.algo}"
        url = studies.storage_url(args.storage, Path(args.out_dir) / "optuna.db")
        storage = studies.open_storage(url, heartbeat=args.heartbeat)
        has_trials = any(s.study_name == name and s.n_trials for s in optuna.get_all_study_summaries(storage))
        study = studies.open_study(storage, name, task.attrs(), make_sampler(args, has_trials), make_pruner(args, task))
    except (UsageError, studies.StorageError) as error:
        print(f"search.py: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"study {name} in {studies.shown(url)}: {task.algo} on {task.env}, {task.timesteps:,} steps x "
          f"{task.seeds} seed(s) per trial, searching {', '.join(task.space)}")  # fmt: skip
    start = time.perf_counter()
    try:
        run_worker(study, task, args.n_trials, poll_seconds=min(args.heartbeat, 10))
    except KeyboardInterrupt:
        print("\nstopped; the same command continues the study", file=sys.stderr)
        raise SystemExit(130) from None
    out = Path(args.out_dir) / name
    written = report.write_outputs(study, task.fixed, out, env=task.env, algo=task.algo)
    finished = count(study, *FINISHED)
    print(f"{finished} finished trials ({(time.perf_counter() - start) / 60:.1f} min in this worker)")
    best = report.best_trial(study)
    if best is None:
        print("no trial completed: nothing to recommend yet")
    else:
        params = " ".join(f"{k}={_short(v)}" for k, v in best.params.items())
        print(f"best value {best.value:.3f} (trial {best.number}): {params}")
    print(f"wrote {', '.join(str(p) for p in written)}")


if __name__ == "__main__":
    main()
