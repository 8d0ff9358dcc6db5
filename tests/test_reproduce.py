"""``benchmarks/reproduce.py``: the grid, its shared queue, resuming a stopped cell, publishing."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import optuna
import pandas as pd
import pytest
import torch as th
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

from reproduction import grid, paper, publishing, queue, runner, targets  # noqa: E402

from sb3_ccfpg.cli import main as ccfpg  # noqa: E402
from sb3_ccfpg.experiment import analysis, studies  # noqa: E402

REPRODUCE = [sys.executable, str(REPO_ROOT / "benchmarks" / "reproduce.py")]


def test_the_grid_is_the_papers_comparison_and_sweep_at_each_budget():
    cells = grid.grid("machine")
    keys = [c.key for c in cells]
    assert len(keys) == len(set(keys))
    main = [c for c in cells if c.message_dim is None]
    assert {(c.env, c.algo) for c in main} == {(e, a) for e in grid.ENVS for a in grid.ALGOS}
    assert set(grid.ALGOS) == {"ccfpg", "ccfpg-concat", "facmac", "g2anet", "fcmnet"}
    assert {c.seed for c in main} == {0, 1, 2} and len(main) == 3 * 3 * 5
    assert {c.timesteps for c in main if c.env == "PredatorPrey-6"} == {300_000}
    assert {c.timesteps for c in main if c.env.startswith("MultiAgentHalfCheetah")} == {100_000}
    sweep = {(c.env, c.message_dim) for c in cells if c.message_dim is not None}
    # the preset's own D (2 on predator-prey, 3 on HalfCheetah) is the comparison's CCFPG run
    assert sweep == {("PredatorPrey-6", d) for d in (1, 3, 6)} | {("MultiAgentHalfCheetah-2x3", d) for d in (1, 2, 6)}
    assert all(c.algo == "ccfpg" for c in cells if c.message_dim is not None)
    paper_sweep = {c.algo for c in grid.grid("paper") if c.message_dim is not None}
    assert paper_sweep == {"ccfpg", "ccfpg-concat"}  # Figures 7/8 sweep both methods with messages
    paper = grid.grid("paper", sweep=False)
    assert {c.seed for c in paper} == set(range(9)) and len(paper) == 9 * 3 * 5
    assert {c.timesteps for c in paper} == {3_000_000, 1_500_000}
    assert [c.env for c in cells[:15]] == ["PredatorPrey-6"] * 15  # one task's comparison completes first
    # the comparison keeps the paper's settings where a task's default recipe is another
    assert {(c.algo, c.settings) for c in cells if c.env == "MultiAgentHalfCheetah-2x3"} == {
        *((a, (("recipe", "paper"),)) for a in ("ccfpg", "ccfpg-concat", "facmac", "g2anet")),
        ("fcmnet", ()),
    }
    # a recipe is given to every algorithm that takes one: FCMNet trains with its authors' settings
    trainable = grid.recipe_grid("machine", "trainable")
    assert {c.algo for c in trainable} == {"ccfpg", "ccfpg-concat", "facmac", "g2anet"} and len(trainable) == 36


def test_cells_are_queued_once_and_claimed_once(tmp_path):
    cells = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("ccfpg", "facmac"), sweep=False)
    url = f"sqlite:///{tmp_path / 'q.db'}"
    study = queue.open_queue(url, "q", cells, heartbeat=5)
    again = queue.open_queue(url, "q", cells, heartbeat=5)  # a second worker joins, queues nothing
    assert len(again.trials) == 2 and {t.state for t in study.trials} == {optuna.trial.TrialState.WAITING}
    with pytest.raises(studies.StorageError, match="other settings"):
        queue.open_queue(url, "q", cells[:1], heartbeat=5)


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_only_claims_the_matching_cells_and_leaves_the_rest_queued_in_order(tmp_path):
    cells = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("ccfpg", "ccfpg-concat", "facmac"), sweep=False)
    url = f"sqlite:///{tmp_path / 'q.db'}"
    study = queue.open_queue(url, "q", cells, heartbeat=5)
    picky = queue.ClaimMatching(study, "*/facmac/*,nothing/*", studies.open_storage(url, heartbeat=5))
    trial = picky.ask()
    assert trial.suggest_categorical("cell", [c.key for c in cells]) == "PredatorPrey-6/facmac/seed0"
    waiting = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    assert [t.system_attrs["fixed_params"]["cell"] for t in waiting] == [
        "PredatorPrey-6/ccfpg/seed0",
        "PredatorPrey-6/ccfpg-concat/seed0",
    ]
    assert study.ask().params == {} and study.trials[0].state == optuna.trial.TrialState.RUNNING  # others: oldest
    assert picky.ask() is None  # nothing of its own left: it claims nothing
    done = subprocess.run([*REPRODUCE, "--budget", "smoke", "--only", "HalfCheetah*", "--list"], cwd=tmp_path,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 2 and "--only 'HalfCheetah*' matches no cell of this grid" in done.stderr


def test_a_worker_given_only_trains_its_cells_and_leaves_the_others_queued(tmp_path):
    args = ["--budget", "smoke", "--envs", "PredatorPrey-6", "--algos", "ccfpg,facmac", "--no-sweep"]
    args += ["--results", str(tmp_path / "results"), "--only", "*/facmac/*"]
    done = subprocess.run([*REPRODUCE, *args], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    db = tmp_path / "runs/reproduce-smoke/optuna.db"
    study = optuna.load_study(study_name="reproduce-smoke", storage=f"sqlite:///{db}")
    states = {t.system_attrs["fixed_params"]["cell"]: t.state.name for t in study.trials}
    assert states == {"PredatorPrey-6/ccfpg/seed0": "WAITING", "PredatorPrey-6/facmac/seed0": "COMPLETE"}
    assert study.trials[1].params == {"cell": "PredatorPrey-6/facmac/seed0"} and study.trials[1].value is not None
    assert (tmp_path / "runs/reproduce-smoke/main/PredatorPrey-6__facmac__seed0/model.zip").exists()


def test_workers_share_the_grid(tmp_path):
    args = ["--budget", "smoke", "--envs", "PredatorPrey-6", "--algos", "ccfpg,facmac", "--no-sweep"]
    args += ["--results", str(tmp_path / "results")]  # not the repository's published runs
    # one worker started alone and, at the same moment, a command that starts two more
    workers = [subprocess.Popen([*REPRODUCE, *args, *extra], cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for extra in ([], ["--workers", "2"])]  # fmt: skip
    outputs = [w.communicate(timeout=600) for w in workers]
    assert [w.returncode for w in workers] == [0, 0], outputs
    db = tmp_path / "runs/reproduce-smoke/optuna.db"  # each budget has folders of its own
    study = optuna.load_study(study_name="reproduce-smoke", storage=f"sqlite:///{db}")
    claimed = [t.params["cell"] for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(claimed) == ["PredatorPrey-6/ccfpg/seed0", "PredatorPrey-6/facmac/seed0"]
    started = [line for out, _ in outputs for line in out.splitlines() if "steps)" in line and "trial" in line]
    assert len(started) == 2  # each cell trained by one worker only
    log = (tmp_path / "runs/reproduce-smoke/commands.log").read_text()
    assert log.count("reproduce.py") == 3  # 3 workers, each with the code and versions it ran
    assert (
        log.count(f"commit {publishing.code_version().split()[1]}") == 3 and log.count(f"torch {th.__version__}") == 3
    )
    for algo in ("ccfpg", "facmac"):
        run = tmp_path / f"runs/reproduce-smoke/main/PredatorPrey-6__{algo}__seed0"
        assert (run / "model.zip").exists() and (run / "timing.csv").exists()
        assert runner._cpu_model() in (run / "timing.csv").read_text()  # which hardware timed it


def test_a_stopped_cell_continues_from_its_checkpoint(tmp_path):
    runs = tmp_path / "runs"
    small = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]
    ccfpg(["train", "--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "100", "--eval-episodes", "2",
           "--checkpoint-every", "200", "--log-dir", str(runs / "main"), *small])  # fmt: skip
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=400)
    run = cell.run_dir(runs)
    config = run / "config.yaml"  # as if stopped at 200 of its 400 steps
    config.write_text(config.read_text().replace("timesteps: 200", "timesteps: 400"))
    with pytest.raises(RuntimeError, match="was made for 400 steps, not 600"):  # never mix two budgets in one run
        runner.train_cell(grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=600), runs)
    with runner._exclusive(run), pytest.raises(runner.CellBusy):  # another worker trains it
        runner.train_cell(cell, runs)
    value = runner.train_cell(cell, runs)
    curve = analysis.load_run(run)
    assert curve.timesteps.tolist() == [100, 200, 300, 400] and value == pytest.approx(curve.curve[-10:].mean())
    assert yaml.safe_load((run / "config.yaml").read_text())["settings"]["batch_size"] == 4  # the same run
    timing = (run / "timing.csv").read_text().splitlines()
    assert timing[1].startswith("200,400,")
    assert runner.train_cell(cell, runs) == value  # a finished cell trains no further
    assert len((run / "timing.csv").read_text().splitlines()) == 2


def test_a_cell_whose_only_checkpoint_was_cut_short_starts_again(tmp_path, capsys):
    runs = tmp_path / "runs"
    small = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]
    ccfpg(["train", "--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "100", "--eval-episodes", "2",
           "--checkpoint-every", "200", "--log-dir", str(runs / "main"), *small])  # fmt: skip
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=2000)  # one evaluation
    run = cell.run_dir(runs)
    config = run / "config.yaml"
    config.write_text(config.read_text().replace("timesteps: 200", "timesteps: 2000"))
    (run / "model.zip").unlink()  # as if stopped at 200 of 2000 steps...
    buffer = run / "checkpoints" / "rl_model_replay_buffer_200_steps.pkl"
    buffer.write_bytes(buffer.read_bytes()[:1000])  # ...by a disk that filled while the buffer was written
    runner.train_cell(cell, runs)
    assert "no checkpoint to continue from" in capsys.readouterr().out
    assert analysis.load_run(run).timesteps.tolist() == [2000]
    assert "batch_size" not in yaml.safe_load(config.read_text())["settings"]  # started anew, as the grid starts it
    assert (run / "timing.csv").read_text().splitlines()[1].startswith("0,2000,")


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_interrupted_cells_are_queued_again_and_failed_ones_on_request(tmp_path):
    cells = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("ccfpg", "facmac"), sweep=False)
    study = queue.open_queue(f"sqlite:///{tmp_path / 'q.db'}", "q", cells, heartbeat=5)
    interrupted, broken = study.ask(), study.ask()
    broken.set_user_attr("error", "diverged")
    for trial in (interrupted, broken):
        trial.suggest_categorical("cell", [c.key for c in cells])
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
    assert queue.requeue_failed(study, errors=False) == 1
    assert queue.requeue_failed(study, errors=False) == 0  # already queued again
    assert queue.requeue_failed(study) == 1  # --retry-failed
    waiting = study.get_trials(states=(optuna.trial.TrialState.WAITING,))
    assert sorted(t.system_attrs["fixed_params"]["cell"] for t in waiting) == sorted(c.key for c in cells)
    queue.requeue_trial(study, interrupted.number)  # what a worker does on its own Ctrl-C: its cell only
    waiting = study.get_trials(states=(optuna.trial.TrialState.WAITING,))
    assert len(waiting) == 3 and waiting[-1].system_attrs["fixed_params"]["cell"] == interrupted.params["cell"]


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_a_worker_returns_the_cells_that_failed_and_the_status_counts_cells_not_trials(tmp_path, monkeypatch):
    cells = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("ccfpg", "facmac"), sweep=False)
    study = queue.open_queue(f"sqlite:///{tmp_path / 'q.db'}", "q", cells, heartbeat=5)

    def train_cell(cell, runs, published):
        if cell.algo == "facmac":
            raise ValueError("diverged")
        return 1.0

    monkeypatch.setattr(queue, "train_cell", train_cell)
    assert queue.work(study, cells, tmp_path / "runs") == ["PredatorPrey-6/facmac/seed0"]
    assert queue.status(study) == "2 cells: 1 complete, 1 fail"
    queue.requeue_failed(study)
    assert queue.status(study) == "2 cells: 1 complete, 1 waiting"  # 3 trials, one per cell counted
    monkeypatch.setattr(queue, "train_cell", lambda cell, runs, published: 2.0)
    assert queue.work(study, cells, tmp_path / "runs") == []
    assert queue.status(study) == "2 cells: 2 complete"


def test_a_cell_with_a_refused_setting_fails_as_a_cell_and_leaves_its_stopped_run_alone(tmp_path):
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=600, settings=(("gamma", "abc"),))
    run = cell.run_dir(tmp_path / "runs")
    run.mkdir(parents=True)
    (run / "timing.csv").write_text("kept\n")  # a stopped run without a checkpoint, which a start would clear
    with pytest.raises(RuntimeError, match=r"PredatorPrey-3/ccfpg/seed0: gamma must be a number in \[0, 1\]"):
        runner.train_cell(cell, tmp_path / "runs")  # what the queue's worker catches (a UsageError it did not)
    assert (run / "timing.csv").read_text() == "kept\n"


def test_the_list_says_a_run_made_for_another_budget_is_refused(tmp_path):
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=600)
    run = cell.run_dir(tmp_path)
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"timesteps": 300}))
    assert runner.progress(cell, tmp_path) == "made for 300 steps, not 600"
    with pytest.raises(RuntimeError, match="was made for 300 steps, not 600"):
        runner.train_cell(cell, tmp_path)


def test_a_worker_whose_cell_failed_exits_1_naming_it(tmp_path, monkeypatch, capsys):
    import reproduce

    monkeypatch.setattr(reproduce, "work", lambda *args, **kwargs: ["PredatorPrey-6/facmac/seed0"])
    args = ["--budget", "smoke", "--envs", "PredatorPrey-6", "--algos", "facmac", "--no-sweep"]
    with pytest.raises(SystemExit) as exit_info:
        reproduce.main([*args, "--runs-dir", str(tmp_path / "runs"), "--results", str(tmp_path / "results")])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert "1 cell failed here (PredatorPrey-6/facmac/seed0)" in err and "--retry-failed queues them again" in err


def test_published_runs_hold_only_csv_and_the_report_is_regenerated_from_them(tmp_path):
    runs = tmp_path / "runs"
    small = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]
    for algo in ("ccfpg", "facmac"):
        ccfpg(["train", "--env", "PredatorPrey-3", "--algo", algo, "--timesteps", "200", "--eval-every", "100",
               "--eval-episodes", "2", "--log-dir", str(runs / "main"), *small])  # fmt: skip
    ccfpg(["train", "--env", "PredatorPrey-3", "--algo", "ccfpg-concat", "--timesteps", "200", "--eval-every", "100",
           "--eval-episodes", "2", "--log-dir", str(runs / "main"), *small])  # fmt: skip
    unfinished = runs / "main/PredatorPrey-3__ccfpg-concat__seed0/config.yaml"  # as if stopped at 200 of 400 steps
    unfinished.write_text(unfinished.read_text().replace("timesteps: 200", "timesteps: 400"))
    results = tmp_path / "results"
    publishing.publish(runs, results)
    assert (results / "in_progress/main/PredatorPrey-3__ccfpg-concat__seed0/evaluations.csv").exists()
    assert not (results / "runs/main/PredatorPrey-3__ccfpg-concat__seed0").exists()
    published = sorted(p.name for p in (results / "runs/main/PredatorPrey-3__ccfpg__seed0").iterdir())
    assert published == ["config.yaml", "diagnostics.csv", "evaluations.csv"]  # CSVs only: no model, no buffer
    finals = (results / "main/final_returns.csv").read_text()
    original = analysis.final_returns(analysis.find_runs([runs / "main"]))
    original = original[original.algo != "ccfpg-concat"].reset_index(drop=True)
    assert analysis.final_returns(analysis.find_runs([results / "runs/main"])).equals(original)
    assert "PredatorPrey-3,ccfpg" in finals and (results / "main/curves_PredatorPrey-3.png").exists()
    summary = (results / "summary.md").read_text()
    assert "| PredatorPrey-3 | ccfpg |" in summary and "— | —" in summary  # no paper number for this task
    assert (results / "main/verdicts.md").exists() and "ccfpg-concat" not in finals
    assert "| main/PredatorPrey-3__ccfpg-concat__seed0 | 200 | 400 |" in summary
    assert "- torch: " in (results / "environment.md").read_text()
    shutil.rmtree(runs)  # the committed CSVs alone remake every table and figure
    shutil.rmtree(results / "main")
    publishing.report(results)
    assert (results / "main/final_returns.csv").read_text() == finals


def test_bad_grid_arguments_exit_2(tmp_path):
    done = subprocess.run([*REPRODUCE, "--envs", "PredatorPrey-7"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 2 and "--envs: expected a comma-separated subset" in done.stderr
    done = subprocess.run([*REPRODUCE, "--workers", "0"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 2 and "--workers must be >= 1" in done.stderr
    args = ["--recipe", "trainable_recompute", "--algos", "facmac", "--list"]
    done = subprocess.run([*REPRODUCE, *args], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 2 and "trains none of ['facmac']" in done.stderr and "recipe_home" in done.stderr
    for args, message in [
        (["--only", "nothing/*"], "--only 'nothing/*' matches no cell of this grid"),
        (["--ablation", "--envs", "MultiAgentHalfCheetah-6x1"], "this grid has no cell for --envs"),
        (["--ablation", "--algos", "facmac"], "--ablation trains CCFPG's arms (ABLATION in reproduction/grid.py)"),
        (["--publish", "--runs-dir", "typo"], f"no runs folder {tmp_path / 'typo'}"),
    ]:
        done = subprocess.run([*REPRODUCE, "--budget", "smoke", *args], cwd=tmp_path, capture_output=True, text=True)
        assert done.returncode == 2 and message in done.stderr, done.stderr
    listed = subprocess.run([*REPRODUCE, "--budget", "smoke", "--list"], cwd=tmp_path, capture_output=True, text=True)
    assert listed.returncode == 0 and listed.stdout.splitlines()[-1].endswith(": not queued yet")
    assert listed.stdout.splitlines()[0].endswith("(not started)")  # where each cell's run stands
    assert list(tmp_path.rglob("optuna.db")) == []  # none of them queued anything, nor made a database


def synthetic(algo: str, finals: list[float], early: float = 0.0, env: str = "PredatorPrey-6") -> list:
    """Runs whose last 10 evaluations equal ``finals[seed]`` and whose first 10 equal ``early``."""
    import numpy as np

    steps = np.arange(1, 21) * 2000
    return [analysis.Run(Path(f"{algo}{seed}"), env, algo, seed, steps,
                         np.r_[np.full(10, early), np.full(10, final)][:, None], {})
            for seed, final in enumerate(finals)]  # fmt: skip


def test_the_sweeps_claims_compare_ccfpg_by_its_message_dimension():
    env = "MultiAgentHalfCheetah-2x3"
    runs = synthetic("ccfpg", [10, 11, 12], env=env) + synthetic("ccfpg", [1, 2, 3], env=env)
    for i, run in enumerate(runs):  # the first three with D = 1, the others with D = 6
        run.config = {"hyperparameters": {"message_dim": 1 if i < 3 else 6}}
    claims = [analysis.Claim(*claim) for claim in paper.SWEEP_CLAIMS if claim[1] == env]
    table = analysis.judge(runs, claims).set_index("claim")
    assert table.verdict.tolist() == ["supports", "not run", "not run"]  # only D = 1 and 6 were run
    assert table.iloc[0].better_mean == pytest.approx(11.0) and table.iloc[0].worse_mean == pytest.approx(2.0)


def test_claims_are_judged_by_the_bounds_of_the_difference_over_seeds():
    runs = synthetic("ccfpg", [10, 11, 12], early=9) + synthetic("facmac", [1, 2, 3], early=0)
    runs += synthetic("ccfpg-concat", [0, 12, 30], early=0) + synthetic("ccfpg", [5], env="MultiAgentHalfCheetah-6x1")
    runs += synthetic("facmac", [1], env="MultiAgentHalfCheetah-6x1")
    claims = [
        analysis.Claim("a", "PredatorPrey-6", "ccfpg", "facmac"),
        analysis.Claim("b", "PredatorPrey-6", "facmac", "ccfpg"),
        analysis.Claim("c", "PredatorPrey-6", "ccfpg", "ccfpg-concat"),
        analysis.Claim("d", "PredatorPrey-6", "ccfpg", "facmac", "auc"),
        analysis.Claim("e", "MultiAgentHalfCheetah-6x1", "ccfpg", "facmac"),
        analysis.Claim("f", "MultiAgentHalfCheetah-2x3", "ccfpg", "facmac"),
    ]
    table = analysis.judge(runs, claims).set_index("claim")
    assert table.verdict.to_dict() == {"a": "supports", "b": "contradicts", "c": "cannot tell", "d": "supports",
                                       "e": "too few seeds", "f": "not run"}  # fmt: skip
    assert table.loc["a", "difference"] == pytest.approx(9.0) and table.loc["d", "difference"] == pytest.approx(9.0)
    assert table.loc["a", "better_low"] > table.loc["a", "worse_high"]
    assert table.loc["c", "worse_low"] < table.loc["c", "better_high"]  # overlap: no verdict
    assert "| a | PredatorPrey-6 | final | 11.0 (" in analysis.verdicts_markdown(table.reset_index())
    shorter = synthetic("facmac", [1, 2, 3])
    for run in shorter:
        run.timesteps = run.timesteps[:-1]
    mixed = analysis.judge(synthetic("ccfpg", [10, 11, 12]) + shorter, claims[:1])
    assert mixed.verdict.tolist() == ["mixed lengths"]


def test_a_published_finished_run_is_not_trained_again(tmp_path):
    small = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]
    ccfpg(["train", "--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "100", "--eval-episodes", "2",
           "--log-dir", str(tmp_path / "old/main"), *small])  # fmt: skip
    publishing.publish(tmp_path / "old", tmp_path / "results")
    fresh = tmp_path / "fresh_clone_runs"  # the runs folder of another machine or session: empty
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=200)
    value = runner.train_cell(cell, fresh, published=tmp_path / "results")
    assert not fresh.exists()
    assert value == pytest.approx(analysis.load_run(tmp_path / "old/main/PredatorPrey-3__ccfpg__seed0").curve.mean())
    longer = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=2000)  # another budget: another run
    runner.train_cell(longer, fresh, published=tmp_path / "results")
    assert analysis.load_run(longer.run_dir(fresh)).timesteps[-1] == 2000


def test_the_committed_results_are_what_the_committed_csvs_make(tmp_path):
    """Every published table comes from the CSVs in results/runs, which are committed with it."""
    committed = REPO_ROOT / "results"
    results = tmp_path / "results"
    shutil.copytree(committed, results)
    shutil.rmtree(results / "main")
    shutil.rmtree(results / "message_dim", ignore_errors=True)
    publishing.report(results)
    names = [
        "main/final_returns.csv",
        "main/bootstrap.csv",
        "main/verdicts.csv",
        "main/iqm.csv",
        "main/reliable.csv",
        "main/reliable.md",
        "summary.md",
        "targets.csv",
        "targets.md",
    ]
    names += [str(p.relative_to(committed)) for p in sorted(committed.glob("message_dim/*/*.csv"))]
    for name in names:
        assert (results / name).read_text() == (committed / name).read_text(), name


def test_a_training_calls_time_is_on_disk_while_it_runs_not_only_when_it_ends(tmp_path):
    """A worker killed outright runs no ``finally``: its call's row must already be there."""
    import time

    run = tmp_path / "fresh"  # ccfpg train has not made its folder yet
    evaluations = run / "evaluations.csv"
    with runner._timed(run, 0, every=0.05):
        assert (run / "timing.csv").read_text().splitlines()[1].startswith("0,0,")  # from the first moment
        evaluations.write_text("timesteps,mean,std,min,max,episodes\n4000,1,0,1,1,10\n8000,1,0,1,1,1")
        time.sleep(0.3)  # the last row is still being written: not counted
        assert (run / "timing.csv").read_text().splitlines()[1].startswith("0,4000,")
        with evaluations.open("a") as f:
            f.write("0\n")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            start, reached, seconds, _ = (run / "timing.csv").read_text().splitlines()[1].split(",", 3)
            if reached == "8000":
                break
            time.sleep(0.05)
        assert (start, reached) == ("0", "8000") and float(seconds) >= 0.3  # as a kill would leave it
    assert not list(run.glob("*.partial"))


