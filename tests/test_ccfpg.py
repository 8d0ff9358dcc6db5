"""CCFPG as an SB3 algorithm: the paper's equations, SB3's contracts, and what communication buys."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import (
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    ProgressBarCallback,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from toy_envs import DiscreteTeam, HeterogeneousTeam, PrivateBitGame

import ccfpg_envs
from ccfpg_envs import JointView, predator_prey_v0
from sb3_ccfpg import CCFPG, FACMAC
from sb3_ccfpg.common.aggregator import AttentionAggregator, DotProductAttentionAggregator
from sb3_ccfpg.common.mixers import QMixer

SMALL = {"net_arch": {"actor": [16], "critic": [16], "encoder": [8]}, "mixer_embed_dim": 8}


def small(cls=CCFPG, env="PredatorPrey-3", **kwargs):
    """A fast model: tiny networks, updates from the first steps; the MLP policy unless told."""
    kwargs.setdefault("policy", "CCFPGPolicy")
    kwargs.setdefault("policy_kwargs", SMALL)
    kwargs.setdefault("learning_starts", 50)
    kwargs.setdefault("warmup_steps", 0)
    return cls(env, seed=kwargs.pop("seed", 0), **kwargs)


def batch_of(env_id: str, n: int = 5, seed: int = 0) -> dict[str, th.Tensor]:
    env = ccfpg_envs.make(env_id)
    obs = [env.reset(seed=seed + i)[0] for i in range(n)]
    return {k: th.as_tensor(np.stack([o[k] for o in obs])) for k in ("obs", "state")}


# ---------------------------------------------------------------------- shapes and equations


@pytest.mark.parametrize("env_id", ccfpg_envs.ENV_IDS)
def test_shapes_for_every_env(env_id):
    model = small(env=env_id)
    view = ccfpg_envs.make(env_id)
    n, a = view.action_space.shape
    obs, _ = view.reset(seed=0)
    action, state = model.predict(obs, deterministic=True)
    assert action.shape == (n, a) and state is None
    comm = model.policy.communicate(batch_of(env_id, 4))
    d = model.policy.message_dim
    assert comm.messages.shape == (4, n, d) and comm.aggregated.shape == (4, n, d)
    assert comm.alpha.shape == (4, n, n, model.policy.attention_dim)


@pytest.mark.parametrize("env_id", ["PredatorPrey-6", "MultiAgentHalfCheetah-6x1"])
def test_attention_weights_sum_to_one_over_senders_and_skip_the_receiver(env_id):
    model = small(env=env_id, attention_dim=7)
    alpha = model.policy.communicate(batch_of(env_id, 8)).alpha  # (B, receiver, sender, D')
    eye = th.eye(alpha.shape[1], dtype=th.bool)
    th.testing.assert_close(alpha.sum(dim=2), th.ones(8, alpha.shape[1], 7))
    assert (alpha[:, eye] == 0).all()
    assert (alpha[:, ~eye] > 0).all()


def test_with_two_agents_each_receiver_takes_its_one_sender_whole():
    """HalfCheetah-2x3: one sender per receiver, so alpha = 1 and m_agg_i = W_P ReLU(W_V m^j)."""
    agg = AttentionAggregator(n_agents=2, message_dim=3, attention_dim=4)
    m = th.randn(5, 2, 3) * 10  # large scores change nothing
    m_agg, alpha = agg(m)
    th.testing.assert_close(alpha[:, [0, 1], [1, 0]], th.ones(5, 2, 4))
    th.testing.assert_close(m_agg, agg.w_p(th.relu(agg.w_v(m.flip(1)))))


def papers_attention(agg, m: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Section 4's attention written receiver by receiver, sender by sender: the reference."""
    q, k, v = agg.w_q(m), agg.w_k(m), th.relu(agg.w_v(m))
    n = m.shape[1]
    m_agg, alpha = [], th.zeros(*m.shape[:2], n, q.shape[-1], dtype=m.dtype)
    for i in range(n):
        senders = [j for j in range(n) if j != i]
        scores = th.stack([q[:, i] * k[:, j] for j in senders], dim=1)  # (B, senders, D'), element-wise
        weights = th.softmax(scores, dim=1)
        m_agg.append(agg.w_p(sum(weights[:, s] * v[:, j] for s, j in enumerate(senders))))
        alpha[:, i, senders] = weights.detach()
    return th.stack(m_agg, dim=1), alpha


