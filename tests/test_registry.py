"""The registry of algorithms (``sb3_ccfpg.registry``) and the contract every registered algorithm
keeps, the way SB3's own tests run over its list of algorithms: construction from an id and from a
PettingZoo env, learning, save/load, callbacks, ``evaluate_policy`` and bad input, with MLP and
recurrent actors. Every command offers the registry's algorithms and no other."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import ccfpg_envs
from ccfpg_envs import predator_prey_v0
from sb3_ccfpg import CCFPG, cli, registry
from sb3_ccfpg.experiment import runs

REPO_ROOT = Path(__file__).resolve().parents[1]
NAMES = registry.names()
POLICIES = ("CCFPGPolicy", "RecurrentPolicy")
NETS = {"net_arch": {"actor": [16], "critic": [16], "encoder": [8]}, "mixer_embed_dim": 8}
RECURRENT = ("RecurrentPolicy", "FCMNetPolicy")


def policies(name: str) -> tuple[str, ...]:
    """The policies of a registered algorithm: MLP and recurrent actors off-policy, FCMNet's own."""
    return POLICIES if registry.get(name).off_policy else ("FCMNetPolicy",)


CASES = [(name, policy) for name in NAMES for policy in policies(name)]


def small(name: str, policy: str, env="PredatorPrey-3", **settings):
    """A fast model of a registered algorithm: tiny networks, updates after 4 episodes (on batches
    of 4 transitions, or of 4 episodes for the recurrent policy); on-policy, rollouts of 50 steps."""
    if policy == "FCMNetPolicy":
        nets = {"encoder_dim": 16, "critic_encoder_dim": 16, "channel_dim": 8, "memory_dim": 8}
        kwargs = {"policy": policy, "n_steps": 50, "batch_size": 25, "n_epochs": 2, **nets}
        return registry.get(name).make(env, seed=0, **{**kwargs, **settings})
    nets = {**NETS, "rnn_hidden_dim": 16} if policy == "RecurrentPolicy" else NETS
    kwargs = {"policy": policy, "policy_kwargs": nets, "learning_starts": 100, "batch_size": 4, "warmup_steps": 0}
    kwargs["buffer_size"] = 50 if policy == "RecurrentPolicy" else 1000  # episodes or transitions
    return registry.get(name).make(env, seed=0, **{**kwargs, **settings})


def greedy_actions(model, env, steps: int = 30) -> np.ndarray:
    """Greedy actions along one seeded trajectory (past an episode's end), through SB3's
    recurrent predict API (which MLP policies take and ignore)."""
    obs, _ = env.reset(seed=3)
    state, start, actions = None, np.ones(1, dtype=bool), []
    for _ in range(steps):
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        actions.append(action)
        start = np.array([terminated or truncated])
        if start[0]:
            obs, _ = env.reset()
    return np.array(actions)


class CountCalls(BaseCallback):
    def __init__(self):
        super().__init__()
        self.started = self.ended = 0

    def _on_training_start(self) -> None:
        self.started += 1

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.ended += 1


