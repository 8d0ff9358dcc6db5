"""G2ANet (the paper's baseline with communication among the critics): what defines its critic's
two-stage attention, and how the algorithm sits on FACMAC's actors. The SB3 contract is
``tests/test_registry.py``'s, which runs over every registered algorithm."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from torch.nn import functional as F

from sb3_ccfpg import G2ANet, registry
from sb3_ccfpg.ccfpg.policies import CCFPGPolicy
from sb3_ccfpg.g2anet import G2ANetCritic, G2ANetPolicy, RecurrentG2ANetPolicy

N, IN = 4, 7


def critic(**kwargs) -> G2ANetCritic:
    th.manual_seed(0)
    return G2ANetCritic(N, IN, [16, 16], shared=True, attention_dim=8, **kwargs)


def keep_none(net: G2ANetCritic) -> None:
    """Make the hard stage drop every sender whatever the inputs."""
    with th.no_grad():
        net.hard_logits.weight.zero_()
        net.hard_logits.bias.copy_(th.tensor([5.0, -5.0]))


def test_hard_weights_are_exactly_0_or_1_and_pass_a_gradient():
    net = critic()
    e = net.embedding(th.randn(64, N, IN))
    for training in (True, False):
        net.train(training)
        w_hard = net.hard_weights(e)
        assert w_hard.shape == (64, N, N - 1)
        assert set(w_hard.detach().unique().tolist()) == {0.0, 1.0}  # both occur, nothing in between
    net.train(True)
    net(th.randn(64, N, IN)).sum().backward()
    for p in (*net.hard_rnn.parameters(), *net.hard_logits.parameters()):
        assert p.grad is not None and p.grad.abs().sum() > 0  # straight-through: the hard stage trains


def test_the_hard_stage_samples_while_training_and_takes_the_argmax_in_eval_mode():
    net = critic(gumbel_temperature=1.0)
    e = net.embedding(th.randn(256, N, IN))
    net.eval()
    assert th.equal(net.hard_weights(e), net.hard_weights(e))
    logits = net.hard_logits(net.hard_rnn(e, net.senders))
    assert th.equal(net.hard_weights(e), (logits[..., 1] > logits[..., 0]).float())
    net.train()
    assert not th.equal(net.hard_weights(e), net.hard_weights(e))  # Gumbel noise


def _pairs(net: G2ANetCritic, e: th.Tensor) -> th.Tensor:
    """Receiver i's sequence [e_i; e_j] over j != i, written independently of the critic."""
    rows = [th.cat([e[:, i], e[:, j]], dim=-1) for i in range(N) for j in range(N) if j != i]
    return th.stack(rows, dim=1).view(e.shape[0] * N, N - 1, -1)


def test_soft_weights_are_the_softmax_over_the_kept_senders():
    net = critic()
    e = net.embedding(th.randn(32, N, IN))
    w_hard = (th.rand(32, N, N - 1) < 0.6).float()
    w_hard[0, 0] = 0.0  # a receiver that keeps nobody
    x, w_soft = net.soft_attention(e, w_hard)
    kept = w_hard.bool()
    assert th.all(w_soft[~kept] == 0)
    sums = w_soft.sum(-1)
    some = kept.any(-1)
    assert th.allclose(sums[some], th.ones_like(sums[some]), atol=1e-6)
    assert th.all(sums[~some] == 0) and th.all(x[0, 0] == 0)
    # against the formula: softmax_{j kept}(q_i . k_j / sqrt(d))
    q, k = net.w_q(e), net.w_k(e)
    b, i = 3, 2
    senders = [j for j in range(N) if j != i]
    scores = th.stack([q[b, i] @ k[b, j] for j in senders]) / math.sqrt(8)
    expected = th.where(kept[b, i], scores, th.tensor(float("-inf"))).softmax(0)
    expected = th.nan_to_num(expected)
    assert th.allclose(w_soft[b, i], expected, atol=1e-6)