def test_attention_is_the_papers_formula():
    model = small(env="PredatorPrey-3", attention_dim=5, message_dim=2)
    agg = model.policy.aggregator
    m = th.randn(4, 3, 2)
    m_agg, alpha = agg(m)
    expected_m_agg, expected_alpha = papers_attention(agg, m)
    th.testing.assert_close(m_agg, expected_m_agg)
    th.testing.assert_close(alpha, expected_alpha)


def test_attention_gradients_are_the_papers_formulas_gradients():
    """The aggregator's hand-written backward pass against autograd through the reference."""
    agg = AttentionAggregator(n_agents=5, message_dim=3, attention_dim=4).double()
    m = th.randn(6, 5, 3, dtype=th.float64, requires_grad=True)
    assert th.autograd.gradcheck(lambda x: agg(x)[0], (m,))
    upstream = th.randn(6, 5, 3, dtype=th.float64)
    inputs = [m, *agg.parameters()]
    ours = th.autograd.grad((agg(m)[0] * upstream).sum(), inputs)
    reference = th.autograd.grad((papers_attention(agg, m)[0] * upstream).sum(), inputs)
    for got, expected in zip(ours, reference, strict=True):
        th.testing.assert_close(got, expected)
    assert not agg(m)[1].requires_grad  # alpha is for inspection: no gradient path through it


def test_the_papers_attention_ranks_the_senders_alike_for_receivers_whose_queries_share_a_sign():
    """Entry d of alpha_ij is softmax_j(q_i[d] k_j[d]): monotonic in k_j[d], so two receivers whose
    q[d] share a sign order their common senders alike, whatever the weights. No entry can send each
    receiver to a sender of its own (the relay game's i -> i + 1)."""
    th.manual_seed(0)
    agg = AttentionAggregator(n_agents=6, message_dim=3, attention_dim=8).double()
    m = th.randn(16, 6, 3, dtype=th.float64)  # weights without ties, so that the orders are defined
    _, alpha = agg(m)
    q, k = agg.w_q(m), agg.w_k(m)
    for i, other in [(0, 1), (2, 5), (3, 4)]:
        common = [j for j in range(6) if j not in (i, other)]
        same_sign = (q[:, i] * q[:, other]) > 0  # (B, D')
        for b, d in same_sign.nonzero().tolist():
            order_i = alpha[b, i, common, d].argsort()
            th.testing.assert_close(order_i, alpha[b, other, common, d].argsort())
            expected = k[b, common, d].argsort(descending=bool(q[b, i, d] < 0))
            th.testing.assert_close(order_i, expected)


