"""Registration with Gymnasium and PettingZoo, and PettingZoo's own API and seed tests."""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

import ccfpg_envs
from ccfpg_envs import predator_prey_v0

EXPECTED_IDS = [
    "PredatorPrey-3",
    "PredatorPrey-6",
    "PredatorPrey-9",
    "PredatorPrey-12",
    "MultiAgentHalfCheetah-2x3",
    "MultiAgentHalfCheetah-6x1",
]


def test_exactly_the_documented_ids_are_registered_everywhere():
    assert list(ccfpg_envs.ENV_IDS) == EXPECTED_IDS
    for env_id in EXPECTED_IDS:
        assert env_id in gymnasium.registry
        assert env_id in pettingzoo.parallel_registry and env_id in pettingzoo.aec_registry


# PettingZoo's tests pass a dummy reset option on purpose; predator-prey warns that it ignores it.
pytestmark = pytest.mark.filterwarnings("ignore:ignoring unknown reset options")


@pytest.mark.parametrize("env_id", EXPECTED_IDS)
def test_pettingzoo_parallel_api_and_seed_tests(env_id):
    parallel_api_test(pettingzoo.make("parallel", env_id), num_cycles=1000)
    parallel_seed_test(lambda: pettingzoo.make("parallel", env_id), num_cycles=200)


@pytest.mark.parametrize("env_id", ["PredatorPrey-3", "MultiAgentHalfCheetah-2x3"])
def test_pettingzoo_aec_api_test(env_id):
    api_test(pettingzoo.make("aec", env_id), num_cycles=100)


def test_max_cycles_is_honoured_through_the_module_convention():
    max_cycles_test(predator_prey_v0)


def test_gymnasium_make_works_in_a_fresh_interpreter():
    code = (
        "import gymnasium\n"
        "env = gymnasium.make('ccfpg_envs:PredatorPrey-6')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(obs['obs'].shape, env.action_space.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(180,) (6, 2)"


def test_keyword_arguments_pass_through_make():
    env = gymnasium.make("PredatorPrey-3", max_cycles=4, view_radius=0.1, team_reward="sum")
    assert env.unwrapped.par_env.view_radius == 0.1 and env.unwrapped.team_reward == "sum"
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        if env.step(env.action_space.sample())[3]:
            break
    assert steps == 4
    par = pettingzoo.make("parallel", "MultiAgentHalfCheetah-2x3", observation="library")
    assert par.observation_space("agent_0").shape == (12,)
    assert pettingzoo.make("parallel", "PredatorPrey-6", max_cycles=10).max_cycles == 10


def test_make_helpers_build_the_registered_envs():
    view = ccfpg_envs.make("PredatorPrey-9")
    assert view.n_agents == 9 and view.observation_space["obs"].shape == (9 * 44,)
    par = ccfpg_envs.make_parallel("MultiAgentHalfCheetah-6x1")
    assert par.max_num_agents == 6 and par.state_space.shape == (17,)


def test_make_gives_the_spec_gymnasium_make_would():
    view = ccfpg_envs.make("PredatorPrey-3", max_cycles=4, team_reward="sum")
    assert view.spec.id == "PredatorPrey-3" and view.spec.max_episode_steps is None
    again = gymnasium.make(view.spec)  # the spec makes the same env
    assert again.unwrapped.par_env.max_cycles == 4 and again.unwrapped.team_reward == "sum"
    assert again.spec.kwargs == view.spec.kwargs and gymnasium.make("PredatorPrey-3").spec.max_episode_steps is None


def test_a_joint_view_of_this_packages_pettingzoo_env_knows_its_id_and_kwargs():
    from ccfpg_envs import mamujoco_v0

    for par_env in (pettingzoo.make("parallel", "PredatorPrey-6", max_cycles=10), ccfpg_envs.make_parallel(
            "PredatorPrey-6", max_cycles=10), predator_prey_v0.parallel_env(n_predators=6, max_cycles=10)):  # fmt: skip
        view = ccfpg_envs.JointView(par_env, team_reward="sum")
        assert view.registered_id == "PredatorPrey-6"
        assert view.spec.kwargs == {"env_id": "PredatorPrey-6", "max_cycles": 10, "team_reward": "sum"}
    assert ccfpg_envs.JointView(predator_prey_v0.parallel_env()).registered_id == "PredatorPrey-3"  # its default
    assert ccfpg_envs.JointView(mamujoco_v0.parallel_env(agent_conf="2x3")).registered_id == "MultiAgentHalfCheetah-2x3"
    for other in (predator_prey_v0.parallel_env(n_predators=5), ccfpg_envs.RelayGame()):  # no registered id
        view = ccfpg_envs.JointView(other)
        assert view.registered_id is None and view.spec is None


def test_unknown_ids_list_the_registered_ones():
    with pytest.raises(ValueError, match=r"registered ids are \['PredatorPrey-3'.*'MultiAgentHalfCheetah-6x1'\]"):
        ccfpg_envs.make("PredatorPrey-7")
    with pytest.raises(ValueError, match="registered ids are"):
        ccfpg_envs.make_parallel("HalfCheetah-6x1")
    with pytest.raises(pettingzoo.env_registry.exceptions.NameNotFound, match="PredatorPrey-3"):
        pettingzoo.make("parallel", "PredatorPrey-7")


def test_joint_views_are_deterministic_under_a_seed():
    def rollout(env_id: str) -> list[np.ndarray]:
        env = ccfpg_envs.make(env_id)
        env.action_space.seed(0)
        obs, _ = env.reset(seed=11)
        out = [obs["state"]]
        for _ in range(30):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            out.append(obs["state"])
            if terminated or truncated:
                obs, _ = env.reset()
        return out

    for env_id in ("PredatorPrey-6", "MultiAgentHalfCheetah-6x1"):
        assert all(np.array_equal(a, b) for a, b in zip(rollout(env_id), rollout(env_id)))
