"""Every hyperparameter is checked up front, in one place, by the constructor, the CLI and the tuner."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import ccfpg_envs
from sb3_ccfpg import CCFPG, FACMAC
from sb3_ccfpg.common import hyperparameters

REPO_ROOT = Path(__file__).resolve().parents[1]

#: a value each rule must refuse, and the words of its message
BAD = {
    "gamma": ("abc", "gamma must be a number in [0, 1], got 'abc'"),
    "tau": (0.0, "tau must be a number in (0, 1], got 0.0"),
    "actor_lr": (-1e-3, "actor_lr must be a number >= 0 or a schedule"),
    "batch_size": (-4, "batch_size must be an integer >= 1, got -4"),
    "buffer_size": (1.5, "buffer_size must be an integer >= 1, got 1.5"),
    "learning_starts": (True, "learning_starts must be an integer >= 0, got True"),
    "train_freq": ((1, "epoch"), "train_freq must be an integer >= 1 or a pair"),
    "message_dim": (0, "message_dim must be an integer >= 1, got 0"),
    "message_noise_std": (float("nan"), "message_noise_std must be a number >= 0, got nan"),
    "adam_eps": (0, "adam_eps must be a number > 0, got 0"),
    "attention_score_l2": (-0.1, "attention_score_l2 must be a number >= 0, got -0.1"),
    "critic_layer_norm": ("yes", "critic_layer_norm must be true or false, got 'yes'"),
    "n_critics": (3, "n_critics must be one of [1, 2], got 3"),
    "policy_delay": (0, "policy_delay must be an integer >= 1, got 0"),
    "recipe": ("fast", "recipe must be one of ['paper', 'trainable'"),
    "n_threads": (0, "n_threads must be an integer >= 1, got 0"),
    "policy": ("FooPolicy", "policy must be one of ['CCFPGPolicy', 'MlpPolicy', 'MultiInputPolicy', 'Recurrent"),
    "action_noise": ("normal", 'action_noise must be "default" (Gaussian, action_noise_std), null (none) or an SB3'),
    "policy_kwargs": ({"net_arch": {"critic": [0]}}, "net_arch must be a mapping of actor, critic and encoder to"),
}


@pytest.mark.parametrize(("name", "bad"), BAD.items())
def test_the_constructor_refuses_a_bad_value_naming_the_argument(name, bad):
    value, message = bad
    with pytest.raises(ValueError) as error:
        CCFPG("PredatorPrey-3", **{name: value})
    assert str(error.value).startswith(message)


@pytest.mark.parametrize(("name", "value", "message"), [
    ("net_arch", {"actor": [64, -1]}, "net_arch must be a mapping of actor, critic and encoder"),
    ("net_arch", {"critics": [64]}, "net_arch must be a mapping of actor, critic and encoder"),
    ("hypernet_layers", 3, "hypernet_layers must be one of [1, 2], got 3"),
])  # fmt: skip
def test_the_preset_only_values_have_rules_too(name, value, message):
    with pytest.raises(ValueError) as error:
        hyperparameters.check(name, value)
    assert str(error.value).startswith(message)


def test_every_preset_value_passes_its_own_rules():
    from sb3_ccfpg.ccfpg import presets

    for env_id in [*presets.preset_ids(), None]:
        for recipe in presets.recipe_names():
            resolved = presets.resolve(env_id, {"recipe": recipe})
            hyperparameters.check_all({k: v for k, v in resolved.items() if k != "mlp_policy"})
    assert set(presets.preset_for(None)) - {"mlp_policy"} <= set(hyperparameters.SPEC) | {"recipe"}


def test_facmac_checks_the_same_values():
    with pytest.raises(ValueError, match="gamma must be a number in"):
        FACMAC("MultiAgentHalfCheetah-2x3", gamma=2.0)


def test_learn_refuses_a_negative_budget_and_predict_a_wrong_observation():
    model = CCFPG("PredatorPrey-3", policy="CCFPGPolicy")
    with pytest.raises(ValueError, match=r"total_timesteps must be an integer >= 0 \(env steps to train\), got -5"):
        model.learn(-5)
    with pytest.raises(ValueError, match=r"predict expects a joint-view observation: a dict with 'obs' of shape"):
        model.predict(np.zeros(5))
    with pytest.raises(ValueError, match=r"got 'state' of shape \(3,\)"):
        model.predict({"obs": np.zeros(48), "state": np.zeros(3)})
    obs, _ = ccfpg_envs.make("PredatorPrey-3").reset(seed=0)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    assert model.predict(obs)[0].shape == (3, 2) and model.predict(batch)[0].shape == (2, 3, 2)


def test_the_tuner_refuses_a_bad_value_in_one_line_and_writes_nothing(tmp_path):
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "tuning" / "search.py"), "--env", "PredatorPrey-3", "--set", "gamma=abc",
         "--out-dir", str(tmp_path / "out")],
        capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip() == "search.py: gamma must be a number in [0, 1], got 'abc'"
    assert not (tmp_path / "out").exists()


def test_numpy_numbers_are_taken_as_the_python_numbers_they_hold():
    from sb3_ccfpg import FCMNet

    model = CCFPG("PredatorPrey-3", seed=np.int64(3), batch_size=np.int64(8), critic_lr=np.float64(1e-3))
    assert model.seed == 3 and type(model.hyperparameters["batch_size"]) is int and model.batch_size == 8
    fcmnet = FCMNet("PredatorPrey-3", seed=np.int64(1), n_steps=np.int64(16), learning_rate=np.float32(0.5))
    assert fcmnet.hyperparameters["n_steps"] == 16 and fcmnet.lr_schedule(1.0) == np.float32(0.5)
    assert type(fcmnet.n_steps) is int and fcmnet.hyperparameters["batch_size"] == 1  # 16 steps, 16 minibatches
    with pytest.raises(ValueError, match=r"seed must be an integer >= 0, got -1$"):
        CCFPG("PredatorPrey-3", seed=np.int64(-1))


def test_what_sb3_accepts_is_accepted():
    # SB3's -1: as many updates as env steps collected (25 per 25-step episode here)
    model = CCFPG("PredatorPrey-3", gradient_steps=-1, learning_starts=25, batch_size=4, seed=0)
    model.learn(1e2)  # a float that is an integer, as configs write 1e6
    assert model.num_timesteps == 100 and model._n_updates == 3 * 25
    with pytest.raises(ValueError, match=r"total_timesteps must be an integer >= 0 \(env steps to train\), got 100.5"):
        model.learn(100.5)
    with pytest.raises(ValueError, match=r"gradient_steps must be an integer >= 0, or -1"):
        CCFPG("PredatorPrey-3", gradient_steps=-2)
    assert type(CCFPG("PredatorPrey-3", policy="MultiInputPolicy").policy).__name__ == "CCFPGPolicy"  # SB3's Dict name


def test_schedules_are_never_read_past_the_end_of_training():
    model = CCFPG("PredatorPrey-3", actor_lr=lambda progress: 1e-3 * progress, learning_starts=10, batch_size=4)
    model.learn(60)  # collection in whole episodes runs to 75 steps
    assert model.num_timesteps == 75 and model._current_progress_remaining == 0.0
    assert [group["lr"] for group in model.policy.actor_optimizer.param_groups] == [0.0]  # not -0.00025


def test_mistakes_sb3_users_make_are_explained():
    with pytest.raises(ValueError, match=r"'MlpPolicy' is a policy's name given as the env: CCFPG takes the env first"):
        CCFPG("MlpPolicy", "PredatorPrey-3")
    with pytest.raises(TypeError, match=r"^FACMAC needs a multi-agent joint view"):
        FACMAC("CartPole-v1")
    for algorithm in (CCFPG, FACMAC):  # SB3's one rate: Python would only call the name unexpected
        with pytest.raises(TypeError, match=rf"^{algorithm.__name__} has two learning rates .+ pass actor_lr"):
            algorithm("PredatorPrey-3", learning_rate=1e-3)
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    normalised = VecNormalize(DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")]), norm_obs_keys=["obs", "state"])
    with pytest.raises(
        ValueError, match="the recurrent policy stores whole episodes, which its replay buffer does not"
    ):
        CCFPG(normalised)
    CCFPG(normalised, policy="CCFPGPolicy")  # transitions: SB3's normalisation applies
    model = CCFPG("PredatorPrey-3")
    obs, _ = ccfpg_envs.make("PredatorPrey-3").reset(seed=0)
    _, one_env = model.predict(obs)
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    with pytest.raises(ValueError, match=r"state must be what predict returned for these 2 env\(s\)"):
        model.predict(batch, state=one_env)
    with pytest.raises(ValueError, match=r"episode_start must hold one flag per env \(2\), got shape \(3,\)"):
        model.predict(batch, episode_start=np.zeros(3, bool))


def test_policy_kwargs_merge_into_the_settings_and_leave_adams_eps_to_adam_eps():
    from sb3_ccfpg import FCMNet

    decay = {"optimizer_kwargs": {"weight_decay": 1e-4}}
    for model in (CCFPG("PredatorPrey-3", adam_eps=0.05, policy_kwargs=decay),
                  FCMNet("PredatorPrey-3", adam_eps=1e-3, policy_kwargs=decay)):  # fmt: skip
        optimizers = [o for o in vars(model.policy).values() if isinstance(o, torch.optim.Optimizer)]
        assert optimizers and all(o.defaults["weight_decay"] == 1e-4 for o in optimizers)
        assert all(o.defaults["eps"] == model.hyperparameters["adam_eps"] for o in optimizers)  # as recorded
    partial = CCFPG("PredatorPrey-3", policy_kwargs={"net_arch": {"encoder": [16]}})
    assert partial.policy.net_arch["encoder"] == [16] and partial.policy.net_arch["critic"] == [64, 64]  # the preset's
    with pytest.raises(ValueError, match=r"optimizer_kwargs'\]\['eps'\]: set Adam's eps with adam_eps"):
        CCFPG("PredatorPrey-3", policy_kwargs={"optimizer_kwargs": {"eps": 1e-4}})
