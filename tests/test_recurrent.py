"""The recurrent setup: GRU actors over trajectories, whole-episode replay, masked updates."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

import ccfpg_envs
from sb3_ccfpg import CCFPG, FACMAC
from sb3_ccfpg.common.buffers import EpisodeReplayBuffer

TINY = {"net_arch": {"actor": [], "critic": [16], "encoder": [8]}, "rnn_hidden_dim": 16, "mixer_embed_dim": 8}


def recurrent(cls=CCFPG, env="PredatorPrey-3", **kwargs):
    kwargs.setdefault("policy", "RecurrentPolicy")
    kwargs.setdefault("policy_kwargs", TINY)
    kwargs.setdefault("learning_starts", 50)
    return cls(env, seed=kwargs.pop("seed", 0), **kwargs)


def rollout(model, env, seed: int, noise: bool = False):
    """One episode through the recurrent predict API; returns observations, actions and states."""
    obs, _ = env.reset(seed=seed)
    observations, actions, states = [obs], [], []
    state, start, done = None, np.ones(1, dtype=bool), False
    while not done:
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=not noise)
        obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        actions.append(action)
        states.append(state)
        start, done = np.zeros(1, dtype=bool), terminated or truncated
    return observations, np.array(actions), states


def test_predator_prey_presets_use_the_recurrent_setup():
    model = CCFPG("PredatorPrey-6")
    assert type(model.policy).__name__ == "RecurrentCCFPGPolicy"
    assert isinstance(model.replay_buffer, EpisodeReplayBuffer)
    assert (model.replay_buffer.buffer_size, model.replay_buffer.max_episode_steps, model.batch_size) == (5000, 25, 32)
    assert model.policy.trajectory.gru.hidden_size == 64 and model.policy.message_dim == 2
    assert type(FACMAC("PredatorPrey-6").policy).__name__ == "RecurrentCCFPGPolicy"
    # the MLP path stays what MuJoCo uses, and explicit arguments win
    assert type(CCFPG("MultiAgentHalfCheetah-2x3", buffer_size=100).policy).__name__ == "CCFPGPolicy"
    assert type(CCFPG("PredatorPrey-6", policy="CCFPGPolicy").policy).__name__ == "CCFPGPolicy"


def test_unrolled_training_forward_equals_step_by_step_collection():
    model = recurrent()
    p = model.policy
    env = ccfpg_envs.make("PredatorPrey-3")
    observations, actions, _ = rollout(model, env, seed=1)
    stepwise_messages, stepwise_q = [], []
    hidden, last = p._state_tensors(None, 1)
    with th.no_grad():
        for t, obs in enumerate(observations[:-1]):
            batch = {k: th.as_tensor(v[None]) for k, v in obs.items()}
            a, comm, hidden = p.step(batch, hidden, last)
            np.testing.assert_allclose(a.numpy()[0], actions[t], atol=1e-6)
            o, _ = p.split(batch)
            stepwise_q.append(p.q_values(o, a, comm.aggregated))
            stepwise_messages.append(comm.messages)
            last = a
        o_seq = th.as_tensor(np.stack([o["obs"] for o in observations[:-1]]))[None].view(1, 25, 3, -1)
        a_seq = th.as_tensor(actions)[None]
        prev = th.cat([th.zeros_like(a_seq[:, :1]), a_seq[:, :-1]], dim=1)
        h, _ = p.unroll(o_seq, prev)
        comm = p.communicate_from(h)
        a_unrolled = p.act(h, comm.aggregated)
        q_unrolled = p.q_values(o_seq, a_unrolled, comm.aggregated)
    th.testing.assert_close(a_unrolled[0], a_seq[0], atol=1e-5, rtol=1e-5)
    th.testing.assert_close(comm.messages[0], th.cat(stepwise_messages), atol=1e-5, rtol=1e-5)
    th.testing.assert_close(q_unrolled[0], th.cat(stepwise_q), atol=1e-5, rtol=1e-5)


def test_hidden_states_restart_at_episode_start_and_stay_per_env():
    model = recurrent()
    env_a, env_b = ccfpg_envs.make("PredatorPrey-3"), ccfpg_envs.make("PredatorPrey-3")
    obs_a, _ = env_a.reset(seed=0)
    obs_b, _ = env_b.reset(seed=5)
    both = {k: np.stack([obs_a[k], obs_b[k]]) for k in obs_a}
    alone_a, state_a = model.predict(obs_a, deterministic=True)
    joint, state = model.predict(both, deterministic=True)
    np.testing.assert_allclose(joint[0], alone_a, atol=1e-6)
    for _ in range(3):  # carry both envs on; env b's history must not touch env a's actions
        obs_a, *_ = env_a.step(alone_a)
        obs_b, *_ = env_b.step(joint[1])
        both = {k: np.stack([obs_a[k], obs_b[k]]) for k in obs_a}
        alone_a, state_a = model.predict(obs_a, state=state_a, deterministic=True)
        joint, state = model.predict(both, state=state, episode_start=np.zeros(2, bool), deterministic=True)
        np.testing.assert_allclose(joint[0], alone_a, atol=1e-6)
    # an episode start clears only that env's row: env b acts as from a fresh state
    fresh_b, _ = model.predict({k: v[1] for k, v in both.items()}, deterministic=True)
    restarted, _ = model.predict(both, state=state, episode_start=np.array([False, True]), deterministic=True)
    np.testing.assert_allclose(restarted[1], fresh_b, atol=1e-6)
    np.testing.assert_allclose(restarted[0], model.predict(obs_a, state=state_a, deterministic=True)[0], atol=1e-6)


def test_collection_stores_whole_episodes_from_fresh_hidden_states():
    model = recurrent(env=two_lengths(), learning_starts=10_000, action_noise=None, message_noise_std=0.0)
    model.learn(42)  # 21 steps per env: four 5-step episodes and three 7-step ones
    buffer = model.replay_buffer
    assert buffer.max_episode_steps == 7
    lengths = sorted(buffer.lengths[: buffer.size()].tolist())
    assert lengths == [5, 5, 5, 5, 7, 7, 7]  # episodes of different lengths, each whole
    p = model.policy
    for e in range(buffer.size()):
        length = int(buffer.lengths[e])
        assert buffer.episodes["mask"][e].sum() == length and (buffer.episodes["mask"][e, :length] == 1).all()
        o = th.as_tensor(buffer.episodes["observations"]["obs"][e, :length]).view(1, length, 3, -1)
        a = th.as_tensor(buffer.episodes["actions"][e, :length]).view(1, length, 3, 2)
        prev = th.cat([th.zeros_like(a[:, :1]), a[:, :-1]], dim=1)
        with th.no_grad():
            expected = p.communicate_from(p.unroll(o, prev)[0]).aggregated.reshape(length, -1)
        # the messages stored are those of a trajectory started from zeros at the episode's start
        np.testing.assert_allclose(buffer.episodes["aggregated_messages"][e, :length], expected.numpy(), atol=1e-5)


def two_lengths() -> DummyVecEnv:
    """Two envs whose episodes last 5 and 7 steps."""
    return DummyVecEnv([lambda n=n: ccfpg_envs.make("PredatorPrey-3", max_cycles=n) for n in (5, 7)])


def test_padding_contributes_nothing_to_any_loss():
    model = recurrent(env=two_lengths(), learning_starts=10_000)
    model.learn(42)
    np.random.seed(0)
    batch = model.replay_buffer.sample(8)
    assert (batch.mask.sum(dim=1) == 5).any() and (batch.mask.sum(dim=1) == 7).any()
    params = [q for q in model.policy.parameters() if q.requires_grad]

    def gradients(b):
        critic_loss = model._critic_loss(model._steps(b))[0]
        actor_loss = model._actor_loss(model._steps(b))[0]
        return [g for loss in (critic_loss, actor_loss) for g in th.autograd.grad(loss, params, allow_unused=True)]

    clean = gradients(batch)
    rng = th.Generator().manual_seed(0)
    pad = batch.mask == 0  # (episodes, T): the padded steps
    pad_obs = th.cat([th.zeros_like(pad[:, :1]), pad], dim=1)  # obs[t + 1] is padding when step t is
    noisy_obs = {k: v.clone() for k, v in batch.observations.items()}
    for v in noisy_obs.values():
        v[pad_obs] = th.randn(v[pad_obs].shape, generator=rng) * 50
    junk = batch._replace(
        observations=noisy_obs,
        actions=th.where(pad[..., None], th.rand(batch.actions.shape, generator=rng), batch.actions),
        rewards=th.where(pad, th.randn(batch.rewards.shape, generator=rng) * 100, batch.rewards),
        terminated=th.where(pad, th.ones_like(batch.terminated), batch.terminated),
        aggregated_messages=th.where(pad[..., None], th.randn(batch.aggregated_messages.shape, generator=rng), 0.0)
        + batch.aggregated_messages,
    )
    for g_clean, g_junk in zip(clean, gradients(junk)):
        if g_clean is None:
            assert g_junk is None
        else:
            th.testing.assert_close(g_clean, g_junk, atol=1e-6, rtol=1e-5)


def test_a_new_learn_call_drops_the_half_collected_episode():
    model = recurrent(learning_starts=10_000, train_freq=1)  # collection stops mid-episode
    model.learn(30)  # one whole episode and 5 steps of the next
    model.learn(50)  # the envs are reset: the 5 steps must not be glued to a new episode
    buffer = model.replay_buffer
    assert buffer.lengths[: buffer.size()].tolist() == [25, 25, 25]
    assert (buffer.episodes["mask"][: buffer.size()].sum(axis=1) == 25).all()


def test_save_load_round_trip_gives_identical_action_sequences(tmp_path):
    model = recurrent(learning_starts=50)
    model.learn(150)
    env = ccfpg_envs.make("PredatorPrey-3")
    _, expected, _ = rollout(model, env, seed=3)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = CCFPG.load(tmp_path / "model")
    _, actions, _ = rollout(loaded, env, seed=3)
    np.testing.assert_array_equal(actions, expected)
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert isinstance(loaded.replay_buffer, EpisodeReplayBuffer) and loaded.replay_buffer.size() == 6
    loaded.set_env(ccfpg_envs.make("PredatorPrey-3"))
    loaded.learn(50, reset_num_timesteps=False)


def test_evaluate_policy_carries_the_recurrent_state():
    model = recurrent(FACMAC)
    model.learn(100)
    mean, _ = evaluate_policy(model, ccfpg_envs.make("PredatorPrey-3"), n_eval_episodes=2, warn=False)
    assert np.isfinite(mean)


def test_an_episode_longer_than_the_buffer_allows_fails_clearly():
    model = recurrent(env=ccfpg_envs.make("PredatorPrey-3"))
    dim = model.replay_buffer.aggregated_dim  # a buffer sized for 10 steps, as if the env declared 10
    model.replay_buffer = EpisodeReplayBuffer(
        5, model.observation_space, model.action_space, max_episode_steps=10, aggregated_dim=dim
    )
    with pytest.raises(ValueError, match="ran past max_episode_steps=10"):
        model.learn(30)


def test_a_model_given_an_env_with_longer_episodes_says_so_before_training(tmp_path):
    model = recurrent(env=ccfpg_envs.make("PredatorPrey-3", max_cycles=10))
    model.save(tmp_path / "short")
    loaded = CCFPG.load(tmp_path / "short", env=ccfpg_envs.make("PredatorPrey-3"))  # 25 steps: acting is fine
    loaded.predict(ccfpg_envs.make("PredatorPrey-3").reset(seed=0)[0])
    with pytest.raises(ValueError, match=r"stores episodes of up to 10 steps.+this env's episodes run to 25"):
        loaded.learn(30)
    assert loaded.num_timesteps == 0  # refused before a step was collected
    CCFPG.load(tmp_path / "short", env=ccfpg_envs.make("PredatorPrey-3", max_cycles=10)).learn(30)


@pytest.mark.slow
def seeded_env():
    """The same 30 evaluation episodes every run: an unseeded env draws new ones each time."""
    env = ccfpg_envs.make("PredatorPrey-6")
    env.reset(seed=100)
    return env


def test_a_short_predator_prey_run_beats_random_play():
    """Recurrent CCFPG with the paper's PredatorPrey-6 preset, 7,500 steps (about 30 s)."""
    model = CCFPG("PredatorPrey-6", seed=0)
    untrained, _ = evaluate_policy(model, seeded_env(), n_eval_episodes=30, warn=False)
    model.learn(7500)
    trained, _ = evaluate_policy(model, seeded_env(), n_eval_episodes=30, warn=False)
    assert trained > untrained + 3.0, (trained, untrained)
    env = ccfpg_envs.make("PredatorPrey-6")
    env.action_space.seed(0)
    returns = []
    for i in range(30):
        env.reset(seed=100 + i)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + r, terminated or truncated
        returns.append(total)
    assert trained > np.mean(returns) + 3.0, (trained, np.mean(returns))


