"""``ccfpg train``: run folders, the evaluation protocol, resuming, seeds, bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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
    assert [path.name for path in sorted((run / "checkpoints").iterdir())] == [
        "rl_model_200_steps.zip",
        "rl_model_400_steps.zip",
        "rl_model_replay_buffer_400_steps.pkl",  # the older buffer went once this one was written
    ]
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
    # The replay buffer came back with the checkpoint. SB3 checkpoints just before a step's
    # transition is stored, so each 400-step leg leaves 15 finished episodes: 30 with the buffer
    # restored, 15 without it.
    from stable_baselines3.common.save_util import load_from_pkl

    assert load_from_pkl(run / "checkpoints" / "rl_model_replay_buffer_800_steps.pkl").size() == 30
    assert (run / "progress_until_400.csv").exists() and (run / "progress.csv").exists()


def test_n_envs_collect_side_by_side_and_a_resume_keeps_them(tmp_path):
    from sb3_ccfpg import CCFPG

    run = train(tmp_path, "--n-envs", "2")
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["n_envs"] == 2
    # two 25-step episodes end together, then two updates: one per episode, as with one env
    assert config["hyperparameters"]["train_freq"] == [25, "step"] and config["hyperparameters"]["gradient_steps"] == 2
    assert CCFPG.load(run / "model").n_envs == 2
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [200, 400]  # env steps, not calls
    main(["train", "--resume", str(run), "--timesteps", "800"])
    model = CCFPG.load(run / "model")
    assert model.n_envs == 2 and model.num_timesteps == 800
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [200, 400, 600, 800]


def test_runs_of_neighbouring_seeds_share_no_env_seed(tmp_path):
    from sb3_ccfpg.cli import make_model

    config = {"env": "PredatorPrey-3", "algo": "ccfpg", "n_envs": 3, "settings": {}}
    first_obs = [make_model({**config, "seed": seed}, tmp_path).env.reset()["obs"] for seed in (0, 1)]
    # SB3 alone would give seed 0 envs 0, 1, 2 and seed 1 envs 1, 2, 3: shared episode starts
    assert not any(np.array_equal(a, b) for a in first_obs[0] for b in first_obs[1])


def fail_mid_save(monkeypatch, method: str, step: int) -> None:
    """Make CCFPG's ``method`` write half its file at ``step`` and fail, like a disk running full."""
    from sb3_ccfpg import CCFPG

    real = getattr(CCFPG, method)

    def save(model, path, *args, **kwargs):
        real(model, path, *args, **kwargs)
        if f"_{step}_steps" in str(path):
            written = Path(path)
            written.write_bytes(written.read_bytes()[: written.stat().st_size // 2])
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(CCFPG, method, save)


def test_resume_falls_back_past_a_checkpoint_cut_short(tmp_path, monkeypatch, capsys):
    fail_mid_save(monkeypatch, "save_replay_buffer", 400)
    with pytest.raises(OSError):
        train(tmp_path)
    monkeypatch.undo()
    run = tmp_path / "PredatorPrey-3__ccfpg__seed0"
    checkpoints = run / "checkpoints"
    assert (checkpoints / "rl_model_replay_buffer_200_steps.pkl").exists()  # kept until 400's is whole
    main(["train", "--resume", str(run), "--timesteps", "600"])
    assert "skipped incomplete checkpoints ['rl_model_400_steps.zip" in capsys.readouterr().err
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [200, 400, 600]  # 400 made again from 200
    diagnostics = (run / "diagnostics.csv").read_text().splitlines()[1:]
    assert [int(row.split(",")[0]) for row in diagnostics] == [200, 400, 600]  # the abandoned 400's row went too
    fail_mid_save(monkeypatch, "save", 800)
    with pytest.raises(OSError):
        main(["train", "--resume", str(run), "--timesteps", "800"])
    monkeypatch.undo()
    main(["train", "--resume", str(run), "--timesteps", "800"])
    assert "rl_model_800_steps.zip (the model zip was cut short)" in capsys.readouterr().err
    assert trained_steps(run / "model.zip") == 800
    for path in checkpoints.glob("rl_model_replay_buffer_*"):
        path.unlink()
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run), "--timesteps", "1000"])
    assert "no checkpoint continues the run faithfully" in capsys.readouterr().err
    assert yaml.safe_load((run / "config.yaml").read_text())["timesteps"] == 800  # the refused total is not kept


