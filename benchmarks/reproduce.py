"""The paper's comparison as one grid of ``ccfpg train`` runs, claimed from a shared queue.

    python benchmarks/reproduce.py --workers 2           # this machine's budget: 300k / 100k steps, 3 seeds
    python benchmarks/reproduce.py --budget paper        # the paper's 3M / 1.5M steps, 9 seeds
    python benchmarks/reproduce.py --storage postgresql://user@host/db   # on every machine of a pool
    python benchmarks/reproduce.py --only 'PredatorPrey-6/*'   # this worker takes only those cells
    python benchmarks/reproduce.py --publish             # results/: curves (CSV), figures and tables

The grid: CCFPG, CCFPG-concat and FACMAC on PredatorPrey-6, MultiAgentHalfCheetah-2x3 and -6x1,
and a message-dimension sweep on PredatorPrey-6 and -2x3 (the paper's Figures 7/8: CCFPG at this
machine's budget, CCFPG and CCFPG w/o attention at the paper's),
each over the budget's seeds (the algorithms: every one of ``sb3_ccfpg.registry``). Every cell is
an Optuna trial queued in advance in one study (the storage code the tuner uses too,
``sb3_ccfpg/experiment/studies.py``): a worker claims a queued trial atomically,
trains its run, and takes the next, so any number of workers on any number of machines share the
grid. A run that stops (Ctrl-C, a killed worker, the end of a session) keeps its checkpoints;
the cell goes back to the queue (at once on Ctrl-C or SIGTERM, after the heartbeat's grace period
when a worker is killed outright) and the next worker that takes it continues the run with ``--resume``, where
the runs folder is shared (locally, always).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fnmatch
import functools
import os
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import optuna
from optuna.storages import RDBStorage
from optuna.trial import TrialState

from sb3_ccfpg import registry
from sb3_ccfpg.experiment import studies

REPO_ROOT = Path(__file__).resolve().parents[1]
ALGOS = registry.names()
ENVS = ("PredatorPrey-6", "MultiAgentHalfCheetah-2x3", "MultiAgentHalfCheetah-6x1")
#: message-dimension sweep (section 5.3): D values per env, for CCFPG
SWEEP = {"PredatorPrey-6": (1, 2, 3, 6), "MultiAgentHalfCheetah-2x3": (1, 2, 3, 6)}
BUDGETS = {  # env steps per family, seeds, and the sweep's algorithms (the paper sweeps both with messages)
    "smoke": ({"PredatorPrey": 2_000, "MultiAgentHalfCheetah": 8_000}, (0,), ("ccfpg",)),
    "machine": ({"PredatorPrey": 300_000, "MultiAgentHalfCheetah": 100_000}, (0, 1, 2), ("ccfpg",)),
    "paper": (
        {"PredatorPrey": 3_000_000, "MultiAgentHalfCheetah": 1_500_000},
        tuple(range(9)),
        ("ccfpg", "ccfpg-concat"),
    ),
}
LAST = 10  # evaluations that make a run's final return, as ``ccfpg compare``
#: the ablation: CCFPG with each ingredient of the ``trainable`` recipe (``sb3_ccfpg/ccfpg/presets.yml``)
#: alone over the paper's settings, and the recipe whole; each arm's ``--set`` overrides
ABLATION = {  # in the order workers take them: the paper and the whole recipe first
    "paper": {},
    "trainable": {"recipe": "trainable"},
    "pre_tanh": {"pre_tanh_l2": 0.01, "action_l2": 0.0},
    "comm_eps": {"comm_adam_eps": 1e-08},
    "state_norm": {"mixer_state_norm": True},
    "td3": {"n_critics": 2, "policy_delay": 2, "target_noise": 0.2},
    "layer_norm": {"critic_layer_norm": True},
    "adam_eps": {"adam_eps": 1e-08},
}
ABLATION_ENVS = ("PredatorPrey-6", "MultiAgentHalfCheetah-2x3")
ABLATION_BUDGETS = {  # long enough to see the saturation and the messages, 2 seeds
    "smoke": ({"PredatorPrey": 2_000, "MultiAgentHalfCheetah": 8_000}, (0,)),
    # 52,000: a multiple of the 4,000-step evaluation interval, so a run's last evaluation is at its end
    "machine": ({"PredatorPrey": 100_000, "MultiAgentHalfCheetah": 52_000}, (0, 1)),
    "paper": ({"PredatorPrey": 1_000_000, "MultiAgentHalfCheetah": 500_000}, (0, 1, 2)),
}


@dataclass(frozen=True)
class Cell:
    """One run of the grid. ``message_dim`` is set for the sweep's runs only; ``part`` names the
    grid a run belongs to (``main``: the comparison with the paper's settings; ``recipe_<name>``:
    the comparison with a recipe; ``ablation_<arm>``) and ``settings`` are its ``--set`` overrides."""

    env: str
    algo: str
    seed: int
    timesteps: int
    message_dim: int | None = None
    part: str = "main"
    settings: tuple[tuple[str, object], ...] = ()

    @property
    def key(self) -> str:
        d = f"/D{self.message_dim}" if self.message_dim is not None else ""
        part = f"/{self.part}" if self.part != "main" else ""
        return f"{self.env}/{self.algo}{d}{part}/seed{self.seed}"

    @property
    def group(self) -> str:
        """Runs folder of its part of the grid: the comparison, one D of the sweep, a recipe or an arm."""
        return self.part if self.message_dim is None else f"message_dim_{self.message_dim}"

    def run_dir(self, runs: Path) -> Path:
        from sb3_ccfpg.experiment.runs import run_name

        return runs / self.group / run_name(self.env, self.algo, self.seed)


class NotQueued(Exception):
    """A trial that did not come from the queue asked for a cell."""


class QueueOnly(optuna.samplers.RandomSampler):
    """Cells come only from the queue (a queued trial's parameters are fixed, so a sampler is
    never asked): a trial started after the last cell was claimed gets no cell of its own."""

    def sample_independent(self, study, trial, param_name, param_distribution):
        raise NotQueued(param_name)


class ClaimMatching:
    """The queue as seen by a worker given ``--only``: it claims the first queued cell whose key
    matches the patterns and leaves the others queued, in their order, for other workers.

    Optuna's queue (``Study.ask``, ``Study.optimize``) pops the oldest waiting trial, with no
    filter. This claims through the storage's public API instead: the same atomic move of one
    waiting trial to running (``BaseStorage.set_trial_state_values``, which refuses a trial that
    another worker took first), on the matching trials only; the trial then runs as one of
    ``Study.ask``'s does, with this worker's heartbeat, and is finished with ``Study.tell``.

    :param storage: the study's storage (``studies.open_storage``), through which trials are claimed
    """

    def __init__(self, study: optuna.Study, patterns: str, storage: RDBStorage):
        self.study, self.storage, self.patterns = study, storage, patterns.split(",")

    def matches(self, trial: optuna.trial.FrozenTrial) -> bool:
        return matches_any(_cell_key(trial) or "", self.patterns)

    def ask(self) -> optuna.Trial | None:
        """The first waiting trial whose cell matches, now running for this worker (``None``: none is left)."""
        trial_id = self._claim()
        return None if trial_id is None else optuna.Trial(self.study, trial_id)

    def _claim(self) -> int | None:
        study_id = self.storage.get_study_id_from_name(self.study.study_name)
        for frozen in self.study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
            if not self.matches(frozen):
                continue
            trial_id = self.storage.get_trial_id_from_study_id_trial_number(study_id, frozen.number)
            try:
                if self.storage.set_trial_state_values(trial_id, TrialState.RUNNING):
                    return trial_id
            except optuna.exceptions.UpdateFinishedTrialError:  # another worker finished it meanwhile
                continue
        return None

    def run(self, objective, catch: tuple[type[Exception], ...], callbacks) -> None:
        """Claim one matching cell and run ``objective`` on it as ``Study.optimize`` runs a trial:
        a heartbeat while it runs, its value, pruning or failure told to the study, then
        ``callbacks``. ``KeyboardInterrupt`` fails the trial and goes on up, as in ``optimize``."""
        trial_id = self._claim()
        if trial_id is None:
            return
        trial, state, value = optuna.Trial(self.study, trial_id), TrialState.FAIL, None
        try:
            with _heartbeat(self.storage, trial_id):
                value, state = objective(trial), TrialState.COMPLETE
        except optuna.TrialPruned:
            state = TrialState.PRUNED
        except catch:  # the objective has said why; the trial fails and the worker goes on
            pass
        finally:
            frozen = self.study.tell(trial, value, state=state)
        for callback in callbacks:
            callback(self.study, frozen)


@contextlib.contextmanager
def _heartbeat(storage: RDBStorage, trial_id: int) -> Iterator[None]:
    """While open, the trial's heartbeat every interval of the storage, so that a killed worker's
    cell is failed and queued again as one run by ``Study.optimize`` would be."""
    interval = storage.get_heartbeat_interval()
    if not interval:
        yield
        return
    stopped = threading.Event()

    def beat() -> None:
        while True:
            storage.record_heartbeat(trial_id)
            if stopped.wait(interval):
                return

    beating = threading.Thread(target=beat, daemon=True)
    beating.start()
    try:
        yield
    finally:
        stopped.set()
        beating.join()


def matches_any(key: str, patterns: list[str]) -> bool:
    return any(fnmatch.fnmatchcase(key, pattern) for pattern in patterns)


def _cell_key(trial: optuna.trial.FrozenTrial) -> str | None:
    return trial.system_attrs.get("fixed_params", {}).get("cell")


def grid(budget: str, envs=ENVS, algos=ALGOS, seeds=None, sweep: bool = True) -> list[Cell]:
    """Every cell, in the order workers take them: the comparison task by task, then the sweep."""
    steps, default_seeds, sweep_algos = BUDGETS[budget]
    seeds = default_seeds if seeds is None else seeds
    cells = [Cell(e, a, s, steps[e.split("-")[0]]) for e in envs for s in seeds for a in algos]
    if sweep:
        from sb3_ccfpg import preset_for

        for env, dims in SWEEP.items():
            default = preset_for(env)["message_dim"]  # that run is the comparison's own
            for algo in (a for a in sweep_algos if a in algos and env in envs):
                cells += [Cell(env, algo, s, steps[env.split("-")[0]], d) for d in dims if d != default for s in seeds]
    return cells


def recipe_grid(budget: str, recipe: str, envs=ENVS, algos=ALGOS, seeds=None) -> list[Cell]:
    """The comparison with a named recipe instead of the paper's settings, every algorithm alike
    that takes recipes (FCMNet, trained with its authors' PPO settings, has none)."""
    takes = [a for a in algos if "recipe" in registry.get(a).arguments]
    return [
        Cell(c.env, c.algo, c.seed, c.timesteps, part=f"recipe_{recipe}", settings=(("recipe", recipe),))
        for c in grid(budget, envs, takes, seeds, sweep=False)
    ]


def ablation_grid(budget: str, envs=ABLATION_ENVS, seeds=None) -> list[Cell]:
    """CCFPG with each arm of :data:`ABLATION`: seed by seed, every task's arms before the next seed's,
    so that a grid stopped early has compared every arm on every task once."""
    steps, default_seeds = ABLATION_BUDGETS[budget]
    seeds = default_seeds if seeds is None else seeds
    ordered = sorted(envs, key=lambda e: not e.startswith("MultiAgentHalfCheetah"))
    return [
        Cell(env, "ccfpg", seed, steps[env.split("-")[0]], part=f"ablation_{arm}", settings=tuple(overrides.items()))
        for seed in seeds
        for env in ordered
        for arm, overrides in ABLATION.items()
    ]


def train_cell(cell: Cell, runs: Path, published: Path | None = None) -> float:
    """Train (or continue) the cell's run; its final return.

    :param published: a ``results/`` folder: a run finished and published there, with no copy of
        it in ``runs``, is taken as it is, so that a fresh clone does not train it again
    """
    from sb3_ccfpg.experiment import analysis
    from sb3_ccfpg.experiment.runs import UsageError

    run = cell.run_dir(runs)
    budget = _budget(run)
    if budget is not None and budget != cell.timesteps:
        raise RuntimeError(f"{run} was made for {budget:,} steps, not {cell.timesteps:,}; use another --runs-dir")
    if published is not None and not run.exists():
        earlier = cell.run_dir(published / "runs")
        if _budget(earlier) == cell.timesteps and _steps_done(earlier) >= cell.timesteps:
            print(f"{cell.key}: finished and published in {earlier}", flush=True)
            return float(analysis.load_run(earlier).curve[-LAST:].mean())
    if not _finished(run, cell.timesteps):
        with _exclusive(run):  # decided under the lock: another worker may be training this run
            training, start_step = _training(cell, run)
            with _timed(run, start_step):
                try:
                    training()
                except UsageError as error:
                    raise RuntimeError(f"{cell.key}: {error}") from None
    return float(analysis.load_run(run).curve[-LAST:].mean())


def _training(cell: Cell, run: Path) -> tuple[functools.partial[Path], int]:
    """What continues the run from its newest whole checkpoint, or starts it afresh when it has
    none (stopped before the first, or every one cut short), as ``ccfpg train`` would; and the
    step it starts from."""
    from sb3_ccfpg.experiment import runs

    resume_from = runs.resumable_checkpoint(run) if (run / runs.CONFIG).exists() else None
    if resume_from is not None:
        start_step = runs.checkpoint_step(resume_from)
        runs.trim_evaluations(run, start_step)  # as --resume does, now: the curve then shows this call's progress
        return functools.partial(runs.resume, run, cell.timesteps), start_step
    if run.exists():
        print(f"{cell.key}: no checkpoint to continue from in {run}; starting it again", flush=True)
        shutil.rmtree(run)
    settings = {"message_dim": cell.message_dim} if cell.message_dim is not None else {}
    settings.update(cell.settings)
    runs.check_settings(cell.algo, settings)
    config = runs.new_config(cell.env, cell.algo, cell.seed, timesteps=cell.timesteps, settings=settings)
    return functools.partial(runs.start, config, run.parent), 0


@contextlib.contextmanager
def _exclusive(run: Path):
    """Hold the run folder's lock while training it: two workers never write one run."""
    import fcntl

    run.parent.mkdir(parents=True, exist_ok=True)
    with open(run.parent / f".{run.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CellBusy(str(run)) from None
        yield


def _budget(run: Path) -> int | None:
    """The total steps a run was configured for (``None`` for no run)."""
    import yaml

    config = run / "config.yaml"
    return int(yaml.safe_load(config.read_text())["timesteps"]) if config.exists() else None


def _finished(run: Path, timesteps: int) -> bool:
    return (run / "model.zip").exists() and _steps_done(run) >= timesteps


def _steps_done(run: Path) -> int:
    """The step of the run's last whole evaluation (0 for none)."""
    path = run / "evaluations.csv"
    text = path.read_text() if path.exists() else ""
    lines = text.splitlines()[1:] if text.endswith("\n") else text.splitlines()[1:-1]  # a row mid-append: not yet
    return int(float(lines[-1].split(",", 1)[0])) if lines else 0


TIMING_HEADER = ["from_step", "to_step", "seconds", "machine"]


@contextlib.contextmanager
def _timed(run: Path, start_step: int, every: float = 60.0) -> Iterator[None]:
    """Time one training call in ``timing.csv`` (evaluations and checkpoints included).

    Its row is written when the call starts and rewritten every ``every`` seconds from a thread,
    not only at the end: a worker killed outright (SIGKILL) runs no ``finally``, and its call's
    time would be lost. It loses at most ``every`` seconds instead. Timing is best effort: a
    write that fails (a full disk) is reported and does not stop the training.

    :param run: the run folder (made here if it does not exist: ``ccfpg train`` accepts it empty)
    :param start_step: the step the call starts from (its checkpoint's, or 0)
    :param every: seconds between rewrites
    """
    run.mkdir(parents=True, exist_ok=True)
    path, start, host = run / "timing.csv", time.perf_counter(), machine()
    rows = _read_rows(path) if path.exists() else [TIMING_HEADER]
    index = len(rows)
    rows.append([])

    def write() -> None:
        reached = max(start_step, _steps_done(run))  # evaluations past start_step were trimmed: this call's
        rows[index] = [start_step, reached, f"{time.perf_counter() - start:.1f}", host]
        _write_rows(path, rows)

    stopped = threading.Event()

    def keep_writing() -> None:
        while not stopped.wait(every):
            write()

    write()
    writer = threading.Thread(target=keep_writing, daemon=True)
    writer.start()
    try:
        yield
    finally:  # an interrupted call's time counts too
        stopped.set()
        writer.join()
        write()


def _read_rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


def _write_rows(path: Path, rows: list[list]) -> None:
    """Replace ``path`` by ``rows`` whole, or leave it as it was: a kill mid-write keeps the last
    version. A failed write is a warning, not an error: the training it times goes on."""
    partial = path.with_name(path.name + ".partial")
    try:
        with partial.open("w", newline="") as f:
            csv.writer(f).writerows(rows)
        os.replace(partial, path)
    except OSError as error:
        partial.unlink(missing_ok=True)
        print(f"could not write {path} ({error}); this call's time is missing from it", file=sys.stderr)


def machine() -> str:
    # The CPU model too: two sessions' "vm" can be different hardware, twice as fast per run.
    return f"{platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, {_cpu_model()})"


def open_queue(url: str, name: str, cells: list[Cell], heartbeat: int) -> optuna.Study:
    """The study whose queued trials are the grid's cells (queued once, by the worker that creates it)."""
    import hashlib

    storage = studies.open_storage(url, heartbeat=heartbeat)
    keys = [c.key for c in cells]
    attrs = {"grid_cells": len(keys), "grid_sha1": hashlib.sha1("\n".join(keys).encode()).hexdigest()[:12]}
    try:
        study = optuna.create_study(storage=storage, study_name=name, direction="maximize", sampler=QueueOnly())
    except optuna.exceptions.DuplicatedStudyError:
        return _join_queue(storage, name, attrs)
    for key, value in attrs.items():
        study.set_user_attr(key, value)
    for cell in cells:
        study.enqueue_trial({"cell": cell.key}, skip_if_exists=False)
    study.set_user_attr("queued", True)
    return study


def _join_queue(storage, name: str, attrs: dict) -> optuna.Study:
    study = studies.open_study(storage, name, attrs, sampler=QueueOnly())
    for _ in range(60):  # the creating worker may still be queueing
        if study.user_attrs.get("queued"):
            return study
        time.sleep(1)
    raise studies.StorageError(f"study {name!r} exists but its grid was never queued; pick another --study-name")


def requeue_trial(study: optuna.Study, number: int | None) -> None:
    """Queue again the cell of trial ``number`` (this worker's, interrupted)."""
    if number is None:
        return
    key = _cell_key(study.get_trials(deepcopy=False)[number])
    if key is not None:
        study.enqueue_trial({"cell": key}, skip_if_exists=False)


def requeue_failed(study: optuna.Study, errors: bool = True) -> int:
    """Queue again the cells whose latest trial failed (not those already queued again).

    :param errors: also those that failed with an error (else only interrupted ones)
    """
    latest: dict[str, optuna.trial.FrozenTrial] = {}
    for trial in study.get_trials(deepcopy=False):
        key = _cell_key(trial)
        if key is not None:
            latest[key] = trial
    failed = [k for k, t in latest.items() if t.state == TrialState.FAIL and (errors or "error" not in t.user_attrs)]
    for key in failed:
        study.enqueue_trial({"cell": key}, skip_if_exists=False)
    return len(failed)


class CellBusy(Exception):
    """Another worker holds the cell's run folder (a cell queued twice): this trial stands down."""


def work(
    study: optuna.Study,
    cells: list[Cell],
    runs: Path,
    published: Path | None = None,
    poll_seconds: float = 30,
    current: list[int | None] | None = None,
) -> None:
    """Claim queued cells until none is left, waiting while others run (one may be a killed
    worker's, queued again once its heartbeat is stale).

    :param current: holds the number of the trial this worker is on, for :func:`main` to queue
        again when interrupted
    """
    current = [None] if current is None else current
    by_key = {cell.key: cell for cell in cells}

    def objective(trial: optuna.Trial) -> float:
        try:
            cell = by_key[trial.suggest_categorical("cell", list(by_key))]
        except NotQueued:  # the queue emptied between our look and our claim
            trial.set_user_attr("not_queued", True)
            raise optuna.TrialPruned("nothing left in the queue") from None
        current[0] = trial.number
        print(f"[{time.strftime('%H:%M:%S')}] trial {trial.number}: {cell.key} ({cell.timesteps:,} steps)", flush=True)
        try:
            return train_cell(cell, runs, published)
        except CellBusy:
            trial.set_user_attr("not_queued", True)
            raise optuna.TrialPruned(f"{cell.key} is being trained by another worker") from None
        except (RuntimeError, FloatingPointError, ValueError) as error:
            trial.set_user_attr("error", str(error).splitlines()[0])
            print(f"trial {trial.number}: {cell.key} failed: {error}", file=sys.stderr, flush=True)
            raise

    def on_end(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        current[0] = None
        if not trial.user_attrs.get("not_queued"):
            outcome = f"final return {trial.value:.2f}" if trial.value is not None else trial.state.name.lower()
            print(f"[{time.strftime('%H:%M:%S')}] trial {trial.number}: {outcome}", flush=True)

    picky = study if isinstance(study, ClaimMatching) else None
    study = picky.study if picky else study
    mine = picky.matches if picky else (lambda trial: True)
    catch = (RuntimeError, FloatingPointError, ValueError)
    while True:
        optuna.storages.fail_stale_trials(study)  # a killed worker's cell goes back to the queue
        if not [t for t in study.get_trials(deepcopy=False, states=(TrialState.WAITING,)) if mine(t)]:
            if not [t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)) if mine(t)]:
                return
            time.sleep(poll_seconds)
            continue
        if picky:
            picky.run(objective, catch, callbacks=[on_end])
        else:
            study.optimize(objective, n_trials=1, catch=catch, callbacks=[on_end])


def status(study: optuna.Study) -> str:
    counts: dict[str, int] = {}
    for trial in study.get_trials(deepcopy=False):
        if not trial.user_attrs.get("not_queued"):
            counts[trial.state.name.lower()] = counts.get(trial.state.name.lower(), 0) + 1
    return ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))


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
    (published runs keep only CSVs, so a part trained elsewhere keeps the frames published then)."""
    from PIL import Image

    from sb3_ccfpg.experiment import analysis

    for part in [runs / "main", *sorted(runs.glob("recipe_*"))]:
        found = [analysis.load_run(c.parent) for c in sorted(part.glob("MultiAgentHalfCheetah*/config.yaml"))]
        found = [r for r in found if _finished(r.path, int(r.config["timesteps"]))]
        for (env, label), run in sorted(analysis.best_runs(found, last=LAST).items()):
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
    for recipe_runs in sorted((results / "runs").glob("recipe_*")):
        out = results / recipe_runs.name
        ccfpg(["compare", str(recipe_runs), "--out", str(out)])
        write_verdicts([recipe_runs], CLAIMS, out)
        write_reliable([recipe_runs], CLAIMS, out)
    write_recipe_verdicts(results)
    report_ablation(results)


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
        + "Arms (`ABLATION` in `benchmarks/reproduce.py`): "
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


#: the paper's claims (section 5) that this grid can test; who learns faster is the mean over a run's curve
CLAIMS = [
    ("CCFPG > CCFPG w/o attention (Table 2)", "PredatorPrey-6", "ccfpg", "ccfpg-concat", "final"),
    ("CCFPG w/o attention > FACMAC (Table 2)", "PredatorPrey-6", "ccfpg-concat", "facmac", "final"),
    ("CCFPG > FACMAC (Table 2)", "PredatorPrey-6", "ccfpg", "facmac", "final"),
    ("CCFPG learns faster than FACMAC before 1M steps (Figure 5)", "MultiAgentHalfCheetah-2x3", "ccfpg", "facmac",
     "auc", 1_000_000),
    ("CCFPG learns faster than CCFPG w/o attention before 1M steps (Figure 5)", "MultiAgentHalfCheetah-2x3", "ccfpg",
     "ccfpg-concat", "auc", 1_000_000),
    ("CCFPG > FACMAC (Table 3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "facmac", "final"),
    ("CCFPG > FACMAC, 486 vs 72 (Table 3)", "MultiAgentHalfCheetah-6x1", "ccfpg", "facmac", "final"),
    ("CCFPG > CCFPG w/o attention (Table 3)", "MultiAgentHalfCheetah-6x1", "ccfpg", "ccfpg-concat", "final"),
    ("CCFPG > G2ANet (Table 2)", "PredatorPrey-6", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 2)", "PredatorPrey-6", "ccfpg", "fcmnet", "final"),
    ("CCFPG > G2ANet (Table 3, 2x3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 3, 2x3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "fcmnet", "final"),
    ("CCFPG > G2ANet (Table 3, 6x1)", "MultiAgentHalfCheetah-6x1", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 3, 6x1)", "MultiAgentHalfCheetah-6x1", "ccfpg", "fcmnet", "final"),
]  # fmt: skip


#: section 5.3 on CCFPG's message dimension D (the sweep's runs are labelled by D). Figure 8: on
#: HalfCheetah a large D gives lower, unstable returns. Figure 7: on predator-prey CCFPG does as well
#: with a low D as with a high one, so there the paper expects "D = 6 > D = 1" not to be supported.
SWEEP_CLAIMS = [
    ("a large D does worse (Figure 8): D = 1 > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=1)", "ccfpg (D=6)"),
    ("a large D does worse (Figure 8): D = 2 > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=2)", "ccfpg (D=6)"),
    ("a large D does worse (Figure 8): D = 3 (preset) > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=3)",
     "ccfpg (D=6)"),
    ("D = 6 > D = 1 (Figure 7: similar, the paper expects no support)", "PredatorPrey-6", "ccfpg (D=6)",
     "ccfpg (D=1)"),
    ("D = 6 > D = 2 (preset; Figure 7: similar, the paper expects no support)", "PredatorPrey-6", "ccfpg (D=6)",
     "ccfpg (D=2)"),
]  # fmt: skip


#: Tables 2 and 3 (mean ± standard error over 9 seeds at 3M / 1.5M steps) and Table 4 (bootstrap mean)
PAPER = {
    ("PredatorPrey-6", "facmac"): (211.58, 40.79, 140),
    ("PredatorPrey-6", "ccfpg-concat"): (241.56, 46.47, 160),
    ("PredatorPrey-6", "ccfpg"): (256.17, 40.29, 176),
    ("MultiAgentHalfCheetah-2x3", "facmac"): (3049.05, 728.11, 2274),
    ("MultiAgentHalfCheetah-2x3", "ccfpg-concat"): (3122.09, 186.62, 2082),
    ("MultiAgentHalfCheetah-2x3", "ccfpg"): (3147.42, 313.99, 2433),
    ("MultiAgentHalfCheetah-6x1", "facmac"): (72.37, 129.53, 45),
    ("MultiAgentHalfCheetah-6x1", "ccfpg-concat"): (275.97, 228.49, 135),
    ("MultiAgentHalfCheetah-6x1", "ccfpg"): (486.46, 558.32, 281),
    ("PredatorPrey-6", "g2anet"): (7.27, 2.64, 11),
    ("MultiAgentHalfCheetah-2x3", "g2anet"): (831.64, 536.04, 749),
    ("MultiAgentHalfCheetah-6x1", "g2anet"): (-73.65, 79.58, -64),
    ("PredatorPrey-6", "fcmnet"): (9.40, 0.65, 9),
    ("MultiAgentHalfCheetah-2x3", "fcmnet"): (-630.77, 87.24, -605),
    ("MultiAgentHalfCheetah-6x1", "fcmnet"): (-681.02, 171.68, -611),
}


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
    root = Path(__file__).resolve().parents[1]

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


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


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


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", choices=list(BUDGETS), default="machine")
    p.add_argument("--envs", default=",".join(ENVS), help="comma-separated subset of the grid's envs")
    p.add_argument("--algos", default=",".join(ALGOS), help="comma-separated subset of the algorithms")
    p.add_argument("--seeds", help="override the budget's seeds: 0-2 or 0,3,5")
    p.add_argument("--no-sweep", action="store_true", help="leave out the message-dimension sweep")
    p.add_argument(
        "--recipe",
        default="paper",
        help="the comparison with this recipe of sb3_ccfpg/ccfpg/presets.yml "
        "(default paper: the paper's settings, with the sweep; another recipe: no sweep)",
    )
    p.add_argument("--ablation", action="store_true", help="the ablation grid instead of the comparison: CCFPG "
                   "with each ingredient of the trainable recipe alone, and all of them (ABLATION)")  # fmt: skip
    p.add_argument("--runs-dir", help="where runs train (default runs/reproduce[-<budget>]; share it between machines)")
    p.add_argument("--storage", help="an Optuna RDB URL shared by workers (default: SQLite in --runs-dir)")
    p.add_argument("--study-name", help="default: reproduce-<budget>")
    p.add_argument("--heartbeat", type=int, default=60)
    p.add_argument("--workers", type=int, default=1, help="worker processes to start on this machine")
    p.add_argument("--retry-failed", action="store_true", help="queue again the cells whose run failed")
    p.add_argument("--only", metavar="PATTERNS", help="claim only the queued cells matching one of these "
                   "comma-separated shell patterns ('*' matches '/' too; --list shows the keys), e.g. "
                   "'PredatorPrey-6/facmac/*,PredatorPrey-6/ccfpg-concat/*'; the others stay queued")  # fmt: skip
    p.add_argument("--list", action="store_true", help="print the grid and the queue's state, train nothing")
    p.add_argument("--publish", action="store_true", help="copy the runs' curves to --results and make the report")
    p.add_argument("--report", action="store_true", help="only remake the report from the CSVs in --results")
    p.add_argument("--results", help="where --publish writes (default the repository's results[-<budget>]/)")
    return p


def main(argv: list[str] | None = None) -> None:
    from sb3_ccfpg.cli import parse_seeds
    from sb3_ccfpg.experiment.runs import UsageError

    args = parser().parse_args(argv)
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # a failed cell is reported in one line, by us
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # heartbeats, every trial
    # each budget has folders of its own, so that no run or table mixes two budgets
    suffix = "" if args.budget == "machine" else f"-{args.budget}"
    runs = Path(args.runs_dir or f"runs/reproduce{suffix}")
    results = Path(args.results or REPO_ROOT / f"results{suffix}")
    if args.publish or args.report:
        publish(runs, results) if args.publish else report(results)
        return
    try:
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1, got {args.workers}")
        envs, algos = _subset(args.envs, ENVS, "--envs"), _subset(args.algos, ALGOS, "--algos")
        seeds = tuple(parse_seeds(args.seeds)) if args.seeds else None
        cells, name = _cells_and_study(args, envs, algos, seeds)
        if args.list:
            for cell in cells:
                print(cell.key, f"{cell.timesteps:,} steps", cell.run_dir(runs))
        if args.storage:
            studies.check_url(args.storage)
        url = studies.storage_url(args.storage, runs / "optuna.db")
        study = open_queue(url, name, cells, args.heartbeat)
        if args.only is not None:
            if not [c for c in cells if matches_any(c.key, args.only.split(","))]:
                raise UsageError(f"--only {args.only!r} matches no cell of this grid; --list shows their keys")
            study = ClaimMatching(study, args.only, studies.open_storage(url, heartbeat=args.heartbeat))
    except (UsageError, studies.StorageError) as error:
        print(f"reproduce.py: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    queue = study.study if isinstance(study, ClaimMatching) else study
    if args.list:
        print(f"queue {name} in {studies.shown(url)}: {status(queue)}")
        return
    if args.retry_failed:
        print(f"queued {requeue_failed(queue)} failed cells again")
    if args.workers > 1:
        raise SystemExit(spawn_workers(args.workers, argv if argv is not None else sys.argv[1:]))
    runs.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/reproduce.py", *(argv if argv is not None else sys.argv[1:])])
    with (runs / "commands.log").open("a") as log:
        log.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {machine()} [{code_version()}; {versions()}]: {command}\n")
    current: list[int | None] = [None]
    with _stop_on_signals():
        try:
            work(study, cells, runs, results, poll_seconds=min(args.heartbeat, 30), current=current)
        except KeyboardInterrupt:  # Optuna marks this worker's trial failed: queue its cell again, checkpoints kept
            held = "its cell is queued again" if current[0] is not None else "it held no cell"
            requeue_trial(queue, current[0])
            print(f"\nworker stopped ({held}); the same command continues the grid", file=sys.stderr)
            raise SystemExit(130) from None
    print(f"queue {name}: {status(queue)}")


def _cells_and_study(args: argparse.Namespace, envs, algos, seeds) -> tuple[list[Cell], str]:
    """The grid the arguments choose and its queue's study name (each part of the grid has its own)."""
    from sb3_ccfpg.ccfpg.presets import recipe_names
    from sb3_ccfpg.experiment.runs import UsageError

    if args.ablation:
        if args.recipe != "paper":
            raise UsageError("--ablation has arms of its own (ABLATION in benchmarks/reproduce.py); drop --recipe")
        chosen = tuple(e for e in envs if e in ABLATION_ENVS) if args.envs != ",".join(ENVS) else ABLATION_ENVS
        return ablation_grid(args.budget, chosen, seeds), args.study_name or f"ablation-{args.budget}"
    if args.recipe not in recipe_names():
        raise UsageError(f"--recipe must be one of {recipe_names()}, got {args.recipe!r}")
    if args.recipe == "paper":
        cells = grid(args.budget, envs, algos, seeds, sweep=not args.no_sweep)
        return cells, args.study_name or f"reproduce-{args.budget}"
    cells = recipe_grid(args.budget, args.recipe, envs, algos, seeds)
    return cells, args.study_name or f"reproduce-{args.budget}-{args.recipe}"


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """While open, SIGTERM (``kill``, a scheduler, the end of a session) stops a worker as Ctrl-C
    does: its cell is queued again at once and its call's time written. A worker started alone in
    the background (``nohup ... &``) inherits SIGINT ignored and takes it back, so ``kill -INT``
    stops it too. After the first signal both are ignored until the context closes, so that a
    second one (a signal to the whole process group reaches a worker twice through
    ``--workers``) cannot cut the requeueing short."""

    def stop(_signum: int, _frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, stop), signal.signal(signal.SIGINT, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before[0])
        signal.signal(signal.SIGINT, before[1])


