"""Recipes and their ingredients: ``paper`` changes nothing, and each ingredient does what it says."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_ccfpg import CCFPG, FACMAC, G2ANet, PaperEvaluation, greedy_returns
from sb3_ccfpg.ccfpg import presets
from sb3_ccfpg.common.aggregator import (
    AttentionAggregator,
    DotProductAttentionAggregator,
    sender_entropy,
    spread_over_senders,
)

SMALL = {"net_arch": {"actor": [16], "critic": [16], "encoder": [8]}, "mixer_embed_dim": 8}

#: the training settings every sb3_ccfpg version before recipes used, and the paper recipe keeps
PAPER_TRAINING = {
    "action_l2": 0.001,
    "pre_tanh_l2": 0.0,
    "attention_score_l2": 0.0,
    "adam_eps": 0.01,
    "max_grad_norm": 0.5,
    "critic_layer_norm": False,
    "n_critics": 1,
    "policy_delay": 1,
    "target_noise": 0.0,
    "critic_state": False,
    "recompute_messages": False,
    "attention_score": "elementwise",  # the paper's score, on an env without a preset too
    "action_noise_correlation": 0.0,  # action noise drawn afresh every step
    "param_noise_distance": 0.0,  # no noise on the actors' parameters
}


def small(cls=CCFPG, env="MultiAgentHalfCheetah-2x3", **kwargs):
    """A small model over the paper's settings (HalfCheetah-2x3's default recipe is another)."""
    kwargs.setdefault("recipe", "paper")
    kwargs.setdefault("policy_kwargs", SMALL)
    kwargs.setdefault("learning_starts", 32)
    kwargs.setdefault("warmup_steps", 0)
    kwargs.setdefault("batch_size", 16)
    return cls(env, seed=kwargs.pop("seed", 0), **kwargs)


def displacement(model) -> th.Tensor:
    return th.cat([p.detach().flatten().clone() for p in model.policy.parameters()])


def _action_penalty(model, a: th.Tensor, pre_tanh: th.Tensor) -> th.Tensor:
    """The actor loss's two penalties, on the tanh output ``a`` and on the pre-tanh output."""
    return (model.action_l2 * model._action_sq(a) + model.pre_tanh_l2 * model._action_sq(pre_tanh)).mean()


# ---------------------------------------------------------------------- the paper recipe changes nothing


#: the tasks whose default recipe is not the paper's, since another won there (results/README.md);
#: None: any env without a preset, where attended messages relay only with state_critics and the
#: attention picks its senders only with state_critics_dot's dot-product score
RECIPE_DEFAULTS = {
    "MultiAgentHalfCheetah-2x3": "state_critics",
    "MultiAgentHalfCheetah-6x1": "state_critics",
    None: "state_critics_dot",
}


@pytest.mark.parametrize("env_id", [*presets.preset_ids(), None])
def test_the_paper_recipe_gives_the_paper_settings_on_every_task(env_id):
    paper = presets.resolve(env_id, {"recipe": "paper"})
    assert paper["recipe"] == "paper"
    assert {k: paper[k] for k in PAPER_TRAINING} == PAPER_TRAINING
    assert presets.recipe("paper") == {}


@pytest.mark.parametrize("env_id", [*presets.preset_ids(), None])
def test_a_task_defaults_to_the_paper_recipe_unless_another_won_there(env_id):
    resolved = presets.resolve(env_id, {})
    name = RECIPE_DEFAULTS.get(env_id, "paper")
    assert resolved["recipe"] == name
    assert resolved == presets.resolve(env_id, {"recipe": name})
    if name != "paper":  # the recipe's settings, over the task's own networks and learning rates
        paper = presets.resolve(env_id, {"recipe": "paper"})
        assert {k: v for k, v in resolved.items() if paper[k] != v} == {**presets.recipe(name), "recipe": name}


@pytest.mark.parametrize("env_id", ["MultiAgentHalfCheetah-2x3", "MultiAgentHalfCheetah-6x1"])
def test_halfcheetah_trains_every_method_with_state_critics_unless_told_otherwise(env_id):
    for cls in (CCFPG, FACMAC, G2ANet):
        for recipe, critic_state, n_critics in [(None, True, 2), ("paper", False, 1)]:
            model = cls(env_id, buffer_size=100, recipe=recipe)
            assert model.recipe == (recipe or "state_critics")
            assert (model.policy.critic_state, model.policy.n_critics) == (critic_state, n_critics)


