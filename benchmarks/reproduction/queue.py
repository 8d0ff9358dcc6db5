"""The grid's queue: cells as Optuna trials queued in advance, claimed atomically, kept alive by a heartbeat."""

from __future__ import annotations

import contextlib
import fnmatch
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import optuna
from optuna.storages import RDBStorage
from optuna.trial import TrialState

from reproduction.grid import Cell
from reproduction.runner import CellBusy, train_cell
from sb3_ccfpg.experiment import studies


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
        trials = self.study.get_trials(deepcopy=False)
        started = {_cell_key(t) for t in trials if t.state != TrialState.WAITING}
        waiting = [t for t in trials if t.state == TrialState.WAITING and self.matches(t)]
        # a cell queued again (a stopped worker's, with its checkpoints) first, then in queue order
        for frozen in sorted(waiting, key=lambda t: (_cell_key(t) not in started, t.number)):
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
    latest = _latest_trials(study)
    failed = [k for k, t in latest.items() if t.state == TrialState.FAIL and (errors or "error" not in t.user_attrs)]
    for key in failed:
        study.enqueue_trial({"cell": key}, skip_if_exists=False)
    return len(failed)


def work(
    study: optuna.Study,
    cells: list[Cell],
    runs: Path,
    published: Path | None = None,
    poll_seconds: float = 30,
    current: list[int | None] | None = None,
) -> list[str]:
    """Claim queued cells until none is left, waiting while others run (one may be a killed
    worker's, queued again once its heartbeat is stale).

    :param current: holds the number of the trial this worker is on, for :func:`main` to queue
        again when interrupted
    :return: the keys of the cells whose run failed in this worker
    """
    current = [None] if current is None else current
    failed: list[str] = []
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
        if trial.state == TrialState.FAIL and "error" in trial.user_attrs:
            failed.append(trial.params["cell"])  # an error comes only from a claimed cell's training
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
                return failed
            time.sleep(poll_seconds)
            continue
        if picky:
            picky.run(objective, catch, callbacks=[on_end])
        else:
            study.optimize(objective, n_trials=1, catch=catch, callbacks=[on_end])


def status(study: optuna.Study) -> str:
    """The queue's cells by the state of each one's latest trial (a cell stopped and queued again,
    or failed and retried, has several trials: it counts once, as it stands now)."""
    counts: dict[str, int] = {}
    for trial in _latest_trials(study).values():
        counts[trial.state.name.lower()] = counts.get(trial.state.name.lower(), 0) + 1
    cells = sum(counts.values())
    states = ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))
    return f"{cells} cell{'s' if cells != 1 else ''}: {states}" if cells else "no cells"


def _latest_trials(study: optuna.Study) -> dict[str, optuna.trial.FrozenTrial]:
    """Each cell's latest trial, by cell key (trials that claimed no cell left out)."""
    latest: dict[str, optuna.trial.FrozenTrial] = {}
    for trial in study.get_trials(deepcopy=False):
        key = _cell_key(trial)
        if key is not None and not trial.user_attrs.get("not_queued"):
            latest[key] = trial
    return latest