def test_a_finished_run_is_not_trained_again(tmp_path):
    run = train(tmp_path)
    before = (run / "model.zip").read_bytes()
    for more in ([], ["--timesteps", "300"], ["--timesteps", "400"]):
        with pytest.raises(SystemExit) as exit_info:
            main(["train", "--resume", str(run), *more])
        assert exit_info.value.code == 2
    assert (run / "model.zip").read_bytes() == before  # neither retrained nor cut back
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [200, 400]
    main(["train", "--resume", str(run), "--timesteps", "600"])  # a larger total trains it on
    assert trained_steps(run / "model.zip") == 600


def test_an_on_policy_run_checkpoints_between_rollouts_and_resumes_from_them(tmp_path, capsys):
    from sb3_ccfpg import FCMNet

    small = ["--set", "n_steps=64", "--set", "batch_size=2", "--set", "encoder_dim=8", "--set", "channel_dim=8"]
    main(["train", "--env", "PredatorPrey-3", "--algo", "fcmnet", "--log-dir", str(tmp_path), "--timesteps", "320",
          "--eval-every", "64", "--eval-episodes", "1", "--checkpoint-every", "100", *small])  # fmt: skip
    run = tmp_path / "PredatorPrey-3__fcmnet__seed0"
    checkpoints = run / "checkpoints"
    # no replay buffer; each save as the first rollout after 100 and 200 steps starts (steps 128, 256)
    assert sorted(path.name for path in checkpoints.iterdir()) == ["rl_model_128_steps.zip", "rl_model_256_steps.zip"]
    assert FCMNet.load(checkpoints / "rl_model_256_steps.zip").num_timesteps == 256
    # a checkpoint saved mid-rollout (SB3's own callback's) counts steps never trained on: passed over
    (checkpoints / "rl_model_300_steps.zip").write_bytes((checkpoints / "rl_model_256_steps.zip").read_bytes())
    main(["train", "--resume", str(run), "--timesteps", "384"])
    assert "rl_model_300_steps.zip (saved mid-rollout: step 300 is not a multiple of 64)" in capsys.readouterr().err
    assert FCMNet.load(run / "model").num_timesteps == 384
    assert np.load(run / "evaluations.npz")["timesteps"].tolist() == [64, 128, 192, 256, 320, 384]  # 320 anew


def test_nested_numbers_in_settings_are_numbers(tmp_path):
    run = train(tmp_path, "--set", "policy_kwargs={optimizer_kwargs: {weight_decay: 1e-5}}")
    settings = yaml.safe_load((run / "config.yaml").read_text())["settings"]
    assert settings["policy_kwargs"] == {"optimizer_kwargs": {"weight_decay": 1e-5}}