def dot_product_attention(agg, m: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The dot-product score receiver by receiver: one weight per pair, shared by the D' entries."""
    q, k, v = agg.w_q(m), agg.w_k(m), th.relu(agg.w_v(m))
    n, width = m.shape[1], q.shape[-1]
    m_agg, alpha = [], th.zeros(*m.shape[:2], n, width, dtype=m.dtype)
    for i in range(n):
        senders = [j for j in range(n) if j != i]
        scores = th.stack([(q[:, i] * k[:, j]).sum(-1) / width**0.5 for j in senders], dim=1)  # (B, senders)
        weights = th.softmax(scores, dim=1)
        m_agg.append(agg.w_p(sum(weights[:, s, None] * v[:, j] for s, j in enumerate(senders))))
        alpha[:, i, senders] = weights.detach()[..., None].expand(-1, -1, width)
    return th.stack(m_agg, dim=1), alpha


def test_dot_product_attention_is_one_scaled_softmax_per_pair_of_agents_and_trains():
    agg = DotProductAttentionAggregator(n_agents=5, message_dim=3, attention_dim=4).double()
    m = th.randn(6, 5, 3, dtype=th.float64, requires_grad=True)
    m_agg, alpha = agg(m)
    expected_m_agg, expected_alpha = dot_product_attention(agg, m)
    th.testing.assert_close(m_agg, expected_m_agg)
    th.testing.assert_close(alpha, expected_alpha)
    th.testing.assert_close(alpha.sum(dim=2), th.ones(6, 5, 4, dtype=th.float64))
    assert (alpha[:, th.eye(5, dtype=th.bool)] == 0).all() and not alpha.requires_grad
    assert th.autograd.gradcheck(lambda x: agg(x)[0], (m,))
    grads = th.autograd.grad(m_agg.sum(), [agg.w_q.weight, agg.w_k.weight])
    assert all(g.abs().sum() > 0 for g in grads)  # the score is trained, unlike alpha's copy


def test_dot_product_attention_can_send_each_receiver_to_a_sender_of_its_own():
    """What the paper's score cannot (above): keys that name their sender and queries that name the
    needed one put nearly all of receiver i's weight on agent i + 1."""
    n = 4
    agg = DotProductAttentionAggregator(n_agents=n, message_dim=n, attention_dim=n)
    with th.no_grad():
        agg.w_k.weight.copy_(th.eye(n))
        agg.w_q.weight.copy_(20.0 * th.eye(n).roll(1, dims=0))  # q_i = 20 e_{i+1}
    _, alpha = agg(th.eye(n)[None])  # m^i = e_i: each message names its sender
    needed = alpha[0, th.arange(n), (th.arange(n) + 1) % n, 0]
    assert (needed > 0.99).all()


def test_the_attention_score_is_a_saved_argument_of_ccfpg_alone(tmp_path):
    model = small(attention_score="dot")
    assert isinstance(model.policy.aggregator, DotProductAttentionAggregator)
    assert type(small().policy.aggregator) is AttentionAggregator  # the paper's, by default
    model.save(tmp_path / "dot")
    assert isinstance(CCFPG.load(tmp_path / "dot").policy.aggregator, DotProductAttentionAggregator)
    with pytest.raises(ValueError, match=r"attention_score must be one of \['elementwise', 'dot'\], got 'cosine'"):
        small(attention_score="cosine")
    with pytest.raises(TypeError, match="attention_score"):
        FACMAC("PredatorPrey-3", attention_score="dot")


def test_qmix_is_monotonic_in_every_agent_utility():
    th.manual_seed(0)
    for layers in (1, 2):
        mixer = QMixer(n_agents=6, state_dim=17, embed_dim=16, hypernet_layers=layers)
        q = th.randn(256, 6, requires_grad=True)
        q_tot = mixer(q, th.randn(256, 17) * 3)
        (grad,) = th.autograd.grad(q_tot.sum(), q)
        assert (grad >= 0).all() and (grad > 0).any()


def test_vdn_mixes_by_summing_and_trains():
    model = small(mixer="vdn", learning_starts=20)
    q, state = th.randn(4, 3), th.randn(4, 48)
    th.testing.assert_close(model.policy.mix(q, state), q.sum(dim=1, keepdim=True))
    model.learn(60)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


def loss_on_agent_q(model, obs, receiver: int):
    """Q_receiver at the current policy's action, with the critic's message input detached."""
    p = model.policy
    comm = p.communicate(obs)
    comm.messages.retain_grad()
    o, _ = p.split(obs)
    q = p.q_values(o, p.act(o, comm.aggregated), comm.aggregated.detach())
    q[:, receiver].sum().backward()
    return comm.messages.grad


@pytest.mark.parametrize("aggregator", ["attention", "concat"])
def test_eq5_a_receivers_q_reaches_every_senders_encoder(aggregator):
    model = small(env="PredatorPrey-6", aggregator=aggregator, policy_kwargs={**SMALL, "share_parameters": False})
    grad_messages = loss_on_agent_q(model, batch_of("PredatorPrey-6"), receiver=2)
    senders = [j for j in range(6) if j != 2]
    assert (grad_messages[:, senders].abs().sum(dim=(0, 2)) > 0).all()
    if aggregator == "concat":  # m^{-i} excludes the receiver's own message
        assert (grad_messages[:, 2] == 0).all()
    # with one encoder per agent, each sender's own parameters get the gradient
    encoder_grad = model.policy.encoder.mlp.net[0].weight.grad  # (N, in, hidden)
    assert (encoder_grad[senders].abs().sum(dim=(1, 2)) > 0).all()


def test_facmac_has_no_encoders_and_its_actors_see_no_messages():
    model = small(FACMAC)
    p = model.policy
    assert p.encoder is None and p.aggregator is None and p.comm_optimizer is None
    assert p.aggregated_dim == 0
    assert "encoder" not in dict(p.named_modules()) and "target.encoder" not in dict(p.named_modules())
    assert p.actor.mlp.net[0].weight.shape[1] == p.obs_dim + p.n_agents  # observation + id only


@pytest.mark.parametrize("cls", [CCFPG, FACMAC])
def test_an_agent_leaving_mid_episode_is_warned_of_once_and_a_whole_team_is_not(cls):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")  # every warning given is recorded: once is the model's doing
        small(cls, env=HeterogeneousTeam(b_leaves_at=2), learning_starts=10, batch_size=8).learn(30)  # 6 episodes
    left = [str(w.message) for w in seen if "left its episode" in str(w.message)]
    assert len(left) == 1 and f"{cls.__name__}: an agent left its episode before the others; it stays" in left[0]
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*left its episode")
        small(cls, env=HeterogeneousTeam(), learning_starts=10, batch_size=8).learn(30)  # episodes end together


def test_padded_action_entries_are_zero_and_never_reach_the_env():
    model = small(env=HeterogeneousTeam(), learning_starts=10, batch_size=8)
    assert model.policy.action_dims == [1, 2]
    obs = JointView(HeterogeneousTeam()).reset()[0]
    action, _ = model.predict(obs, deterministic=False)
    assert action[0, 1] == 0.0
    model.learn(30)
    assert (model.replay_buffer.actions[:30, 0].reshape(30, 2, 2)[:, 0, 1] == 0).all()


# ---------------------------------------------------------------------- the algorithm's contracts


def test_learning_logs_every_component():
    model = small(learning_starts=30)
    model.set_logger(configure(None, ["csv"]))
    model.learn(80)
    logged = model.logger.name_to_value
    for key in ("critic_loss", "actor_loss", "q_abs_mean", "q_tot_mean", "message_norm", "attention_entropy"):
        assert np.isfinite(logged[f"train/{key}"]), key
    assert logged["train/attention_entropy"] == pytest.approx(np.log(2), abs=0.2)  # two senders
    rates = model.hyperparameters  # SB3 logs learning_rate, the critics'; each component's is logged
    assert logged["train/learning_rate"] == rates["critic_lr"]
    assert logged["train/actor_learning_rate"] == rates["actor_lr"]
    assert logged["train/comm_learning_rate"] == rates["comm_lr"]


def test_aggregated_messages_are_stored_with_each_transition():
    model = small(learning_starts=1000)  # collect only
    model.learn(40)
    stored = model.replay_buffer.aggregated_messages[:40, 0]
    assert stored.shape == (40, 3 * model.policy.message_dim) and np.abs(stored).sum() > 0
    # they are the messages the policy aggregates from the stored observation, plus noise
    obs = {k: th.as_tensor(v[:40, 0]) for k, v in model.replay_buffer.observations.items()}
    clean = model.policy.communicate(obs).aggregated.reshape(40, -1).detach().numpy()
    difference = np.abs(stored - clean)
    assert difference.max() < 1.0 and difference.mean() > 1e-4  # same messages, message noise on top


def test_truncations_are_bootstrapped_and_terminations_are_not():
    truncating = small(learning_starts=1000)  # predator-prey only truncates, at step 25
    truncating.learn(50)
    assert truncating.replay_buffer.sample(50).dones.sum() == 0
    terminating = small(env=PrivateBitGame(), learning_starts=1000)  # every step terminates
    terminating.learn(20)
    assert (terminating.replay_buffer.sample(20).dones == 1).all()


def test_exploration_noise_only_when_not_deterministic():
    model = small()
    obs = ccfpg_envs.make("PredatorPrey-3").reset(seed=0)[0]
    greedy = [model.predict(obs, deterministic=True)[0] for _ in range(2)]
    np.testing.assert_array_equal(*greedy)
    assert not np.array_equal(model.predict(obs, deterministic=False)[0], greedy[0])  # message noise
    explored = model.policy.explore({k: v[None] for k, v in obs.items()})
    assert not np.array_equal(explored[0][0], greedy[0])
    assert model.action_noise is not None and np.allclose(model.action_noise._sigma, 0.1)


def test_seeded_runs_give_identical_actions_and_losses():
    def run():
        model = small(learning_starts=20, seed=3)
        model.set_logger(configure(None, ["csv"]))
        model.learn(60)
        obs = ccfpg_envs.make("PredatorPrey-3").reset(seed=0)[0]
        return model.predict(obs, deterministic=True)[0], dict(model.logger.name_to_value)

    (a1, l1), (a2, l2) = run(), run()
    np.testing.assert_array_equal(a1, a2)
    assert l1 == l2


def test_save_load_round_trip(tmp_path):
    model = small(learning_starts=20)
    model.learn(50)
    obs = ccfpg_envs.make("PredatorPrey-3").reset(seed=2)[0]
    expected = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = CCFPG.load(tmp_path / "model", env=ccfpg_envs.make("PredatorPrey-3"))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    assert loaded.hyperparameters == model.hyperparameters and loaded.aggregator == "attention"
    loaded.load_replay_buffer(tmp_path / "buffer")
    np.testing.assert_array_equal(
        loaded.replay_buffer.aggregated_messages[:50], model.replay_buffer.aggregated_messages[:50]
    )
    loaded.learn(20, reset_num_timesteps=False)  # training resumes
    # get/set_parameters move the weights between models
    fresh = small(seed=9)
    fresh.set_parameters(model.get_parameters())
    np.testing.assert_array_equal(fresh.predict(obs, deterministic=True)[0], expected)


def test_a_replay_buffer_the_model_cannot_add_to_is_refused_and_its_own_kept(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv

    saved = {}
    for name, model in [("ccfpg", small(learning_starts=20)), ("facmac", small(FACMAC, learning_starts=20)),
                        ("concat", small(aggregator="concat", learning_starts=20))]:  # fmt: skip
        model.learn(30)
        model.save_replay_buffer(tmp_path / name)
        saved[name] = model
    two_envs = small(env=DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2))
    for model, other, message in [
        (saved["ccfpg"], "facmac", "a DictReplayBuffer of 0 message entries per step, where this CCFPG stores 6"),
        (saved["ccfpg"], "concat", "a CommReplayBuffer of 12 message entries per step, where this CCFPG stores 6"),
        (saved["facmac"], "ccfpg", "a CommReplayBuffer of 6 message entries per step, where this FACMAC stores 0"),
        (two_envs, "ccfpg", "saved with 1 env\\(s\\), and this model steps 2: load it with as many envs"),
    ]:
        own = model.replay_buffer
        with pytest.raises(ValueError, match=message):
            model.load_replay_buffer(tmp_path / other)
        assert model.replay_buffer is own


def test_loading_another_algorithms_save_fails_clearly(tmp_path):
    TD3("MlpPolicy", "Pendulum-v1", learning_starts=10).save(tmp_path / "td3")
    with pytest.raises(ValueError, match=r"not a CCFPG save .*TD3"):
        CCFPG.load(tmp_path / "td3")
    small(FACMAC).save(tmp_path / "facmac")
    with pytest.raises(ValueError, match=r"not a CCFPG save \(load it with FACMAC.load\)"):
        CCFPG.load(tmp_path / "facmac")
    assert isinstance(FACMAC.load(tmp_path / "facmac"), FACMAC)
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 save"):
        CCFPG.load(tmp_path / "junk.zip")


def test_sb3_callbacks_and_evaluate_policy_work_unchanged(tmp_path):
    model = small(learning_starts=20)
    eval_env = ccfpg_envs.make("PredatorPrey-3")
    stop = StopTrainingOnRewardThreshold(reward_threshold=1e9)
    callbacks = CallbackList([
        EvalCallback(eval_env, eval_freq=50, n_eval_episodes=2, log_path=str(tmp_path), callback_on_new_best=stop),
        CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"), save_replay_buffer=True),
        ProgressBarCallback(),
    ])  # fmt: skip
    model.learn(100, callback=callbacks)
    assert (tmp_path / "evaluations.npz").exists()
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir())[:2] == [
        "rl_model_100_steps.zip",
        "rl_model_50_steps.zip",
    ]
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=3)
    assert np.isfinite(mean) and std >= 0