def test_a_resumed_call_counts_only_its_own_progress(tmp_path):
    """Evaluations past the checkpoint are made again, so a call resumed from 200 that is stopped
    before its first evaluation has trained 0 timed steps, not up to the old curve's end."""
    runs = tmp_path / "runs"
    small = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]
    ccfpg(["train", "--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "100", "--eval-episodes", "1",
           "--checkpoint-every", "200", "--log-dir", str(runs / "main"), *small])  # fmt: skip
    cell = grid.Cell("PredatorPrey-3", "ccfpg", 0, timesteps=400)
    run = cell.run_dir(runs)
    config = run / "config.yaml"  # as if stopped at 400 of its 400 steps with only the 200 checkpoint whole
    config.write_text(config.read_text().replace("timesteps: 200", "timesteps: 400"))
    (run / "model.zip").unlink()
    with (run / "evaluations.csv").open("a") as f:
        f.write("300,1,0,1,1,1\n400,1,0,1,1,1\n")
    from sb3_ccfpg.experiment.runs import resume

    training, start_step = runner._training(cell, run)
    assert training.func is resume and start_step == 200  # the run continues from its whole checkpoint
    assert analysis.load_run(run).timesteps.tolist() == [100, 200]  # trimmed before the call is timed
    with runner._timed(run, start_step):
        pass
    assert (run / "timing.csv").read_text().splitlines()[-1].startswith("200,200,")


