"""Parameter noise on the actors while collecting: one draw per env and episode, the perturbed
actor exactly theta + sigma z, sigma adapted to the target distance, the learned actor untouched."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_ccfpg import CCFPG, FACMAC
from sb3_ccfpg.ccfpg.actor import Actor
from sb3_ccfpg.common import param_noise
from sb3_ccfpg.common.param_noise import ParameterNoise


def actor(shared: bool = True) -> Actor:
    th.manual_seed(0)
    return Actor(n_agents=3, in_features=5, hidden=[8], action_mask=th.ones(3, 2), shared=shared)


@pytest.mark.parametrize("shared", [True, False])
def test_each_env_acts_with_its_own_perturbed_parameters(shared):
    net = actor(shared)
    noise = ParameterNoise({"actor": net}, distance=0.2, scale=0.3, seed=0)
    noise.redraw(n_envs=2, episode_start=None)
    inputs = th.randn(2, 3, 5)
    actions = noise.act(inputs, unperturbed=net(inputs))
    for e in range(2):
        perturbed = copy.deepcopy(net)
        with th.no_grad():
            for name, p in perturbed.named_parameters():
                p += 0.3 * noise.z["actor"][name][e]
        th.testing.assert_close(actions[e], perturbed(inputs[e : e + 1])[0])
    assert not th.allclose(actions[0], net(inputs[:1])[0])


def test_a_draw_is_kept_through_an_episode_and_renewed_where_one_begins():
    noise = ParameterNoise({"actor": actor()}, distance=0.2, seed=0)
    noise.redraw(n_envs=2, episode_start=None)
    first = {name: z.clone() for name, z in noise.z["actor"].items()}
    noise.redraw(n_envs=2, episode_start=np.array([False, False]))
    for name, z in noise.z["actor"].items():
        th.testing.assert_close(z, first[name])
    noise.redraw(n_envs=2, episode_start=np.array([False, True]))  # env 1's next episode
    for name, z in noise.z["actor"].items():
        th.testing.assert_close(z[0], first[name][0])
        assert not th.allclose(z[1], first[name][1])


def test_the_scale_grows_while_the_actions_stay_nearer_than_the_target_and_shrinks_past_it():
    noise = ParameterNoise({"actor": actor()}, distance=0.2, scale=1.0, seed=0)
    noise.adapt(0.1)
    assert noise.scale == pytest.approx(param_noise.ADAPTATION)
    noise.adapt(0.3)
    noise.adapt(0.3)
    assert noise.scale == pytest.approx(1 / param_noise.ADAPTATION)
    with pytest.raises(ValueError, match="distance must be > 0"):
        ParameterNoise({"actor": actor()}, distance=0.0)


def test_the_measured_distance_settles_at_the_target():
    net = actor()
    noise = ParameterNoise({"actor": net}, distance=0.1, scale=1.0, seed=0)
    inputs = th.randn(1, 3, 5)
    for step in range(2000):  # a new draw every 25 steps, as episodes would
        noise.redraw(1, np.array([step % 25 == 0]))
        noise.act(inputs, unperturbed=net(inputs))
    assert noise.scale < 0.5  # came down from 1
    recent = []
    for step in range(500):
        noise.redraw(1, np.array([step % 25 == 0]))
        noise.act(inputs, unperturbed=net(inputs))
        recent.append(noise.last_distance)
    assert np.mean(recent) == pytest.approx(0.1, rel=0.3)


def collected(model, steps: int) -> dict[str, th.Tensor]:
    model.learn(steps, reset_num_timesteps=False)
    return {name: z.clone() for name, z in model._param_noise.z["actor"].items()}


@pytest.mark.parametrize("cls", [CCFPG, FACMAC])
def test_collection_perturbs_per_episode_and_leaves_the_learned_actor_alone(cls):
    # MLP actors collect step by step; no update happens before learning_starts
    model = cls("PredatorPrey-3", seed=0, policy="CCFPGPolicy", learning_starts=1_000, param_noise_distance=0.2)
    before = [p.detach().clone() for p in model.policy.actor.parameters()]
    first = collected(model, 10)
    same_episode = collected(model, 10)
    next_episode = collected(model, 10)  # steps 20 to 30: the second episode began at 25
    for name in first:
        th.testing.assert_close(same_episode[name], first[name])
        assert not th.allclose(next_episode[name], first[name])
    for p, q in zip(model.policy.actor.parameters(), before):
        th.testing.assert_close(p, q)
    assert model.param_noise_scale != 0.2  # adapted on every step


def test_greedy_actions_and_everything_else_drawn_are_as_without_it():
    plain = CCFPG("PredatorPrey-3", seed=0, learning_starts=1_000)
    assert plain.param_noise_distance == 0.0 and plain._param_noise is None  # the paper's: none
    noisy = CCFPG("PredatorPrey-3", seed=0, learning_starts=1_000, param_noise_distance=0.3)
    plain.learn(50)
    noisy.learn(50)
    obs = plain.env.reset()
    np.testing.assert_array_equal(noisy.predict(obs, deterministic=True)[0], plain.predict(obs, deterministic=True)[0])
    stored = [m.replay_buffer.episodes["actions"][:2] for m in (plain, noisy)]
    assert not np.allclose(*stored)  # collected with the perturbed actors...
    firsts = [m.replay_buffer.episodes["observations"]["obs"][:2, 0] for m in (plain, noisy)]
    np.testing.assert_array_equal(*firsts)  # ...from the same first observations: the env drew the same


def test_no_draw_during_the_warm_up():
    model = CCFPG("PredatorPrey-3", seed=0, learning_starts=1_000, warmup_steps=50, param_noise_distance=0.2)
    model.learn(50)
    assert model._param_noise.z is None and model.param_noise_scale is None
    model.learn(25, reset_num_timesteps=False)
    assert model._param_noise.z is not None and model.param_noise_scale is not None


def test_a_recurrent_actor_acts_through_its_perturbed_gru_and_sends_the_unperturbed_messages():
    model = CCFPG("PredatorPrey-3", seed=0, learning_starts=1_000, param_noise_distance=0.5)
    policy, noise = model.policy, model._param_noise
    assert set(noise.modules) == {"trajectory", "actor"}
    noise.redraw(1, None)
    perturbed = copy.deepcopy(policy)  # its GRU and head: theta + scale z, set before each step
    obs, state, h_perturbed = model.env.reset(), None, None
    for step in range(3):
        with th.no_grad():
            for module in ("trajectory", "actor"):
                theta = dict(getattr(policy, module).named_parameters())
                for name, p in getattr(perturbed, module).named_parameters():
                    p.copy_(theta[name] + noise.scale * noise.z[module][name][0])
        th.manual_seed(step)
        actions, m_agg, next_state = policy.explore(obs, state, None, noise)
        th.manual_seed(step)
        _, clean_m_agg, clean_state = policy.explore(obs, state, None)
        np.testing.assert_allclose(m_agg, clean_m_agg)  # the messages: the unperturbed GRU's
        np.testing.assert_allclose(next_state[0], clean_state[0])  # and so the state carried on
        o, _ = policy.split(policy.obs_to_tensor(obs)[0])
        last = th.zeros(1, 3, 2) if state is None else th.as_tensor(state[1])
        with th.no_grad():
            h, h_perturbed = perturbed.trajectory(policy._with_id(o[:, None], last[:, None]), h_perturbed)
            inputs = policy._with_id(h[:, 0], th.as_tensor(m_agg).reshape(1, 3, -1))
            np.testing.assert_allclose(actions, perturbed.actor(inputs).numpy(), atol=1e-5)
        state = policy.continue_with(next_state, actions)
        obs, *_ = model.env.step(actions)
    noise.redraw(1, np.array([True]))  # a new episode: the perturbed GRU restarts from zeros too
    np.testing.assert_array_equal(noise.hidden.numpy(), 0.0)


def test_several_envs_each_get_a_draw():
    env = make_vec_env("PredatorPrey-3", n_envs=2, seed=0)
    model = CCFPG(env, seed=0, learning_starts=1_000, param_noise_distance=0.2)
    model.learn(50)
    for z in [*model._param_noise.z["trajectory"].values(), *model._param_noise.z["actor"].values()]:
        assert z.shape[0] == 2 and not th.allclose(z[0], z[1])


def test_the_scale_is_saved_and_resumed(tmp_path):
    model = CCFPG("PredatorPrey-3", seed=0, learning_starts=1_000, param_noise_distance=0.2)
    model.learn(50)
    model.save(tmp_path / "m.zip")
    loaded = CCFPG.load(tmp_path / "m.zip")
    assert loaded.param_noise_distance == 0.2 and loaded._param_noise is not None
    assert loaded.param_noise_scale == model.param_noise_scale == loaded._param_noise.scale


@pytest.mark.parametrize("value", [-0.1, "far"])
def test_a_negative_distance_is_refused(value):
    with pytest.raises(ValueError, match="param_noise_distance must be a number >= 0"):
        CCFPG("PredatorPrey-3", param_noise_distance=value)