@pytest.mark.parametrize(
    ("name", "cls", "env", "kwargs", "steps", "golden"),
    [
        # sum |theta - theta_0| and sum (theta - theta_0) after training, measured on the code before
        # recipes existed (commit 59013ae): the paper recipe must train bit for bit as it did
        ("hc_ccfpg", CCFPG, "MultiAgentHalfCheetah-2x3",
         {"learning_starts": 100, "warmup_steps": 100, "batch_size": 32}, 150, (261.5554504394531, 97.10379791259766)),
        ("hc_facmac", FACMAC, "MultiAgentHalfCheetah-2x3",
         {"learning_starts": 100, "warmup_steps": 100, "batch_size": 32}, 150, (262.49542236328125, 96.2631607055664)),
        ("pp_ccfpg", CCFPG, "PredatorPrey-3", {"learning_starts": 100, "batch_size": 4}, 400,
         (87.37535095214844, -4.7633585929870605)),
    ],
)  # fmt: skip
def test_the_paper_recipe_trains_as_before_recipes_existed(name, cls, env, kwargs, steps, golden):
    model = cls(env, seed=0, recipe="paper", **kwargs)
    model.action_space.seed(0)  # the warm-up's actions as SB3 seeded them when these were measured
    start = displacement(model)
    model.learn(steps)
    moved = displacement(model) - start
    # float rounding differs between CPU models: a few parts in a million, far below what any
    # ingredient changes (the pre-tanh penalty alone changes these sums by percent)
    assert float(moved.abs().sum()) == pytest.approx(golden[0], rel=1e-4)
    assert float(moved.sum()) == pytest.approx(golden[1], rel=1e-3, abs=1e-3)


def test_a_recipe_fills_what_the_user_leaves_and_explicit_arguments_win():
    model = small(recipe="trainable")
    for name, value in presets.recipe("trainable").items():
        assert model.hyperparameters[name] == value
    explicit = small(recipe="trainable", pre_tanh_l2=0.5)
    assert explicit.pre_tanh_l2 == 0.5 and explicit.hyperparameters["recipe"] == "trainable"


def test_trainable_recompute_is_trainable_with_critics_fitted_on_todays_messages():
    assert presets.recipe("trainable_recompute") == {**presets.recipe("trainable"), "recompute_messages": True}
    assert small(recipe="trainable_recompute")._recomputes
    # FACMAC sends no messages: the recipe trains it exactly as trainable does
    moved = []
    for recipe in ("trainable", "trainable_recompute"):  # one after the other: SB3 seeds global generators
        model = small(FACMAC, recipe=recipe, learning_starts=20)
        moved.append(displacement(model.learn(60)))
    assert th.equal(*moved)


def test_state_critics_is_trainable_recompute_with_critics_that_see_the_state_at_eps_1e_8():
    assert presets.recipe("state_critics") == {
        **presets.recipe("trainable_recompute"), "critic_state": True, "critic_adam_eps": 1e-8}  # fmt: skip
    model = small(recipe="state_critics")
    assert model.policy.critic_state and model._recomputes
    assert all(g["eps"] == 1e-8 for g in model.policy.critic_optimizer.param_groups)
    assert all(g["eps"] == 0.01 for g in model.policy.actor_optimizer.param_groups)


def test_state_critics_dot_is_state_critics_with_the_dot_product_attention_for_ccfpg_alone():
    assert presets.recipe("state_critics_dot") == {**presets.recipe("state_critics"), "attention_score": "dot"}
    assert isinstance(small(recipe="state_critics_dot").policy.aggregator, DotProductAttentionAggregator)
    assert type(small(recipe="state_critics").policy.aggregator) is AttentionAggregator
    # the methods without an attention train exactly as with state_critics
    for cls, kwargs in [(FACMAC, {}), (CCFPG, {"aggregator": "concat"})]:
        moved = []
        for recipe in ("state_critics", "state_critics_dot"):
            model = small(cls, recipe=recipe, learning_starts=20, **kwargs)
            moved.append(displacement(model.learn(60)))
        assert th.equal(*moved)


def test_param_noise_pre_tanh_is_param_noise_with_the_pre_tanh_penalty_in_place_of_the_tanh_one():
    assert presets.recipe("param_noise") == {"param_noise_distance": 1.0}
    assert presets.recipe("param_noise_pre_tanh") == {
        **presets.recipe("param_noise"), "action_l2": 0.0, "pre_tanh_l2": 0.01}  # fmt: skip
    model = small(recipe="param_noise_pre_tanh")
    assert (model.param_noise_distance, model.action_l2, model.pre_tanh_l2) == (1.0, 0.0, 0.01)


def test_param_noise_pre_tanh_dot_changes_only_the_attention_score_of_param_noise_pre_tanh():
    assert presets.recipe("param_noise_pre_tanh_dot") == {
        **presets.recipe("param_noise_pre_tanh"), "attention_score": "dot"}  # fmt: skip
    model = small(recipe="param_noise_pre_tanh_dot")
    assert type(model.policy.aggregator) is DotProductAttentionAggregator
    assert (model.param_noise_distance, model.action_l2, model.pre_tanh_l2) == (1.0, 0.0, 0.01)


def test_param_noise_pre_tanh_dot_comm_eps_adds_only_the_communications_adam_eps():
    assert presets.recipe("param_noise_pre_tanh_dot_comm_eps") == {
        **presets.recipe("param_noise_pre_tanh_dot"), "comm_adam_eps": 1e-8}  # fmt: skip
    model = small(recipe="param_noise_pre_tanh_dot_comm_eps")
    eps = {group["eps"] for group in model.policy.comm_optimizer.param_groups}
    assert eps == {1e-8} and model.policy.actor_optimizer.param_groups[0]["eps"] == 0.01  # FACMAC's, unchanged


