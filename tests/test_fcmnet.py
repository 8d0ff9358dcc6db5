"""FCMNet: what defines it (channels along the team, memory across time), and SB3's contracts."""

from __future__ import annotations

import inspect
import json
import zipfile

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv
from toy_envs import HeterogeneousTeam, PrivateBitGame

import ccfpg_envs
from sb3_ccfpg.fcmnet import FCMNet, FCMNetPolicy, MessageChannels, channel_orders
from sb3_ccfpg.fcmnet.buffers import FCMNetRolloutBuffer

#: fast: one minibatch of the whole rollout, two epochs
FAST = {"n_steps": 64, "batch_size": 64, "n_epochs": 2}


def fcmnet(env="PredatorPrey-3", **kwargs) -> FCMNet:
    return FCMNet(env, seed=kwargs.pop("seed", 0), **{**FAST, **kwargs})


def observations(env, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` reset observations of a joint view, stacked as a batch."""
    obs = [env.reset(seed=seed + i)[0] for i in range(n)]
    return {k: np.stack([o[k] for o in obs]) for k in ("obs", "state")}


def collected(model: FCMNet) -> FCMNetRolloutBuffer:
    """One rollout in the model's buffer, with nothing trained."""
    _, callback = model._setup_learn(model.n_steps, None)
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
    return model.rollout_buffer


# ---------------------------------------------------------------------- the channels


@pytest.mark.parametrize("n_agents", [2, 3, 6])
def test_channel_orders_put_each_agent_last_exactly_once(n_agents):
    orders = channel_orders(n_agents)
    assert orders.shape == (n_agents, n_agents)
    for order in orders:
        assert sorted(order) == list(range(n_agents))  # a permutation: every agent visited once
    assert sorted(orders[:, -1]) == list(range(n_agents))
    assert list(orders[:, -1]) == list(range(n_agents))  # channel c ends at agent c


def test_channel_orders_are_the_authors_for_five_agents_and_bounded():
    # FCMNet.py, communication_layer: one_inputs = [1, 2, 3, 4, 0], ..., five_inputs = [0, 1, 2, 3, 4]
    expected = [[1, 2, 3, 4, 0], [0, 2, 3, 4, 1], [0, 1, 3, 4, 2], [0, 1, 2, 4, 3], [0, 1, 2, 3, 4]]
    assert channel_orders(5).tolist() == expected
    assert channel_orders(4, 2).tolist() == [[1, 2, 3, 0], [0, 2, 3, 1]]
    for bad in (0, 5, 2.0, True):
        with pytest.raises(ValueError, match="n_channels"):
            channel_orders(4, bad)


def test_channels_are_lstm_cells_run_along_the_agents_in_their_orders():
    th.manual_seed(0)
    orders = channel_orders(4)
    channels = MessageChannels(orders, in_features=7, channel_dim=5)
    e = th.randn(3, 4, 7)
    with th.no_grad():
        y = channels(e)  # (B, N, C, H)
        for c, order in enumerate(orders):
            cell = th.nn.LSTMCell(7, 5)
            cell.weight_ih.copy_(channels.weight_ih[c])
            cell.weight_hh.copy_(channels.weight_hh[c])
            cell.bias_ih.copy_(channels.bias[c])
            cell.bias_hh.zero_()
            h = cc = th.zeros(3, 5)  # from zeros at every step
            for agent in order:
                h, cc = cell(e[:, agent], (h, cc))
                th.testing.assert_close(y[:, agent, c], h)  # agent reads its own position


@pytest.mark.parametrize("env", ["PredatorPrey-3", "relay-4"])
def test_any_agents_observation_reaches_every_other_agents_action_in_one_step(env):
    env = ccfpg_envs.make(env) if env != "relay-4" else ccfpg_envs.JointView(ccfpg_envs.RelayGame(4))
    model = FCMNet(env, seed=0)
    n, d = model.policy.n_agents, model.policy.obs_dim
    obs = observations(env, 1)
    action, _ = model.predict(obs, deterministic=True)
    for j in range(n):
        changed = {k: v.copy() for k, v in obs.items()}
        changed["obs"].reshape(n, d)[j] += 0.5
        other, _ = model.predict(changed, deterministic=True)
        moved = np.abs(other - action).reshape(n, -1).max(axis=1)
        assert (moved[np.arange(n) != j] > 1e-6).all(), (j, moved)
    # the channels are the only way between agents: without them nothing crosses
    with th.no_grad():
        for network in (model.policy.actor, model.policy.critic):
            network.channels.weight_ih.zero_()
    action, _ = model.predict(obs, deterministic=True)
    changed = {k: v.copy() for k, v in obs.items()}
    changed["obs"].reshape(n, d)[0] += 0.5
    other, _ = model.predict(changed, deterministic=True)
    moved = np.abs(other - action).reshape(n, -1).max(axis=1)
    assert moved[0] > 1e-6 and (moved[1:] == 0).all()


def test_with_the_messages_zeroed_no_agents_observation_reaches_another_agents_action():
    env = ccfpg_envs.make("PredatorPrey-3")
    model = FCMNet(env, seed=0)
    n, d = model.policy.n_agents, model.policy.obs_dim
    obs = observations(env, 1)
    changed = {k: v.copy() for k, v in obs.items()}
    changed["obs"].reshape(n, d)[0] += 0.5
    with model.policy.zeroed_messages():
        action, _ = model.predict(obs, deterministic=True)
        other, _ = model.predict(changed, deterministic=True)
    moved = np.abs(other - action).reshape(n, -1).max(axis=1)
    assert moved[0] > 1e-6 and (moved[1:] == 0).all()
    # each agent still reads its own encoding through the channels, from the zero state
    channels = model.policy.actor.channels
    e = th.randn(2, n, channels.weight_ih.shape[-1])
    with th.no_grad():
        full = channels(e)
        channels.messages_zeroed = True
        alone = channels(e)
        channels.messages_zeroed = False
    for c, order in enumerate(channels.orders.tolist()):
        th.testing.assert_close(alone[:, order[0], c], full[:, order[0], c])  # the first receives nothing anyway
        assert not th.allclose(alone[:, order[-1], c], full[:, order[-1], c])
    # and outside the block the messages are back
    restored, _ = model.predict(changed, deterministic=True)
    assert (np.abs(restored - action).reshape(n, -1).max(axis=1)[1:] > 1e-6).all()


def test_evaluate_messages_zeroed_takes_an_fcmnet_model(tmp_path):
    from sb3_ccfpg.experiment.evaluation import PaperEvaluation, greedy_returns

    model = fcmnet()
    returns = greedy_returns(model, ccfpg_envs.make("PredatorPrey-3"), n_episodes=2, messages_zeroed=True)
    assert returns.shape == (2,) and not model.policy.actor.channels.messages_zeroed
    # and a run's diagnostics record the return without them at every evaluation
    evaluation = PaperEvaluation(
        ccfpg_envs.make("PredatorPrey-3"), tmp_path, every_steps=64, n_episodes=2,
        zeroed_env=ccfpg_envs.make("PredatorPrey-3"),
    )  # fmt: skip
    model.learn(128, callback=evaluation)
    rows = (tmp_path / "diagnostics.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert len(rows) == 3 and all(row.split(",")[header.index("return_messages_zeroed")] for row in rows[1:])


# ---------------------------------------------------------------------- the memory across time


def test_the_memory_restarts_at_an_episode_start():
    model = fcmnet()
    env = ccfpg_envs.make("PredatorPrey-3")
    obs = observations(env, 2)
    fresh, zeros = model.predict(obs, deterministic=True)
    assert all(x.shape == (2, 3, 64) for x in zeros)
    rng = np.random.default_rng(0)
    state = tuple(rng.normal(size=(2, 3, 64)).astype(np.float32) for _ in range(2))
    restarted, _ = model.predict(obs, state=state, episode_start=np.ones(2, bool), deterministic=True)
    np.testing.assert_array_equal(restarted, fresh)
    carried, new_state = model.predict(obs, state=state, episode_start=np.zeros(2, bool), deterministic=True)
    assert (np.abs(carried - fresh).reshape(2, -1).max(axis=1) > 1e-4).all()
    assert not np.allclose(new_state[0], zeros[0])
    # per env: only the env that starts an episode restarts
    mixed, _ = model.predict(obs, state=state, episode_start=np.array([True, False]), deterministic=True)
    np.testing.assert_array_equal(mixed[0], fresh[0])
    np.testing.assert_array_equal(mixed[1], carried[1])


def test_updates_unroll_the_sequences_that_collection_stepped_through():
    env = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2)
    model = fcmnet(env, batch_size=24)
    buffer = collected(model)
    p = model.policy
    assert buffer.episode_starts[[0, 25, 50]].all() and buffer.episode_starts.sum() == 6  # 25-step episodes
    # every minibatch of sequences, unrolled from its stored memories, gives back what collection saw
    seen = 0
    with th.no_grad():
        for data in buffer.get(model.batch_size):
            assert not data.episode_starts[1:].any()  # sequences are cut at episode starts
            values, log_prob, _ = p.evaluate_actions(data.observations, data.actions, data.memory, data.episode_starts)
            real = data.mask > 0
            th.testing.assert_close(values[real], data.old_values[real], atol=1e-5, rtol=1e-5)
            th.testing.assert_close(log_prob[real], data.old_log_prob[real], atol=1e-4, rtol=1e-5)
            seen += int(real.sum())
    assert seen == 64 * 2
    # the whole rollout as one sequence per env, episode starts inside: the memory restarts there
    obs = {k: th.as_tensor(v) for k, v in buffer.observations.items()}
    starts = th.as_tensor(buffer.episode_starts)
    with th.no_grad():
        values, log_prob, _ = p.evaluate_actions(obs, th.as_tensor(buffer.actions), p.initial_state(2), starts)
    np.testing.assert_allclose(values.numpy(), buffer.values, atol=1e-5)
    np.testing.assert_allclose(log_prob.numpy(), buffer.log_probs, atol=1e-4)
    # the team reward goes to every agent; a truncated episode is bootstrapped from each agent's V_i
    truncated = buffer.rewards[[24, 49]]
    assert (np.ptp(truncated, axis=-1) > 0).all()
    others = np.delete(buffer.rewards, [24, 49], axis=0)
    assert (np.ptp(others, axis=-1) == 0).all()


def test_advantages_are_each_agents_gae():
    model = fcmnet()
    buffer = collected(model)
    last = th.as_tensor(np.random.default_rng(0).normal(size=(1, 3)).astype(np.float32))
    buffer.compute_returns_and_advantage(last, np.zeros(1, bool))
    for i in range(3):  # agent by agent, SB3's own GAE
        gae = 0.0
        for t in reversed(range(64)):
            next_v = last[0, i].item() if t == 63 else buffer.values[t + 1, 0, i]
            keep = 1.0 if t == 63 else 1.0 - buffer.episode_starts[t + 1, 0]
            delta = buffer.rewards[t, 0, i] + 0.99 * next_v * keep - buffer.values[t, 0, i]
            gae = delta + 0.99 * 0.95 * keep * gae
            assert buffer.advantages[t, 0, i] == pytest.approx(gae, abs=1e-4)
    np.testing.assert_allclose(buffer.returns, buffer.advantages + buffer.values)


# ---------------------------------------------------------------------- the Gaussian policy


def test_an_agent_leaving_mid_episode_is_warned_of():
    with pytest.warns(UserWarning, match="FCMNet: an agent left its episode before the others; it stays in the team"):
        fcmnet(HeterogeneousTeam(b_leaves_at=2)).learn(64)


def test_log_prob_and_entropy_ignore_padded_action_entries():
    model = fcmnet(HeterogeneousTeam())  # agent a: 1 action entry of a_max = 2
    p = model.policy
    assert p.action_mask.tolist() == [[1.0, 0.0], [1.0, 1.0]]
    obs = {k: th.as_tensor(v)[None] for k, v in observations(model.env.envs[0].unwrapped, 4).items()}
    starts = th.ones(1, 4)
    with th.no_grad():
        p.log_std.copy_(th.tensor([[0.3, -2.0], [0.1, -0.4]]))
        mean, _ = p.action_mean(obs, p.initial_state(4).pi, starts)
        assert (mean[..., 0, 1] == 0).all()
        actions = p.sample(mean, deterministic=False)
        assert (actions[..., 0, 1] == 0).all() and (actions[..., 1, :] != 0).all()
        log_prob = p.log_prob(mean, actions)
        junk = actions.clone()
        junk[..., 0, 1] = 5.0
        th.testing.assert_close(p.log_prob(mean, junk), log_prob)
        normal = th.distributions.Normal(mean[..., 0, 0], th.exp(p.log_std[0, 0]))
        th.testing.assert_close(log_prob[..., 0], normal.log_prob(actions[..., 0, 0]))
        entropy = p.entropy(log_prob)
        th.testing.assert_close(entropy[..., 0], normal.entropy())
        p.log_std[0, 1] = 3.0  # the padded entry's own log-std counts nowhere
        th.testing.assert_close(p.entropy(log_prob), entropy)
        th.testing.assert_close(p.log_prob(mean, actions), log_prob)
    # and the env never gets anything there
    action, _ = model.predict(observations(model.env.envs[0].unwrapped, 1), deterministic=False)
    assert action[:, 0, 1].tolist() == [0.0]


# ---------------------------------------------------------------------- SB3's contracts


class Counter(BaseCallback):
    def __init__(self):
        super().__init__()
        self.steps = self.rollouts = 0

    def _on_step(self) -> bool:
        self.steps += 1
        return True

    def _on_rollout_end(self) -> None:
        self.rollouts += 1


def test_defaults_are_the_authors():
    defaults = {k: v.default for k, v in inspect.signature(FCMNet.__init__).parameters.items()}
    authors = dict(
        learning_rate=3e-4, n_steps=512, n_epochs=10, gamma=0.99, gae_lambda=0.95, clip_range=0.2, clip_range_vf=0.2,
        ent_coef=0.01, vf_coef=1.0, max_grad_norm=20.0, encoder_dim=128, critic_encoder_dim=256, channel_dim=64,
        memory_dim=64, adam_eps=1e-5, n_channels=None, batch_size=None,
    )  # fmt: skip
    assert {k: defaults[k] for k in authors} == authors
    model = FCMNet(DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 4))
    assert model.batch_size == 4 * 512 // 16  # the authors' 16 minibatches per epoch
    assert model.hyperparameters["n_channels"] == 3 and model.policy.actor.channels.n_channels == 3
    assert model.policy.optimizer.defaults["eps"] == 1e-5
    assert model.env_id == "PredatorPrey-3"


def test_a_load_with_other_envs_keeps_16_minibatches_and_a_given_batch_size(tmp_path):
    four = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 4)
    FCMNet("PredatorPrey-3").save(tmp_path / "default")
    FCMNet("PredatorPrey-3", batch_size=50).save(tmp_path / "given")
    loaded = FCMNet.load(tmp_path / "default", env=four)
    assert loaded.batch_size == 4 * 512 // 16 and loaded.hyperparameters["batch_size"] == 128
    assert FCMNet.load(tmp_path / "given", env=four).batch_size == 50


def test_learns_saves_and_loads_as_an_sb3_algorithm(tmp_path):
    model = fcmnet("PredatorPrey-3")
    counter = Counter()
    model.learn(128, callback=counter)
    assert (counter.steps, counter.rollouts, model.num_timesteps) == (128, 2, 128)
    assert (model.algorithm, model.env_id, model.recurrent) == ("FCMNet", "PredatorPrey-3", True)
    assert json.loads(json.dumps(model.hyperparameters)) == model.hyperparameters
    assert model.hyperparameters["clip_range"] == 0.2 and model.hyperparameters["batch_size"] == 64
    model.save(tmp_path / "fcmnet")
    loaded = FCMNet.load(tmp_path / "fcmnet")
    assert (loaded.algorithm, loaded.env_id, loaded.hyperparameters) == (
        "FCMNet",
        "PredatorPrey-3",
        model.hyperparameters,
    )
    env = ccfpg_envs.make("PredatorPrey-3")
    obs, _ = env.reset(seed=3)
    state = loaded_state = None
    start = np.ones(1, bool)
    for _ in range(5):  # a few steps, so that the memory matters
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        again, loaded_state = loaded.predict(obs, state=loaded_state, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(action, again)
        obs, *_ = env.step(action)
        start = np.zeros(1, bool)
    mean, _ = evaluate_policy(loaded, env, n_eval_episodes=2, deterministic=True, warn=False)
    assert np.isfinite(mean)
    loaded.set_env(ccfpg_envs.make("PredatorPrey-3"))
    loaded.learn(64)  # training goes on after a load


def test_takes_a_parallel_env_and_several_envs():
    model = fcmnet(HeterogeneousTeam())
    assert model.env_id is None and model.policy.action_dims == [1, 2]
    model.learn(64)
    model = fcmnet(DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2))
    model.learn(128)
    assert model.num_timesteps == 128
    with pytest.raises(ValueError, match="joint-view observation"):
        model.predict(np.zeros(3))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"clip_range": -1}, "clip_range"),
        ({"n_steps": 0}, "n_steps"),
        ({"n_epochs": 0}, "n_epochs"),
        ({"batch_size": 0}, "batch_size"),
        ({"gae_lambda": 1.5}, "gae_lambda"),
        ({"gamma": 2.0}, "gamma"),
        ({"learning_rate": -1.0}, "learning_rate"),
        ({"ent_coef": -0.1}, "ent_coef"),
        ({"clip_range_vf": 0.0}, "clip_range_vf"),
        ({"max_grad_norm": 0.0}, "max_grad_norm"),
        ({"log_std_init": float("nan")}, "log_std_init"),
        ({"channel_dim": 0}, "channel_dim"),
        ({"n_channels": 4}, "n_channels"),
        ({"n_channels": 0}, "n_channels"),
    ],
)
def test_bad_arguments_raise_naming_them(kwargs, name):
    with pytest.raises(ValueError, match=name):
        FCMNet("PredatorPrey-3", **kwargs)


def test_refuses_what_it_cannot_take(tmp_path):
    with pytest.raises(ValueError, match="total_timesteps"):
        fcmnet().learn(-1)
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("data", json.dumps({"algorithm": "CCFPG"}))
    with pytest.raises(ValueError, match=r"not a FCMNet save \(load it with CCFPG.load\)"):
        FCMNet.load(tmp_path / "other.zip")
    with pytest.raises(TypeError, match="FCMNet needs"):
        FCMNetPolicy(ccfpg_envs.make("PredatorPrey-3").observation_space["obs"], None, lambda _: 3e-4)


# ---------------------------------------------------------------------- it learns what needs the channels


def test_learns_to_tell_each_agent_the_others_private_bit():
    # Each agent must output the other's bit, which only the channels carry: greedy return -1
    # (a = 0) without them, 0 with them.
    small = {"encoder_dim": 32, "critic_encoder_dim": 32, "channel_dim": 16, "memory_dim": 16}
    model = FCMNet(PrivateBitGame(), n_steps=128, batch_size=64, learning_rate=1e-3, seed=0, **small)
    env = ccfpg_envs.JointView(PrivateBitGame())
    before, _ = evaluate_policy(model, env, n_eval_episodes=50, deterministic=True, warn=False)
    model.learn(1024)
    after, _ = evaluate_policy(model, env, n_eval_episodes=50, deterministic=True, warn=False)
    assert before < -0.8 and after > -0.2, (before, after)
