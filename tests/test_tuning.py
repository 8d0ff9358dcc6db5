"""``tuning/search.py``: a sweep's outputs, resuming, shared storages (SQLite and a real PostgreSQL
server), killed workers, pruning, the search space, and bad input."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import sqlalchemy
import yaml
from PIL import Image

from sb3_ccfpg import CCFPG

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from tuning import search  # noqa: E402
from tuning import space as search_space  # noqa: E402
from tuning.report import best_trial, best_yaml  # noqa: E402
from tuning.storage import StorageError, open_storage, open_study  # noqa: E402

SEARCH = [sys.executable, str(REPO_ROOT / "tuning" / "search.py")]
# PredatorPrey-3, a few hundred steps: updates start after 4 episodes, on batches of 4
TINY = ["--env", "PredatorPrey-3", "--timesteps", "300", "--eval-every", "100", "--eval-episodes", "2", "--last", "2",
        "--set", "learning_starts=100", "--set", "batch_size=4", "--set", "buffer_size=50"]  # fmt: skip
OUTPUTS = ("trials.csv", "best.yaml", "history.png", "importances.png", "message_dim.png")


def run_search(cwd: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([*SEARCH, *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def load(cwd: Path, name: str = "PredatorPrey-3__ccfpg", url: str | None = None) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=url or f"sqlite:///{cwd / 'runs/tuning/optuna.db'}")


def trial_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("trial ")]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """One tiny 2-trial sweep, shared: tests that change it work on a copy."""
    cwd = tmp_path_factory.mktemp("sweep")
    return cwd, run_search(cwd, *TINY, "--n-trials", "2")


def copy_of(sweep, tmp_path: Path) -> Path:
    shutil.copytree(sweep[0], tmp_path, dirs_exist_ok=True)
    return tmp_path


def test_a_tiny_sweep_writes_every_output_and_a_config_the_trainer_takes(sweep, tmp_path):
    cwd, done = sweep
    lines = trial_lines(done.stdout)
    assert len(lines) == 2 and all("message_dim=" in line and "actor_lr=" in line for line in lines)
    assert "best value" in done.stdout
    out = cwd / "runs/tuning/PredatorPrey-3__ccfpg"
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0, name
    for name in OUTPUTS[2:]:
        assert Image.open(out / name).format == "PNG"
    study = load(cwd)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for trial in study.trials:  # one report per evaluation; the value is the mean of the last two
        assert sorted(trial.intermediate_values) == [100, 200, 300]
        assert trial.value == pytest.approx(np.mean([trial.intermediate_values[s] for s in (200, 300)]))
    best = yaml.safe_load((out / "best.yaml").read_text())
    assert set(best) == {"learning_starts", "batch_size", "buffer_size", "message_dim", "actor_lr", "critic_lr",
                         "comm_lr"}  # fmt: skip
    assert best["message_dim"] == study.best_trial.params["message_dim"]
    model = CCFPG("PredatorPrey-3", **best)  # the YAML is the algorithm's keyword arguments...
    assert model.hyperparameters["message_dim"] == best["message_dim"]
    trained = subprocess.run(  # ...and the training command's --config
        [sys.executable, "-m", "sb3_ccfpg", "train", "--env", "PredatorPrey-3", "--config", str(out / "best.yaml"),
         "--timesteps", "100", "--eval-every", "100", "--eval-episodes", "1", "--log-dir", str(tmp_path / "train")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    config = yaml.safe_load((tmp_path / "train/PredatorPrey-3__ccfpg__seed0/config.yaml").read_text())
    assert config["hyperparameters"]["actor_lr"] == pytest.approx(best["actor_lr"])


def test_a_second_invocation_resumes_the_study(sweep, tmp_path):
    copy_of(sweep, tmp_path)
    first = [(t.params, t.value) for t in load(tmp_path).trials]
    done = run_search(tmp_path, *TINY, "--n-trials", "3")
    assert len(trial_lines(done.stdout)) == 1  # only the missing trial runs
    trials = load(tmp_path).trials
    assert len(trials) == 3 and [(t.params, t.value) for t in trials[:2]] == first
    again = run_search(tmp_path, *TINY, "--n-trials", "3")  # nothing left to do
    assert trial_lines(again.stdout) == [] and len(load(tmp_path).trials) == 3


def test_the_first_worker_on_a_fresh_embedded_study_is_reproducible(sweep, tmp_path):
    run_search(tmp_path, *TINY, "--n-trials", "2")
    assert [t.params for t in load(tmp_path).trials] == [t.params for t in load(sweep[0]).trials]


def two_workers(cwd: Path, *args: str) -> list[subprocess.CompletedProcess]:
    workers = [subprocess.Popen([*SEARCH, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for _ in range(2)]  # fmt: skip
    results = []
    for worker in workers:
        out, err = worker.communicate(timeout=600)
        assert worker.returncode == 0, err
        results.append(subprocess.CompletedProcess(worker.args, worker.returncode, out, err))
    return results


def check_shared(study: optuna.Study, results: list[subprocess.CompletedProcess], n_trials: int) -> None:
    numbers = [t.number for t in study.trials]
    finished = [t for t in study.trials if t.state.is_finished()]
    # Optuna's own n_trials semantics: concurrent workers may start one trial each past the total
    assert n_trials <= len(finished) <= n_trials + 1 and len(finished) == len(study.trials)
    reported = [line.split()[1] for r in results for line in trial_lines(r.stdout)]
    assert sorted(reported, key=int) == [str(n) for n in numbers]  # each trial run by exactly one worker


def test_two_workers_share_an_embedded_study(tmp_path):
    results = two_workers(tmp_path, *TINY, "--n-trials", "4")
    check_shared(load(tmp_path), results, 4)


@pytest.fixture
def postgres_url() -> str:
    url = os.environ.get("CCFPG_TEST_POSTGRES_URL")
    if not url:
        reason = os.environ.get("CCFPG_TEST_POSTGRES_SKIP", "CCFPG_TEST_POSTGRES_URL is not set")
        message = f"no PostgreSQL server ({reason}); `make test` and .ci/run start one via scripts/with_postgres.sh"
        if os.environ.get("CCFPG_REQUIRE_POSTGRES") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return url


def test_two_workers_share_a_study_on_postgresql(tmp_path, postgres_url):
    name = f"pytest-{os.getpid()}-{time.time_ns()}"
    results = two_workers(tmp_path, *TINY, "--n-trials", "4", "--storage", postgres_url, "--study-name", name)
    check_shared(load(tmp_path, name, postgres_url), results, 4)
    assert not (tmp_path / "runs/tuning/optuna.db").exists()  # the shared storage, not the embedded one
    assert (tmp_path / f"runs/tuning/{name}/best.yaml").exists()


def test_a_killed_workers_trial_is_failed_by_heartbeat_and_run_again(tmp_path):
    slow = [*TINY, "--timesteps", "2000", "--heartbeat", "1", "--n-trials", "1"]
    worker = subprocess.Popen([*SEARCH, *slow], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until its trial has reported once: it is surely running
        time.sleep(0.5)
        if not (tmp_path / "runs/tuning/optuna.db").exists():
            continue
        try:
            trials = load(tmp_path).trials
        except (KeyError, sqlalchemy.exc.SQLAlchemyError):  # the worker is still creating the study
            continue
        if trials and trials[0].intermediate_values:
            break
    else:
        pytest.fail("the first worker never started a trial")
    os.kill(worker.pid, signal.SIGKILL)
    worker.wait()
    killed = load(tmp_path).trials[0]
    assert killed.state == optuna.trial.TrialState.RUNNING  # nobody has noticed yet
    time.sleep(2.5)  # past the grace period (twice the heartbeat)
    done = run_search(tmp_path, *slow)  # the same command, restarted
    trials = load(tmp_path).trials
    assert [t.state.name for t in trials] == ["FAIL", "COMPLETE"]
    assert trials[1].params == killed.params and trials[1].system_attrs["failed_trial"] == 0
    assert trial_lines(done.stdout)[0].startswith("trial   1  value")


def test_study_settings_must_match_to_join(sweep, tmp_path):
    copy_of(sweep, tmp_path)
    done = run_search(tmp_path, *TINY, "--n-trials", "3", "--seeds", "2", check=False)
    assert done.returncode == 2 and "made for other settings" in done.stderr and "seeds" in done.stderr
    assert len(load(tmp_path).trials) == 2


def test_the_report_leaves_the_matplotlib_backend_to_its_importer(tmp_path):
    # A notebook importing it keeps its inline backend; the plots are files, drawn under any backend.
    code = textwrap.dedent("""
        import sys
        from pathlib import Path

        import matplotlib
        import optuna

        from tuning.report import write_outputs

        study = optuna.create_study(direction="maximize")
        study.optimize(lambda trial: trial.suggest_float("actor_lr", 1e-4, 1.0), n_trials=3)
        write_outputs(study, {}, Path(sys.argv[1]), "PredatorPrey-3", "ccfpg")
        print(matplotlib.get_backend())
    """)
    env = {**os.environ, "MPLBACKEND": "svg"}
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO_ROOT, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-1].lower() == "svg"
    for name in ("history.png", "importances.png"):
        assert Image.open(tmp_path / name).format == "PNG"


@pytest.mark.parametrize(("algo", "build"), [("ccfpg-concat", 'CCFPG(env, aggregator="concat", **params)'),
                                             ("facmac", "FACMAC(env, **params)")])  # fmt: skip
def test_best_yaml_says_how_to_build_each_algorithm(algo, build):
    study = optuna.create_study(direction="maximize")
    lr = optuna.distributions.FloatDistribution(1e-4, 1)
    study.add_trial(optuna.create_trial(params={"actor_lr": 0.01}, value=3.0, distributions={"actor_lr": lr}))
    text = best_yaml(best_trial(study), {"gamma": 0.9}, study, "PredatorPrey-3", algo)
    assert f"--algo {algo} --config best.yaml" in text and build in text
    assert yaml.safe_load(text) == {"gamma": 0.9, "actor_lr": 0.01}


def test_the_pruners():
    task = make_task()
    args = search.parser().parse_args([*TINY, "--pruner", "halving"])
    halving = search.make_pruner(args, task)
    assert isinstance(halving, optuna.pruners.SuccessiveHalvingPruner) and halving._min_resource == 100
    median = search.make_pruner(search.parser().parse_args([*TINY, "--prune-after", "200"]), task)
    assert isinstance(median, optuna.pruners.MedianPruner) and median._n_warmup_steps == 200


class AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial) -> bool:
        return True


def make_task(**changes) -> search.Task:
    args = search.parser().parse_args([*TINY, "--seeds", "2"])
    for key, value in changes.items():
        setattr(args, key, value)
    return search.make_task(args)


def test_a_trial_reports_every_evaluation_and_is_pruned_at_the_first_one_the_pruner_refuses():
    task = make_task()
    study = optuna.create_study(direction="maximize", pruner=AlwaysPrune())
    study.optimize(lambda trial: search.train_and_score(trial, task), n_trials=1)
    trial = study.trials[0]
    assert trial.state == optuna.trial.TrialState.PRUNED and list(trial.intermediate_values) == [100]
    assert trial.user_attrs["curve"] == [[100, trial.intermediate_values[100]]]


def test_a_trial_that_trained_its_whole_budget_completes_whatever_the_pruner_says():
    task = make_task(timesteps=100, last=1)  # one evaluation: the first report is also the last
    study = optuna.create_study(direction="maximize", pruner=AlwaysPrune())
    study.optimize(lambda trial: search.train_and_score(trial, task), n_trials=1)
    trial = study.trials[0]
    assert trial.state == optuna.trial.TrialState.COMPLETE and trial.value == trial.intermediate_values[100]
    assert best_trial(study).number == trial.number


def test_seeds_are_averaged_in_lockstep(monkeypatch):
    from stable_baselines3.common import callbacks

    seen = []

    def fake_evaluation(model, env, n_eval_episodes, **kwargs):  # seed 0 scores 1, seed 1 scores 3
        seen.append((model.seed, model.num_timesteps))
        return [1.0 + 2 * model.seed] * n_eval_episodes, [25] * n_eval_episodes

    monkeypatch.setattr(callbacks, "evaluate_policy", fake_evaluation)  # the paper's callback evaluates with it
    study = optuna.create_study(direction="maximize")
    study.optimize(lambda trial: search.train_and_score(trial, make_task()), n_trials=1)
    assert seen == [(0, 100), (1, 100), (0, 200), (1, 200), (0, 300), (1, 300)]
    assert study.trials[0].intermediate_values == {100: 2.0, 200: 2.0, 300: 2.0} and study.trials[0].value == 2.0


def test_the_search_space():
    default = search_space.build("ccfpg", recurrent=True)
    assert list(default) == ["message_dim", "actor_lr", "critic_lr", "comm_lr"]
    assert default["message_dim"].low == 1 and default["message_dim"].high >= 8 and default["actor_lr"].log
    assert list(search_space.build("facmac", recurrent=True)) == ["actor_lr", "critic_lr"]  # no messages
    optional = search_space.build("ccfpg-concat", True, tune=["tau", "attention_dim", "batch_size"])
    assert "attention_dim" not in optional and optional["batch_size"].choices == (16, 32, 64)  # episodes
    assert search_space.build("ccfpg", False, tune=["batch_size"])["batch_size"].choices == (64, 100, 256)
    assert "message_dim" not in search_space.build("ccfpg", True, fixed={"message_dim": 3})
    overrides = {
        "comm_lr": None,
        "message_dim": {"type": "int", "low": 2, "high": 12},
        "tau": {"type": "float", "low": "1e-3", "high": 0.1, "log": True},  # YAML 1.1 reads 1e-3 as a string
    }
    edited = search_space.build("ccfpg", True, overrides=overrides)
    assert "comm_lr" not in edited and edited["message_dim"].high == 12 and edited["tau"].low == 1e-3
    g2anet = search_space.build("g2anet", True, tune=["critic_attention_dim", "gumbel_temperature"])
    assert list(g2anet) == ["actor_lr", "critic_lr", "critic_attention_dim", "gumbel_temperature"]
    assert "critic_attention_dim" not in search_space.build("ccfpg", True, overrides={"critic_attention_dim": {
        "type": "categorical", "choices": [16]}})  # fmt: skip
    from sb3_ccfpg.ccfpg.presets import recipe_names

    assert search_space.build("ccfpg", True, tune=["recipe"])["recipe"].choices == tuple(recipe_names())  # every one
    from sb3_ccfpg.common.aggregator import ATTENTION_SCORES

    scores = search_space.build("ccfpg", True, tune=["attention_score"])["attention_score"].choices
    assert scores == tuple(ATTENTION_SCORES)
    with pytest.raises(ValueError, match=r"--space: no registered algorithm has \['gama'\]"):
        search_space.build("ccfpg", True, overrides={"gama": {"type": "float", "low": 0.9, "high": 0.99}})
    with pytest.raises(ValueError, match="choose from"):
        search_space.build("ccfpg", True, tune=["gamma"])
    with pytest.raises(ValueError, match="low <= high"):
        search_space.build("ccfpg", True, overrides={"tau": {"type": "float", "low": 1, "high": 0}})
    # what a space can draw must pass the constructor's rules, before any study is made with it
    for name, spec, message in [
        ("message_dim", {"type": "float", "low": 1, "high": 4}, "it can draw 1.0, but message_dim must be an integer"),
        ("gamma", {"type": "float", "low": 0.5, "high": 1.5}, r"it can draw 1.5, but gamma must be a number in \["),
        ("n_critics", {"type": "categorical", "choices": [1, 3]}, "it can draw 3, but n_critics must be one of"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=rf"^--space {name}: {message}"):
            search_space.build("ccfpg", True, overrides={name: spec})


def test_every_setting_a_recipe_uses_lies_in_the_range_the_tuner_searches():
    """A sweep over an ingredient can reach the value its recipe fixes (0, an ingredient off, aside:
    a log-uniform range cannot hold it, and ``--set NAME=0`` fixes it)."""
    from sb3_ccfpg.ccfpg.presets import recipe, recipe_names

    searchable = {**search_space.DEFAULT, **search_space.OPTIONAL}
    used = [(name, setting, value) for name in recipe_names() for setting, value in recipe(name).items()]
    assert [setting for _, setting, _ in used if setting not in searchable] == []  # each one --tune takes
    outside = [(name, s, v) for name, s, v in used if v != 0 and not _within(searchable[s], v)]
    assert outside == []
    assert _within(searchable["param_noise_distance"], 1.0) and not _within(searchable["pre_tanh_l2"], 1.0)


def test_the_tuning_readme_documents_every_parameter_the_tuner_can_search():
    text = (REPO_ROOT / "tuning" / "README.md").read_text()
    table = text.split("## The search space")[1].split("\n\n")[1]
    names = {**search_space.DEFAULT, **search_space.ON_POLICY_DEFAULT, **search_space.OPTIONAL}
    assert [name for name in names if f"`{name}`" not in table] == []


def _within(param: search_space.Param, value) -> bool:
    return value in param.choices if param.type == "categorical" else param.low <= value <= param.high


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "PredatorPrey-7"], "unknown env 'PredatorPrey-7'; registered ids are"),
        (["--env", "PredatorPrey-3", "--algo", "td3"], "unknown algo 'td3'; expected one of"),
        (["--env", "PredatorPrey-3", "--set", "gamma"], "--set expects key=value, got 'gamma'"),
        (["--env", "PredatorPrey-3", "--set", "gama=0.9"], "unknown hyperparameters ['gama']"),
        (["--env", "PredatorPrey-3", "--set", "seed=5"], "['seed'] belong to the run, not to ccfpg's settings"),
        (["--env", "PredatorPrey-3", "--set", "policy=Nope"], "policy must be one of ['CCFPGPolicy', 'MlpPolicy'"),
        (["--env", "PredatorPrey-3", "--set", "device=nope"], "Expected one of cpu, cuda"),
        (["--env", "PredatorPrey-3", "--tune", "gamma"], "--tune: unknown parameters ['gamma']"),
        (["--env", "PredatorPrey-3", "--storage", "postgresql://nobody@127.0.0.1:1/none"], "cannot reach storage"),
        (["--env", "PredatorPrey-3", "--storage", "mongodb://host/db"], "unknown database kind 'mongodb'"),
        (["--env", "PredatorPrey-3", "--storage", "not a url"], "is not a database URL"),
        (["--env", "PredatorPrey-3", "--timesteps", "10"], "must be a multiple of the evaluation interval (2000)"),
        (["--env", "PredatorPrey-3", "--timesteps", "4000", "--last", "3"], "--last 3 exceeds the 2 evaluations"),
        (["--env", "PredatorPrey-3", "--algo", "facmac", "--tune", "attention_dim"], "facmac has no such parameter"),
        (["--env", "PredatorPrey-3", "--tune", "critic_attention_dim"], "ccfpg has no such parameter"),
        (["--env", "PredatorPrey-3", "--startup-trials", "-1"], "--startup-trials must be >= 0"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, message):
    done = run_search(tmp_path, *args, check=False)
    assert done.returncode == 2 and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("search.py: ")
    assert list(tmp_path.iterdir()) == []


def test_a_study_with_another_direction_is_refused(tmp_path):
    db = tmp_path / "shared.db"
    optuna.create_study(study_name="loss", storage=f"sqlite:///{db}", direction="minimize")
    done = run_search(tmp_path, *TINY, "--storage", f"sqlite:///{db}", "--study-name", "loss", check=False)
    assert done.returncode == 2 and "direction ['minimize']" in done.stderr
    assert "pick another --study-name" in done.stderr
    assert len(optuna.load_study(study_name="loss", storage=f"sqlite:///{db}").trials) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shared.db"]


def test_a_study_of_someone_elses_with_trials_is_refused_without_waiting(tmp_path, monkeypatch):
    from sb3_ccfpg.experiment import studies

    storage = open_storage(f"sqlite:///{tmp_path / 's.db'}", heartbeat=5)
    theirs = optuna.create_study(study_name="theirs", storage=storage, direction="maximize")
    theirs.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=1)
    waits = []
    monkeypatch.setattr(studies.time, "sleep", waits.append)
    with pytest.raises(StorageError, match=r"has no \['env'\] settings: not made by this command"):
        open_study(storage, "theirs", {"env": "PredatorPrey-3"})
    assert waits == []  # only a study without trials may still be in its creator's hands
    optuna.create_study(study_name="empty", storage=storage, direction="maximize")
    with pytest.raises(StorageError, match="not made by this command"):
        open_study(storage, "empty", {"env": "PredatorPrey-3"})
    assert waits == [1] * 30


def test_open_study_refuses_other_settings_in_python(tmp_path):
    storage = open_storage(f"sqlite:///{tmp_path / 's.db'}", heartbeat=5)
    open_study(storage, "s", {"env": "PredatorPrey-3"})
    assert open_study(storage, "s", {"env": "PredatorPrey-3"}).user_attrs["env"] == "PredatorPrey-3"
    with pytest.raises(StorageError, match="env: study has 'PredatorPrey-3', this command 'PredatorPrey-6'"):
        open_study(storage, "s", {"env": "PredatorPrey-6"})


def test_optuna_dashboard_reads_the_embedded_storage(sweep):
    import socket
    import urllib.request

    tmp_path = sweep[0]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dashboard = Path(sys.executable).with_name("optuna-dashboard")
    server = subprocess.Popen([str(dashboard), f"sqlite:///{tmp_path / 'runs/tuning/optuna.db'}", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        for _ in range(60):
            try:
                body = urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=2).read().decode()
                break
            except OSError:
                time.sleep(0.5)
        else:
            pytest.fail("optuna-dashboard did not answer")
        assert "PredatorPrey-3__ccfpg" in body
    finally:
        server.terminate()
        server.wait()


def test_two_workers_never_claim_the_same_queued_trial(tmp_path):
    # SQLite takes no row lock for SELECT ... FOR UPDATE, so Optuna's read-then-write claim of a
    # waiting trial could hand it to two workers: here one pauses between the read and the write
    import threading

    url = f"sqlite:///{tmp_path / 's.db'}"
    first, second = open_storage(url, heartbeat=5), open_storage(url, heartbeat=5)
    study = open_study(first, "q", {"env": "PredatorPrey-3"})
    study.enqueue_trial({"x": 1})
    trial_id = study.trials[0]._trial_id
    reading = threading.Event()

    def pause_after_reading(conn, cursor, statement, *args) -> None:
        if statement.lstrip().upper().startswith("SELECT") and "FROM trials" in statement and not reading.is_set():
            reading.set()
            time.sleep(1.0)  # the other worker claims meanwhile, if it can

    sqlalchemy.event.listen(first.engine, "after_cursor_execute", pause_after_reading)
    claims: dict[str, bool] = {}
    running = optuna.trial.TrialState.RUNNING
    slow = threading.Thread(target=lambda: claims.update(first=first.set_trial_state_values(trial_id, running)))
    slow.start()
    assert reading.wait(10)
    claims["second"] = second.set_trial_state_values(trial_id, running)
    slow.join()
    assert sorted(claims.values()) == [False, True], claims  # exactly one worker has it


@pytest.mark.parametrize("algo", ["ccfpg", "fcmnet"])
def test_a_trials_curve_is_that_of_ccfpg_train_with_its_settings(tmp_path, algo):
    """Each seed of a trial is the run ``ccfpg train --seed k`` makes: evaluated at the step as it
    is, and with its own random generators though the seeds learn in turns in one process."""
    from sb3_ccfpg.cli import main

    fixed = {"ccfpg": {"learning_starts": 100, "batch_size": 4, "buffer_size": 50, "actor_lr": 0.01},
             "fcmnet": {"n_steps": 64, "batch_size": 32, "learning_rate": 0.001}}[algo]  # fmt: skip
    task = search.Task(env="PredatorPrey-6", algo=algo, timesteps=300, eval_every=100, eval_episodes=5, seeds=2,
                       last=2, fixed=fixed, space={})  # fmt: skip
    study = optuna.create_study(direction="maximize")
    study.optimize(lambda trial: search.train_and_score(trial, task), n_trials=1)
    curve = study.trials[0].user_attrs["curve"]
    sets = [f"--set={name}={value}" for name, value in fixed.items()]
    runs = []
    for seed in (0, 1):
        main(["train", "--env", "PredatorPrey-6", "--algo", algo, "--seed", str(seed), "--timesteps", "300",
              "--eval-every", "100", "--eval-episodes", "5", "--log-dir", str(tmp_path), *sets])  # fmt: skip
        runs.append(np.load(tmp_path / f"PredatorPrey-6__{algo}__seed{seed}" / "evaluations.npz")["results"].mean(1))
    assert [step for step, _ in curve] == [100, 200, 300]
    np.testing.assert_allclose([value for _, value in curve], np.mean(runs, axis=0))
    assert len({tuple(r) for r in runs}) == 2  # the seeds differ: the check is not of one run twice