def test_the_pre_tanh_penalty_reaches_the_encoders_of_messages_that_saturate_the_actors():
    """Messages grown large drive nearly every action to tanh's flat end (a seed of ``param_noise`` on
    PredatorPrey-6): the tanh-side penalty then tells the encoders nothing, the pre-tanh one does."""
    pulled, saturated = {}, {}
    for recipe in ("param_noise", "param_noise_pre_tanh"):
        model = small(recipe=recipe)
        model.learn(40)
        p = model.policy
        with th.no_grad():  # messages 1e4 times larger than the encoders' own
            [m for m in p.encoder.mlp.net if hasattr(m, "weight")][-1].weight.mul_(1e4)
        batch = model.replay_buffer.sample(16)
        o, _ = p.split(batch.observations)
        a, pre = p.act_and_pre_tanh(o, p.communicate(batch.observations).aggregated)
        grads = th.autograd.grad(_action_penalty(model, a, pre), list(p.encoder.parameters()))
        pulled[recipe] = max(g.abs().max().item() for g in grads)
        saturated[recipe] = (a.abs() > 0.999).float().mean().item()
    assert min(saturated.values()) > 0.8  # the entries left off the bounds carry the tanh side's gradient
    assert pulled["param_noise_pre_tanh"] > 1.0
    assert pulled["param_noise_pre_tanh"] > 1e3 * pulled["param_noise"]


def test_an_unknown_recipe_names_the_known_ones():
    with pytest.raises(ValueError, match=r"recipe must be one of \['paper', 'trainable'"):
        small(recipe="fast")


def test_the_ingredients_are_saved_with_the_model(tmp_path):
    model = small(
        pre_tanh_l2=0.02, adam_eps=1e-6, n_critics=2, policy_delay=3, critic_layer_norm=True, critic_state=True
    )
    model.learn(40)
    model.save(tmp_path / "m")
    loaded = CCFPG.load(tmp_path / "m")
    assert (loaded.pre_tanh_l2, loaded.policy_delay, loaded.policy.n_critics) == (0.02, 3, 2)
    assert loaded.policy.critic_layer_norm and loaded.policy.critic_2 is not None and loaded.policy.critic_state
    assert all(g["eps"] == 1e-6 for opt in (loaded.policy.actor_optimizer, loaded.policy.critic_optimizer)
               for g in opt.param_groups)  # fmt: skip


# ---------------------------------------------------------------------- each ingredient


def _saturate(model, pre_tanh: float = 8.0) -> None:
    """Push every actor output to tanh's flat end: pre-tanh = ``pre_tanh`` for every input."""
    last = [m for m in model.policy.actor.mlp.net if hasattr(m, "weight")][-1]
    with th.no_grad():
        last.weight.zero_()
        last.bias.fill_(pre_tanh)


@pytest.mark.parametrize("cls", [CCFPG, FACMAC])
def test_the_pre_tanh_penalty_pulls_saturated_actors_back_where_the_tanh_penalty_cannot(cls):
    pulled = {}
    for name, settings in {"tanh": {"action_l2": 1.0}, "pre_tanh": {"action_l2": 0.0, "pre_tanh_l2": 1.0}}.items():
        model = small(cls, **settings)
        model.learn(40)  # a replay buffer to draw observations from
        _saturate(model)
        batch = model.replay_buffer.sample(16)
        o, _ = model.policy.split(batch.observations)
        a, pre = model.policy.act_and_pre_tanh(o, model.policy.communicate(batch.observations).aggregated)
        penalty = _action_penalty(model, a, pre)
        last = [m for m in model.policy.actor.mlp.net if hasattr(m, "bias")][-1]
        (grad,) = th.autograd.grad(penalty, last.bias)
        pulled[name] = grad.abs().max().item()
    # d/dx tanh(x)^2 = 2 tanh(x) (1 - tanh(x)^2) is ~1e-6 at x = 8; d/dx x^2 = 2x does not vanish
    assert pulled["tanh"] < 1e-5
    assert pulled["pre_tanh"] > 1.0


def test_the_pre_tanh_penalty_enters_the_actor_loss_of_mlp_and_recurrent_actors():
    for policy, env in [("CCFPGPolicy", "MultiAgentHalfCheetah-2x3"), ("RecurrentPolicy", "PredatorPrey-3")]:
        model = small(env=env, policy=policy, action_l2=0.0, pre_tanh_l2=1.0, batch_size=4)
        model.learn(100)
        _saturate(model, 5.0)
        batch = model.replay_buffer.sample(4)
        model._n_updates = 0
        stats = model._update(model._steps(batch))
        # loss = -Q_tot + 1.0 * mean(x^2) with x = 5 everywhere: the penalty alone is 25
        assert stats["pre_tanh_abs"].item() == pytest.approx(5.0, abs=1e-4)
        assert stats["actions_at_bounds"].item() == 1.0
        assert stats["actor_loss"].item() > 25.0 - stats["q_tot_mean"].abs().item() - 10.0