def test_a_sender_the_hard_stage_drops_changes_nothing_downstream():
    net = critic()
    e = net.embedding(th.randn(8, N, IN))
    w_hard = th.ones(8, N, N - 1)
    w_hard[:, 1, 2] = 0.0  # receiver 1 drops its third sender, agent 3
    e_moved = e.clone()
    e_moved[:, 3] += 5.0
    x, _ = net.soft_attention(e, w_hard)
    x_moved, _ = net.soft_attention(e_moved, w_hard)
    assert th.equal(x[:, 1], x_moved[:, 1])
    assert not th.allclose(x[:, 0], x_moved[:, 0])  # a receiver that kept agent 3 sees it

    # the whole critic, with every sender dropped: Q_i is a function of agent i's inputs alone
    keep_none(net)
    net.eval()
    inputs = th.randn(8, N, IN)
    moved = inputs.clone()
    moved[:, 1:] += 3.0
    assert th.equal(net(inputs)[:, 0], net(moved)[:, 0])


def test_a_receiver_that_keeps_nobody_gets_a_finite_gradient():
    net = critic()
    keep_none(net)
    inputs = th.randn(8, N, IN, requires_grad=True)
    net(inputs).sum().backward()
    assert th.isfinite(inputs.grad).all() and all(
        th.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None
    )


def _scaled_keys(net: G2ANetCritic, scale: float) -> None:
    """Make the soft attention's scores ``scale`` times larger (the hard stage unchanged)."""
    with th.no_grad():
        net.w_k.weight.mul_(scale)