def trained_steps(path: Path) -> int:
    from sb3_ccfpg import CCFPG

    return CCFPG.load(path).num_timesteps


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
    (["--set", "learning_rate=0.001"], "ccfpg (CCFPG) has two learning rates (Table 1): pass actor_lr and critic_lr"),
    (["--resume", "/nonexistent"], "is not a run folder"),
    (["--seeds", ""], "--seeds expects a range"),
    (["--seeds", "5,5"], "--seeds 5,5 names seed(s) [5] more than once"),
    (["--seeds", "0-1", "--seed", "3"], "--seed and --seeds both given; pass one"),
    (["--resume", "x", "--eval-every", "25", "--algo", "facmac"], "drop --algo, --eval-every"),
    (["--set", "seed=5"], "['seed'] belong to the run, not to ccfpg's settings"),
    (["--set", "action_noise=foo"], "action_noise must be \"default\" (Gaussian, action_noise_std), null (none) or"),
    (["--set", "policy_kwargs={net_arch: [64, 64]}"], "net_arch must be a mapping of actor, critic and encoder"),
    (["--seeds", "0-1", "--set", "gamm=0.9"], "unknown hyperparameters"),
    (["--resume", "x", "--seeds", "0-1"], "--resume continues a run as it was configured"),
    (["--eval-every", "-5"], "--eval-every must be >= 1"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be >= 1"),
    (["--n-envs", "0"], "--n-envs must be >= 1"),
    (["--resume", "x", "--n-envs", "2"], "continues a run as it was configured; drop --n-envs"),
    (["--n-envs", "3", "--timesteps", "1000"], "--timesteps 1000 is not a multiple of --n-envs 3"),
    (["--n-envs", "3", "--timesteps", "6000"], "--eval-every 2000 is not a multiple of --n-envs 3"),
    (["--set", "policy=CCFPGPolicy", "--n-envs", "2"], "add --set gradient_steps=2 to keep the preset's ratio"),
    (["--config", "/nonexistent.yaml"], "cannot read --config"),
    (["--set", "gamma=abc"], "gamma must be a number in [0, 1], got 'abc'"),
    (["--set", "batch_size=-4"], "batch_size must be an integer >= 1, got -4"),
    (["--set", "train_freq=[1, epsiode]"], "train_freq must be an integer >= 1 or a pair"),
    (["--set", "recipe=fast"], "recipe must be one of ['paper', 'trainable'"),
    (["--seeds", "0-1", "--set", "tau=0"], "tau must be a number in (0, 1], got 0"),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_info:
        log_dir = [] if "--resume" in args else ["--log-dir", str(tmp_path / "runs")]  # --resume refuses it
        main(["train", *log_dir, *args])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message.split(r"\[")[0] in err.replace("\\", "")
    assert not (tmp_path / "runs").exists()  # nothing written


def test_numbers_in_exponent_form_are_numbers(tmp_path):
    run = train(tmp_path, "--set", "actor_lr=1e-3")
    assert yaml.safe_load((run / "config.yaml").read_text())["hyperparameters"]["actor_lr"] == 0.001


def test_compare_splits_a_message_dimension_sweep_and_refuses_repeated_seeds(tmp_path):
    for d, final in [(2, 10.0), (6, 20.0)]:
        run = fake_run(tmp_path / f"runs_d{d}", "PredatorPrey-6", "ccfpg", 0, [0.0, final])
        config = yaml.safe_load((run / "config.yaml").read_text())
        (run / "config.yaml").write_text(yaml.safe_dump({**config, "hyperparameters": {"message_dim": d}}))
    main(["compare", str(tmp_path / "runs_d2"), str(tmp_path / "runs_d6"), "--out", str(tmp_path / "r"), "--last", "1"])
    table = (tmp_path / "r" / "final_returns.md").read_text()
    assert "| PredatorPrey-6 | ccfpg (D=2) | 10.00 ± — | 1 |" in table  # one seed: no standard error
    assert "| PredatorPrey-6 | ccfpg (D=6) | 20.00 ± — | 1 |" in table
    fake_run(tmp_path / "again", "PredatorPrey-6", "facmac", 0, [1.0])
    fake_run(tmp_path / "again2", "PredatorPrey-6", "facmac", 0, [2.0])
    with pytest.raises(SystemExit) as exit_info:
        main(["compare", str(tmp_path / "again"), str(tmp_path / "again2")])
    assert exit_info.value.code == 2


def test_an_unknown_algo_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "maddpg"])
    assert exit_info.value.code == 2 and "invalid choice: 'maddpg'" in capsys.readouterr().err


def fake_run(root, env, algo, seed, curve):
    """A run folder with a known evaluation curve (3 episodes per evaluation, mean = curve)."""
    run = root / f"{env}__{algo}__seed{seed}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"env": env, "algo": algo, "seed": seed}))
    curve = np.asarray(curve, dtype=float)
    results = np.stack([curve - 1, curve, curve + 1], axis=1)
    steps = np.arange(1, len(curve) + 1) * 2000
    np.savez(run / "evaluations.npz", timesteps=steps, results=results, ep_lengths=np.full(results.shape, 25))
    return run