def test_only_runs_timed_from_their_first_step_to_their_last_give_minutes_per_run(tmp_path):
    for seed, calls in enumerate(["0,60000,100\n40000,100000,200", "60000,100000,300"]):
        run = tmp_path / f"PredatorPrey-6__ccfpg__seed{seed}"
        run.mkdir()
        (run / "config.yaml").write_text("timesteps: 100000\n")
        (run / "timing.csv").write_text("from_step,to_step,seconds,machine\n" + calls.replace("\n", ",m\n") + ",m\n")
    (timings,) = publishing._timings(tmp_path).values()
    assert [(t.budget, t.steps, t.seconds, t.whole) for t in timings] == [
        (100000, 120000, 300.0, True),  # 40,000 to 60,000 trained twice, both timed
        (100000, 40000, 300.0, False),  # its first 60,000 steps were never timed
    ]


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_a_cell_queued_again_is_claimed_before_the_cells_behind_it(tmp_path):
    """A stopped worker's cell (its checkpoints on disk) goes back to the end of Optuna's queue;
    the next worker takes it first, so a half-trained run does not wait behind the whole grid."""
    cells = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("ccfpg", "facmac"), sweep=False)
    url = f"sqlite:///{tmp_path / 'q.db'}"
    study = queue.open_queue(url, "q", cells, heartbeat=5)
    worker = queue.ClaimMatching(study, "*", studies.open_storage(url, heartbeat=5))
    first = worker.ask()
    assert first.suggest_categorical("cell", [c.key for c in cells]) == "PredatorPrey-6/ccfpg/seed0"
    study.tell(first, state=optuna.trial.TrialState.FAIL)  # stopped
    queue.requeue_trial(study, first.number)
    again = worker.ask()
    assert again.number == 2 and again.suggest_categorical("cell", [c.key for c in cells]) == cells[0].key