def test_stop_training_on_reward_threshold_stops():
    model = small(learning_starts=10)
    stop = StopTrainingOnRewardThreshold(reward_threshold=-1.0)  # any return beats it
    model.learn(1000, callback=EvalCallback(ccfpg_envs.make("PredatorPrey-3"), eval_freq=30, callback_on_new_best=stop))
    assert model.num_timesteps < 1000


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_two_envs(vec_cls):
    kwargs = {"start_method": "forkserver"} if vec_cls is SubprocVecEnv else {}
    vec = vec_cls([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2, **kwargs)
    model = small(env=vec, learning_starts=20, batch_size=16)
    model.learn(60)
    assert model.num_timesteps == 60 and model.replay_buffer.pos == 30
    assert np.abs(model.replay_buffer.aggregated_messages[:30]).sum(axis=(0, 2)).min() > 0  # both envs
    vec.close()


def test_set_env_swaps_in_a_compatible_env_and_refuses_another():
    model = small()
    model.set_env(ccfpg_envs.make("PredatorPrey-3", view_radius=0.5))
    model.learn(10, reset_num_timesteps=False)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        model.set_env(ccfpg_envs.make("PredatorPrey-6"))


def test_env_inputs_a_user_may_pass():
    assert small(env=predator_prey_v0.parallel_env(n_predators=3)).env.num_envs == 1  # ParallelEnv, wrapped
    assert small(env=ccfpg_envs.make("PredatorPrey-3")).policy.n_agents == 3  # joint view
    assert small(env="ccfpg_envs:PredatorPrey-6").policy.n_agents == 6  # module-qualified id


# ---------------------------------------------------------------------- presets


def test_presets_apply_to_known_ids_and_explicit_arguments_win():
    pp = CCFPG("PredatorPrey-12")
    assert (pp.gamma, pp.batch_size, pp.policy.message_dim, pp.policy.actor_lr) == (0.85, 32, 6, 0.01)
    assert pp.policy.net_arch == {"actor": [], "critic": [64, 64], "encoder": [32]}
    assert type(pp.policy).__name__ == "RecurrentCCFPGPolicy" and pp.policy.rnn_hidden_dim == 64
    assert (pp.buffer_size, pp.train_freq.frequency, pp.train_freq.unit.value, pp.gradient_steps) == (
        5000,
        1,
        "episode",
        1,
    )
    hc = CCFPG("MultiAgentHalfCheetah-6x1", learning_starts=None, buffer_size=1000)
    assert (hc.gamma, hc.tau, hc.batch_size, hc.policy.message_dim) == (0.99, 0.001, 100, 3)
    assert hc.policy.net_arch["actor"] == [400, 400] and hc.warmup_steps == 10_000 and hc.buffer_size == 1000
    explicit = small(env="PredatorPrey-6", gamma=0.5, message_dim=4, critic_lr=0.002)
    assert (explicit.gamma, explicit.policy.message_dim, explicit.policy.critic_optimizer.param_groups[0]["lr"]) == (
        0.5,
        4,
        0.002,
    )


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize(("env", "error", "message"), [
    (lambda: DiscreteTeam(), TypeError, r"Box \(continuous\) action spaces"),
    (lambda: "Pendulum-v1", TypeError, "multi-agent joint view"),
    (lambda: DummyVecEnv([lambda: __import__("gymnasium").make("Pendulum-v1")]), TypeError, "multi-agent joint view"),
    (lambda: JointView(SingleAgentTeam()), ValueError, "at least 2 agents"),
])  # fmt: skip
def test_envs_ccfpg_cannot_learn_are_refused_at_construction(env, error, message):
    with pytest.raises(error, match=message):
        CCFPG(env())


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"message_dim": 0}, "message_dim must be an integer >= 1, got 0"),
    ({"aggregator": "mean"}, r"aggregator must be one of \['attention', 'concat'\]"),
    ({"mixer": "qtran"}, r"mixer must be one of \['qmix', 'vdn'\]"),
])  # fmt: skip
def test_impossible_hyperparameters_list_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CCFPG("PredatorPrey-3", **kwargs)


