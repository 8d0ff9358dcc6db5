"""Message aggregators: what each receiver makes of the other agents' messages m^{-i}.

- :class:`AttentionAggregator` is CCFPG's (section 4, "Attentional Continuous Communication").
- :class:`DotProductAttentionAggregator` is the same with one scaled dot-product weight per pair of
  agents (a departure from the paper: ``attention_score="dot"``).
- :class:`ConcatAggregator` is "CCFPG w/o attention": the receiver gets m^{-i} concatenated.
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from torch import nn
from torch.autograd.function import once_differentiable
from torch.nn import functional as F

from sb3_ccfpg.common import kernels


class AttentionAggregator(nn.Module):
    """``m_i^agg = W_P sum_{j != i} alpha_ij * ReLU(W_V m^j)`` with
    ``alpha_ij = softmax_j(W_Q m^i * W_K m^j)`` in R^{D'}: one weight per value dimension.

    The product ``W_Q m^i * W_K m^j`` is element-wise (the paper's ⊗), so ``alpha_ij`` is a vector
    and the softmax runs over senders separately for each of its D' entries. A receiver never
    attends to itself. The matrices carry no bias, as the paper writes them.

    :param n_agents: N
    :param message_dim: D
    :param attention_dim: D'
    :param init_gain: the four matrices' initial weights times this (1: PyTorch's ``nn.Linear``
        init, whose variance 1 / (3 fan_in) shrinks a message's spread about threefold per matrix;
        sqrt(3) keeps it)
    """

    def __init__(self, n_agents: int, message_dim: int, attention_dim: int, init_gain: float = 1.0):
        super().__init__()
        self.output_dim = message_dim
        self.w_q = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_k = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_v = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_p = nn.Linear(attention_dim, message_dim, bias=False)
        if init_gain != 1.0:
            with th.no_grad():
                for linear in (self.w_q, self.w_k, self.w_v, self.w_p):
                    linear.weight.mul_(init_gain)

    def forward(self, m: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:param m: messages ``(B, N, D)``
        :return: ``m_agg`` ``(B, N, D)`` and ``alpha`` ``(B, N_receivers, N_senders, D')``
        """
        if m.dim() != 3:
            raise ValueError(f"the attention expects messages shaped (B, N, D), got {tuple(m.shape)}")
        if m.shape[1] < 2:
            raise ValueError(f"the attention needs 2 agents or more (each receiver needs a sender), got {m.shape[1]}")
        query, key, value = self.w_q(m), self.w_k(m), F.relu(self.w_v(m))
        weighted, alpha = self.attend(query, key, value)  # sum_{j != i} alpha_ij * value_j
        return self.w_p(weighted), alpha

    def attend(self, query: th.Tensor, key: th.Tensor, value: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``sum_{j != i} alpha_ij * value_j`` and ``alpha`` ``(B, N, N, D')``, from ``(B, N, D')`` each."""
        return _SenderAttention.apply(query, key, value)

    def scores(self, m: th.Tensor) -> th.Tensor:
        """The softmax's inputs ``W_Q m^i * W_K m^j`` ``(B, N_receivers, N_senders, D')``, self pairs
        included, differentiable (the fused forward keeps none of them: this recomputes them)."""
        return self.w_q(m).unsqueeze(2) * self.w_k(m).unsqueeze(1)

    def score_spread(self, m: th.Tensor) -> th.Tensor:
        """``mean_{i, j != i, d} (s_ij[d] - mean_{j' != i} s_ij'[d])^2`` per sample ``(B,)``: how far
        the scores ``s`` of messages ``m`` ``(B, N, D)`` spread over each receiver's senders. The
        softmax ignores a shift common to all senders, so only the spread sets how sharp ``alpha``
        is; where it is large the softmax saturates and passes no gradient to the senders it left
        out (the attention's counterpart of tanh's saturation, ``attention_score_l2``)."""
        return spread_over_senders(self.scores(m))


class DotProductAttentionAggregator(AttentionAggregator):
    """CCFPG's aggregator with ``alpha_ij = softmax_{j != i}(W_Q m^i . W_K m^j / sqrt(D'))``: one
    weight per pair of agents, shared by the D' value dimensions (a Transformer's scaled dot-product
    attention), in place of the paper's element-wise ``W_Q m^i * W_K m^j`` with a softmax per entry.

    Why it exists: with the paper's score, entry d of ``alpha_ij`` is ``softmax_j(q_i[d] k_j[d])``,
    which is monotonic in ``k_j[d]``. Every receiver whose ``q_i[d]`` has the same sign ranks the
    senders alike on that entry, so no entry can send each receiver to a sender of its own (the relay
    game's i -> i + 1, results/README.md). A dot product gives each receiver its own direction in key
    space, so any assignment of receivers to senders is a set of weights. A departure from the paper,
    named ``attention_score="dot"``; ``alpha`` comes back expanded to ``(B, N, N, D')``, so that
    every diagnostic reads it as it reads the paper's.
    """

    def __init__(self, n_agents: int, message_dim: int, attention_dim: int, init_gain: float = 1.0):
        super().__init__(n_agents, message_dim, attention_dim, init_gain)
        self.register_buffer("self_pairs", th.eye(n_agents, dtype=th.bool), persistent=False)  # i == j

    def attend(self, query: th.Tensor, key: th.Tensor, value: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        width = query.shape[2]
        scores = self._scaled_dot(query, key)
        alpha = th.softmax(scores.masked_fill(self.self_pairs, -math.inf), dim=2)  # over senders j != i
        weighted = th.einsum("bij,bjd->bid", alpha, value)
        return weighted, alpha.detach().unsqueeze(-1).expand(-1, -1, -1, width)

    def scores(self, m: th.Tensor) -> th.Tensor:
        """``W_Q m^i . W_K m^j / sqrt(D')`` ``(B, N, N, 1)``: one score per pair, self pairs included."""
        return self._scaled_dot(self.w_q(m), self.w_k(m)).unsqueeze(-1)

    @staticmethod
    def _scaled_dot(query: th.Tensor, key: th.Tensor) -> th.Tensor:
        """``q_i . k_j / sqrt(D')`` ``(B, N, N)`` from ``(B, N, D')`` each."""
        return th.einsum("bid,bjd->bij", query, key) / math.sqrt(query.shape[2])


#: ``attention_score`` -> the attention it builds (``"elementwise"``: the paper's)
ATTENTION_SCORES: dict[str, type[AttentionAggregator]] = {
    "elementwise": AttentionAggregator,
    "dot": DotProductAttentionAggregator,
}


class _SenderAttention(th.autograd.Function):
    """``u_i = sum_{j != i} alpha_ij * v_j``, ``alpha_ij = softmax_{j != i}(q_i * k_j)``, all element-wise
    in D', with its gradient written out.

    Autograd's graph of the same three broadcasts makes about twice as many passes over the
    ``(B, N, N, D')`` tensors, which are most of the attention's time on CPU; this is 1.5-1.7x
    faster forward and backward (``benchmarks/train_throughput.py --predator-prey`` times the
    update). On CPU both passes run fused in :mod:`sb3_ccfpg.common.kernels` (one pass over the senders
    instead of several over ``(B, N, N, D')`` tensors, 3x faster again). It is differentiable once:
    nothing here takes second derivatives.
    With ``g`` the gradient of ``u``, the softmax's Jacobian gives
    ``dL/ds_ij = alpha_ij * g_i * (v_j - u_i)``, zero on the self pairs where ``alpha_ii = 0``.
    ``alpha`` is returned for inspection only: no gradient flows back through it.
    """

    @staticmethod
    def forward(ctx: Any, q: th.Tensor, k: th.Tensor, v: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        ctx.fused = kernels.applies(q, k, v)
        u, alpha = kernels.attention_forward(q, k, v) if ctx.fused else _SenderAttention.attend(q, k, v)
        ctx.save_for_backward(q, k, v, alpha, u)
        ctx.mark_non_differentiable(alpha)
        ctx.set_materialize_grads(False)  # no zero-filled gradient for alpha, which takes none
        return u, alpha

    @staticmethod
    def attend(q: th.Tensor, k: th.Tensor, v: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The forward pass as PyTorch operations: ``u`` and ``alpha``."""
        scores = q.unsqueeze(2) * k.unsqueeze(1)  # (B, i, j, D'): W_Q m^i ⊗ W_K m^j
        scores.diagonal(dim1=1, dim2=2).fill_(float("-inf"))  # a receiver never attends to itself
        alpha = th.softmax(scores, dim=2)  # over senders j != i
        return (alpha * v.unsqueeze(1)).sum(dim=2), alpha

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_u: th.Tensor | None, _grad_alpha: None) -> tuple[th.Tensor | None, ...]:
        q, k, v, alpha, u = ctx.saved_tensors
        if grad_u is None:
            return None, None, None
        if ctx.fused:
            return kernels.attention_backward(q, k, v, u, alpha, grad_u)
        weighted_grad = alpha * grad_u.unsqueeze(2)  # alpha_ij * g_i, reused as scratch below
        grad_v = weighted_grad.sum(dim=1)  # sum_i alpha_ij g_i
        grad_scores = (v.unsqueeze(1) - u.unsqueeze(2)).mul_(weighted_grad)  # alpha_ij g_i (v_j - u_i)
        grad_q = th.mul(grad_scores, k.unsqueeze(1), out=weighted_grad).sum(dim=2)  # sum_j dL/ds_ij k_j
        grad_k = grad_scores.mul_(q.unsqueeze(2)).sum(dim=1)  # sum_i dL/ds_ij q_i
        return grad_q, grad_k, grad_v


def spread_over_senders(scores: th.Tensor) -> th.Tensor:
    """``mean_{i, j != i, d} (s_ij[d] - mean_{j' != i} s_ij'[d])^2`` of ``scores`` ``(B, N, N, D')``
    (the self pairs' entries are left out) -> ``(B,)``."""
    n = scores.shape[1]
    others = ~th.eye(n, dtype=th.bool, device=scores.device)  # the pairs j != i
    s = scores[:, others].view(scores.shape[0], n, n - 1, scores.shape[-1])
    return (s - s.mean(dim=2, keepdim=True)).pow(2).mean(dim=(1, 2, 3))


def sender_entropy(alpha: th.Tensor) -> th.Tensor:
    """The attention's entropy over senders, ``-sum_{j != i} alpha_ij log alpha_ij``, per receiver
    and value dimension: ``alpha`` ``(..., N, N, D')`` -> ``(..., N, D')``; log(N - 1) when uniform."""
    if kernels.applies(alpha):
        return kernels.sender_entropy(alpha)
    # in place (2x faster than special.entr); the self pairs' alpha = 0 give 0 * log(1e-30) = 0
    return -alpha.clamp_min(1e-30).log_().mul_(alpha).sum(dim=-2)


def listening_shares(aggregator: nn.Module, m: th.Tensor) -> th.Tensor:
    """Whom each receiver's ``m_i^agg`` depends on: the share of sender j in the squared norm of the
    Jacobian ``d m_i^agg / d m^j``, summed over a batch of messages ``m`` ``(B, N, D)``;
    ``(N, N)``, rows summing to 1, zero on the diagonal.

    Unlike the mean of ``alpha_ij`` over its D' entries, this counts only what reaches ``m_i^agg``:
    a value dimension that ``W_P`` ignores, or a sender whose value is constant, weighs nothing.
    An attention that selects sender j puts share 1 on it; one that averages puts 1 / (N - 1) on
    each sender, as concatenation does."""
    m = m.detach().requires_grad_(True)
    with th.enable_grad():
        m_agg, _ = aggregator(m)
        n = m.shape[1]
        squared = m.new_zeros(n, n)
        for i in range(n):
            for d in range(m_agg.shape[-1]):
                # each sample's m_agg depends on its own messages only, so the batch's sum keeps them apart
                (grad,) = th.autograd.grad(m_agg[:, i, d].sum(), m, retain_graph=True)
                squared[i] += grad.pow(2).sum(dim=(0, 2))
    return squared / squared.sum(dim=1, keepdim=True).clamp_min(1e-30)


def senders_of(n_agents: int) -> th.Tensor:
    """``(N, N - 1)``: row i holds receiver i's senders ``j != i``, in agent order."""
    return th.tensor([[j for j in range(n_agents) if j != i] for i in range(n_agents)])


class ConcatAggregator(nn.Module):
    """``m_i^agg = [m^j for j != i]``, in agent order: the receiver sees every other message.

    :param n_agents: N
    :param message_dim: D
    """

    def __init__(self, n_agents: int, message_dim: int):
        super().__init__()
        self.output_dim = (n_agents - 1) * message_dim
        self.register_buffer("senders", senders_of(n_agents), persistent=False)

    def forward(self, m: th.Tensor) -> tuple[th.Tensor, None]:
        """:param m: messages ``(B, N, D)``; :return: ``m_agg`` ``(B, N, (N - 1) * D)`` and no weights."""
        return m[:, self.senders].flatten(start_dim=2), None
