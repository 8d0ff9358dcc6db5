"""JointView: one Gymnasium env for a PettingZoo team, as SB3 consumes it."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor
from toy_envs import DiscreteTeam, HeterogeneousTeam

import ccfpg_envs
from ccfpg_envs import JointView, predator_prey_v0


@pytest.mark.parametrize("env_id", ccfpg_envs.ENV_IDS)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id):
    env = ccfpg_envs.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
    env.close()


def test_checkers_pass_on_a_heterogeneous_team_too():
    env = JointView(HeterogeneousTeam())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)


def test_observations_are_stacked_zero_padded_and_state_is_the_envs():
    par = predator_prey_v0.parallel_env(n_predators=6)
    env = JointView(par)
    obs, info = env.reset(seed=0)
    assert env.observation_space["obs"].shape == (6 * 30,)
    stacked = obs["obs"].reshape(6, 30)
    for i, _agent in enumerate(par.possible_agents):
        np.testing.assert_array_equal(stacked[i], par._observation[i])
    np.testing.assert_array_equal(obs["state"], par.state())
    assert obs["obs"].dtype == obs["state"].dtype == np.float32
    assert info["active"].all()


def test_heterogeneous_widths_pad_observations_and_rescale_actions():
    team = HeterogeneousTeam()
    env = JointView(team)
    assert env.observation_space["obs"].shape == (2 * 3,)
    assert env.action_space.shape == (2, 2)
    assert (env.obs_dims, env.action_dims) == ([2, 3], [1, 2])
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([[-1.0, 0.7], [0.0, 1.0]], dtype=np.float32))
    # a's [0, 2] bound: -1 -> 0; b's [-4, 4]: (0, 1) -> (0, 4); a's padded entry (0.7) is ignored
    np.testing.assert_allclose(team.received[-1]["a"], [0.0])
    np.testing.assert_allclose(team.received[-1]["b"], [0.0, 4.0])
    np.testing.assert_allclose(obs["obs"].reshape(2, 3), [[0.0, 1.0, 0.0], [0.0, 4.0, 1.0]])
    # no state(): the state is the concatenated (unpadded) observations
    np.testing.assert_allclose(obs["state"], [0.0, 1.0, 0.0, 4.0, 1.0])
    assert reward == 1.0 and not terminated and not truncated
    assert info["agents"] == {"a": {"t": 1}, "b": {"t": 1}}


class StateWithoutSpace(HeterogeneousTeam):
    """An env whose ``state()`` has no ``state_space`` to give its shape."""

    def state(self):
        return np.zeros(7)


def test_a_state_without_a_state_space_is_refused_not_replaced():
    with pytest.raises(ValueError, match=r"StateWithoutSpace defines state\(\) but no state_space.*state='concat'"):
        JointView(StateWithoutSpace())
    assert JointView(StateWithoutSpace(), state="concat").observation_space["state"].shape == (5,)
    with pytest.raises(ValueError, match=r"StateWithoutSpace has no state_space$"):
        JointView(StateWithoutSpace(), state="env")
    with pytest.raises(ValueError, match=r"HeterogeneousTeam has no state\(\) and no state_space$"):
        JointView(HeterogeneousTeam(), state="env")
    wrapped = JointView(BaseParallelWrapper(HeterogeneousTeam()))  # the wrapper's state() forwards PettingZoo's default
    assert wrapped.observation_space["state"].shape == (5,)


class StateOfTheWrapper(BaseParallelWrapper):
    """A wrapper that gives the team a state of its own, with its space."""

    state_space = gymnasium.spaces.Box(-1.0, 1.0, (7,), np.float32)

    def state(self):
        return np.full(7, 0.5, dtype=np.float32)


class SpaceWithoutState(HeterogeneousTeam):
    state_space = gymnasium.spaces.Box(-1.0, 1.0, (7,), np.float32)


def test_a_wrappers_own_state_is_the_state_and_a_space_without_a_state_is_refused():
    for state in ("auto", "env"):
        view = JointView(StateOfTheWrapper(HeterogeneousTeam()), state=state)
        obs, _ = view.reset(seed=0)
        assert view.observation_space["state"].shape == (7,) and (obs["state"] == 0.5).all()
    with pytest.raises(ValueError, match=r"SpaceWithoutState declares a state_space but no state\(\).*state='concat'"):
        JointView(SpaceWithoutState())  # it failed at reset, in PettingZoo's default state()
    assert JointView(SpaceWithoutState(), state="concat").observation_space["state"].shape == (5,)


def test_an_agent_that_leaves_is_padded_with_zeros_and_gets_no_action():
    team = HeterogeneousTeam(b_leaves_at=2)
    env = JointView(team)
    env.reset(seed=0)
    env.step(np.zeros((2, 2), dtype=np.float32))
    obs, _, terminated, truncated, info = env.step(np.zeros((2, 2), dtype=np.float32))
    assert not terminated and not truncated
    assert list(info["active"]) == [True, False]
    obs, *_ = env.step(np.ones((2, 2), dtype=np.float32))
    assert set(team.received[-1]) == {"a"}
    np.testing.assert_array_equal(obs["obs"].reshape(2, 3)[1], 0.0)


def test_the_final_observation_of_an_episode_is_kept():
    env = JointView(HeterogeneousTeam(episode_length=2))
    env.reset(seed=0)
    env.step(np.zeros((2, 2), dtype=np.float32))
    obs, _, _, truncated, info = env.step(np.ones((2, 2), dtype=np.float32))
    assert truncated and not info["active"].any()
    # SB3 bootstraps from this observation: it must be the env's, not zeros
    np.testing.assert_allclose(obs["obs"].reshape(2, 3), [[2.0, 2.0, 0.0], [4.0, 4.0, 2.0]])
    np.testing.assert_allclose(obs["state"], [2.0, 2.0, 4.0, 4.0, 2.0])


def test_the_stacked_fast_path_and_the_dict_path_agree():
    fast, generic = JointView(predator_prey_v0.parallel_env()), JointView(predator_prey_v0.parallel_env())
    generic._stacked = False  # force the per-agent dict path
    rng = np.random.default_rng(0)
    a, b = fast.reset(seed=4)[0], generic.reset(seed=4)[0]
    for _ in range(25):
        np.testing.assert_array_equal(a["obs"], b["obs"])
        np.testing.assert_array_equal(a["state"], b["state"])
        action = rng.uniform(-1, 1, fast.action_space.shape).astype(np.float32)
        a, ra, ta, ua, _ = fast.step(action)
        b, rb, tb, ub, _ = generic.step(action)
        assert (ra, ta, ua) == (rb, tb, ub)
    np.testing.assert_array_equal(a["obs"], b["obs"])
    assert ua and np.abs(a["obs"]).sum() > 0


def test_episode_end_maps_to_truncated_and_further_steps_are_refused():
    env = JointView(HeterogeneousTeam(episode_length=3))
    env.reset(seed=0)
    flags = [env.step(np.zeros((2, 2), dtype=np.float32))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 2), dtype=np.float32))


def test_team_reward_modes():
    team = HeterogeneousTeam(rewards=(1.0, 3.0))
    advice = r"JointView\(env, team_reward='sum'\) or 'mean' \(for a registered id: ccfpg_envs.make\(id, team_reward="
    with pytest.raises(ValueError, match=advice):
        env = JointView(team)
        env.reset()
        env.step(np.zeros((2, 2), dtype=np.float32))
    for mode, expected in [("sum", 4.0), ("mean", 2.0)]:
        env = JointView(HeterogeneousTeam(rewards=(1.0, 3.0)), team_reward=mode)
        env.reset()
        assert env.step(np.zeros((2, 2), dtype=np.float32))[1] == expected


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros((2, 3)), r"action must have shape \(2, 2\)"),
        (np.zeros(4), r"action must have shape \(2, 2\)"),
        (np.array([[0.0, 0.0], [np.inf, 0.0]]), r"NaN or infinite values for \['b'\]"),
    ],
)
def test_bad_joint_actions_raise_before_the_env_steps(action, message):
    team = HeterogeneousTeam()
    env = JointView(team)
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(action)
    assert team.received == []


def test_non_box_spaces_are_refused_with_a_reason():
    with pytest.raises(TypeError, match="Box \\(continuous\\) action spaces"):
        JointView(DiscreteTeam())
    with pytest.raises(TypeError, match="ParallelEnv"):
        JointView(gymnasium.make("CartPole-v1"))


def test_monitor_records_team_episodes():
    env = Monitor(ccfpg_envs.make("PredatorPrey-3"))
    env.reset(seed=0)
    done, total = False, 0.0
    while not done:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        done = terminated or truncated
    assert info["episode"]["l"] == 25 and info["episode"]["r"] == pytest.approx(total)


def test_vec_envs_and_vec_monitor_work():
    def make():
        return ccfpg_envs.make("PredatorPrey-3")

    for vec in (DummyVecEnv([make, make]), SubprocVecEnv([make, make], start_method="forkserver")):
        vec = VecMonitor(vec)
        vec.seed(0)
        obs = vec.reset()
        assert obs["obs"].shape == (2, 48) and obs["state"].shape == (2, 48)
        episodes = []
        for _ in range(50):
            obs, _rewards, _dones, infos = vec.step(np.stack([vec.action_space.sample() for _ in range(2)]))
            episodes += [info["episode"] for info in infos if "episode" in info]
        assert len(episodes) == 4 and all(ep["l"] == 25 for ep in episodes)
        # time-limit truncations are flagged for bootstrapping, with the final observation
        assert all(info["TimeLimit.truncated"] for info in infos if "episode" in info)
        assert all("terminal_observation" in info for info in infos if "episode" in info)
        vec.close()


def test_render_passes_through():
    env = JointView(predator_prey_v0.parallel_env(render_mode="rgb_array"))
    assert env.render_mode == "rgb_array" and "rgb_array" in env.metadata["render_modes"]
    env.reset(seed=0)
    assert env.render().shape == (400, 400, 3)
