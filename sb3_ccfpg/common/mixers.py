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


class RunningNorm(nn.Module):
    """``(x - mean) / std`` over running statistics of every ``x`` seen by :meth:`update`, clipped to
    ``[-clip, clip]``: the state as the hypernetworks see it, whatever the env's units.

    The statistics are buffers (saved with the policy, not trained) and follow Chan et al.'s
    parallel update, as SB3's ``RunningMeanStd`` does in NumPy.

    :param dim: width of ``x``
    :param clip: bound of the normalised values
    """

    def __init__(self, dim: int, clip: float = 10.0):
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", th.zeros(dim))
        self.register_buffer("var", th.ones(dim))
        self.register_buffer("count", th.tensor(1e-4))

    @th.no_grad()
    def update(self, x: th.Tensor) -> None:
        """Fold a batch ``(..., dim)`` into the statistics."""
        x = x.reshape(-1, x.shape[-1]).float()
        n = x.shape[0]
        batch_mean, batch_var = x.mean(dim=0), x.var(dim=0, unbiased=False)
        delta, total = batch_mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return ((x - self.mean) / th.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)