def test_a_run_started_again_from_its_first_step_keeps_the_time_of_its_stopped_calls(tmp_path):
    cell = grid.grid("smoke", envs=("PredatorPrey-6",), algos=("facmac",), sweep=False)[0]
    run = cell.run_dir(tmp_path)
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"env": cell.env, "algo": cell.algo, "seed": cell.seed}))
    (run / "timing.csv").write_text('from_step,to_step,seconds,machine\n0,0,23.8,"vm"\n')  # stopped before a checkpoint
    _, start = runner._training(cell, run)
    assert start == 0 and not (run / "config.yaml").exists()  # started afresh
    assert (run / "timing.csv").read_text().splitlines()[1:] == ['0,0,23.8,"vm"']


def test_a_terminated_worker_queues_its_cell_again_and_keeps_its_time(tmp_path):
    import signal
    import time

    args = ["--budget", "smoke", "--envs", "PredatorPrey-6", "--algos", "facmac", "--no-sweep"]
    args += ["--results", str(tmp_path / "results")]
    worker = subprocess.Popen(
        [*REPRODUCE, *args],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # as `&`
    run = tmp_path / "runs/reproduce-smoke/main/PredatorPrey-6__facmac__seed0"
    deadline = time.monotonic() + 300
    while not (run / "config.yaml").exists() and worker.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # ccfpg train writes its config as it starts training
    assert worker.poll() is None, "the cell finished before it could be stopped"
    worker.send_signal(signal.SIGTERM)  # what kill sends, mid-training
    _, err = worker.communicate(timeout=120)
    assert worker.returncode == 130, err
    assert "(its cell is queued again)" in err
    db = tmp_path / "runs/reproduce-smoke/optuna.db"
    study = optuna.load_study(study_name="reproduce-smoke", storage=f"sqlite:///{db}")
    waiting = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    assert [t.system_attrs["fixed_params"]["cell"] for t in waiting] == ["PredatorPrey-6/facmac/seed0"]
    (row,) = (run / "timing.csv").read_text().splitlines()[1:]
    assert row.startswith("0,") and float(row.split(",")[2]) > 0


def test_publishing_from_a_fresh_runs_folder_keeps_the_workers_already_logged(tmp_path):
    published = tmp_path / "results/commands.log"
    published.parent.mkdir()
    earlier = "2026-12-15 20:19:10 vm (x86_64, 2 cores): python benchmarks/reproduce.py --workers 1\n"
    published.write_text(earlier * 2)  # two workers started in the same second
    fresh = tmp_path / "runs/commands.log"  # a new clone's runs folder logs only its own workers
    fresh.parent.mkdir()
    later = "2026-12-16 13:46:31 vm (x86_64, 2 cores) [commit 81f910b26b]: python benchmarks/reproduce.py --workers 1\n"
    fresh.write_text(later)
    publishing.publish(fresh.parent, published.parent)
    assert published.read_text() == earlier * 2 + later
    fresh.write_text(later + later.replace("13:46:31", "13:47:13"))  # the same folder, one more worker
    publishing.publish(fresh.parent, published.parent)
    assert published.read_text() == earlier * 2 + later + later.replace("13:46:31", "13:47:13")


def test_the_ablation_and_recipe_grids_train_their_settings_in_folders_of_their_own(tmp_path):
    cells = grid.ablation_grid("machine")
    assert {c.part for c in cells} == {f"ablation_{arm}" for arm in grid.ABLATION}
    assert {(c.env, c.timesteps) for c in cells} == {("PredatorPrey-6", 100_000), ("MultiAgentHalfCheetah-2x3", 52_000)}
    assert {c.seed for c in cells} == {0, 1} and {c.algo for c in cells} == {"ccfpg"}
    assert [c.part for c in cells[:2]] == ["ablation_paper", "ablation_trainable"]  # compared first
    keys = {c.key for c in cells}
    assert len(keys) == len(cells) and not keys & {c.key for c in grid.grid("machine")}
    training, _ = runner._training(next(c for c in cells if c.part == "ablation_layer_norm"), tmp_path / "run")
    assert training.args[0]["settings"] == {"recipe": "paper", "critic_layer_norm": True}  # over the paper's
    assert {c.settings for c in cells if c.part == "ablation_trainable"} == {(("recipe", "trainable"),)}
    assert {c.settings for c in cells if c.part == "ablation_param_noise_pre_tanh_dot_comm_eps"} == {
        (("recipe", "param_noise_pre_tanh_dot"), ("comm_adam_eps", 1e-08))
    }  # a recipe, then what the arm adds
    # two agents give each receiver one sender (alpha = 1): an arm of the score alone is not run there
    # and with it the scores' spread over senders is 0: an arm of the score penalty is not run there either
    score_arms = {"dot", "trainable_recompute_dot", *(arm for arm in grid.ABLATION if "score_l2" in arm)}
    assert len(score_arms) == 6
    for arm in score_arms:
        assert {c.env for c in cells if c.part == f"ablation_{arm}"} == {"PredatorPrey-6"}
    assert len({c.part for c in cells if c.env == "MultiAgentHalfCheetah-2x3"}) == len(grid.ABLATION) - 6
    recipe = grid.recipe_grid("machine", "trainable")
    assert len(recipe) == 36 and {c.settings for c in recipe} == {(("recipe", "trainable"),)}
    assert recipe[0].run_dir(tmp_path).parent.name == "recipe_trainable"
    # FACMAC and G2ANet send no messages: trainable_recompute trains them as trainable does, once
    recompute = grid.recipe_grid("machine", "trainable_recompute")
    assert {c.algo for c in recompute} == {"ccfpg", "ccfpg-concat"} and len(recompute) == 18
    assert {a: grid.recipe_home("trainable_recompute", a) for a in ("ccfpg", "ccfpg-concat", "facmac", "g2anet")} == {
        "ccfpg": "trainable_recompute", "ccfpg-concat": "trainable_recompute", "facmac": "trainable",
        "g2anet": "trainable"}  # fmt: skip
    assert grid.recipe_home("trainable", "facmac") == "trainable" and grid.recipe_home("paper", "ccfpg") == "paper"
    # the dot-product score is CCFPG's alone: the other methods' runs are param_noise_pre_tanh's
    dot = grid.recipe_grid("machine", "param_noise_pre_tanh_dot", envs=("PredatorPrey-6",))
    assert {c.algo for c in dot} == {"ccfpg"} and len(dot) == 3
    assert {a: grid.recipe_home("param_noise_pre_tanh_dot", a) for a in ("ccfpg-concat", "facmac")} == {
        "ccfpg-concat": "param_noise_pre_tanh", "facmac": "param_noise_pre_tanh"}  # fmt: skip


def test_a_recipes_comparison_takes_the_runs_an_earlier_recipe_trained_alike(tmp_path):
    runs = tmp_path / "runs"
    for part, run in [
        ("recipe_trainable", "PredatorPrey-6__ccfpg__seed0"),
        ("recipe_trainable", "PredatorPrey-6__facmac__seed0"),
        ("recipe_trainable", "PredatorPrey-6__g2anet__seed1"),
        ("recipe_trainable_recompute", "PredatorPrey-6__ccfpg__seed0"),
        ("main", "PredatorPrey-6__ccfpg__seed0"),
        ("main", "PredatorPrey-6__fcmnet__seed0"),  # FCMNet takes no recipe: its runs serve every one
    ]:
        (runs / part / run).mkdir(parents=True)
    found = publishing.recipe_runs(tmp_path, runs / "recipe_trainable_recompute")
    assert [f"{p.parent.name}/{p.name}" for p in found] == [
        "recipe_trainable_recompute/PredatorPrey-6__ccfpg__seed0",
        "recipe_trainable/PredatorPrey-6__facmac__seed0",
        "recipe_trainable/PredatorPrey-6__g2anet__seed1",
        "main/PredatorPrey-6__fcmnet__seed0",
    ]
    trainable = sorted((runs / "recipe_trainable").iterdir())
    assert publishing.recipe_runs(tmp_path, runs / "recipe_trainable") == [
        *trainable,
        runs / "main" / "PredatorPrey-6__fcmnet__seed0",
    ]
    (runs / "recipe_trainable_recompute" / "PredatorPrey-6__facmac__seed0").mkdir()  # its own: nothing borrowed
    assert [p.parent.name for p in publishing.recipe_runs(tmp_path, runs / "recipe_trainable_recompute")] == [
        "recipe_trainable_recompute", "recipe_trainable_recompute", "recipe_trainable", "main"]  # fmt: skip


def _target_rows(values: dict[tuple[str, int], float], column: str, env: str = "PredatorPrey-6") -> pd.DataFrame:
    return pd.DataFrame([{"env": env, "algo": algo, "seed": seed, column: v} for (algo, seed), v in values.items()])


def test_a_target_is_judged_on_three_seeds_by_the_mean_and_a_no_run_target_by_its_worst_run():
    final = next(t for t in targets.TARGETS if t.column == "final_return" and t.env == "PredatorPrey-6")
    two = _target_rows({("ccfpg", 0): 30.0, ("ccfpg", 1): 40.0}, "final_return")
    assert targets.judge_target(final, two)["verdict"] == "too few seeds"
    three = _target_rows({("ccfpg", 0): 30.0, ("ccfpg", 1): 40.0, ("ccfpg", 2): 4.0}, "final_return")
    judged = targets.judge_target(final, three)
    assert judged["value"] == pytest.approx(74 / 3) and judged["runs"] == 3 and judged["verdict"] == "not met"
    three.loc[2, "final_return"] = 6.0
    assert targets.judge_target(final, three)["verdict"] == "met"  # 25.3 >= 25
    other = _target_rows({("facmac", s): 90.0 for s in range(3)}, "final_return")
    assert targets.judge_target(final, other)["verdict"] == "not run"  # another method's runs do not count

    bounds = next(t for t in targets.TARGETS if t.combine == "max")
    assert set(bounds.algos) == {"ccfpg", "ccfpg-concat", "facmac"}
    env = bounds.env
    one_bad = _target_rows({("ccfpg", 0): 0.7}, bounds.column, env)
    assert targets.judge_target(bounds, one_bad)["verdict"] == "not met"  # one run past the bound is enough
    fine = _target_rows({(a, s): 0.1 for a in ("ccfpg", "facmac") for s in range(3)}, bounds.column, env)
    assert targets.judge_target(bounds, fine)["verdict"] == "too few seeds"  # CCFPG w/o attention not run
    concat = _target_rows({("ccfpg-concat", s): 0.5 for s in range(3)}, bounds.column, env)
    fine = pd.concat([fine, concat], ignore_index=True)
    judged = targets.judge_target(bounds, fine)
    assert judged["verdict"] == "met" and judged["value"] == 0.5 and judged["runs"] == 9
    fine.loc[0, bounds.column] = float("nan")  # a run made before the diagnostics existed
    assert targets.judge_target(bounds, fine)["runs"] == 8
    assert targets.judge_target(bounds, fine.assign(**{bounds.column: float("nan")}))["verdict"] == "no diagnostics"


def test_the_targets_of_the_issue_are_those_it_states():
    by_text = {t.text: t for t in targets.TARGETS}
    assert len(by_text) == len(targets.TARGETS) == 7
    assert {(t.env, t.column, t.op, t.bound) for t in targets.TARGETS} == {
        ("MultiAgentHalfCheetah-2x3", "max_at_bounds_after", "<=", 0.5),
        ("MultiAgentHalfCheetah-2x3", "final_return", ">=", 1500.0),
        ("MultiAgentHalfCheetah-6x1", "final_return", ">=", 500.0),
        ("PredatorPrey-6", "final_return", ">=", 25.0),
        ("PredatorPrey-6", "encoder_moved", ">=", 0.5),
        ("PredatorPrey-6", "final_attention_entropy", "<", 0.8 * math.log(5)),
        ("PredatorPrey-6", "messages_worth", ">=", 0.2),
    }
    assert targets.SEEDS == 3


@pytest.mark.slow
def test_publish_draws_the_cheetah_of_the_best_run_of_each_method(tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        ccfpg(["train", "--env", "MultiAgentHalfCheetah-2x3", "--seed", str(seed), "--timesteps", "200",
               "--eval-every", "200", "--eval-episodes", "1", "--log-dir", str(runs / "main"),
               "--set", "learning_starts=100", "--set", "warmup_steps=100", "--set", "batch_size=16"])  # fmt: skip
    started = runs / "main" / "MultiAgentHalfCheetah-6x1__ccfpg__seed0"  # a worker's run before its first evaluation
    started.mkdir()
    (started / "config.yaml").write_text(
        (runs / "main" / "MultiAgentHalfCheetah-2x3__ccfpg__seed0" / "config.yaml").read_text()
    )
    publishing.write_frames(runs, tmp_path / "results")
    from PIL import Image

    strip = Image.open(tmp_path / "results" / "frames" / "main" / "MultiAgentHalfCheetah-2x3__ccfpg.png")
    assert strip.size[0] == 6 * strip.size[1]  # six square frames side by side
    # a published run of the method trained elsewhere (CSVs only) that returned more keeps its frames
    strip_path = tmp_path / "results" / "frames" / "main" / "MultiAgentHalfCheetah-2x3__ccfpg.png"
    strip_path.write_bytes(b"the frames of the best run, published earlier")
    elsewhere = tmp_path / "results" / "runs" / "main" / "MultiAgentHalfCheetah-2x3__ccfpg__seed2"
    elsewhere.mkdir(parents=True)
    here = runs / "main" / "MultiAgentHalfCheetah-2x3__ccfpg__seed0"
    (elsewhere / "config.yaml").write_text((here / "config.yaml").read_text().replace("seed: 0", "seed: 2"))
    evaluations = pd.read_csv(here / "evaluations.csv")
    evaluations.assign(mean=1e6).to_csv(elsewhere / "evaluations.csv", index=False)
    publishing.write_frames(runs, tmp_path / "results")
    assert strip_path.read_bytes() == b"the frames of the best run, published earlier"