@pytest.mark.parametrize(("name", "policy"), CASES)
def test_every_algorithm_keeps_the_sb3_contract(name, policy, tmp_path):
    spec = registry.get(name)
    model = small(name, policy)
    assert type(model) is spec.cls and registry.name_of(model) == name
    assert model.recurrent == (policy in RECURRENT)
    counter = CountCalls()
    checkpoints = CheckpointCallback(save_freq=150, save_path=str(tmp_path / "checkpoints"))
    model.learn(300, callback=CallbackList([counter, checkpoints]))
    assert model.num_timesteps == 300 and counter.n_calls == 300 and counter.started == counter.ended == 1
    assert model._n_updates > 0  # it trained
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "rl_model_150_steps.zip",
        "rl_model_300_steps.zip",
    ]
    assert registry.name_of(registry.load(tmp_path / "checkpoints" / "rl_model_150_steps.zip")) == name

    model.save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
    assert data["algorithm"] == spec.cls.__name__  # what load() checks: a variant is saved by its class
    for key, value in spec.fixed.items():
        assert data[key] == value
    for loaded in (registry.load(tmp_path / "model.zip"), spec.cls.load(tmp_path / "model")):
        assert type(loaded) is spec.cls and registry.name_of(loaded) == name
        assert loaded.hyperparameters == model.hyperparameters and loaded.num_timesteps == 300
        env = ccfpg_envs.make("PredatorPrey-3")
        np.testing.assert_array_equal(greedy_actions(loaded, env), greedy_actions(model, env))
    model.policy.save(tmp_path / "policy.pt")  # SB3's BasePolicy.save/load: the networks alone
    policy = type(model.policy).load(tmp_path / "policy.pt")
    assert policy.optimizer_kwargs == model.policy.optimizer_kwargs
    np.testing.assert_array_equal(greedy_actions(policy, env), greedy_actions(model, env))

    mean, std = evaluate_policy(model, Monitor(ccfpg_envs.make("PredatorPrey-3")), n_eval_episodes=2)
    assert np.isfinite(mean) and np.isfinite(std)


@pytest.mark.parametrize(("name", "policy"), CASES)
def test_every_algorithm_takes_a_pettingzoo_parallel_env(name, policy):
    model = small(name, policy, env=predator_prey_v0.parallel_env(n_predators=3))
    by_id = small(name, policy)
    assert model.observation_space == by_id.observation_space and model.action_space == by_id.action_space
    model.learn(150)  # past learning_starts: updates run on the PettingZoo env
    action, _ = model.predict(ccfpg_envs.make("PredatorPrey-3").reset(seed=0)[0], deterministic=True)
    assert action.shape == (3, 2) and np.all(np.abs(action) <= 1)


@pytest.mark.parametrize("name", NAMES)
def test_a_pettingzoo_env_of_a_registered_task_gets_that_tasks_preset(name):
    """As ``CCFPG("PredatorPrey-3")`` would: the env's id found from the PettingZoo env itself."""
    import pettingzoo

    by_id = registry.get(name).make("PredatorPrey-3", seed=0)
    by_pettingzoo = registry.get(name).make(pettingzoo.make("parallel", "PredatorPrey-3", max_cycles=10), seed=0)
    assert by_pettingzoo.env_id == "PredatorPrey-3" and by_pettingzoo.env_kwargs == {"max_cycles": 10}
    assert by_pettingzoo.hyperparameters == by_id.hyperparameters


@pytest.mark.parametrize("name", NAMES)
def test_every_algorithm_refuses_bad_input_naming_it(name):
    spec = registry.get(name)
    with pytest.raises(ValueError, match=r"unknown hyperparameters \['gamm'\]"):
        spec.make("PredatorPrey-3", gamm=0.9)
    with pytest.raises(ValueError, match=r"gamma must be a number in \[0, 1\], got 'abc'"):
        spec.make("PredatorPrey-3", gamma="abc")
    for fixed in spec.fixed:  # what makes it this algorithm is not a setting
        with pytest.raises(ValueError, match=rf"unknown hyperparameters \['{fixed}'\]"):
            spec.make("PredatorPrey-3", **{fixed: spec.fixed[fixed]})
    for absent in spec.absent:
        with pytest.raises(ValueError, match=rf"{name} \(.+\) has no \['{absent}'\]"):
            spec.make("PredatorPrey-3", **{absent: 1})
    for own in ("seed", "verbose", "tensorboard_log"):  # make() takes them; a run's settings may not
        assert own not in spec.arguments
        with pytest.raises(ValueError, match=rf"\['{own}'\] belong to the run, not to {name}'s settings"):
            spec.kwargs({own: 1})
    if spec.off_policy:  # CCFPG's family has Table 1's two rates, not SB3's one
        assert "learning_rate" not in spec.arguments
        with pytest.raises(ValueError, match=rf"{name} \(.+\) has two learning rates .+ pass actor_lr and critic_lr"):
            spec.make("PredatorPrey-3", learning_rate=1e-3)
    else:
        assert "learning_rate" in spec.arguments
    with pytest.raises(ValueError, match="total_timesteps must be an integer >= 0"):
        small(name, policies(name)[0]).learn(-1)


