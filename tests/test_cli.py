"""``ccfpg train``: run folders, the evaluation protocol, resuming, seeds, bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from sb3_ccfpg.cli import main

FAST = ["--timesteps", "400", "--eval-every", "200", "--eval-episodes", "2", "--checkpoint-every", "200"]
SMALL = ["--set", "batch_size=4", "--set", "learning_starts=100", "--set", "buffer_size=100"]


def train(tmp_path, *extra):
    main(["train", "--env", "PredatorPrey-3", "--log-dir", str(tmp_path), *FAST, *SMALL, *extra])
    return tmp_path / "PredatorPrey-3__ccfpg__seed0"


def test_a_run_folder_holds_config_logs_checkpoints_curve_and_model(tmp_path):
    run = train(tmp_path)
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["env"] == "PredatorPrey-3" and config["settings"]["batch_size"] == 4
    assert config["hyperparameters"]["gamma"] == 0.85 and config["hyperparameters"]["policy"] == "RecurrentPolicy"
    assert (run / "progress.csv").exists() and list(run.glob("events.out.tfevents*"))
    assert (run / "checkpoints" / "rl_model_200_steps.zip").exists()
    assert (run / "checkpoints" / "rl_model_replay_buffer_200_steps.pkl").exists()
    assert (run / "model.zip").exists()
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [200, 400] and evaluations["results"].shape == (2, 2)
    rows = (run / "evaluations.csv").read_text().splitlines()
    assert rows[0] == "timesteps,mean,std,min,max,episodes" and len(rows) == 3


def test_resume_continues_model_buffer_and_curve(tmp_path):
    run = train(tmp_path)
    config = yaml.safe_load((run / "config.yaml").read_text())
    config["timesteps"] = 800  # as if the run had been stopped at 400 of 800
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    main(["train", "--resume", str(run)])
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [200, 400, 600, 800]
    assert len((run / "evaluations.csv").read_text().splitlines()) == 5
    from sb3_ccfpg import CCFPG

    model = CCFPG.load(run / "model")
    assert model.num_timesteps == 800


def test_seeds_run_in_parallel_processes(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "sb3_ccfpg", "train", "--env", "PredatorPrey-3", "--algo", "facmac", "--seeds", "0-1",
         "--log-dir", str(tmp_path), "--timesteps", "200", "--eval-every", "100", "--eval-episodes", "1", *SMALL],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    for seed in (0, 1):
        assert (tmp_path / f"PredatorPrey-3__facmac__seed{seed}" / "model.zip").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--seeds", "3-1"], "empty range"),
    (["--seeds", "a"], "--seeds expects a range"),
    (["--env", "PredatorPrey-7"], "unknown env 'PredatorPrey-7'; registered ids are"),
    (["--set", "gamma"], "--set expects key=value"),
    (["--set", "gamm=0.9"], r"unknown hyperparameters \['gamm'\]"),
    (["--resume", "/nonexistent"], "is not a run folder"),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--log-dir", str(tmp_path), *args])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message.split(r"\[")[0] in err.replace("\\", "")


def test_an_unknown_algo_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "maddpg"])
    assert exit_info.value.code == 2 and "invalid choice: 'maddpg'" in capsys.readouterr().err