def test_facmac_refuses_communication_arguments():
    with pytest.raises(TypeError, match=r"FACMAC has no communication, so \['message_dim'\] do not apply"):
        FACMAC("PredatorPrey-3", message_dim=3)


def test_a_nan_loss_stops_training_and_names_the_loss():
    model = small(learning_starts=10)
    with th.no_grad():
        model.policy.critic.mlp.net[0].weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="critic_loss became nan"):
        model.learn(30)


class SingleAgentTeam(HeterogeneousTeam):
    def __init__(self):
        super().__init__()
        self.possible_agents = ["a"]


# ---------------------------------------------------------------------- what communication buys


def evaluate_bit_game(model, episodes: int = 1000) -> float:
    env = JointView(PrivateBitGame())
    env.reset(seed=2024)  # evaluate_policy's resets then draw from this generator
    return evaluate_policy(model, env, n_eval_episodes=episodes, warn=False)[0]


@pytest.mark.slow
def test_only_communication_solves_the_private_bit_game():
    """Each agent must output the bit only the other sees: no-communication optimum is -1."""
    kwargs = dict(
        seed=0,
        learning_starts=100,
        warmup_steps=100,
        batch_size=64,
        actor_lr=3e-3,
        critic_lr=3e-3,
        tau=0.02,
        policy_kwargs={
            "net_arch": {"actor": [32], "critic": [32, 32], "encoder": [16]},
            "hypernet_layers": 1,
            "mixer_embed_dim": 16,
        },
    )
    ccfpg = CCFPG(PrivateBitGame(), message_dim=2, attention_dim=8, comm_lr=3e-3, **kwargs).learn(2500)
    facmac = FACMAC(PrivateBitGame(), **kwargs).learn(2500)
    # 1,000 episodes from a seeded env: a return's std over episodes is about 0.47, so 200 unseeded
    # ones left the mean a standard error of 0.03 (-0.446 over 2,000 episodes; one CI run saw -0.502)
    ccfpg_return, facmac_return = (evaluate_bit_game(model) for model in (ccfpg, facmac))
    assert ccfpg_return > -0.5, "CCFPG should beat the no-communication optimum of -1 clearly"
    assert facmac_return < -0.9, "without messages no policy can beat -1"