@pytest.mark.parametrize("name", [n for n in NAMES if registry.get(n).off_policy])
def test_the_warm_up_actions_are_not_the_envs_own_draws(name):
    """SB3 seeds the action space with the run's seed, and an env reset with that seed draws from
    the same stream: on the relay game every warm-up action was then the agent's private value."""
    from ccfpg_envs import JointView, RelayGame

    stored = []
    for _ in range(2):
        model = registry.get(name).make(JointView(RelayGame(6, "uniform")), seed=0, policy_kwargs=NETS,
                                        learning_starts=1000, warmup_steps=1000)  # fmt: skip
        model.learn(40)
        stored.append((model.replay_buffer.actions[:40, 0], model.replay_buffer.observations["obs"][:40, 0]))
    (actions, observations), (again, _) = stored
    assert np.array_equal(actions, again)  # the same seed, the same actions
    assert abs(np.corrcoef(actions.ravel(), observations.ravel())[0, 1]) < 0.2  # 240 pairs: independent


@pytest.mark.parametrize("name", NAMES)
def test_the_tuner_searches_only_what_an_algorithm_has(name):
    sys.path.insert(0, str(REPO_ROOT))
    from tuning import space

    spec = registry.get(name)
    searched = space.build(name, recurrent=True, tune=list(space.OPTIONAL))
    assert searched and set(searched) <= spec.arguments and not set(searched) & spec.absent


def test_old_ccfpg_concat_saves_and_run_folders_load_as_ccfpg_concat(tmp_path):
    # Saved as every earlier ccfpg-concat model was: by class CCFPG, aggregator "concat".
    CCFPG("PredatorPrey-3", aggregator="concat", policy_kwargs=NETS).save(tmp_path / "concat")
    for loaded in (CCFPG.load(tmp_path / "concat"), registry.load(tmp_path / "concat.zip")):
        assert type(loaded) is CCFPG and loaded.aggregator == "concat" and registry.name_of(loaded) == "ccfpg-concat"
    config = runs.new_config("PredatorPrey-3", "ccfpg-concat", settings={"batch_size": 4})  # a config.yaml's algo
    model = runs.make_model(config, tmp_path)
    assert type(model) is CCFPG and model.aggregator == "concat"
    with pytest.raises(runs.UsageError, match=r"unknown algorithm 'maddpg'; expected one of \['ccfpg'"):
        runs.make_model({**config, "algo": "maddpg"}, tmp_path)


def test_the_registry_api():
    assert NAMES == ("ccfpg", "ccfpg-concat", "facmac", "g2anet", "fcmnet")
    assert [registry.label(n) for n in NAMES] == ["CCFPG", "CCFPG w/o attention", "FACMAC", "G2ANet", "FCMNet"]
    assert [registry.get(n).off_policy for n in NAMES] == [True, True, True, True, False]
    assert registry.get("ccfpg-concat").constructor() == 'CCFPG(env, aggregator="concat", **params)'
    assert registry.get("ccfpg").constructor() == "CCFPG(env, **params)"  # attention is CCFPG's default
    assert registry.get("ccfpg-concat").kwargs({"gamma": 0.9}) == {"aggregator": "concat", "gamma": 0.9}
    with pytest.raises(ValueError, match=r"unknown algorithm 'maddpg'; expected one of \['ccfpg', 'ccfpg-concat'"):
        registry.get("maddpg")
    with pytest.raises(ValueError, match="an algorithm named 'ccfpg' is registered already"):
        registry.register(registry.Algorithm("ccfpg", "Another", CCFPG, {"mixer": "vdn"}))
    assert registry.register(registry.get("ccfpg")) is registry.get("ccfpg")  # the same one again: once
    with pytest.raises(ValueError, match=r"CCFPG takes no \['aggregatr'\]"):
        registry.Algorithm("typo", "Typo", CCFPG, {"aggregatr": "concat"})
    assert registry.names() == NAMES  # nothing above registered anything