def test_scores_far_beyond_exp_s_range_give_finite_weights_and_gradients():
    # scores of several hundred or more, as critics whose attention saturates reach: a dropped sender far
    # above the kept ones, or a receiver that keeps nobody, must not turn into 0 * exp(inf) = NaN
    net = critic()
    _scaled_keys(net, 4000.0)
    e = net.embedding(th.randn(64, N, IN))
    scores = net.attention_scores(e)
    assert scores.abs().max() > 500
    for keep in ((scores < scores.amax(-1, keepdim=True)).float(), th.zeros_like(scores)):
        w_hard = keep.clone().requires_grad_(True)  # the top sender dropped, or every sender
        x, w_soft = net.soft_attention(e.detach(), w_hard)
        assert th.isfinite(x).all() and th.isfinite(w_soft).all()
        (x.sum() + w_soft.sum()).backward()
        assert th.isfinite(w_hard.grad).all()
        # the softmax over the kept senders, exactly as before
        expected = th.nan_to_num(scores.masked_fill(keep == 0, float("-inf")).softmax(-1)).detach()
        assert th.allclose(w_soft, expected, atol=1e-6)

    inputs = th.randn(64, N, IN, requires_grad=True)
    net(inputs).sum().backward()
    assert th.isfinite(inputs.grad).all()
    assert all(th.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_a_receiver_that_keeps_nobody_is_drawn_towards_each_sender_by_its_softmax_weight():
    # d x_i / d w^h_ij = softmax_j(scores) v_j where nobody is kept, whatever the scores' scale
    for scale in (1.0, 4000.0):
        net = critic()
        _scaled_keys(net, scale)
        e = net.embedding(th.randn(16, N, IN)).detach()
        w_hard = th.zeros(16, N, N - 1, requires_grad=True)
        x, _ = net.soft_attention(e, w_hard)
        assert th.all(x == 0)
        x.sum().backward()
        scores = net.attention_scores(e)
        v_j = F.relu(net.w_v(e))[:, net.senders]
        expected = scores.softmax(-1) * v_j.sum(-1)
        assert th.allclose(w_hard.grad, expected.detach(), rtol=1e-5, atol=1e-6)


def test_a_dropped_sender_above_the_kept_ones_is_drawn_in_as_if_it_scored_their_maximum():
    # receiver i keeps only its lowest-scoring sender k and drops the top one j: w^s_ik = 1, and
    # d x_i / d w^h_ij = exp(s_ij - s_ik) (v_j - v_k) with exp capped at 1, i.e. v_j - v_k
    net = critic()
    e = net.embedding(th.randn(16, N, IN)).detach()
    scores = net.attention_scores(e)
    low, top = scores.argmin(-1, keepdim=True), scores.argmax(-1, keepdim=True)
    w_hard = th.zeros_like(scores).scatter_(-1, low, 1.0).requires_grad_(True)
    x, _ = net.soft_attention(e, w_hard)
    x.sum().backward()
    v_j = F.relu(net.w_v(e))[:, net.senders].sum(-1)  # (B, N, N - 1), summed over d
    expected = v_j.gather(-1, top) - v_j.gather(-1, low)
    assert th.allclose(w_hard.grad.gather(-1, top), expected.detach(), atol=1e-5)


def test_the_critic_takes_any_leading_shape():
    net = critic().eval()
    inputs = th.randn(3, 5, N, IN)  # (episodes, steps, N, in), as the recurrent update feeds it
    assert th.allclose(net(inputs), net(inputs.view(15, N, IN)).view(3, 5, N), atol=1e-6)


def test_g2anet_is_facmac_s_actors_with_critics_that_see_the_other_agents():
    model = registry.get("g2anet").make("PredatorPrey-3", seed=0)
    policy = model.policy
    assert isinstance(policy, RecurrentG2ANetPolicy) and not policy.communicates
    assert isinstance(policy.critic, G2ANetCritic) and isinstance(policy.target["critic"], G2ANetCritic)
    mlp = G2ANet("MultiAgentHalfCheetah-2x3", recipe="paper", n_critics=2, critic_attention_dim=16, seed=0)
    assert isinstance(mlp.policy, G2ANetPolicy)
    assert all(isinstance(c, G2ANetCritic) and c.attention_dim == 16 for c in (mlp.policy.critic, mlp.policy.critic_2))
    assert mlp.hyperparameters["critic_attention_dim"] == 16 and mlp.hyperparameters["gumbel_temperature"] == 1.0

    # Q_1 moves with agent 2's action when the hard stage keeps it; the actors see no messages
    p = mlp.policy
    p.set_training_mode(False)
    with th.no_grad():
        p.critic.hard_logits.weight.zero_()
        p.critic.hard_logits.bias.copy_(th.tensor([-5.0, 5.0]))  # keep every sender
        o = th.randn(4, p.n_agents, p.obs_dim)
        a = th.zeros(4, p.n_agents, p.action_width)
        moved = a.clone()
        moved[:, 1] = 0.9
        empty = o.new_zeros(4, p.n_agents, 0)
        assert not th.allclose(p.q_values(o, a, empty)[:, 0], p.q_values(o, moved, empty)[:, 0])
        obs = {"obs": th.randn(1, p.n_agents * p.obs_dim), "state": th.randn(1, p.state_dim)}
        other = {"obs": obs["obs"].clone(), "state": obs["state"]}
        other["obs"][0, p.obs_dim :] += 1.0  # only agent 2's observation
        assert th.equal(p._predict(obs, True)[0, 0], p._predict(other, True)[0, 0])


def test_saved_and_loaded_with_its_own_settings(tmp_path):
    model = G2ANet("MultiAgentHalfCheetah-2x3", gumbel_temperature=0.5, learning_starts=10, batch_size=8, seed=0)
    model.learn(40)
    model.save(tmp_path / "g2a")
    loaded = registry.load(tmp_path / "g2a")
    assert type(loaded) is G2ANet and loaded.policy.critic.gumbel_temperature == 0.5
    obs = model.env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="is not a FACMAC save"):
        registry.get("facmac").cls.load(tmp_path / "g2a")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"critic_attention_dim": 0}, "critic_attention_dim must be an integer >= 1"),
        ({"gumbel_temperature": 0.0}, "gumbel_temperature must be a number > 0"),
        (
            {"attention_dim": 8},
            r"G2ANet sends no messages between actors \(its critics' attention width is critic_attention_dim",
        ),
    ],
)
def test_bad_settings_are_refused_naming_them(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        G2ANet("PredatorPrey-3", **kwargs)


def test_a_policy_without_g2anet_s_critics_is_refused():
    with pytest.raises(TypeError, match="G2ANet needs a policy with G2ANet's critics, got CCFPGPolicy"):
        G2ANet("PredatorPrey-3", policy=CCFPGPolicy)
    with pytest.raises(ValueError, match="critic"):
        G2ANet("PredatorPrey-3", policy_kwargs={"net_arch": {"critic": []}})


def test_the_pair_gru_is_a_bidirectional_gru_over_each_receiver_s_pairs():
    net = critic()
    e = net.embedding(th.randn(3, N, IN)).detach().requires_grad_(True)
    out = net.hard_rnn(e, net.senders)
    expected, _ = net.hard_rnn.gru(_pairs(net, e))  # nn.GRU itself, on the pairs written out
    assert th.allclose(out, expected.view(3, N, N - 1, -1), atol=1e-6)
    weights = list(net.hard_rnn.parameters())
    ours = th.autograd.grad(out.square().sum(), [e, *weights])
    theirs = th.autograd.grad(expected.square().sum(), [e, *weights])
    for a, b in zip(ours, theirs):
        assert th.allclose(a, b, atol=1e-5)