# ---------------------------------------------------------------------- the update itself


def test_the_real_update_moves_every_senders_encoder_through_the_actor_loss():
    """Eq. 5 in the algorithm's own update: with actor and critic frozen (lr 0), only the actor
    loss's gradient through the aggregator and the actors can move the encoders."""
    model = small(env="PredatorPrey-6", actor_lr=0.0, critic_lr=0.0, comm_lr=0.05, learning_starts=30)
    model.learn(40)
    before = [q.detach().clone() for q in model.policy.encoder.parameters()]
    actor_before = [q.detach().clone() for q in model.policy.actor.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.encoder.parameters()))
    assert all(th.equal(a, b) for a, b in zip(actor_before, model.policy.actor.parameters()))


@pytest.mark.parametrize("policy", ["CCFPGPolicy", "RecurrentPolicy"])
def test_the_critics_gradients_are_eq1s_alone_and_they_stay_trainable(policy):
    """The actor loss's backward pass leaves the critics and the mixer out (they are frozen for
    it, then trainable again): their gradients after an update are exactly the TD loss's."""
    rates = dict(actor_lr=0.0, critic_lr=0.0, comm_lr=0.0, max_grad_norm=1e9)  # nothing moves
    model = small(env="PredatorPrey-3", policy=policy, learning_starts=60, batch_size=4, **rates)
    model.learn(75)
    batch = model.replay_buffer.sample(4)
    model.replay_buffer.sample = lambda *args, **kwargs: batch
    p = model.policy
    critics = [*p.critic.parameters(), *p.mixer.parameters()]
    if model.recurrent:
        td_loss = model._critic_loss(model._steps(batch))[0]
    else:
        o, s = p.split(batch.observations)
        q = p.q_values(o, batch.actions.view(-1, p.n_agents, p.action_width), batch.aggregated_messages.view(4, 3, -1))
        td_loss = th.nn.functional.mse_loss(p.mix(q, s), model._td_target(model._steps(batch)))
    expected = th.autograd.grad(td_loss, critics)
    model.train(gradient_steps=1, batch_size=4)
    for grad, param in zip(expected, critics):
        assert param.requires_grad
        th.testing.assert_close(param.grad, grad)


