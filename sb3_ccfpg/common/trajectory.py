"""The trajectory representation h_i of tau_i = (o_0, a_0, ..., o_t) (the paper's RNN(64) actor).

One GRU for every agent (parameters shared, agent id in the input), as FACMAC's predator-prey
actor: Linear(in, H) -> ReLU -> GRU(H). The same module unrolls whole episodes in training and
steps once per env step while collecting, so both compute the same h. On CPU the recurrence runs
in :mod:`sb3_ccfpg.common.kernels` (one fused pass per step), elsewhere in ``nn.GRU``: the same parameters
and the same maths.
"""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_ccfpg.common import kernels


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
        x = F.relu(self.input(inputs))
        h_init = None if h0 is None else h0.reshape(b * n, self.hidden_dim)
        g = self.gru
        if kernels.applies(x, g.weight_hh_l0):  # time-major: each step's rows are contiguous for the kernel
            x = x.transpose(0, 1).reshape(t, b * n, self.hidden_dim)  # agents into the batch
            out, h_last = kernels.gru(x, h_init, g.weight_ih_l0, g.weight_hh_l0, g.bias_ih_l0, g.bias_hh_l0)
            return out.view(t, b, n, self.hidden_dim).transpose(0, 1), h_last.view(b, n, self.hidden_dim)
        x = x.transpose(1, 2).reshape(b * n, t, self.hidden_dim)  # agents into the batch
        out, h_last = self.gru(x, None if h_init is None else h_init[None].contiguous())
        return out.reshape(b, n, t, self.hidden_dim).transpose(1, 2), h_last.reshape(b, n, self.hidden_dim)
