"""The trajectory representation h_i of tau_i = (o_0, a_0, ..., o_t) (the paper's RNN(64) actor).

One GRU for every agent (parameters shared, agent id in the input), as FACMAC's predator-prey
actor: Linear(in, H) -> ReLU -> GRU(H). The same module unrolls whole episodes in training and
steps once per env step while collecting, so both compute the same h.
"""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F


class TrajectoryEncoder(nn.Module):
    """``h_{i,t} = GRU(ReLU(W [o_{i,t}, a_{i,t-1}, id_i]), h_{i,t-1})`` for all agents at once.

    :param in_features: width of one agent's step input
    :param hidden_dim: H
    """

    def __init__(self, in_features: int, hidden_dim: int):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.input = nn.Linear(in_features, hidden_dim)
        self.gru = nn.GRU(hidden_dim, hidden_dim, batch_first=True)

    def forward(self, inputs: th.Tensor, h0: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """:param inputs: ``(B, T, N, in)``; :param h0: ``(B, N, H)`` (zeros when None)
        :return: ``h`` for every step ``(B, T, N, H)`` and the last one ``(B, N, H)``
        """
        b, t, n, _ = inputs.shape
        x = F.relu(self.input(inputs)).transpose(1, 2).reshape(b * n, t, self.hidden_dim)  # agents into the batch
        h_init = None if h0 is None else h0.reshape(1, b * n, self.hidden_dim).contiguous()
        out, h_last = self.gru(x, h_init)
        return out.reshape(b, n, t, self.hidden_dim).transpose(1, 2), h_last.reshape(b, n, self.hidden_dim)