def test_td_target_bootstraps_truncations_but_not_terminations():
    terminating = small(env=PrivateBitGame(), learning_starts=1000)
    terminating.learn(20)
    batch = terminating.replay_buffer.sample(20)
    th.testing.assert_close(terminating._td_target(terminating._steps(batch)), batch.rewards)  # y = r
    truncating = small(learning_starts=1000)
    truncating.learn(50)
    batch = truncating.replay_buffer.sample(50)
    p = truncating.policy
    with th.no_grad():
        o2, s2 = p.split(batch.next_observations)
        comm = p.communicate(batch.next_observations, target=True)
        q2 = p.mix(p.q_values(o2, p.act(o2, comm.aggregated, True), comm.aggregated, True), s2, True)
    th.testing.assert_close(truncating._td_target(truncating._steps(batch)), batch.rewards + truncating.gamma * q2)


def test_every_target_network_moves_tau_towards_its_online_network():
    model = small(learning_starts=30, tau=0.3)
    model.learn(40)
    old = [q.detach().clone() for q in model.policy.target.parameters()]
    model.train(gradient_steps=1, batch_size=8)
    online = [q for name in model.policy.target for q in getattr(model.policy, name).parameters()]
    for target_old, target_new, q in zip(old, model.policy.target.parameters(), online):
        th.testing.assert_close(target_new, target_old + 0.3 * (q.detach() - target_old))