def test_two_envs_train_once_per_episode():
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2)
    model = recurrent(env=vec, learning_starts=60)
    assert (model.train_freq.frequency, model.train_freq.unit.value, model.gradient_steps) == (25, "step", 2)
    model.learn(200)
    assert model.replay_buffer.size() == 8 and model._n_updates == 6  # two per pair of episodes


def test_a_model_loaded_with_another_number_of_envs_still_trains_once_per_episode(tmp_path):
    one_env = recurrent(learning_starts=50)
    one_env.learn(50)
    one_env.save(tmp_path / "one")
    one_env.save_replay_buffer(tmp_path / "buffer")
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2)
    two_envs = CCFPG.load(tmp_path / "one", env=vec)  # SB3's way to change the number of envs
    assert (two_envs.train_freq.frequency, two_envs.train_freq.unit.value, two_envs.gradient_steps) == (25, "step", 2)
    assert (two_envs.hyperparameters["train_freq"], two_envs.hyperparameters["gradient_steps"]) == ([25, "step"], 2)
    two_envs.load_replay_buffer(tmp_path / "buffer")  # its 2 finished episodes, collected by one env
    assert two_envs.replay_buffer.size() == 2 and two_envs.replay_buffer.n_envs == 2
    before = two_envs._n_updates
    two_envs.learn(100, reset_num_timesteps=False)
    assert two_envs._n_updates - before == 4 and two_envs.replay_buffer.size() == 6  # 2 episodes in each env
    two_envs.save(tmp_path / "two")
    again = CCFPG.load(tmp_path / "two", env=ccfpg_envs.make("PredatorPrey-3"))
    assert (again.train_freq.frequency, again.train_freq.unit.value, again.gradient_steps) == (1, "episode", 1)
    before = again._n_updates
    again.learn(50, reset_num_timesteps=False)  # its action noise is one env's again
    assert again._n_updates - before == 2


