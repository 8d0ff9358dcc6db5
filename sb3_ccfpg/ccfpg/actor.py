"""The decentralised deterministic actor pi_i(o_i, m_i^agg) (Figure 1b), tanh-bounded."""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_ccfpg.common.layers import AgentMLP


class Actor(nn.Module):
    """``a_i = tanh(MLP([o_i, m_i^agg, id_i]))`` for every agent; padded action entries are zeroed.

    :param n_agents: N
    :param in_features: width of the input (observation, aggregated message, id)
    :param hidden: hidden widths
    :param action_mask: ``(N, a_max)`` ones on each agent's real action entries
    :param shared: one network for every agent (else one per agent)
    """

    def __init__(self, n_agents: int, in_features: int, hidden: list[int], action_mask: th.Tensor, shared: bool):
        super().__init__()
        self.mlp = AgentMLP(n_agents, in_features, hidden, action_mask.shape[1], shared, output_activation=nn.Tanh)
        self.register_buffer("action_mask", action_mask.float(), persistent=False)

    def zero_input_weights(self, start: int, stop: int) -> None:
        """Set the first layer's weights on input features ``start:stop`` to 0, for every agent."""
        with th.no_grad():  # the input is dim 1 of both layouts: shared (out, in), per agent (N, in, out)
            self.mlp.net[0].weight[:, start:stop] = 0.0

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """:param inputs: ``(B, N, in)``; :return: actions ``(B, N, a_max)`` in [-1, 1]."""
        return self.act_and_pre_tanh(inputs)[0]

    def act_and_pre_tanh(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Actions and the pre-tanh outputs ``x`` they come from, ``a = tanh(x)``, both zero on padding."""
        pre_tanh = self.mlp.net[:-1](inputs) * self.action_mask  # the MLP without its final Tanh
        return th.tanh(pre_tanh), pre_tanh
