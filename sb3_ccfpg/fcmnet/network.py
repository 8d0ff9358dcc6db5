"""The FCMNet network (marmotlab/FCMNet, ``FCMNet.py``), for any number of agents.

Each agent encodes its input (a shared Dense layer with ReLU). ``C`` message channels, each an
LSTM run along the agents in its own order, carry messages across the team within one step:
channel ``c`` visits every other agent in ascending order and agent ``c`` last, so that with
``C = N`` every agent is the last of one channel and reads a message that has seen the whole team.
Agent ``i`` reads each channel's hidden state at its own position. A memory LSTM per agent carries
state across time. The head reads the ``C`` channel outputs and the memory output, concatenated.

The authors' code fixes ``N = 5`` and writes the five channels out by hand; here the orders are
computed, the channels share one batched recurrence over the ``N`` positions (one set of weights
per channel), and everything else is batched over time, envs and agents.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_ccfpg.common.layers import AgentLinear


def channel_orders(n_agents: int, n_channels: int | None = None) -> np.ndarray:
    """The order in which each channel visits the agents, ``(C, N)``.

    Row ``c`` is every agent but ``c`` in ascending order, then ``c``: the authors' orders
    (``FCMNet.py``, ``communication_layer``: channel one visits agents 1, 2, 3, 4, 0 ... channel
    five 0, 1, 2, 3, 4), for any ``N``.

    :param n_agents: N (at least 1)
    :param n_channels: C, in ``[1, N]``; ``None``: ``N``, one channel ending at each agent
    """
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)) or n_agents < 1:
        raise ValueError(f"n_agents must be an integer >= 1, got {n_agents!r}")
    n_channels = n_agents if n_channels is None else n_channels
    if isinstance(n_channels, bool) or not isinstance(n_channels, (int, np.integer)) or not 1 <= n_channels <= n_agents:
        raise ValueError(
            f"n_channels must be an integer in [1, {n_agents}] (at most one channel ending at each of the "
            f"{n_agents} agents) or None for {n_agents}, got {n_channels!r}"
        )
    agents = np.arange(n_agents)
    return np.stack([np.append(np.delete(agents, c), c) for c in range(n_channels)])


def tf_lstm_init_(weight_ih: th.Tensor, weight_hh: th.Tensor, biases: list[th.Tensor], hidden: int) -> None:
    """TensorFlow's ``BasicLSTMCell`` initialisation, as the authors' cells have it.

    Glorot-uniform over the cell's one ``(in + H, 4H)`` kernel, zero bias, and the cell's constant
    ``forget_bias=1.0`` folded into the first bias's forget gate (PyTorch gate order i, f, g, o).
    Channels' weights carry a leading channel dimension, which does not change the bound.
    """
    in_features = weight_ih.shape[-1]
    bound = math.sqrt(6.0 / (in_features + hidden + 4 * hidden))
    with th.no_grad():
        weight_ih.uniform_(-bound, bound)
        weight_hh.uniform_(-bound, bound)
        for bias in biases:
            bias.zero_()
        biases[0][..., hidden : 2 * hidden] = 1.0


class MessageChannels(nn.Module):
    """``C`` LSTM cells, each run along the agents in its order, starting from zeros every step.

    :param orders: ``(C, N)`` the agents in each channel's order (:func:`channel_orders`)
    :param in_features: width of each agent's input (its encoding)
    :param channel_dim: H, each channel's hidden width (the authors' 64)
    """

    def __init__(self, orders: np.ndarray, in_features: int, channel_dim: int):
        super().__init__()
        n_channels, n_agents = orders.shape
        self.n_channels, self.n_agents, self.channel_dim = n_channels, n_agents, channel_dim
        # positions[c, i]: where agent i stands in channel c's order, to read its output back
        positions = np.argsort(orders, axis=1)
        self.register_buffer("orders", th.as_tensor(orders, dtype=th.long), persistent=False)
        self.register_buffer("positions", th.as_tensor(positions, dtype=th.long), persistent=False)
        self.register_buffer("channel_ids", th.arange(n_channels)[:, None], persistent=False)
        self.weight_ih = nn.Parameter(th.empty(n_channels, 4 * channel_dim, in_features))
        self.weight_hh = nn.Parameter(th.empty(n_channels, 4 * channel_dim, channel_dim))
        self.bias = nn.Parameter(th.empty(n_channels, 4 * channel_dim))
        tf_lstm_init_(self.weight_ih, self.weight_hh, [self.bias], channel_dim)
        #: every position starts from the zero state: no agent receives what the ones before it sent
        self.messages_zeroed = False

    def forward(self, e: th.Tensor) -> th.Tensor:
        """:param e: the agents' encodings ``(B, N, in)``
        :return: each agent's read of every channel, ``(B, N, C, H)``; with ``messages_zeroed``
            each agent's read is the cell's on its own encoding from the zero state (the message
            it receives, the state the agent before it passes on, set to zero)
        """
        batch, n, width = e.shape
        # the input half of every gate, of every agent in every channel, in one product: only
        # h @ W_hh is sequential
        weight_ih = self.weight_ih.reshape(-1, width)
        gates_in = F.linear(e, weight_ih, self.bias.reshape(-1)).view(batch, n, self.n_channels, -1)
        # (N positions, C, B, 4H): position k of channel c holds agent orders[c, k]
        gates_in = gates_in[:, self.orders, self.channel_ids].permute(2, 1, 0, 3).contiguous()
        weight_hh = self.weight_hh.transpose(1, 2)  # (C, H, 4H)
        h = c = None
        outputs = []
        for k in range(self.n_agents):
            # each channel starts from a zero state at every time step (static_rnn without a state)
            if self.messages_zeroed:
                h = c = None
            gates = gates_in[k] if h is None else th.baddbmm(gates_in[k], h, weight_hh)
            i, f, g, o = gates.chunk(4, dim=-1)
            c = th.sigmoid(i) * th.tanh(g) if c is None else th.sigmoid(f) * c + th.sigmoid(i) * th.tanh(g)
            h = th.sigmoid(o) * th.tanh(c)
            outputs.append(h)
        y = th.stack(outputs)  # (N positions, C, B, H)
        return y[self.positions, self.channel_ids].permute(2, 1, 0, 3)  # (B, N agents, C, H)


class FCMNetwork(nn.Module):
    """One FCMNet: ``out_i = W [ch_1(e)_i, ..., ch_C(e)_i, mem(e_i)]`` with ``e_i = ReLU(W_e x_i)``.

    The actor (``x_i = o_i``, the authors' Dense 128) and the critic (``x_i = (o_i, s)``, Dense 256)
    are two of these. Dense layers have orthogonal weights and zero bias, as the authors'
    ``shared_dense_layer``; the LSTMs TensorFlow's initialisation (:func:`tf_lstm_init_`).

    :param n_agents: N
    :param in_features: width of each agent's input
    :param out_features: width of each agent's output
    :param encoder_dim: width of the encoding Dense layer
    :param n_channels: C (``None``: N)
    :param channel_dim: each channel's LSTM width
    :param memory_dim: the memory LSTM's width
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        out_features: int,
        encoder_dim: int = 128,
        n_channels: int | None = None,
        channel_dim: int = 64,
        memory_dim: int = 64,
    ):
        super().__init__()
        self.n_agents, self.memory_dim = n_agents, memory_dim
        self.encoder = AgentLinear(n_agents, in_features, encoder_dim)
        self.channels = MessageChannels(channel_orders(n_agents, n_channels), encoder_dim, channel_dim)
        self.memory = nn.LSTM(encoder_dim, memory_dim)
        m = self.memory
        tf_lstm_init_(m.weight_ih_l0, m.weight_hh_l0, [m.bias_ih_l0, m.bias_hh_l0], memory_dim)
        self.head = AgentLinear(n_agents, self.channels.n_channels * channel_dim + memory_dim, out_features)
        for dense in (self.encoder, self.head):
            nn.init.orthogonal_(dense.weight)
            nn.init.zeros_(dense.bias)

    def forward(
        self, x: th.Tensor, memory: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Unroll over time-major sequences.

        :param x: inputs ``(L, B, N, in)``
        :param memory: the memory cell's ``(h, c)`` before the first step, each ``(B, N, H)``
        :param episode_starts: ``(L, B)``, 1 where a step starts an episode: the memory restarts
            from zeros there
        :return: outputs ``(L, B, N, out)`` and the memory after the last step
        """
        steps, batch, n = x.shape[:3]
        e = F.relu(self.encoder(x))
        # the channels carry no state across time: one pass over every step of every sequence
        messages = self.channels(e.reshape(steps * batch, n, -1)).reshape(steps, batch, n, -1)
        remembered, memory = self.remember(e, memory, episode_starts)
        return self.head(th.cat([messages, remembered], dim=-1)), memory

    def remember(
        self, e: th.Tensor, memory: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """The memory cell over time, every agent its own state: ``(L, B, N, enc) -> (L, B, N, H)``."""
        steps, batch, n, width = e.shape
        # 0 where a step starts an episode, per env, repeated over its agents' rows of the batch
        keep = (1.0 - episode_starts.float())[:, :, None].expand(steps, batch, n).reshape(steps, 1, batch * n, 1)
        h, c = (s.reshape(1, batch * n, self.memory_dim) for s in memory)
        x = e.reshape(steps, batch * n, width)  # agents into the LSTM's batch: one set of weights
        # Sequences from the rollout buffer start at an episode start or not at all: one fused call.
        if steps == 1 or not bool(episode_starts[1:].any()):
            out, (h, c) = self.memory(x, (h * keep[0], c * keep[0]))
        else:
            outputs = []
            for t in range(steps):
                out_t, (h, c) = self.memory(x[t : t + 1], (h * keep[t], c * keep[t]))
                outputs.append(out_t)
            out = th.cat(outputs)
        return out.view(steps, batch, n, -1), (h.view(batch, n, -1), c.view(batch, n, -1))