@pytest.mark.parametrize("cls", [CCFPG, FACMAC, G2ANet])
@pytest.mark.parametrize("policy", ["CCFPGPolicy", "RecurrentPolicy"])
def test_critic_state_shows_every_critic_the_state_and_only_with_it(cls, policy):
    """With ``critic_state`` each Q_i changes with the global state s at fixed (o_i, a_i, m_i^agg);
    without it Q_i cannot see s (only the mixer does)."""
    for critic_state in (False, True):
        model = cls("PredatorPrey-3", seed=0, policy=policy, critic_state=critic_state, learning_starts=10_000)
        model.learn(30)
        p = model.policy
        x = model._steps(model.replay_buffer.sample(4))
        other_state = x._replace(s=x.s + 1.0)
        with th.no_grad():
            q = [p.q_values(p.critic_view(y.o, y.s), y.a, y.m_agg) for y in (x, other_state)]
        assert (not th.equal(*q)) == critic_state
        assert p.critic_view(x.o, x.s).shape[-1] == p.obs_dim + (p.state_dim if critic_state else 0)


def test_adam_eps_reaches_every_optimizer():
    model = small(adam_eps=1e-7)
    optimizers = [model.policy.actor_optimizer, model.policy.critic_optimizer, model.policy.comm_optimizer]
    assert all(group["eps"] == 1e-7 for opt in optimizers for group in opt.param_groups)
    assert all(group["eps"] == 0.01 for group in small().policy.critic_optimizer.param_groups)


def test_critic_layer_norm_adds_a_norm_to_every_hidden_layer_of_every_critic():
    model = small(critic_layer_norm=True, n_critics=2, policy_kwargs={"net_arch": {"critic": [16, 8]}})
    for critic in (model.policy.critic, model.policy.critic_2):
        norms = [m for m in critic.modules() if isinstance(m, th.nn.LayerNorm)]
        assert [n.normalized_shape for n in norms] == [(16,), (8,)]
    assert not [m for m in small().policy.critic.modules() if isinstance(m, th.nn.LayerNorm)]


def test_twin_critics_take_the_smaller_target_q_tot():
    model = small(n_critics=2)
    model.learn(40)
    batch = model.replay_buffer.sample(16)
    p = model.policy
    with th.no_grad():
        o, s = p.split(batch.next_observations)
        m = p.communicate(batch.next_observations, target=True).aggregated
        a = p.act(o, m, target=True)
        q1 = p.mix(p.q_values(o, a, m, target=True), s, target=True)
        q2 = p.mix(p.q_values(o, a, m, target=True, twin=True), s, target=True, twin=True)
        y = model._td_target(model._steps(batch))
    assert not th.allclose(q1, q2)  # two critics, initialised apart
    th.testing.assert_close(y, batch.rewards + (1 - batch.dones) * model.gamma * th.minimum(q1, q2))
    assert set(p.target) >= {"critic_2", "mixer_2"}
    trained = {id(q) for g in p.critic_optimizer.param_groups for q in g["params"]}
    assert all(id(q) in trained for q in [*p.critic_2.parameters(), *p.mixer_2.parameters()])


def test_policy_delay_trains_the_actors_and_moves_the_targets_every_kth_update_only():
    model = small(policy_delay=3)
    model.learn(40)
    batch = model.replay_buffer.sample(16)
    p = model.policy
    for n_update in (1, 2, 3):
        model._n_updates = n_update
        actor, target, critic = (displacement_of(m) for m in (p.actor, p.target, p.critic))
        stats = model._update(model._steps(batch))
        changed = [not th.equal(before, displacement_of(m)) for before, m in [(actor, p.actor), (target, p.target)]]
        assert changed == [n_update == 3] * 2
        assert not th.equal(critic, displacement_of(p.critic))  # the critic learns on every update
        assert ("actor_loss" in stats) == (n_update == 3)


def displacement_of(module) -> th.Tensor:
    return th.cat([q.detach().flatten().clone() for q in module.parameters()])


def test_target_noise_is_clipped_and_keeps_actions_in_bounds_and_padding_empty():
    model = small(env="PredatorPrey-3", policy="CCFPGPolicy", target_noise=100.0, target_noise_clip=0.3)
    for actor in (model.policy.actor, model.policy.target["actor"]):
        actor.action_mask[1, 1] = 0.0  # as if agent 1 had a one-wide action
    features = th.randn(64, 3, model.policy.obs_dim)
    m_agg = th.zeros(64, 3, model.policy.aggregated_dim)
    clean = model.policy.act(features, m_agg, target=True)
    noisy = model._target_actions(features, m_agg)
    assert (noisy - clean).abs().max() <= 0.3 + 1e-6 and noisy.abs().max() <= 1.0
    assert (noisy[:, 1, 1] == 0).all()
    assert not th.equal(noisy, clean)
    quiet = small(env="PredatorPrey-3", policy="CCFPGPolicy")  # target_noise 0: the target actors' own actions
    assert th.equal(quiet._target_actions(features, m_agg), quiet.policy.act(features, m_agg, target=True))


# ---------------------------------------------------------------------- diagnostics


