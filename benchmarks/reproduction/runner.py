"""Training one cell: its run folder locked, resumed from its checkpoint, its wall-clock timed."""

from __future__ import annotations

import contextlib
import csv
import functools
import os
import platform
import shutil
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from reproduction.grid import LAST, Cell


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
    earlier = _published_instead(cell, runs, published)
    if earlier is not None:
        print(f"{cell.key}: finished and published in {earlier}", flush=True)
        return float(analysis.load_run(earlier).curve[-LAST:].mean())
    if not _finished(run, cell.timesteps):
        with _exclusive(run):  # decided under the lock: another worker may be training this run
            try:  # a refused setting or run folder fails this cell, and the worker takes the next
                training, start_step = _training(cell, run)
                with _timed(run, start_step):
                    training()
            except UsageError as error:
                raise RuntimeError(f"{cell.key}: {error}") from None
    return float(analysis.load_run(run).curve[-LAST:].mean())


def progress(cell: Cell, runs: Path, published: Path | None = None) -> str:
    """Where the cell's run stands, in words: finished (here, or published in ``published``, which
    a worker then takes as done), trained so far, or not started."""
    run = cell.run_dir(runs)
    budget = _budget(run)
    if budget is not None and budget != cell.timesteps:  # a worker refuses it (train_cell)
        return f"made for {budget:,} steps, not {cell.timesteps:,}"
    if _finished(run, cell.timesteps):
        return "finished"
    if _published_instead(cell, runs, published) is not None:
        return "finished, published"
    done = _steps_done(run)
    return f"{done:,} steps so far" if done else "not started"


def _published_instead(cell: Cell, runs: Path, published: Path | None) -> Path | None:
    """The cell's run finished and published in ``published``, where ``runs`` has no copy of it."""
    if published is None or cell.run_dir(runs).exists():
        return None
    earlier = cell.run_dir(published / "runs")
    return earlier if _budget(earlier) == cell.timesteps and _steps_done(earlier) >= cell.timesteps else None


def _training(cell: Cell, run: Path) -> tuple[functools.partial[Path], int]:
    """What continues the run from its newest whole checkpoint, or starts it afresh when it has
    none (stopped before the first, or every one cut short), as ``ccfpg train`` would; and the
    step it starts from."""
    from sb3_ccfpg.experiment import runs

    settings = {"message_dim": cell.message_dim} if cell.message_dim is not None else {}
    settings.update(cell.settings)
    runs.check_settings(cell.algo, settings)  # before anything of a stopped run is removed
    resume_from = runs.resumable_checkpoint(run) if (run / runs.CONFIG).exists() else None
    if resume_from is not None:
        start_step = runs.checkpoint_step(resume_from)
        runs.trim_evaluations(run, start_step)  # as --resume does, now: the curve then shows this call's progress
        return functools.partial(runs.resume, run, cell.timesteps), start_step
    if run.exists():
        print(f"{cell.key}: no checkpoint to continue from in {run}; starting it again", flush=True)
        timing = run / "timing.csv"
        spent = timing.read_text() if timing.exists() else None  # the stopped calls' time counts too
        shutil.rmtree(run)
        if spent:
            run.mkdir(parents=True)
            timing.write_text(spent)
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


class CellBusy(Exception):
    """Another worker holds the cell's run folder (a cell queued twice): this trial stands down."""


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