def test_compare_writes_the_papers_curves_and_tables(tmp_path, capsys):
    for seed, final in enumerate([10.0, 20.0, 30.0]):
        fake_run(tmp_path / "runs", "PredatorPrey-6", "ccfpg", seed, [0.0, final / 2, final])
        fake_run(tmp_path / "runs", "PredatorPrey-6", "facmac", seed, [0.0, 1.0, 2.0 + seed])
    starting = tmp_path / "runs" / "PredatorPrey-6__ccfpg__seed3"  # training beside them, not yet evaluated
    starting.mkdir()
    (starting / "config.yaml").write_text(yaml.safe_dump({"env": "PredatorPrey-6", "algo": "ccfpg", "seed": 3}))
    main(["compare", str(tmp_path / "runs"), "--out", str(tmp_path / "report"), "--last", "1"])
    printed = capsys.readouterr()
    assert printed.err == f"ccfpg compare: skipped {starting} has no evaluations yet\n"
    report = tmp_path / "report"
    assert (report / "curves_PredatorPrey-6.png").exists()
    curves = (report / "curves.csv").read_text().splitlines()
    assert "PredatorPrey-6,ccfpg,6000,20.0,10.0,30.0,3" in curves  # mean and min-max across seeds
    table = (report / "final_returns.md").read_text()
    assert "| PredatorPrey-6 | ccfpg | 20.00 ± 5.77 | 3 | 6000 |" in table  # se = std(10, 20, 30) / sqrt(3)
    assert "| PredatorPrey-6 | facmac | 3.00 ± 0.58 | 3 | 6000 |" in table
    boot = (report / "bootstrap.csv").read_text().splitlines()[1].split(",")
    assert boot[:2] == ["PredatorPrey-6", "ccfpg"] and 10.0 <= float(boot[3]) < 20.0 < float(boot[4]) <= 30.0
    assert "ccfpg | 20.00 ± 5.77" in printed.out


def test_compare_says_which_runs_have_fewer_evaluations_than_last(tmp_path, capsys):
    short = fake_run(tmp_path / "runs", "PredatorPrey-6", "ccfpg", 0, [0.0, 4.0])
    fake_run(tmp_path / "runs", "PredatorPrey-6", "ccfpg", 1, [0.0, 0.0, 6.0, 8.0])
    main(["compare", str(tmp_path / "runs"), "--out", str(tmp_path / "report"), "--last", "3"])
    err = capsys.readouterr().err
    assert err == (f"ccfpg compare: {short} has 2 evaluations, fewer than --last 3: "
                   "its final return averages all of them\n")  # fmt: skip
    table = (tmp_path / "report" / "final_returns.md").read_text()
    assert "| ccfpg | 3.33 ± 1.33 | 2 |" in table  # seed 0: mean(0, 4) = 2; seed 1: mean(0, 6, 8) = 4.67
    assert "averaged over all they have: PredatorPrey-6__ccfpg__seed0 (2)." in table


def test_evaluate_a_run_prints_mean_and_standard_error_and_renders(tmp_path, capsys):
    run = train(tmp_path)
    main(["evaluate", str(run), "--episodes", "4", "--render", str(tmp_path / "episode.gif")])
    out = capsys.readouterr().out
    assert "(mean ± standard error, 4 greedy episodes)" in out
    from PIL import Image

    assert Image.open(tmp_path / "episode.gif").n_frames == 26


def test_evaluate_without_offscreen_gl_still_prints_the_return_and_says_in_one_line_what_to_install(
    tmp_path, capsys, monkeypatch
):
    """On a headless machine without EGL or OSMesa, the HalfCheetah env refuses rgb_array when made:
    the evaluation still prints, and the GIF is declined in one line naming the packages."""
    import os

    from ccfpg_envs import rendering
    from sb3_ccfpg import CCFPG

    monkeypatch.setattr(rendering, "_chosen_backend", None)
    monkeypatch.setattr(rendering, "display_available", lambda: False)
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: False)
    for name in ("MUJOCO_GL", "PYOPENGL_PLATFORM"):
        monkeypatch.delenv(name, raising=False)
    run = tmp_path / "hc"
    run.mkdir()
    CCFPG("MultiAgentHalfCheetah-2x3", buffer_size=100, seed=0).save(run / "model.zip")
    main(["evaluate", str(run), "--episodes", "1", "--render", str(run / "episode.gif")])
    out, err = capsys.readouterr()
    assert "on MultiAgentHalfCheetah-2x3: " in out and " ± — (mean ± standard error, 1 greedy episode)" in out
    assert err.startswith("no GIF: MultiAgentHalfCheetah-2x3 cannot render here (MuJoCo cannot render offscreen")
    assert "apt-get install" in err and len(err.splitlines()) == 1
    assert not (run / "episode.gif").exists() and "MUJOCO_GL" not in os.environ