def test_the_diagnostics_are_logged_and_the_messages_can_be_zeroed(tmp_path):
    from stable_baselines3.common.logger import configure

    import ccfpg_envs

    model = small(env="PredatorPrey-3")
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    evaluation = PaperEvaluation(
        ccfpg_envs.make("PredatorPrey-3"), tmp_path, every_steps=100, n_episodes=2,
        zeroed_env=ccfpg_envs.make("PredatorPrey-3"),
    )  # fmt: skip
    model.learn(200, callback=evaluation, log_interval=1)
    header = (tmp_path / "log" / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"train/actions_at_bounds", "train/pre_tanh_abs", "train/encoder_moved", "train/aggregator_moved"} <= set(
        header
    )
    assert {"actions_at_bounds", "pre_tanh_abs", "attention_entropy", "encoder_moved", "aggregator_moved"} <= set(
        model.last_diagnostics
    )
    assert 0 < model.last_diagnostics["encoder_moved"] < 10
    rows = (tmp_path / "diagnostics.csv").read_text().splitlines()
    assert rows[0].startswith("timesteps,return,return_messages_zeroed,actions_at_bounds")
    assert [r.split(",")[0] for r in rows[1:]] == ["100", "200"]
    with model.policy.zeroed_messages():
        comm = model.policy.communicate({"obs": np.ones((2, 48), np.float32), "state": np.ones((2, 48), np.float32)})
        assert th.equal(comm.aggregated, th.zeros_like(comm.aggregated))
    assert not model.policy.messages_zeroed


def test_zeroed_messages_change_what_a_communicating_policy_does():
    import ccfpg_envs

    model = small(env="PredatorPrey-3")
    with th.no_grad():
        model.policy.aggregator.w_p.weight.mul_(100.0)  # messages that matter
    obs, _ = ccfpg_envs.make("PredatorPrey-3").reset(seed=0)
    with_messages, _ = model.predict(obs, deterministic=True)
    with model.policy.zeroed_messages():
        without, _ = model.predict(obs, deterministic=True)
    assert not np.allclose(with_messages, without)


def test_facmac_has_no_messages_to_zero():
    import ccfpg_envs

    with pytest.raises(ValueError, match="FACMAC sends no messages"):
        greedy_returns(small(FACMAC), ccfpg_envs.make("MultiAgentHalfCheetah-2x3"), 1, messages_zeroed=True)


def test_the_mixer_state_norm_follows_the_collected_states_and_is_shared_by_the_targets():
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    model = small(mixer_state_norm=True)
    model.learn(60)
    states = model.replay_buffer.observations["state"][:60, 0]
    reference = RunningMeanStd(epsilon=1e-4, shape=states.shape[1:])
    reference.update(states)
    norm = model.policy.state_norm
    np.testing.assert_allclose(norm.mean.numpy(), reference.mean, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), reference.var, rtol=1e-3, atol=1e-5)
    state = th.as_tensor(states[:4])
    q = th.zeros(4, 2)
    seen = norm(state)
    assert seen.abs().max() <= norm.clip
    th.testing.assert_close(model.policy.mix(q, state), model.policy.mixer(q, seen))
    th.testing.assert_close(model.policy.mix(q, state, target=True), model.policy.target["mixer"](q, seen))
    assert small().policy.state_norm is None


def test_comm_adam_eps_sets_the_communications_optimizer_only():
    model = small(comm_adam_eps=1e-8)
    assert all(g["eps"] == 1e-8 for g in model.policy.comm_optimizer.param_groups)
    assert all(g["eps"] == 0.01 for opt in (model.policy.actor_optimizer, model.policy.critic_optimizer)
               for g in opt.param_groups)  # fmt: skip
    assert all(g["eps"] == 0.01 for g in small().policy.comm_optimizer.param_groups)


def test_critic_adam_eps_sets_the_critics_and_mixers_optimizer_only():
    model = small(critic_adam_eps=1e-8, n_critics=2)
    critic_params = {id(q) for m in model.policy.critics_and_mixers() for q in m.parameters()}
    assert {id(q) for g in model.policy.critic_optimizer.param_groups for q in g["params"]} == critic_params
    assert all(g["eps"] == 1e-8 for g in model.policy.critic_optimizer.param_groups)
    assert all(g["eps"] == 0.01 for opt in (model.policy.actor_optimizer, model.policy.comm_optimizer)
               for g in opt.param_groups)  # fmt: skip
    assert all(g["eps"] == 0.01 for g in small().policy.critic_optimizer.param_groups)


@pytest.mark.parametrize("cls", [FACMAC, G2ANet])
def test_critic_adam_eps_is_an_argument_of_the_methods_without_messages_too(cls):
    model = small(cls, critic_adam_eps=1e-8)
    assert all(g["eps"] == 1e-8 for g in model.policy.critic_optimizer.param_groups)
    assert all(g["eps"] == 0.01 for g in model.policy.actor_optimizer.param_groups)


def test_critic_adam_eps_survives_save_and_load(tmp_path):
    small(critic_adam_eps=1e-8).save(tmp_path / "model")
    loaded = CCFPG.load(tmp_path / "model")
    assert all(g["eps"] == 1e-8 for g in loaded.policy.critic_optimizer.param_groups)
    assert loaded.hyperparameters["critic_adam_eps"] == 1e-8