@pytest.mark.parametrize(("gradient_steps", "fitted"), [(1, 2), (0, 0), (-1, -1)])
def test_several_envs_scale_the_updates_per_episode_but_none_and_one_per_step(gradient_steps, fitted):
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2)
    model = recurrent(env=vec, gradient_steps=gradient_steps)
    assert (model.train_freq.frequency, model.gradient_steps) == (25, fitted)  # -1: SB3's, per step collected


def test_a_callback_stopping_mid_episode_leaves_no_broken_episode():
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 13

    model = recurrent(learning_starts=10_000, train_freq=1, action_noise=None, message_noise_std=0.0)
    model.learn(100, callback=StopAt())
    model.learn(50, reset_num_timesteps=False)
    buffer, p = model.replay_buffer, model.policy
    assert buffer.lengths[: buffer.size()].tolist() == [25, 25]
    for e in range(buffer.size()):
        o = th.as_tensor(buffer.episodes["observations"]["obs"][e, :25]).view(1, 25, 3, -1)
        a = th.as_tensor(buffer.episodes["actions"][e]).view(1, 25, 3, 2)
        with th.no_grad():
            h, _ = p.unroll(o, th.cat([th.zeros_like(a[:, :1]), a[:, :-1]], dim=1))
            recomputed = p.act(h, p.communicate_from(h).aggregated)
        th.testing.assert_close(recomputed, a, atol=1e-5, rtol=1e-5)


