"""The message encoder f_enc (Figure 1a): each agent's observation to a real-valued message."""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_ccfpg.common.layers import AgentMLP


class MessageEncoder(nn.Module):
    """``m^i = f_enc(o_i)``, ``m^i`` in R^D, for every agent at once.

    :param n_agents: N
    :param in_features: width of an agent's input (observation, and id when shared)
    :param hidden: hidden widths (the paper: MLP(32) predator-prey, MLP(100) MuJoCo)
    :param message_dim: D
    :param shared: one encoder for every agent (else one per agent)
    """

    def __init__(self, n_agents: int, in_features: int, hidden: list[int], message_dim: int, shared: bool = True):
        super().__init__()
        self.message_dim = message_dim
        self.mlp = AgentMLP(n_agents, in_features, hidden, message_dim, shared)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        """:param inputs: ``(B, N, in)``; :return: messages ``(B, N, D)``."""
        return self.mlp(inputs)