def test_attention_init_gain_scales_the_attentions_initial_weights_only():
    plain, scaled = small(), small(attention_init_gain=3.0)
    for name in ("w_q", "w_k", "w_v", "w_p"):
        th.testing.assert_close(getattr(scaled.policy.aggregator, name).weight,
                                3.0 * getattr(plain.policy.aggregator, name).weight)  # fmt: skip
    th.testing.assert_close(scaled.policy.target["aggregator"].w_q.weight, scaled.policy.aggregator.w_q.weight)
    th.testing.assert_close(scaled.policy.encoder.mlp.net[0].weight, plain.policy.encoder.mlp.net[0].weight)


def test_a_model_saved_before_recipes_keeps_the_papers_settings_whatever_the_tasks_default(tmp_path):
    import json
    import zipfile

    model = small()
    model.save(tmp_path / "new")
    with zipfile.ZipFile(tmp_path / "new.zip") as archive:  # what a save made before recipes holds
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    for name in ("recipe", "pre_tanh_l2", "policy_delay", "target_noise", "target_noise_clip"):
        data.pop(name, None)
    data["hyperparameters"].pop("recipe")
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    assert CCFPG("MultiAgentHalfCheetah-2x3").pre_tanh_l2 == 0.01  # the task's default is now another recipe
    loaded = CCFPG.load(tmp_path / "old.zip", env=model.env)
    assert (loaded.recipe, loaded.pre_tanh_l2, loaded.policy_delay, loaded.target_noise) == ("paper", 0.0, 1, 0.0)


@pytest.mark.parametrize("aggregator", ["attention", "concat"])
@pytest.mark.parametrize("policy", ["CCFPGPolicy", "RecurrentPolicy"])
def test_zero_init_messages_starts_every_actor_deaf_to_m_agg(aggregator, policy):
    """With ``zero_init_messages`` the initial actions do not depend on m_i^agg (each actor starts
    as FACMAC's, online and target alike); without it they do."""
    for zero in (False, True):
        model = CCFPG("PredatorPrey-3", seed=0, policy=policy, aggregator=aggregator, zero_init_messages=zero)
        p = model.policy
        features = th.randn(5, p.n_agents, p.features_dim)
        m_agg = [th.randn(5, p.n_agents, p.aggregated_dim) for _ in range(2)]
        with th.no_grad():
            for target in (False, True):
                actions = [p.act(features, m, target=target) for m in m_agg]
                assert th.equal(*actions) == zero
        assert p.zero_init_messages == zero


def test_zero_init_messages_opens_the_message_weights_and_then_trains_the_encoders():
    """The zeroed weights get a gradient at the first actor update; the encoders and the aggregator,
    whose gradient passes through those weights, get theirs from the second on (6 agents: with 2,
    each receiver's one sender has alpha = 1, and W_Q, W_K never get a gradient)."""
    model = small(env="MultiAgentHalfCheetah-6x1", zero_init_messages=True, learning_starts=32)
    p = model.policy
    columns = slice(p.features_dim, p.features_dim + p.aggregated_dim)
    comm = [*p.encoder.parameters(), *p.aggregator.parameters()]
    model.learn(33)  # the first update
    assert p.actor.mlp.net[0].weight[:, columns].abs().sum() > 0
    assert all(q.grad is not None and not q.grad.any() for q in comm)
    model.learn(1, reset_num_timesteps=False)
    assert all(q.grad.any() for q in comm)


def test_zero_init_messages_is_saved_with_the_model_and_refused_by_facmac(tmp_path):
    model = small(zero_init_messages=True)
    model.save(tmp_path / "m")
    assert CCFPG.load(tmp_path / "m").policy.zero_init_messages
    with pytest.raises(TypeError, match="zero_init_messages"):
        FACMAC("MultiAgentHalfCheetah-2x3", zero_init_messages=True)


@pytest.mark.parametrize("policy", ["CCFPGPolicy", "RecurrentPolicy"])
def test_recompute_messages_shows_the_critic_loss_todays_messages_instead_of_the_stored_ones(policy):
    """With ``recompute_messages`` the TD loss is the same whatever m_agg the buffer holds, and it
    changes when the encoders do; without it the stored m_agg is what the critics see."""
    for recompute in (False, True):
        model = CCFPG("PredatorPrey-3", seed=0, policy=policy, recompute_messages=recompute, learning_starts=10_000)
        model.learn(60)
        x = model._steps(model.replay_buffer.sample(4))
        stale = x._replace(m_agg=x.m_agg + 1.0)
        with th.no_grad():
            losses = [model._critic_loss(y)[0] for y in (x, stale)]
            assert th.equal(*losses) == recompute
            if recompute:
                th.testing.assert_close(model._critic_messages(x), model.policy.communicate_from(model._features(x))[1])
                model.policy.encoder.mlp.net[-1].bias.add_(1.0)
                assert not th.equal(model._critic_loss(x)[0], losses[0])


def test_message_staleness_is_what_recompute_messages_removes():
    """The distance between the m_agg the critics are fitted on and today's: above 0 with the stored
    messages (collected with noise, by encoders trained since), exactly 0 with recompute_messages."""
    stale, fresh = (small(recompute_messages=r) for r in (False, True))
    for model in (stale, fresh):
        model.learn(80)
    assert stale.last_diagnostics["message_staleness"] > 0.01
    assert fresh.last_diagnostics["message_staleness"] == 0.0
    facmac = small(FACMAC)
    facmac.learn(80)
    assert "message_staleness" not in facmac.last_diagnostics


