"""The factorised critic Q_i(o_i, a_i, m_i^agg) (Figure 1c): one utility per agent, to be mixed."""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_ccfpg.common.layers import AgentMLP


class FactorizedCritic(nn.Module):
    """``Q_i = MLP([o_i, a_i, m_i^agg, id_i])``: the agent's own observation, action and the
    aggregated message it received ("a dedicated factorized critic based on communication").

    :param n_agents: N
    :param in_features: width of the input
    :param hidden: hidden widths (the paper: 64 predator-prey, 400 MuJoCo)
    :param shared: one network for every agent (else one per agent)
    :param layer_norm: a LayerNorm after every hidden layer
    """

    def __init__(self, n_agents: int, in_features: int, hidden: list[int], shared: bool, layer_norm: bool = False):
        super().__init__()
        self.mlp = AgentMLP(n_agents, in_features, hidden, 1, shared, layer_norm=layer_norm)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """:param inputs: ``(B, N, in)``; :return: ``Q_i`` ``(B, N)``."""
        return self.mlp(inputs).squeeze(-1)