def spawn_workers(n: int, argv: list[str]) -> int:
    """``n`` worker processes on this machine's queue, one per core (torch uses one thread each);
    the exit code is the worst of theirs."""
    alone = [a for i, a in enumerate(argv) if a != "--workers" and (i == 0 or argv[i - 1] != "--workers")]
    alone = [a for a in alone if not a.startswith("--workers=")]
    workers: list[subprocess.Popen] = []
    stopping = threading.Event()

    def forward(_signum: int, _frame: object) -> None:  # each worker stops as it does alone, then we return
        stopping.set()
        for worker in workers:
            worker.terminate()

    # Ctrl-C reaches the workers by itself; `kill` of this process, SIGTERM or SIGINT, does not
    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    for _ in range(n):
        if not stopping.is_set():
            workers.append(subprocess.Popen([sys.executable, __file__, *alone]))
    return max((worker.wait() for worker in workers), default=130)


def _subset(text: str, allowed: tuple[str, ...], flag: str) -> tuple[str, ...]:
    from sb3_ccfpg.experiment.runs import UsageError

    chosen = tuple(x for x in text.split(",") if x)
    unknown = [x for x in chosen if x not in allowed]
    if unknown or not chosen:
        raise UsageError(f"{flag}: expected a comma-separated subset of {list(allowed)}, got {text!r}")
    return chosen


if __name__ == "__main__":
    main()
