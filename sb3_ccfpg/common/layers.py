"""Layers applied to every agent at once: tensors carry agents as a dimension, ``(..., N, features)``.

With shared parameters (the default, as FACMAC) one weight serves every agent and a one-hot agent
id in the input lets the network tell agents apart; with separate parameters each agent has its
own weight and the layer is one batched matrix product over agents, never a loop.
"""

from __future__ import annotations

import itertools
import math

import torch as th
from torch import nn
from torch.nn import functional as F


class AgentLinear(nn.Module):
    """``(..., N, in) -> (..., N, out)``, one weight for all agents or one per agent.

    :param n_agents: N
    :param in_features: input width
    :param out_features: output width
    :param shared: one weight for every agent (else one weight per agent)
    :param bias: whether to add a bias
    """

    def __init__(self, n_agents: int, in_features: int, out_features: int, shared: bool = True, bias: bool = True):
        super().__init__()
        self.shared, self.n_agents = shared, n_agents
        shape = (out_features, in_features) if shared else (n_agents, in_features, out_features)
        self.weight = nn.Parameter(th.empty(shape))
        self.bias = nn.Parameter(th.empty(out_features if shared else (n_agents, out_features))) if bias else None
        self.reset_parameters(in_features)

    def reset_parameters(self, in_features: int) -> None:
        # nn.Linear's initialisation, agent by agent
        bound = 1.0 / math.sqrt(in_features) if in_features > 0 else 0.0
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.shared:
            return F.linear(x, self.weight, self.bias)
        out = th.einsum("...ni,nio->...no", x, self.weight)
        return out if self.bias is None else out + self.bias


class AgentMLP(nn.Module):
    """An MLP over agents: ``AgentLinear`` layers with ReLU between them.

    :param n_agents: N
    :param in_features: input width
    :param hidden: hidden layer widths
    :param out_features: output width
    :param shared: one set of parameters for every agent (else one per agent)
    :param output_activation: applied to the output (``None``: linear)
    :param layer_norm: a LayerNorm (one for all agents) after every hidden layer, before its ReLU
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        hidden: list[int],
        out_features: int,
        shared: bool = True,
        output_activation: type[nn.Module] | None = None,
        layer_norm: bool = False,
    ):
        super().__init__()
        widths = [in_features, *hidden, out_features]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            layers.append(AgentLinear(n_agents, a, b, shared))
            if i < len(widths) - 2:
                layers += [nn.LayerNorm(b), nn.ReLU()] if layer_norm else [nn.ReLU()]
        if output_activation is not None:
            layers.append(output_activation())
        self.net = nn.Sequential(*layers)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.net(x)
