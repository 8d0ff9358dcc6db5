"""G2ANet's critic (Liu et al., AAAI 2020, GA-AC): each agent's Q_i attends to the other agents'
embeddings in two stages, a hard one deciding whether i and j interact, a soft one weighting
those that do.

The original has no public code; what is fixed here, and what is chosen, is in
:class:`G2ANetCritic`'s docstring (and the README's section on the baselines).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_ccfpg.common.aggregator import senders_of
from sb3_ccfpg.common.layers import AgentLinear, AgentMLP


class G2ANetCritic(nn.Module):
    """``Q_i = MLP([e_i, x_i])`` with ``e_i = ReLU(W_e [o_i, a_i, id_i])`` and ``x_i`` the two-stage
    attention over the other agents' ``e_j``, a drop-in for the factorised critic (same inputs
    ``(..., N, in)``, same output ``Q_i`` ``(..., N)``), so QMIX or VDN mixes the ``Q_i``.

    - Hard attention: for receiver i, the pairs ``[e_i; e_j]`` over ``j != i`` (in agent order) run
      through a bidirectional GRU; each output, through ``Linear(., 2)``, is a Gumbel-softmax whose
      second component is ``w^h_ij``. Straight-through: the forward pass uses the one-hot sample,
      exactly 0 or 1, the backward pass the gradient of the softmax at ``gumbel_temperature``.
      In eval mode (``set_training_mode(False)``) the sample is the argmax, without noise.
    - Soft attention: ``q_i = W_q e_i``, ``k_j = W_k e_j`` (no bias), ``v_j = ReLU(W_v e_j)``;
      ``w^s_ij = w^h_ij exp(q_i.k_j / sqrt(d)) / sum_l w^h_il exp(q_i.k_l / sqrt(d))``, the
      softmax over the senders the hard stage kept (the paper's formula; the public network of
      starry-sky6688/MARL-Algorithms multiplies by ``w^h`` after a softmax over all senders, which
      lets the weights sum below 1); ``x_i = sum_j w^s_ij v_j``, zero when no sender is kept.
      Chosen here, for the straight-through gradient the formula leaves open where it is 0 / 0 or
      unbounded: :func:`_shifted_exp`.

    Sizes as the issue and the paper fix them: ``e_i`` as wide as the factorised critic's first
    layer, the Q head the rest of its layers (so the critic has FACMAC's widths), attention width
    ``d`` (32). Chosen here: the bidirectional GRU's width is ``d`` too (the public network uses its
    RNN width, 64), and the temperature is 1 (PyTorch's default; the public network's 0.01 is a
    soft sample with no straight-through estimator).

    :param n_agents: N (at least 2)
    :param in_features: the width of ``[o_i, a_i, id_i]``
    :param hidden: the factorised critic's hidden widths (at least one)
    :param shared: one embedding and Q head for every agent (else one per agent); the attention's
        matrices are shared either way, as in G2ANet
    :param layer_norm: a LayerNorm after the embedding and every hidden layer of the Q head
    :param attention_dim: d
    :param gumbel_temperature: the temperature of the straight-through gradient
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        hidden: list[int],
        shared: bool,
        layer_norm: bool = False,
        attention_dim: int = 32,
        gumbel_temperature: float = 1.0,
    ):
        super().__init__()
        if n_agents < 2:
            raise ValueError(f"G2ANet's critic attends to other agents: it needs 2 agents or more, got {n_agents}")
        if not hidden:
            raise ValueError("G2ANet's critic needs at least one hidden layer in net_arch['critic'] (the embedding)")
        self.n_agents, self.attention_dim, self.gumbel_temperature = n_agents, attention_dim, gumbel_temperature
        width = hidden[0]
        self.embed = AgentLinear(n_agents, in_features, width, shared)
        self.embed_norm = nn.LayerNorm(width) if layer_norm else nn.Identity()
        self.hard_rnn = PairGRU(width, attention_dim)
        self.hard_logits = nn.Linear(2 * attention_dim, 2)
        self.w_q = nn.Linear(width, attention_dim, bias=False)
        self.w_k = nn.Linear(width, attention_dim, bias=False)
        self.w_v = nn.Linear(width, attention_dim)
        self.head = AgentMLP(n_agents, width + attention_dim, hidden[1:], 1, shared, layer_norm=layer_norm)
        self.register_buffer("senders", senders_of(n_agents), persistent=False)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """:param inputs: ``[o_i, a_i, id_i]`` ``(..., N, in)``; :return: ``Q_i`` ``(..., N)``."""
        lead = inputs.shape[:-2]
        e = self.embedding(inputs.reshape(-1, *inputs.shape[-2:]))
        x, _ = self.soft_attention(e, self.hard_weights(e))
        return self.head(th.cat([e, x], dim=-1)).squeeze(-1).view(*lead, self.n_agents)

    def embedding(self, inputs: th.Tensor) -> th.Tensor:
        """``e_i`` ``(B, N, width)`` of ``[o_i, a_i, id_i]`` ``(B, N, in)``."""
        return F.relu(self.embed_norm(self.embed(inputs)))

    def hard_weights(self, e: th.Tensor) -> th.Tensor:
        """``w^h_ij`` ``(B, N, N - 1)`` over receiver i's senders ``j != i`` (in agent order): exactly
        0 or 1, with the straight-through gradient of the Gumbel-softmax."""
        logits = self.hard_logits(self.hard_rnn(e, self.senders))  # (B, N, N - 1, 2)
        if self.training:
            gumbel = -th.empty_like(logits).exponential_().log()
            y_soft = F.softmax((logits + gumbel) / self.gumbel_temperature, dim=-1)
        else:
            y_soft = F.softmax(logits / self.gumbel_temperature, dim=-1)
        y_hard = F.one_hot(y_soft.argmax(dim=-1), 2).to(y_soft.dtype)
        # y_soft - y_soft is exactly zero, so the forward value is exactly the one-hot sample
        # (torch's gumbel_softmax computes y_hard - y_soft + y_soft, which can miss 1 by an ulp)
        return (y_hard + (y_soft - y_soft.detach()))[..., 1]

    def attention_scores(self, e: th.Tensor) -> th.Tensor:
        """``q_i.k_j / sqrt(d)`` ``(B, N, N - 1)`` over receiver i's senders ``j != i``."""
        k_j = self.w_k(e)[:, self.senders]  # (B, N, N - 1, d)
        return (self.w_q(e).unsqueeze(2) * k_j).sum(-1) / math.sqrt(self.attention_dim)

    def soft_attention(self, e: th.Tensor, w_hard: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``x_i`` ``(B, N, d)`` and ``w^s_ij`` ``(B, N, N - 1)``: the scaled dot-product attention of
        receiver i over the senders it kept (``w_hard``)."""
        scores = self.attention_scores(e)
        v_j = F.relu(self.w_v(e))[:, self.senders]  # (B, N, N - 1, d)
        # the softmax over kept senders, written out so that w_hard's gradient passes through it
        exp_scores, total_of_none_kept = _shifted_exp(scores, w_hard.detach() != 0)
        weights = w_hard * exp_scores
        total = weights.sum(dim=-1, keepdim=True)  # >= 1 where a sender is kept (the kept max's is 1)
        w_soft = weights / th.where(total > 0, total, total_of_none_kept)
        return (w_soft.unsqueeze(-1) * v_j).sum(dim=2), w_soft


def _shifted_exp(scores: th.Tensor, kept: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``exp(score_ij)`` shifted per receiver by its largest kept score (the shift cancels in the
    softmax) and capped at 1; and, for a receiver that keeps nobody, the sum it is divided by.

    The cap changes no forward value (a kept sender's is <= 1 already, a dropped one's is
    multiplied by 0) and no kept sender's gradient: it bounds the straight-through gradient towards
    keeping a dropped sender that scores above every kept one at the kept maximum's. Uncapped, a
    dropped score 89 above the shift overflowed ``exp`` to inf, and ``0 * inf`` is NaN: critics
    whose scores grow large (as under the state_critics recipe) stopped with a NaN loss. A receiver
    that keeps nobody (``x_i = 0``) is shifted by its largest score and divided by the sum over
    every sender, so its gradient towards keeping j is ``softmax_j(scores) v_j``, whatever the
    scale of the scores (it was ``exp(score_ij) v_j``, unshifted).

    :param scores: ``q_i.k_j / sqrt(d)`` ``(B, N, N - 1)``
    :param kept: whether the hard stage kept j for i, the same shape
    :return: the capped ``exp``, the same shape, and the divisor ``(B, N, 1)``
    """
    detached = scores.detach()
    kept_max = detached.masked_fill(~kept, float("-inf")).amax(dim=-1, keepdim=True)
    shift = th.where(kept.any(dim=-1, keepdim=True), kept_max, detached.amax(dim=-1, keepdim=True))
    exp_scores = th.exp((scores - shift).clamp(max=0.0))
    return exp_scores, exp_scores.detach().sum(dim=-1, keepdim=True)


class PairGRU(nn.Module):
    """The hard attention's bidirectional GRU: for each receiver i, ``nn.GRU(bidirectional=True)``
    run along the sequence ``[e_i; e_j]`` over its senders ``j != i`` in agent order.

    The parameters are ``nn.GRU``'s (``self.gru``) and so is the maths, but the input projection
    ``W_ih [e_i; e_j] = W_ih^recv e_i + W_ih^send e_j`` is computed once per agent and added up per
    pair, instead of once per pair: N times less of the layer's largest product, which otherwise
    makes G2ANet's critic several times slower than FACMAC's. The recurrence over the N - 1 senders
    then runs as PyTorch operations on the precomputed gates (the fused GRU kernel takes inputs,
    not gates: fed the gates through an identity weight it was slower than these few steps), each
    step adding up its own pairs, so that no tensor of every pair is flipped or transposed.

    :param width: the width of ``e_i``
    :param hidden: each direction's width
    """

    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.width, self.hidden = width, hidden
        self.gru = nn.GRU(2 * width, hidden, batch_first=True, bidirectional=True)

    def forward(self, e: th.Tensor, senders: th.Tensor) -> th.Tensor:
        """:param e: ``(B, N, width)``; :param senders: ``(N, N - 1)``, receiver i's senders
        :return: both directions' outputs at every pair ``(B, N, N - 1, 2 hidden)``"""
        batch, n, _ = e.shape
        directions = []
        for suffix, backwards in (("", False), ("_reverse", True)):
            w_ih, b_ih = getattr(self.gru, f"weight_ih_l0{suffix}"), getattr(self.gru, f"bias_ih_l0{suffix}")
            w_hh, b_hh = getattr(self.gru, f"weight_hh_l0{suffix}"), getattr(self.gru, f"bias_hh_l0{suffix}")
            receiver = F.linear(e, w_ih[:, : self.width], b_ih)  # (B, N, 3H): W_ih^recv e_i + b_ih
            sender = F.linear(e, w_ih[:, self.width :])  # W_ih^send e_j
            # step k's input gates for every receiver, gathered as the step needs them: no
            # (B, N, N - 1, 3H) tensor is built, flipped or transposed, and the gradient of each
            # gather lands in a (B, N, 3H) tensor, where a slice of the whole would fill a zero
            # tensor of the whole per step
            order = range(n - 1)[::-1] if backwards else range(n - 1)
            gates = ((receiver + sender[:, senders[:, k]]).view(batch * n, -1) for k in order)
            h = self._recurrence(gates, w_hh, b_hh)
            directions.append(th.stack(h[::-1] if backwards else h, dim=1))  # (B N, N - 1, H), in sender order
        return th.cat(directions, dim=-1).view(batch, n, n - 1, 2 * self.hidden)

    def _recurrence(self, gates: Iterator[th.Tensor], w_hh: th.Tensor, b_hh: th.Tensor) -> list[th.Tensor]:
        """``h_t`` for every step from its input gates ``(rows, 3H)`` (PyTorch's r, z, n order)."""
        h, steps = None, []
        for gx_t in gates:
            if h is None:
                h = gx_t.new_zeros(gx_t.shape[0], self.hidden)
            r_x, z_x, n_x = gx_t.chunk(3, dim=-1)
            r_h, z_h, n_h = F.linear(h, w_hh, b_hh).chunk(3, dim=-1)
            r, z = th.sigmoid(r_x + r_h), th.sigmoid(z_x + z_h)
            h = (1 - z) * th.tanh(n_x + r * n_h) + z * h
            steps.append(h)
        return steps