@pytest.mark.parametrize("policy", ["CCFPGPolicy", "RecurrentPolicy"])
def test_message_staleness_of_a_buffer_is_zero_until_noise_or_training_moves_the_messages(policy):
    quiet = CCFPG("PredatorPrey-3", seed=0, policy=policy, message_noise_std=0.0, learning_starts=10_000)
    quiet.learn(75)
    assert quiet.message_staleness(2)["staleness"] == pytest.approx(0.0, abs=1e-6)
    assert quiet.message_staleness(2)["noise_floor"] == 0.0
    quiet.policy.encoder.mlp.net[-1].bias.data.add_(1.0)  # today's encoders send other messages
    moved = quiet.message_staleness(2)
    assert moved["staleness"] > 0.1 and moved["today_norm"] > moved["stored_norm"]
    noisy = CCFPG("PredatorPrey-3", seed=0, policy=policy, learning_starts=10_000)
    noisy.learn(75)
    stale = noisy.message_staleness(2)  # collected by today's encoders: only the noise sets them apart
    assert stale["noise_floor"] > 0.01 and stale["staleness"] == pytest.approx(stale["noise_floor"], rel=0.5)
    with pytest.raises(ValueError, match="n_batches must be an integer >= 1, got 0"):
        noisy.message_staleness(0)
    with pytest.raises(ValueError, match="replay buffer is empty"):
        CCFPG("PredatorPrey-3", seed=0, policy=policy).message_staleness()
    with pytest.raises(ValueError, match="sends no messages"):
        FACMAC("PredatorPrey-3", seed=0, policy=policy).message_staleness()


def test_a_run_resumed_by_a_later_version_keeps_the_columns_of_its_diagnostics(tmp_path):
    import ccfpg_envs

    old_header = "timesteps,return,return_messages_zeroed,actions_at_bounds,pre_tanh_abs,attention_entropy"
    (tmp_path / "diagnostics.csv").write_text(old_header + "\n50,1.0,2.0,0.5,1.0,0.6\n")
    evaluation = PaperEvaluation(
        ccfpg_envs.make("PredatorPrey-3"), tmp_path, every_steps=100, n_episodes=1,
        zeroed_env=ccfpg_envs.make("PredatorPrey-3"),
    )  # fmt: skip
    small(env="PredatorPrey-3").learn(100, callback=evaluation)
    rows = (tmp_path / "diagnostics.csv").read_text().splitlines()
    assert rows[0] == old_header and len(rows) == 3
    assert {len(row.split(",")) for row in rows} == {6} and rows[2].startswith("100,")


def test_recompute_messages_is_saved_refused_by_facmac_and_off_for_models_saved_before_it(tmp_path):
    import json
    import zipfile

    model = small(recompute_messages=True)
    model.save(tmp_path / "m")
    assert CCFPG.load(tmp_path / "m").recompute_messages
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    data.pop("recompute_messages")
    data["hyperparameters"].pop("recompute_messages")
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    assert CCFPG.load(tmp_path / "old").recompute_messages is False
    with pytest.raises(TypeError, match="recompute_messages"):
        FACMAC("MultiAgentHalfCheetah-2x3", recompute_messages=True)


def test_the_papers_action_noise_is_drawn_afresh_every_step():
    noise = CCFPG("PredatorPrey-3", seed=0).action_noise
    assert isinstance(noise, NormalActionNoise)
    np.testing.assert_allclose(noise._sigma, 0.1)


@pytest.mark.parametrize("cls", [CCFPG, FACMAC])
def test_correlated_action_noise_keeps_its_std_and_has_the_correlation_asked(cls):
    noise = cls("PredatorPrey-3", seed=0, action_noise_std=0.3, action_noise_correlation=0.8).action_noise
    assert isinstance(noise, OrnsteinUhlenbeckActionNoise)
    np.random.seed(0)
    x = np.array([noise() for _ in range(40_000)])[2_000:, 0, 0]  # past the start at 0
    assert x.std() == pytest.approx(0.3, rel=0.05)
    assert np.corrcoef(x[1:], x[:-1])[0, 1] == pytest.approx(0.8, abs=0.02)


def test_correlated_action_noise_restarts_at_zero_with_every_episode():
    # MLP actors collect step by step (the recurrent setup collects whole episodes)
    model = CCFPG("PredatorPrey-3", seed=0, policy="CCFPGPolicy", learning_starts=1_000, action_noise_correlation=0.9)
    model.learn(30)  # an episode and 5 steps of the next
    assert np.abs(model.action_noise.noise_prev).sum() > 0
    model.learn(20, reset_num_timesteps=False)  # to the second episode's end
    np.testing.assert_array_equal(model.action_noise.noise_prev, 0.0)


@pytest.mark.parametrize("value", [1.0, -0.1, "high"])
def test_a_correlation_outside_0_to_1_is_refused(value):
    with pytest.raises(ValueError, match=r"action_noise_correlation must be a number in \[0, 1\)"):
        CCFPG("PredatorPrey-3", action_noise_correlation=value)


# ---------------------------------------------------------------------- the attention scores' penalty


