"""The FCMNet policy: the FCMNet actor with a Gaussian head, and the FCMNet critic giving V_i.

Observations arrive as the joint view's ``obs`` (N agents' observations, zero-padded to one width
``d``, flattened) and ``state``. The actor reads ``o_i``, the critic ``(o_i, s)`` (the authors'
``cent_state``, ``runner.py``); each has its own memory cell, whose ``(h, c)`` per env and agent is
the recurrent state (SB3's recurrent API, as sb3-contrib's ``RecurrentActorCriticPolicy``).

The authors' actions are discrete; as the CCFPG paper adapts FCMNet to continuous actions, the
actor's output is the mean of a Gaussian with a state-independent log-std (one per action entry
of every agent), sampled while training and taken as is when greedy. Padded action entries (an
agent narrower than the widest) are zero and left out of log-probabilities and entropies.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_ccfpg.common.joint_view import joint_view_dims
from sb3_ccfpg.fcmnet.network import FCMNetwork
from sb3_ccfpg.fcmnet.type_aliases import RNNStates

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class FCMNetPolicy(BasePolicy):
    """Actor and critic of FCMNet (marmotlab/FCMNet, ``FCMNet.py`` and ``policy.py``).

    :param observation_space: the joint view's Dict observation space
    :param action_space: the joint view's ``(N, a_max)`` Box action space
    :param lr_schedule: the learning-rate schedule (SB3's convention)
    :param n_channels: C, the message channels (``None``: N, one ending at each agent)
    :param encoder_dim: the actor's encoding width (``ACTOR_LAYER1 = 128``)
    :param critic_encoder_dim: the critic's encoding width (``CRITIC_LAYER1 = 256``)
    :param channel_dim: each channel's LSTM width (``ACTOR_LAYER2 = CRITIC_LAYER2 = 64``)
    :param memory_dim: the memory cell's width (the same 64 in the authors' code)
    :param log_std_init: the initial log-std of every action entry
    :param action_dims: each agent's real action width (the rest of ``a_max`` is padding)
    :param agent_id: append a one-hot agent id to each agent's input (the authors' code has none:
        agents differ by their observations and their places in the channels)
    :param optimizer_class: the optimiser
    :param optimizer_kwargs: its keyword arguments (default: the authors' Adam ``eps=1e-5``)
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        n_channels: int | None = None,
        encoder_dim: int = 128,
        critic_encoder_dim: int = 256,
        channel_dim: int = 64,
        memory_dim: int = 64,
        log_std_init: float = 0.0,
        action_dims: list[int] | None = None,
        agent_id: bool = False,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        optimizer_kwargs = {"eps": 1e-5} if optimizer_kwargs is None else optimizer_kwargs
        super().__init__(
            observation_space, action_space, optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs
        )
        n, d, a_max, s = joint_view_dims(observation_space, action_space, "FCMNet")
        self.n_agents, self.obs_dim, self.action_width, self.state_dim = n, d, a_max, s
        self.n_channels = n if n_channels is None else n_channels
        self.encoder_dim, self.critic_encoder_dim = encoder_dim, critic_encoder_dim
        self.channel_dim, self.memory_dim = channel_dim, memory_dim
        self.log_std_init, self.agent_id = log_std_init, agent_id
        self.action_dims = list(action_dims) if action_dims is not None else [a_max] * n
        if len(self.action_dims) != n or not all(1 <= w <= a_max for w in self.action_dims):
            raise ValueError(f"action_dims must give each of the {n} agents a width in [1, {a_max}], got {action_dims}")
        ids = n if agent_id else 0
        widths = dict(n_channels=self.n_channels, channel_dim=channel_dim, memory_dim=memory_dim)
        self.actor = FCMNetwork(n, d + ids, a_max, encoder_dim, **widths)
        self.critic = FCMNetwork(n, d + s + ids, 1, critic_encoder_dim, **widths)
        self.log_std = nn.Parameter(th.full((n, a_max), float(log_std_init)))
        mask = th.zeros(n, a_max)
        for i, width in enumerate(self.action_dims):
            mask[i, :width] = 1.0
        self.register_buffer("action_mask", mask, persistent=False)
        self.register_buffer("one_hot_ids", th.eye(n), persistent=False)
        # One Adam over both networks is the authors' two Adams (same rate and eps, disjoint
        # parameters); FCMNet.train clips the two networks' gradients apart, as they do.
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    #: the channels are messages: :meth:`zeroed_messages` measures what they are worth
    communicates = True

    @contextlib.contextmanager
    def zeroed_messages(self) -> Iterator[None]:
        """Within the block no agent receives a message: each channel's cell runs on the agent's
        own encoding from the zero state (the analogue of CCFPG's ``m_agg = 0``, for
        ``ccfpg evaluate --messages-zeroed``); the actor's memory and head are untouched."""
        self.actor.channels.messages_zeroed = True
        try:
            yield
        finally:
            self.actor.channels.messages_zeroed = False

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_channels=self.n_channels,
            encoder_dim=self.encoder_dim,
            critic_encoder_dim=self.critic_encoder_dim,
            channel_dim=self.channel_dim,
            memory_dim=self.memory_dim,
            log_std_init=self.log_std_init,
            action_dims=self.action_dims,
            agent_id=self.agent_id,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            lr_schedule=self._dummy_schedule,  # as SB3's policies: the rate is the algorithm's to set
        )
        data.pop("normalize_images", None)  # observations are vectors: this policy takes no such argument
        return data

    # ------------------------------------------------------------------ networks

    def actor_parameters(self) -> list[nn.Parameter]:
        """What the actor loss trains (the authors' ``actor_network`` scope): the actor and the log-std."""
        return [*self.actor.parameters(), self.log_std]

    def critic_parameters(self) -> list[nn.Parameter]:
        """What the value loss trains (the authors' ``critic_network`` scope)."""
        return list(self.critic.parameters())

    def initial_state(self, n_envs: int) -> RNNStates:
        """Zero memory for ``n_envs`` envs: ``(h, c)`` ``(n_envs, N, H)`` of actor and critic."""

        def zeros() -> tuple[th.Tensor, th.Tensor]:
            shape = (n_envs, self.n_agents, self.memory_dim)
            return th.zeros(shape, device=self.device), th.zeros(shape, device=self.device)

        return RNNStates(zeros(), zeros())

    def _inputs(self, obs: PyTorchObs, critic: bool) -> th.Tensor:
        """Each agent's input, ``(L, B, N, in)``, from observations ``(L, B, ...)``."""
        lead = obs["obs"].shape[:2]
        o = obs["obs"].float().reshape(*lead, self.n_agents, self.obs_dim)
        parts = [o]
        if critic:  # the authors' critic sees (o_i, s): the state copied to every agent
            parts.append(obs["state"].float().reshape(*lead, 1, self.state_dim).expand(-1, -1, self.n_agents, -1))
        if self.agent_id:
            parts.append(self.one_hot_ids.expand(*lead, -1, -1))
        return th.cat(parts, dim=-1)

    def action_mean(
        self, obs: PyTorchObs, memory: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """The Gaussian's mean ``(L, B, N, a_max)`` (zero on padding) and the actor's memory after.

        :param obs: observations ``(L, B, ...)``, time-major
        :param memory: the actor's ``(h, c)`` before the first step, ``(B, N, H)``
        :param episode_starts: ``(L, B)``
        """
        mean, memory = self.actor(self._inputs(obs, critic=False), memory, episode_starts)
        return mean * self.action_mask, memory

    def values(
        self, obs: PyTorchObs, memory: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """``V_i`` ``(L, B, N)`` and the critic's memory after, as :meth:`action_mean`."""
        v, memory = self.critic(self._inputs(obs, critic=True), memory, episode_starts)
        return v.squeeze(-1), memory

    def log_prob(self, mean: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """Each agent's ``log pi(a_i)`` ``(..., N)``, over its real action entries only."""
        log_std = self.log_std
        per_entry = -0.5 * ((actions - mean) * th.exp(-log_std)) ** 2 - log_std - _HALF_LOG_2PI
        return (per_entry * self.action_mask).sum(dim=-1)

    def entropy(self, like: th.Tensor) -> th.Tensor:
        """Each agent's entropy ``(..., N)`` (state-independent), over its real entries, shaped as ``like``."""
        per_agent = ((0.5 + _HALF_LOG_2PI + self.log_std) * self.action_mask).sum(dim=-1)
        return per_agent.expand(like.shape)

    def sample(self, mean: th.Tensor, deterministic: bool) -> th.Tensor:
        """Gaussian actions around ``mean`` (``mean`` itself when greedy), zero on padding."""
        if deterministic:
            return mean
        return (mean + th.exp(self.log_std) * th.randn_like(mean)) * self.action_mask

    # ------------------------------------------------------------------ SB3's on-policy hooks

    def forward(
        self, obs: PyTorchObs, states: RNNStates, episode_starts: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, RNNStates]:
        """One step for a batch of envs (collection).

        :param obs: observations ``(B, ...)``
        :param states: the memories before this step
        :param episode_starts: ``(B,)``
        :return: actions ``(B, N, a_max)`` (unclipped), ``V_i`` and ``log pi(a_i)`` ``(B, N)``, and
            the memories after this step
        """
        obs, starts = _one_step(obs, episode_starts)
        mean, pi = self.action_mean(obs, states.pi, starts)
        values, vf = self.values(obs, states.vf, starts)
        actions = self.sample(mean, deterministic)
        return actions[0], values[0], self.log_prob(mean, actions)[0], RNNStates(pi, vf)

    def predict_values(
        self, obs: PyTorchObs, memory: tuple[th.Tensor, th.Tensor], episode_starts: th.Tensor
    ) -> th.Tensor:
        """``V_i`` ``(B, N)`` for one step, from the critic's memory ``(h, c)``."""
        obs, starts = _one_step(obs, episode_starts)
        return self.values(obs, memory, starts)[0][0]

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor, states: RNNStates, episode_starts: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``V_i``, ``log pi(a_i)`` and entropies, ``(L, B, N)``, unrolled over time-major sequences.

        :param obs: observations ``(L, B, ...)``
        :param actions: ``(L, B, N, a_max)``
        :param states: the memories at each sequence's first step, ``(B, N, H)``
        :param episode_starts: ``(L, B)``
        """
        mean, _ = self.action_mean(obs, states.pi, episode_starts)
        values, _ = self.values(obs, states.vf, episode_starts)
        log_prob = self.log_prob(mean, actions)
        return values, log_prob, self.entropy(log_prob)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Actions from zero memory (an episode's first step); :meth:`predict` carries the memory."""
        n = observation["obs"].shape[0]
        obs, starts = _one_step(observation, th.ones(n, device=self.device))
        mean, _ = self.action_mean(obs, self.initial_state(n).pi, starts)
        return self.sample(mean, deterministic)[0]

    def predict(  # type: ignore[override]
        self,
        observation: dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Actions and the actor's next memory, SB3's recurrent contract (``RecurrentPPO``'s).

        :param observation: one joint-view observation or a batch (leading ``n_envs`` axis)
        :param state: the actor's memory ``(h, c)``, each ``(n_envs, N, H)``; ``None``: zeros
        :param episode_start: ``(n_envs,)``; where true the memory restarts from zeros
        :param deterministic: the Gaussian's mean (greedy) instead of a sample
        :return: actions clipped to [-1, 1] ``([n_envs,] N, a_max)`` and the next ``(h, c)``
        """
        self.set_training_mode(False)
        obs, vectorized = self.obs_to_tensor(observation)
        n = obs["obs"].shape[0]
        if state is None:
            memory = self.initial_state(n).pi
        else:
            memory = tuple(th.as_tensor(np.asarray(x), dtype=th.float32, device=self.device) for x in state)
            want = (n, self.n_agents, self.memory_dim)
            if len(memory) != 2 or any(tuple(x.shape) != want for x in memory):
                got = [tuple(x.shape) for x in memory]
                raise ValueError(f"state must be the memory cell's (h, c), each of shape {want}; got shapes {got}")
        starts = th.zeros(n) if episode_start is None else th.as_tensor(np.asarray(episode_start, dtype=np.float32))
        with th.no_grad():
            obs, starts = _one_step(obs, starts.reshape(n).to(self.device))
            mean, (h, c) = self.action_mean(obs, memory, starts)
            actions = self.sample(mean, deterministic)[0].cpu().numpy()
        actions = np.clip(actions, self.action_space.low, self.action_space.high)
        return (actions if vectorized else actions[0]), (h.cpu().numpy(), c.cpu().numpy())


def _one_step(obs: PyTorchObs, episode_starts: th.Tensor) -> tuple[PyTorchObs, th.Tensor]:
    """A batch of one step, ``(B, ...)``, as sequences of length 1, ``(1, B, ...)``."""
    return {key: x[None] for key, x in obs.items()}, episode_starts.reshape(1, -1)
