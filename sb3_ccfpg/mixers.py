"""Mixers f_s: the agents' utilities Q_i into Q_tot (Figure 1d). QMIX is monotonic in every Q_i."""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F


def _hypernet(state_dim: int, out: int, layers: int, hidden: int) -> nn.Module:
    if layers == 1:
        return nn.Linear(state_dim, out)
    return nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, out))


class QMixer(nn.Module):
    """``Q_tot = W_2 ELU(W_1 Q + b_1) + V(s)`` with ``W_1 = |hyper_1(s)|``, ``W_2 = |hyper_2(s)|``.

    The absolute values keep every ``dQ_tot / dQ_i >= 0``.

    :param n_agents: N
    :param state_dim: width of the global state
    :param embed_dim: mixing width (64 in the paper)
    :param hypernet_layers: 1 (a linear map, FACMAC's predator-prey) or 2 (MuJoCo)
    :param hypernet_dim: hidden width of two-layer hypernetworks
    """

    def __init__(
        self, n_agents: int, state_dim: int, embed_dim: int = 64, hypernet_layers: int = 1, hypernet_dim: int = 64
    ):
        super().__init__()
        if hypernet_layers not in (1, 2):
            raise ValueError(f"hypernet_layers must be 1 or 2, got {hypernet_layers}")
        self.n_agents, self.embed_dim = n_agents, embed_dim
        self.hyper_w1 = _hypernet(state_dim, n_agents * embed_dim, hypernet_layers, hypernet_dim)
        self.hyper_w2 = _hypernet(state_dim, embed_dim, hypernet_layers, hypernet_dim)
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.value = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def forward(self, q: th.Tensor, state: th.Tensor) -> th.Tensor:
        """:param q: ``(B, N)``; :param state: ``(B, S)``; :return: ``Q_tot`` ``(B, 1)``."""
        w1 = th.abs(self.hyper_w1(state)).view(-1, self.n_agents, self.embed_dim)
        # sum_i Q_i W_1[i]: a broadcast product, twice as fast as a batch of (1 x N)(N x E) bmm on CPU
        hidden = F.elu((q.unsqueeze(-1) * w1).sum(dim=1) + self.hyper_b1(state))
        w2 = th.abs(self.hyper_w2(state))
        return (hidden * w2).sum(dim=1, keepdim=True) + self.value(state)


class VDNMixer(nn.Module):
    """``Q_tot = sum_i Q_i``."""

    def forward(self, q: th.Tensor, state: th.Tensor) -> th.Tensor:
        return q.sum(dim=1, keepdim=True)