def test_evaluate_takes_any_folder_with_a_model_and_knows_the_task_it_was_trained_on(tmp_path, capsys):
    run = train(tmp_path)
    demo = tmp_path / "demo"  # as `make demo` writes it: a model and its curve, no config.yaml
    demo.mkdir()
    (run / "model.zip").rename(demo / "model.zip")
    main(["evaluate", str(demo), "--episodes", "2"])
    assert f"{demo / 'model.zip'} on PredatorPrey-3:" in capsys.readouterr().out
    main(["evaluate", str(demo / "model.zip"), "--episodes", "2", "--messages-zeroed"])
    assert "2 greedy episodes, messages zeroed)" in capsys.readouterr().out
    runs = tmp_path / "runs"  # make demo, then make notebook (or ccfpg compare runs): no run yet
    runs.mkdir()
    demo.rename(runs / "demo")
    with pytest.raises(SystemExit) as exit_info:
        main(["compare", str(runs)])
    error = capsys.readouterr().err
    assert exit_info.value.code == 2 and f"{runs / 'demo'} holds a model but no config.yaml" in error
    assert f"`ccfpg evaluate {runs / 'demo'}` evaluates it" in error and "makes a run" in error


def test_evaluate_uses_the_env_a_model_was_made_with(tmp_path, capsys):
    import ccfpg_envs
    from sb3_ccfpg import CCFPG

    model = CCFPG(ccfpg_envs.make("PredatorPrey-3", max_cycles=10, toroidal=True), learning_starts=20, batch_size=2)
    model.learn(40)
    assert model.env_kwargs == {"max_cycles": 10, "toroidal": True}
    model.save(tmp_path / "custom")
    main(["evaluate", str(tmp_path / "custom.zip"), "--episodes", "2", "--render", str(tmp_path / "custom.gif")])
    assert "custom.zip on PredatorPrey-3 (max_cycles=10, toroidal=True): " in capsys.readouterr().out
    main(["evaluate", str(tmp_path / "custom"), "--episodes", "1"])  # SB3's load("custom") form
    assert "custom.zip on PredatorPrey-3 (max_cycles=10, toroidal=True): " in capsys.readouterr().out
    from PIL import Image

    assert Image.open(tmp_path / "custom.gif").n_frames == 11  # its own 10-step episodes, not 25


def test_evaluate_refuses_to_zero_the_messages_of_a_model_without_any(tmp_path, capsys):
    train(tmp_path, "--algo", "facmac")
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", str(tmp_path / "PredatorPrey-3__facmac__seed0"), "--messages-zeroed"])
    assert exit_info.value.code == 2 and "it sends no messages to set to zero" in capsys.readouterr().err


@pytest.mark.parametrize(("command", "message"), [
    (lambda p: ["compare", str(p / "empty")], "no runs in"),
    (lambda p: ["compare", str(fake_empty(p))], "has evaluations yet"),  # no run of the folder has
    (lambda p: ["evaluate", str(td3_model(p)), "--env", "PredatorPrey-3"], "is a TD3 save; expected a CCFPG or FACMAC"),
    (lambda p: ["evaluate", str(p / "nothing.zip")], "neither a folder with a model nor a model file"),
    (lambda p: ["evaluate", str(not_a_save(p))], "junk.zip is not a Stable-Baselines3 save (a zip holding its data)"),
    (lambda p: ["evaluate", str(p / "empty")], "has no model yet (no model.zip, no checkpoint)"),
    (lambda p: ["evaluate", str(td3_model(p)), "--env", "Pendulum-v1"], "unknown env 'Pendulum-v1'"),
    (lambda p: ["compare", str(p), "--last", "0"], "--last must be >= 1"),
])  # fmt: skip
def test_evaluate_and_compare_bad_input(tmp_path, capsys, command, message):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(command(tmp_path))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def not_a_save(root):
    (root / "junk.zip").write_text("not a zip")
    return root / "junk.zip"


def fake_empty(root):
    run = root / "runs" / "PredatorPrey-6__ccfpg__seed0"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"env": "PredatorPrey-6", "algo": "ccfpg", "seed": 0}))
    return root / "runs"


def td3_model(root):
    from stable_baselines3 import TD3

    TD3("MlpPolicy", "Pendulum-v1").save(root / "td3")
    return root / "td3.zip"