def test_stored_messages_are_those_the_stored_actions_were_chosen_from():
    model = small(learning_starts=1000, action_noise=None)
    model.learn(40)
    buffer, p = model.replay_buffer, model.policy
    o = th.as_tensor(buffer.observations["obs"][:40, 0]).view(40, 3, -1)
    m_agg = th.as_tensor(buffer.aggregated_messages[:40, 0]).view(40, 3, -1)
    with th.no_grad():
        recomputed = p.act(o, m_agg).reshape(40, -1).numpy()
    np.testing.assert_allclose(recomputed, buffer.actions[:40, 0], atol=1e-6)


def test_optimizer_states_survive_save_and_load(tmp_path):
    model = small(learning_starts=20)
    model.learn(60)
    model.save(tmp_path / "m")
    loaded = CCFPG.load(tmp_path / "m")
    for name in ("actor_optimizer", "critic_optimizer", "comm_optimizer"):
        saved, restored = getattr(model.policy, name).state_dict(), getattr(loaded.policy, name).state_dict()
        assert saved["state"].keys() == restored["state"].keys() and saved["state"]
        for key, value in saved["state"].items():
            th.testing.assert_close(value["exp_avg"], restored["state"][key]["exp_avg"])


def test_presets_follow_envs_made_by_this_package_and_vec_envs():
    assert small(env=ccfpg_envs.make("PredatorPrey-6"), policy_kwargs=None).gamma == 0.85
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-6")])
    assert small(env=vec, policy_kwargs=None).gamma == 0.85


def test_mlp_actors_on_predator_prey_get_transition_settings():
    model = CCFPG("PredatorPrey-6", policy="CCFPGPolicy")
    assert model.policy.net_arch["actor"] == [64, 64] and model.buffer_size == 125_000
    assert model.train_freq.unit.value == "step" and model.batch_size == 32


def test_set_env_and_load_accept_a_parallel_env(tmp_path):
    model = small()
    model.set_env(predator_prey_v0.parallel_env(n_predators=3))
    model.save(tmp_path / "m")
    loaded = CCFPG.load(tmp_path / "m", env=predator_prey_v0.parallel_env(n_predators=3))
    loaded.learn(10, reset_num_timesteps=False)


def test_listening_shares_say_whom_each_receivers_aggregate_depends_on():
    from sb3_ccfpg.common.aggregator import ConcatAggregator, listening_shares

    m = th.rand(64, 3, 1) + 0.5  # positive messages, one dimension
    concat = listening_shares(ConcatAggregator(3, 1), m)
    assert th.allclose(concat, (1 - th.eye(3)) / 2)  # every sender alike, never the receiver itself
    agg = AttentionAggregator(n_agents=3, message_dim=1, attention_dim=1)
    with th.no_grad():
        for linear in (agg.w_v, agg.w_p):
            linear.weight.fill_(1.0)
        agg.w_q.weight.fill_(0.0)  # every score 0: uniform weights, only the values carry m^j
        assert th.allclose(listening_shares(agg, m), (1 - th.eye(3)) / 2)
        agg.w_q.weight.fill_(30.0)
        agg.w_k.weight.fill_(30.0)  # s_ij = 900 m_i m_j: each receiver picks its largest other message
    m = th.tensor([[[1.0], [1.1], [1.2]]]).expand(8, 3, 1)
    shares = listening_shares(agg, m)
    assert shares[0, 2] > 0.99 and shares[1, 2] > 0.99 and shares[2, 1] > 0.99
    assert th.allclose(shares.sum(dim=1), th.ones(3)) and (shares.diagonal() == 0).all()
