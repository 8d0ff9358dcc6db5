"""Message aggregators: what each receiver makes of the other agents' messages m^{-i}.

- :class:`AttentionAggregator` is CCFPG's (section 4, "Attentional Continuous Communication").
- :class:`ConcatAggregator` is "CCFPG w/o attention": the receiver gets m^{-i} concatenated.
"""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F


class AttentionAggregator(nn.Module):
    """``m_i^agg = W_P sum_{j != i} alpha_ij * ReLU(W_V m^j)`` with
    ``alpha_ij = softmax_j(W_Q m^i * W_K m^j)`` in R^{D'}: one weight per value dimension.

    The product ``W_Q m^i * W_K m^j`` is element-wise (the paper's ⊗), so ``alpha_ij`` is a vector
    and the softmax runs over senders separately for each of its D' entries. A receiver never
    attends to itself. The matrices carry no bias, as the paper writes them.

    :param n_agents: N
    :param message_dim: D
    :param attention_dim: D'
    """

    def __init__(self, n_agents: int, message_dim: int, attention_dim: int):
        super().__init__()
        self.output_dim = message_dim
        self.w_q = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_k = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_v = nn.Linear(message_dim, attention_dim, bias=False)
        self.w_p = nn.Linear(attention_dim, message_dim, bias=False)
        self.register_buffer("self_pair", th.eye(n_agents, dtype=th.bool)[:, :, None], persistent=False)

    def forward(self, m: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:param m: messages ``(B, N, D)``
        :return: ``m_agg`` ``(B, N, D)`` and ``alpha`` ``(B, N_receivers, N_senders, D')``
        """
        query, key, value = self.w_q(m), self.w_k(m), F.relu(self.w_v(m))
        scores = query[:, :, None, :] * key[:, None, :, :]  # (B, i, j, D'): W_Q m^i ⊗ W_K m^j
        alpha = th.softmax(scores.masked_fill(self.self_pair, float("-inf")), dim=2)  # over senders j != i
        m_agg = self.w_p((alpha * value[:, None, :, :]).sum(dim=2))
        return m_agg, alpha


class ConcatAggregator(nn.Module):
    """``m_i^agg = [m^j for j != i]``, in agent order: the receiver sees every other message.

    :param n_agents: N
    :param message_dim: D
    """

    def __init__(self, n_agents: int, message_dim: int):
        super().__init__()
        self.output_dim = (n_agents - 1) * message_dim
        senders = th.tensor([[j for j in range(n_agents) if j != i] for i in range(n_agents)])
        self.register_buffer("senders", senders, persistent=False)

    def forward(self, m: th.Tensor) -> tuple[th.Tensor, None]:
        """:param m: messages ``(B, N, D)``; :return: ``m_agg`` ``(B, N, (N - 1) * D)`` and no weights."""
        return m[:, self.senders].flatten(start_dim=2), None