PLUGIN = """
from sb3_ccfpg import CCFPG
from sb3_ccfpg.registry import Algorithm


class VdnCCFPG(CCFPG):
    '''CCFPG whose Q_i are summed (VDN) instead of mixed by QMIX.'''
    # what it fixes, refused with the reason (by ccfpg train --set and the tuner alike)
    refused_arguments = {**CCFPG.refused_arguments, "mixer": "sums its Q_i (VDN): its mixer is not a setting"}

    def __init__(self, env, policy=None, **kwargs):
        super().__init__(env, policy, mixer="vdn", **kwargs)


CCFPG_VDN = Algorithm("ccfpg-vdn", "CCFPG (VDN)", VdnCCFPG, {"aggregator": "attention"})
NOT_AN_ALGORITHM = 3
"""


def plugin_package(root: Path, entries: str) -> dict[str, str]:
    """An installed package (its module and dist-info on ``PYTHONPATH``) whose entry points are
    ``entries``; the environment that makes new processes see it."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "my_algorithms.py").write_text(PLUGIN)
    info = root / "my_algorithms-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-algorithms\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{registry.ENTRY_POINTS}]\n{entries}\n")
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}


def test_another_packages_algorithm_joins_every_process_through_the_entry_point(tmp_path):
    env = plugin_package(
        tmp_path / "site", "ccfpg-vdn = my_algorithms:CCFPG_VDN\nbroken = my_algorithms:NOT_AN_ALGORITHM"
    )
    small = ["--set", "batch_size=4", "--set", "learning_starts=50", "--set", "buffer_size=200"]
    train = [sys.executable, "-m", "sb3_ccfpg", "train", "--env", "PredatorPrey-3", "--algo", "ccfpg-vdn",
             "--seeds", "0-1", "--timesteps", "100", "--eval-every", "100", "--eval-episodes", "1",
             "--log-dir", str(tmp_path / "runs"), *small]  # fmt: skip
    done = subprocess.run(train, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr  # each seed's own process knows the algorithm too
    assert "entry point broken = 'my_algorithms:NOT_AN_ALGORITHM' is left out: it is of type int" in done.stderr
    run = tmp_path / "runs" / "PredatorPrey-3__ccfpg-vdn__seed1"
    evaluate = [sys.executable, "-m", "sb3_ccfpg", "evaluate", str(run), "--episodes", "1"]
    done = subprocess.run(evaluate, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "greedy episode" in done.stdout, done.stderr
    assert yaml.safe_load((run / "config.yaml").read_text())["algo"] == "ccfpg-vdn"
    # in a process that sees the entry point: the grid is still the paper's comparison, a script
    # may register the package's algorithm itself too, and what the class fixes is refused
    look = (
        "import my_algorithms\n"
        "from reproduction import grid\n"
        "from sb3_ccfpg import registry\n"
        "registry.register(my_algorithms.CCFPG_VDN)\n"
        "print(registry.names(), grid.ALGOS, registry.known_everywhere('ccfpg-vdn'))\n"
        "registry.get('ccfpg-vdn').kwargs({'mixer': 'qmix'})\n"
    )
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT / "benchmarks"), env["PYTHONPATH"]])
    done = subprocess.run([sys.executable, "-c", look], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.stdout.strip() == f"{(*NAMES, 'ccfpg-vdn')} {NAMES} True", done.stderr
    assert "ccfpg-vdn' is left out" not in done.stderr and "is registered already" not in done.stderr
    assert "ValueError: ccfpg-vdn (CCFPG (VDN)) sums its Q_i (VDN): its mixer is not a setting" in done.stderr


def test_an_algorithm_registered_by_a_script_is_refused_for_seeds_in_processes_of_their_own(monkeypatch, capsys):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register(registry.Algorithm("mine", "Mine", CCFPG, {"mixer": "vdn"}))
    assert not registry.known_everywhere("mine") and registry.known_everywhere("ccfpg")
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--env", "PredatorPrey-3", "--algo", "mine", "--seeds", "0-1"])
    assert exit_info.value.code == 2
    assert "--algo mine is registered in this process only" in capsys.readouterr().err


def test_every_command_offers_the_registered_algorithms(tmp_path):
    commands = next(a for a in cli.parser()._actions if isinstance(a, argparse._SubParsersAction))
    train_algo = next(a for a in commands.choices["train"]._actions if a.dest == "algo")
    assert tuple(train_algo.choices) == NAMES
    # the tuner, run as the README runs it (no sys.path patch: it must import on its own)
    tuner = subprocess.run([sys.executable, str(REPO_ROOT / "tuning" / "search.py"), "--help"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert tuner.returncode == 0, tuner.stderr
    assert f"one of {', '.join(NAMES)}" in " ".join(tuner.stdout.split())
    sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
    from reproduction import grid

    assert tuple(grid.ALGOS) == NAMES


@pytest.mark.parametrize(("saved", "policy", "buffer"), [
    ("mlp", "CCFPGPolicy", "CommReplayBuffer"), ("recurrent", "RecurrentCCFPGPolicy", "EpisodeReplayBuffer"),
])  # fmt: skip
def test_models_saved_before_the_algorithms_had_folders_still_load_and_train(saved, policy, buffer):
    # saved by commit 8636989, when the policies and buffers were sb3_ccfpg.policies and sb3_ccfpg.buffers
    model = registry.load(REPO_ROOT / "tests" / "data" / f"flat_layout_ccfpg_{saved}.zip", env="PredatorPrey-3")
    assert type(model) is CCFPG and registry.name_of(model) == "ccfpg"
    assert type(model.policy).__name__ == policy and type(model.replay_buffer).__name__ == buffer
    model.learn(300)
    assert model.num_timesteps == 300


@pytest.mark.parametrize("name", NAMES)
def test_load_sets_torchs_threads_as_the_model_was_made_and_only_then(name, tmp_path):
    """``n_threads`` is process-wide: a load restores the saved setting (or load's own), and a
    model made with ``n_threads=None`` leaves torch's setting as it is."""
    import torch as th

    before = th.get_num_threads()
    try:
        small(name, policies(name)[0], n_threads=None).save(tmp_path / "untouched")
        small(name, policies(name)[0], n_threads=1).save(tmp_path / "one")
        th.set_num_threads(2)
        registry.load(tmp_path / "untouched")
        assert th.get_num_threads() == 2
        registry.load(tmp_path / "one", n_threads=None)
        assert th.get_num_threads() == 2
        registry.load(tmp_path / "one")
        assert th.get_num_threads() == 1
    finally:
        th.set_num_threads(before)


@pytest.mark.parametrize("name", [n for n in NAMES if registry.get(n).off_policy])
def test_load_takes_table_1s_rates_and_a_new_update_schedule(name, tmp_path):
    """As SB3's ``load(path, learning_rate=...)`` changes a TD3: the rates (learning_rate refused,
    as by the constructor) and, for the recurrent setup, the episodes between updates."""
    small(name, "RecurrentPolicy").save(tmp_path / "m")
    model = registry.load(tmp_path / "m", env="PredatorPrey-3", actor_lr=1e-5, critic_lr=2e-5)
    model.learn(150)  # past learning_starts: updates ran with the new rates
    assert [g["lr"] for g in model.policy.actor_optimizer.param_groups] == [1e-5]
    assert [g["lr"] for g in model.policy.critic_optimizer.param_groups] == [2e-5]
    assert (model.hyperparameters["actor_lr"], model.hyperparameters["critic_lr"]) == (1e-5, 2e-5)
    rescheduled = registry.load(tmp_path / "m", env="PredatorPrey-3", train_freq=(2, "episode"), gradient_steps=3)
    assert (rescheduled.train_freq.frequency, rescheduled.train_freq.unit.value) == (2, "episode")
    assert rescheduled.gradient_steps == 3 and rescheduled.hyperparameters["gradient_steps"] == 3
    with pytest.raises(TypeError, match="has two learning rates"):
        registry.load(tmp_path / "m", learning_rate=1e-5)