def test_the_unrolled_history_feeds_the_previous_action():
    model = recurrent(learning_starts=10_000)
    model.learn(50)
    batch = model.replay_buffer.sample(2)
    x = model._steps(batch)
    o_all, prev = x.history
    th.testing.assert_close(prev[:, 1:], x.a)
    assert (prev[:, 0] == 0).all()
    th.testing.assert_close(o_all[:, 1:], x.o_next)  # step t's next observation is step t + 1's


def _velocity_residual(v: np.ndarray, v_next: np.ndarray, a: np.ndarray) -> np.ndarray:
    """|v' - (0.75 v + 0.3 a)| per predator: the reference's integration (damping 0.25, accel 3,
    dt 0.1), exact where no contact force and no speed cap intervene."""
    return np.linalg.norm(v_next - (0.75 * v + 0.3 * a), axis=-1)


def test_each_stored_action_is_the_one_the_env_applied_after_the_stored_observation():
    # The critics learn Q(o_t, a_t): an action stored beside the wrong observation would teach them
    # nothing about what an action does. The physics tells which action moved each predator.
    model = recurrent(learning_starts=10_000, action_noise_std=0.5)
    model.learn(250)  # ten 25-step episodes
    episodes, n = model.replay_buffer.episodes, model.replay_buffer.size()
    o = episodes["observations"]["obs"][:n].reshape(n, -1, 3, 16)
    a = episodes["actions"][:n].reshape(n, 25, 3, 2)
    v, v_next = o[:, :24, :, 0:2], o[:, 1:25, :, 0:2]
    free = np.linalg.norm(v_next, axis=-1) < 0.9
    assert np.median(_velocity_residual(v, v_next, a[:, :24])[free]) < 1e-5
    assert np.median(_velocity_residual(v, v_next, a[:, 1:25])[free]) > 1e-2  # one step off: wrong


def test_each_stored_transition_pairs_an_action_with_the_observations_around_it():
    model = recurrent(policy="CCFPGPolicy", policy_kwargs=None, learning_starts=10_000, action_noise_std=0.5)
    model.learn(250)
    buffer, n = model.replay_buffer, model.replay_buffer.size()
    o = buffer.observations["obs"][:n, 0].reshape(n, 3, 16)
    o_next = buffer.next_observations["obs"][:n, 0].reshape(n, 3, 16)
    a = buffer.actions[:n, 0].reshape(n, 3, 2)
    free = np.linalg.norm(o_next[..., 0:2], axis=-1) < 0.9
    assert np.median(_velocity_residual(o[..., 0:2], o_next[..., 0:2], a)[free]) < 1e-5