def _spread_by_hand(aggregator, m: np.ndarray) -> np.ndarray:
    """``mean_{i, j != i, d} (s_ij[d] - mean_{j' != i} s_ij'[d])^2`` per sample, written out in numpy."""
    w_q, w_k = (layer.weight.detach().numpy().astype(np.float64) for layer in (aggregator.w_q, aggregator.w_k))
    q, k = m @ w_q.T, m @ w_k.T  # (B, N, D')
    n = m.shape[1]
    spreads = []
    for b in range(m.shape[0]):
        rows = []
        for i in range(n):
            if isinstance(aggregator, DotProductAttentionAggregator):
                s = np.array([[q[b, i] @ k[b, j] / np.sqrt(q.shape[-1])] for j in range(n) if j != i])
            else:
                s = np.array([q[b, i] * k[b, j] for j in range(n) if j != i])  # (N - 1, D')
            rows.append(((s - s.mean(axis=0)) ** 2).mean())
        spreads.append(np.mean(rows))
    return np.array(spreads)


@pytest.mark.parametrize("score", ["elementwise", "dot"])
def test_the_score_penalty_adds_its_weight_times_the_scores_spread_to_the_actor_loss(score):
    model = small(env="PredatorPrey-3", attention_score=score, batch_size=4, attention_score_l2=0.5)
    model.learn(100)
    with th.no_grad():  # scores of order 1, so that float32's rounding of the loss stays far below
        for layer in (model.policy.aggregator.w_q, model.policy.aggregator.w_k):
            layer.weight.mul_(30.0)
    x = model._steps(model.replay_buffer.sample(4))
    with_penalty, comm, _, _ = model._actor_loss(x)
    model.attention_score_l2 = 0.0
    without, _, _, _ = model._actor_loss(x)
    m = comm.messages.detach().numpy().astype(np.float64)  # (E, T, N, D)
    by_hand = _spread_by_hand(model.policy.aggregator, m.reshape(-1, *m.shape[-2:])).reshape(m.shape[:2])
    mask = np.ones(m.shape[:2]) if x.mask is None else x.mask.numpy()
    expected = 0.5 * (by_hand * mask).sum() / mask.sum()
    assert expected > 0.01  # three agents: two senders per receiver, whose scores differ
    assert (with_penalty - without).item() == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("attention", [AttentionAggregator, DotProductAttentionAggregator])
def test_the_score_penalty_reaches_a_softmax_saturated_on_one_sender_where_the_entropy_cannot(attention):
    th.manual_seed(0)
    aggregator = attention(4, 3, 8)
    with th.no_grad():
        aggregator.w_q.weight.mul_(3000.0)  # scores so far apart that each alpha sits on one sender
    scores = aggregator.scores(th.randn(64, 4, 3)).detach().requires_grad_(True)
    self_pairs = th.eye(4, dtype=th.bool).unsqueeze(-1)
    alpha = th.softmax(scores.masked_fill(self_pairs, -th.inf), dim=2)  # over senders j != i
    assert sender_entropy(alpha).mean().item() < 0.02  # saturated (ln 3 = 1.1 when uniform)
    (entropy_grad,) = th.autograd.grad(-alpha.clamp_min(1e-30).log().mul(alpha).sum(), scores)
    (penalty_grad,) = th.autograd.grad(spread_over_senders(scores).sum(), scores)
    # the softmax passes alpha_ij (1 - alpha_ij) ~ 0 back to its scores; the penalty's 2 (s - mean s) grows
    assert entropy_grad.abs().mean().item() < 0.01 < 1.0 < penalty_grad.abs().mean().item()


def test_the_score_penalty_trains_the_encoders_and_w_q_w_k_towards_a_smaller_spread():
    model = small(env="PredatorPrey-3", attention_score="dot", batch_size=4, attention_score_l2=1.0)
    model.learn(100)
    x = model._steps(model.replay_buffer.sample(4))
    p = model.policy

    def spread() -> th.Tensor:
        return p.score_spread(model._today(x, grad=True)[1].messages).mean()

    p.comm_optimizer.zero_grad()  # the last update's gradients
    before = spread()
    before.backward()
    for module in (p.encoder, p.aggregator.w_q, p.aggregator.w_k):
        assert all(w.grad is not None and w.grad.abs().sum() > 0 for w in module.parameters())
    assert p.aggregator.w_v.weight.grad is None  # the values are not a score
    th.optim.SGD([w for w in p.comm_optimizer.param_groups[0]["params"] if w.grad is not None], lr=1e-3).step()
    assert spread().item() < before.item()


def test_the_score_penalty_changes_nothing_without_attention_and_facmac_has_none():
    model = small(env="PredatorPrey-3", aggregator="concat", batch_size=4, attention_score_l2=1.0)
    model.learn(100)
    x = model._steps(model.replay_buffer.sample(4))
    assert model.policy.score_spread(model._today(x, grad=False)[1].messages) is None
    with_penalty = model._actor_loss(x)[0].item()
    model.attention_score_l2 = 0.0
    assert model._actor_loss(x)[0].item() == with_penalty
    with pytest.raises(TypeError, match="FACMAC has no communication, so \\['attention_score_l2'\\]"):
        small(FACMAC, env="PredatorPrey-3", attention_score_l2=1.0)
