"""Multi-Agent HalfCheetah over gymnasium-robotics' MaMuJoCo: partitions, observations, state."""

from __future__ import annotations

import numpy as np
import pytest

from ccfpg_envs import mamujoco_v0


@pytest.fixture(scope="module")
def cheetah_6x1():
    env = mamujoco_v0.parallel_env(agent_conf="6x1")
    yield env
    env.close()


@pytest.mark.parametrize(("conf", "n_agents", "obs_dim", "act_dim"), [("2x3", 2, 3, 3), ("6x1", 6, 1, 1)])
def test_partitions_and_the_papers_observation_setting(conf, n_agents, obs_dim, act_dim):
    env = mamujoco_v0.parallel_env(agent_conf=conf)
    obs, _ = env.reset(seed=0)
    assert env.agents == [f"agent_{i}" for i in range(n_agents)]
    assert all(o.shape == (obs_dim,) and o.dtype == np.float32 for o in obs.values())
    assert all(env.action_space(a).shape == (act_dim,) for a in env.agents)
    assert env.state_space.shape == env.state().shape == (17,)
    assert env.state().dtype == np.float32
    env.close()


def test_each_agent_sees_only_its_own_joint_positions():
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    qpos = env.single_agent_env.unwrapped.data.qpos
    # HalfCheetah qpos: rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot; the
    # library lists an agent's joints foot first.
    np.testing.assert_allclose(obs["agent_0"], qpos[[5, 4, 3]], rtol=1e-6)
    np.testing.assert_allclose(obs["agent_1"], qpos[[8, 7, 6]], rtol=1e-6)
    env.close()


def test_the_librarys_richer_observations_stay_reachable():
    env = mamujoco_v0.parallel_env(agent_conf="6x1", observation="library")
    assert [env.observation_space(a).shape[0] for a in env.possible_agents] == [9, 9, 8, 9, 9, 8]
    env.close()
    # positions only, out to the neighbouring joint across the torso (bthigh <-> fthigh)
    env = mamujoco_v0.parallel_env(agent_conf="2x3", agent_obsk=1)
    assert [env.observation_space(a).shape[0] for a in env.possible_agents] == [4, 4]
    env.close()


def test_actions_drive_the_partitioned_joints(cheetah_6x1):
    env = cheetah_6x1
    env.reset(seed=0)
    actions = {a: np.zeros(1, dtype=np.float32) for a in env.agents}
    actions["agent_4"] = np.ones(1, dtype=np.float32)  # fshin
    env.step(actions)
    ctrl = env.single_agent_env.unwrapped.data.ctrl
    np.testing.assert_array_equal(ctrl, [0, 0, 0, 0, 1, 0])


def test_team_reward_is_forward_velocity_minus_control_cost(cheetah_6x1):
    env = cheetah_6x1
    env.reset(seed=0)
    actions = {a: np.full(1, 0.5, dtype=np.float32) for a in env.agents}
    _, rewards, _, _, infos = env.step(actions)
    info = infos["agent_0"]
    expected = info["x_velocity"] - 0.1 * 6 * 0.25
    assert len(set(rewards.values())) == 1
    assert rewards["agent_0"] == pytest.approx(expected)
    assert infos["agent_0"] is not infos["agent_1"]  # each agent owns its info dict


def test_truncates_at_1000_steps_and_then_refuses_to_step():
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    env.reset(seed=0)
    zero = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    steps, truncs = 0, {}
    while env.agents:
        _, _, terms, truncs, _ = env.step(zero)
        steps += 1
        assert not any(terms.values())
    assert steps == 1000 and all(truncs.values())
    assert env.possible_agents == ["agent_0", "agent_1"]  # not emptied along with agents
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zero)
    env.reset(seed=1)
    assert env.agents == env.possible_agents
    env.close()


def test_max_cycles_sets_the_time_limit():
    env = mamujoco_v0.parallel_env(agent_conf="6x1", max_cycles=7)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(1, dtype=np.float32) for a in env.agents})
        steps += 1
    assert steps == 7
    env.close()


def test_seeded_resets_reproduce_trajectories():
    def rollout() -> list[np.ndarray]:
        env = mamujoco_v0.parallel_env(agent_conf="2x3")
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        states = [env.state()]
        for _ in range(20):
            env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})
            states.append(env.state())
        env.close()
        return states

    assert all(np.array_equal(a, b) for a, b in zip(rollout(), rollout()))


def test_other_scenarios_pass_through_the_adapter():
    env = mamujoco_v0.parallel_env(scenario="Swimmer", agent_conf="2x1")
    obs, _ = env.reset(seed=0)
    assert len(obs) == 2 and env.state_space.shape == env.state().shape
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"agent_conf": "3x2"}, r"agent_conf for HalfCheetah must be one of \['2x3', '6x1'\]"),
        ({"scenario": "Cheetah"}, "scenario must be one of"),
        ({"observation": "full"}, r"observation must be one of \['paper', 'library'\]"),
        ({"max_cycles": 0}, "max_cycles must be an integer >= 1"),
    ],
)
def test_impossible_arguments_say_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mamujoco_v0.parallel_env(**kwargs)


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ({"agent_0": np.zeros(3)}, r"missing: \['agent_1'\]"),
        ({"agent_0": np.zeros(3), "agent_1": np.zeros(2)}, "must have shape"),
        ({"agent_0": np.zeros(3), "agent_1": np.array([0, np.nan, 0])}, r"NaN or infinite values for \['agent_1'\]"),
    ],
)
def test_bad_actions_never_reach_the_physics(actions, message):
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    env.reset(seed=0)
    before = env.state()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    np.testing.assert_array_equal(env.state(), before)
    env.close()
