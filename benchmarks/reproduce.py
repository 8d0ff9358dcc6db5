"""The paper's comparison as one grid of ``ccfpg train`` runs, claimed from a shared queue.

    python benchmarks/reproduce.py --workers 2           # this machine's budget: 300k / 100k steps, 3 seeds
    python benchmarks/reproduce.py --budget paper        # the paper's 3M / 1.5M steps, 9 seeds
    python benchmarks/reproduce.py --storage postgresql://user@host/db   # on every machine of a pool
    python benchmarks/reproduce.py --only 'PredatorPrey-6/*'   # this worker takes only those cells
    python benchmarks/reproduce.py --publish             # results/: curves (CSV), figures and tables

The grid: every algorithm of this package (CCFPG, CCFPG w/o attention, FACMAC, G2ANet, FCMNet) on
PredatorPrey-6, MultiAgentHalfCheetah-2x3 and -6x1,
and a message-dimension sweep on PredatorPrey-6 and -2x3 (the paper's Figures 7/8: CCFPG at this
machine's budget, CCFPG and CCFPG w/o attention at the paper's),
each over the budget's seeds (the algorithms: ``sb3_ccfpg.registry.own_names()``, so that another
package's registered algorithm never changes the paper's comparison). Every cell is
an Optuna trial queued in advance in one study (the storage code the tuner uses too,
``sb3_ccfpg/experiment/studies.py``): a worker claims a queued trial atomically,
trains its run, and takes the next, so any number of workers on any number of machines share the
grid. A run that stops (Ctrl-C, a killed worker, the end of a session) keeps its checkpoints;
the cell goes back to the queue (at once on Ctrl-C or SIGTERM, after the heartbeat's grace period
when a worker is killed outright) and the next worker that takes it continues the run with ``--resume``, where
the runs folder is shared (locally, always).

This file is the command; ``reproduction/`` holds the rest by responsibility: ``grid.py`` (the
cells of each grid), ``queue.py`` (the shared queue), ``runner.py`` (training one cell: locking,
resuming, timing), ``paper.py`` (the claims and the paper's numbers), ``publishing.py``
(``results/``).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import optuna
from reproduction.grid import ABLATION_ENVS, ALGOS, BUDGETS, ENVS, REPO_ROOT, Cell, ablation_grid, grid, recipe_grid
from reproduction.publishing import code_version, publish, report, versions
from reproduction.queue import ClaimMatching, matches_any, open_queue, requeue_failed, requeue_trial, status, work
from reproduction.runner import machine, progress

from sb3_ccfpg.experiment import studies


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
        if args.publish and not runs.is_dir():  # a mistyped or relative --runs-dir would publish nothing
            print(f"reproduce.py: no runs folder {runs.resolve()}; pass the grid's --runs-dir", file=sys.stderr)
            raise SystemExit(2)
        publish(runs, results) if args.publish else report(results)
        return
    try:
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1, got {args.workers}")
        envs, algos = _subset(args.envs, ENVS, "--envs"), _subset(args.algos, ALGOS, "--algos")
        seeds = tuple(parse_seeds(args.seeds)) if args.seeds else None
        cells, name = _cells_and_study(args, envs, algos, seeds)
        if not cells:
            tasks = list(ABLATION_ENVS)
            raise UsageError(f"this grid has no cell for --envs {args.envs} (the ablation's tasks: {tasks})")
        if args.only is not None and not [c for c in cells if matches_any(c.key, args.only.split(","))]:
            raise UsageError(f"--only {args.only!r} matches no cell of this grid; --list shows their keys")
        if args.storage:
            studies.check_url(args.storage)
        url = studies.storage_url(args.storage, runs / "optuna.db")
        if args.list:  # reads the queue where there is one; queues nothing
            for cell in cells:
                print(cell.key, f"{cell.timesteps:,} steps", cell.run_dir(runs), f"({progress(cell, runs, results)})")
            queued = _existing_study(url, name)
            print(f"queue {name} in {studies.shown(url)}: {status(queued) if queued else 'not queued yet'}")
            return
        # every worker claims as ClaimMatching does: its cells (all of them without --only), a cell
        # queued again by a stopped worker before the others
        queued = open_queue(url, name, cells, args.heartbeat)
        study = ClaimMatching(queued, args.only or "*", studies.open_storage(url, heartbeat=args.heartbeat))
    except (UsageError, studies.StorageError) as error:
        print(f"reproduce.py: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    queue = study.study if isinstance(study, ClaimMatching) else study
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
            failed = work(study, cells, runs, results, poll_seconds=min(args.heartbeat, 30), current=current)
        except KeyboardInterrupt:  # Optuna marks this worker's trial failed: queue its cell again, checkpoints kept
            held = "its cell is queued again" if current[0] is not None else "it held no cell"
            requeue_trial(queue, current[0])
            print(f"\nworker stopped ({held}); the same command continues the grid", file=sys.stderr)
            raise SystemExit(130) from None
    print(f"queue {name}: {status(queue)}")
    if failed:
        cells_failed = f"{len(failed)} cell{'s' if len(failed) > 1 else ''} failed here"
        print(f"reproduce.py: {cells_failed} ({', '.join(failed)}); each one's error is above, "
              "and --retry-failed queues them again", file=sys.stderr)  # fmt: skip
        raise SystemExit(1)


def _existing_study(url: str, name: str) -> optuna.Study | None:
    """The study ``name`` where its storage holds it, creating neither the storage nor the study."""
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
        return None
    storage = studies.open_storage(url)
    return optuna.load_study(study_name=name, storage=storage) if name in optuna.get_all_study_names(storage) else None


def _cells_and_study(args: argparse.Namespace, envs, algos, seeds) -> tuple[list[Cell], str]:
    """The grid the arguments choose and its queue's study name (each part of the grid has its own)."""
    from sb3_ccfpg.ccfpg.presets import recipe_names
    from sb3_ccfpg.experiment.runs import UsageError

    if args.ablation:
        if args.recipe != "paper":
            raise UsageError("--ablation has arms of its own (ABLATION in reproduction/grid.py); drop --recipe")
        given = {"--algos": args.algos != ",".join(ALGOS), "--no-sweep": args.no_sweep}
        ignored = [flag for flag, on in given.items() if on]
        if ignored:
            raise UsageError(
                f"--ablation trains CCFPG's arms (ABLATION in reproduction/grid.py); drop {' and '.join(ignored)}"
            )
        chosen = tuple(e for e in envs if e in ABLATION_ENVS) if args.envs != ",".join(ENVS) else ABLATION_ENVS
        return ablation_grid(args.budget, chosen, seeds), args.study_name or f"ablation-{args.budget}"
    if args.recipe not in recipe_names():
        raise UsageError(f"--recipe must be one of {recipe_names()}, got {args.recipe!r}")
    if args.recipe == "paper":
        cells = grid(args.budget, envs, algos, seeds, sweep=not args.no_sweep)
        return cells, args.study_name or f"reproduce-{args.budget}"
    cells = recipe_grid(args.budget, args.recipe, envs, algos, seeds)
    if not cells:
        raise UsageError(
            f"--recipe {args.recipe} trains none of {list(algos)}: FCMNet takes no recipe, and an algorithm that "
            "trains with it as with an earlier recipe is that recipe's grid's (recipe_home in reproduction/grid.py)"
        )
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
