"""The CCFPG policy: encoders, aggregator, actors, factorised critics and mixer, with their targets.

Everything is batched over agents: observations arrive as the joint view's ``obs`` (N agents'
observations, zero-padded to one width ``d``, flattened) and ``state``, and every network maps
``(B, N, features)`` tensors in one call.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_ccfpg.ccfpg.actor import Actor
from sb3_ccfpg.ccfpg.critic import FactorizedCritic
from sb3_ccfpg.ccfpg.encoder import MessageEncoder
from sb3_ccfpg.common.aggregator import ATTENTION_SCORES, AttentionAggregator, ConcatAggregator
from sb3_ccfpg.common.joint_view import joint_view_dims
from sb3_ccfpg.common.mixers import QMixer, RunningNorm, VDNMixer
from sb3_ccfpg.common.param_noise import ParameterNoise
from sb3_ccfpg.common.trajectory import TrajectoryEncoder

AGGREGATORS = ("attention", "concat", "none")
MIXERS = ("qmix", "vdn")
DEFAULT_NET_ARCH = {"actor": [400, 400], "critic": [400, 400], "encoder": [100]}


class Communication(NamedTuple):
    """One round of communication for a batch: ``messages`` m^i ``(B, N, D)``, ``aggregated``
    m_i^agg ``(B, N, M)`` and, for attention, ``alpha`` ``(B, receivers, senders, D')``."""

    messages: th.Tensor
    aggregated: th.Tensor
    alpha: th.Tensor | None


class CCFPGPolicy(BasePolicy):
    """Policy (and critic) of CCFPG, CCFPG without attention, and FACMAC.

    :param observation_space: the joint view's Dict observation space
    :param action_space: the joint view's ``(N, a_max)`` Box action space
    :param lr_schedule: the critic's learning-rate schedule (SB3's convention)
    :param net_arch: hidden widths of ``actor``, ``critic`` and ``encoder``
    :param aggregator: ``"attention"`` (CCFPG), ``"concat"`` (CCFPG w/o attention) or
        ``"none"`` (FACMAC: no messages)
    :param mixer: ``"qmix"`` or ``"vdn"``
    :param message_dim: D
    :param attention_dim: D'
    :param mixer_embed_dim: QMIX's mixing width
    :param hypernet_layers: depth of QMIX's hypernetworks (1 or 2)
    :param share_parameters: one set of parameters for all agents (else one per agent)
    :param agent_id: append a one-hot agent id to every network's input (default: when shared)
    :param message_noise_std: std of the Gaussian noise on messages while exploring
    :param action_dims: each agent's real action width (the rest of ``a_max`` is padding)
    :param actor_lr: initial learning rate of the actors
    :param comm_lr: initial learning rate of the encoders and the aggregator
    :param critic_layer_norm: a LayerNorm after every hidden layer of the critics
    :param critic_state: each agent's critic also sees the global state, ``Q_i(o_i, s, a_i, m_i^agg)``
        (a departure from the paper, whose critics see ``o_i`` and leave ``s`` to the mixer)
    :param n_critics: 1, or 2 for twin critics and mixers (TD3's clipped double Q on Q_tot)
    :param mixer_state_norm: the hypernetworks see the state normalised by running statistics
    :param comm_eps: Adam's eps of the encoders and the aggregator (``None``: the other components')
    :param critic_eps: Adam's eps of the critics and mixers (``None``: the other components')
    :param attention_init_gain: the attention's initial weights times this (1: ``nn.Linear``'s)
    :param attention_score: ``"elementwise"`` (the paper's ``W_Q m^i * W_K m^j``, a softmax per entry)
        or ``"dot"`` (one scaled dot-product weight per pair of agents, a departure)
    :param zero_init_messages: the actors' first-layer weights on ``m_i^agg`` start at 0
    :param optimizer_class: optimiser of every component
    :param optimizer_kwargs: its keyword arguments (default: FACMAC's ``eps=0.01``, ``foreach``)
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: dict[str, list[int]] | None = None,
        aggregator: str = "attention",
        mixer: str = "qmix",
        message_dim: int = 3,
        attention_dim: int = 32,
        mixer_embed_dim: int = 64,
        hypernet_layers: int = 2,
        share_parameters: bool = True,
        agent_id: bool | None = None,
        message_noise_std: float = 0.1,
        action_dims: list[int] | None = None,
        actor_lr: float = 1e-3,
        comm_lr: float = 1e-3,
        critic_layer_norm: bool = False,
        critic_state: bool = False,
        n_critics: int = 1,
        mixer_state_norm: bool = False,
        comm_eps: float | None = None,
        critic_eps: float | None = None,
        attention_init_gain: float = 1.0,
        attention_score: str = "elementwise",
        zero_init_messages: bool = False,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        # FACMAC's Adam eps; foreach: one fused kernel per parameter group instead of one per tensor.
        optimizer_kwargs = {"eps": 0.01, "foreach": True} if optimizer_kwargs is None else optimizer_kwargs
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        check_choice("aggregator", aggregator, AGGREGATORS)
        check_choice("mixer", mixer, MIXERS)
        check_choice("attention_score", attention_score, tuple(ATTENTION_SCORES))
        if isinstance(message_dim, bool) or not isinstance(message_dim, int) or message_dim < 1:
            raise ValueError(f"message_dim (D) must be an integer >= 1, got {message_dim!r}")
        self.n_agents, self.obs_dim, self.action_width, self.state_dim = joint_view_dims(
            observation_space, action_space
        )
        self.net_arch = {**DEFAULT_NET_ARCH, **(net_arch or {})}
        self.aggregator_name, self.mixer_name = aggregator, mixer
        self.message_dim, self.attention_dim = message_dim, attention_dim
        self.mixer_embed_dim, self.hypernet_layers = mixer_embed_dim, hypernet_layers
        self.share_parameters = share_parameters
        self.agent_id = share_parameters if agent_id is None else agent_id
        self.message_noise_std = message_noise_std
        self.action_dims = list(action_dims) if action_dims is not None else [self.action_width] * self.n_agents
        self.actor_lr, self.comm_lr = actor_lr, comm_lr
        self.critic_layer_norm, self.critic_state = critic_layer_norm, critic_state
        if n_critics not in (1, 2):
            raise ValueError(f"n_critics must be 1 or 2 (twin critics), got {n_critics!r}")
        self.n_critics = n_critics
        self.mixer_state_norm = mixer_state_norm
        self.comm_eps, self.critic_eps = comm_eps, critic_eps
        self.attention_init_gain, self.attention_score = attention_init_gain, attention_score
        self.zero_init_messages = zero_init_messages
        #: while True (see :meth:`zeroed_messages`) every receiver gets m_agg = 0
        self.messages_zeroed = False
        self._build(lr_schedule)

    # ------------------------------------------------------------------ construction

    @property
    def communicates(self) -> bool:
        return self.aggregator_name != "none"

    def _build(self, lr_schedule: Schedule) -> None:
        n, a = self.n_agents, self.action_width
        ids = n if self.agent_id else 0
        shared, arch = self.share_parameters, self.net_arch
        self.register_buffer("one_hot_ids", th.eye(n), persistent=False)
        mask = th.zeros(n, a)
        for i, width in enumerate(self.action_dims):
            mask[i, :width] = 1.0
        representation = self._build_representation()  # what encoders and actors see of agent i
        features = self.features_dim
        self.encoder: MessageEncoder | None = None
        self.aggregator: nn.Module | None = None
        m_agg = 0
        if self.communicates:
            self.encoder = MessageEncoder(n, features + ids, arch["encoder"], self.message_dim, shared)
            if self.aggregator_name == "attention":
                attention = ATTENTION_SCORES[self.attention_score]
                self.aggregator = attention(n, self.message_dim, self.attention_dim, self.attention_init_gain)
            else:
                self.aggregator = ConcatAggregator(n, self.message_dim)
            m_agg = self.aggregator.output_dim
        self.aggregated_dim = m_agg
        self.actor = Actor(n, features + m_agg + ids, arch["actor"], mask, shared)
        if self.zero_init_messages:  # before the targets are copied, so they start alike
            self.actor.zero_input_weights(features, features + m_agg)
        critic_in = self.obs_dim + (self.state_dim if self.critic_state else 0) + a + m_agg + ids
        self.critic = self._make_critic(critic_in)
        self.mixer = self._make_mixer()
        # one set of statistics for the online and target mixers: the targets must see the same state
        self.state_norm = RunningNorm(self.state_dim) if self.mixer_state_norm else None
        online = {**representation, "actor": self.actor, "critic": self.critic, "mixer": self.mixer}
        self.critic_2: nn.Module | None = None
        self.mixer_2: nn.Module | None = None
        if self.n_critics == 2:  # TD3's clipped double Q, here on Q_tot: a second critic and mixer
            self.critic_2 = self._make_critic(critic_in)
            self.mixer_2 = self._make_mixer()
            online.update(critic_2=self.critic_2, mixer_2=self.mixer_2)
        if self.communicates:
            online.update(encoder=self.encoder, aggregator=self.aggregator)
        self.target = nn.ModuleDict({name: copy.deepcopy(module) for name, module in online.items()})
        self.target.requires_grad_(False)
        mode_layers = (nn.modules.dropout._DropoutNd, nn.modules.batchnorm._BatchNorm)
        self._mode_dependent = any(isinstance(m, mode_layers) for m in self.modules())

        opt = self.optimizer_class
        actor_params = [q for module in (*representation.values(), self.actor) for q in module.parameters()]
        self.actor_optimizer = opt(actor_params, lr=self.actor_lr, **self.optimizer_kwargs)
        critic_params = [q for module in self.critics_and_mixers() for q in module.parameters()]
        self.critic_optimizer = opt(critic_params, lr=lr_schedule(1), **self._optimizer_kwargs(self.critic_eps))
        self.comm_optimizer = None
        if self.communicates:
            comm_params = [*self.encoder.parameters(), *self.aggregator.parameters()]
            self.comm_optimizer = opt(comm_params, lr=self.comm_lr, **self._optimizer_kwargs(self.comm_eps))

    def _optimizer_kwargs(self, eps: float | None) -> dict[str, Any]:
        """The optimiser's keyword arguments, with ``eps`` over theirs where given."""
        return {**self.optimizer_kwargs, **({"eps": eps} if eps is not None else {})}

    def _make_critic(self, in_features: int) -> nn.Module:
        """One factorised critic: per-agent inputs ``(..., N, in_features)`` to ``Q_i`` ``(..., N)``."""
        return FactorizedCritic(
            self.n_agents, in_features, self.net_arch["critic"], self.share_parameters, self.critic_layer_norm
        )

    def _make_mixer(self) -> nn.Module:
        if self.mixer_name == "qmix":
            return QMixer(self.n_agents, self.state_dim, self.mixer_embed_dim, self.hypernet_layers)
        return VDNMixer()

    def critics_and_mixers(self) -> list[nn.Module]:
        """Every module the TD loss trains: the critics and their mixers (two of each with twin critics)."""
        return [m for m in (self.critic, self.mixer, self.critic_2, self.mixer_2) if m is not None]

    def _build_representation(self) -> dict[str, nn.Module]:
        """Modules between an agent's observation and its encoder and actor, trained with the
        actor (none here: encoders and actors see the observation itself)."""
        self.features_dim = self.obs_dim
        return {}

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            aggregator=self.aggregator_name,
            mixer=self.mixer_name,
            message_dim=self.message_dim,
            attention_dim=self.attention_dim,
            mixer_embed_dim=self.mixer_embed_dim,
            hypernet_layers=self.hypernet_layers,
            share_parameters=self.share_parameters,
            agent_id=self.agent_id,
            message_noise_std=self.message_noise_std,
            action_dims=self.action_dims,
            actor_lr=self.actor_lr,
            comm_lr=self.comm_lr,
            critic_layer_norm=self.critic_layer_norm,
            critic_state=self.critic_state,
            n_critics=self.n_critics,
            mixer_state_norm=self.mixer_state_norm,
            comm_eps=self.comm_eps,
            critic_eps=self.critic_eps,
            attention_init_gain=self.attention_init_gain,
            attention_score=self.attention_score,
            zero_init_messages=self.zero_init_messages,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            lr_schedule=self._dummy_schedule,  # as SB3's TD3Policy: the critic's rate is the algorithm's to set
        )
        data.pop("squash_output", None)
        data.pop("normalize_images", None)  # observations are vectors: this policy takes no such argument
        return data

    # ------------------------------------------------------------------ the forward pass, piece by piece

    def split(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """``o`` ``(B, N, d)`` and ``s`` ``(B, S)`` from a joint-view observation batch."""
        return obs["obs"].float().view(-1, self.n_agents, self.obs_dim), obs["state"].float().view(-1, self.state_dim)

    def _with_id(self, *parts: th.Tensor) -> th.Tensor:
        if self.agent_id:
            parts = (*parts, self.one_hot_ids.expand(*parts[0].shape[:-1], -1))
        return th.cat(parts, dim=-1)

    def communicate(
        self, obs: PyTorchObs | dict[str, np.ndarray], noise_std: float = 0.0, target: bool = False
    ) -> Communication:
        """Messages ``m^i = f_enc(o_i) (+ noise)`` and their aggregation ``m_i^agg`` for a batch.

        :param obs: a joint-view observation batch (tensors, or numpy arrays as from the env)
        :param noise_std: std of the Gaussian exploration noise on messages (Algorithm 1, line 5)
        :param target: use the target encoder and aggregator
        """
        if not isinstance(obs["obs"], th.Tensor):
            obs, _ = self.obs_to_tensor(obs)
        o, _ = self.split(obs)
        return self.communicate_from(o, noise_std, target)

    def communicate_from(self, features: th.Tensor, noise_std: float = 0.0, target: bool = False) -> Communication:
        """Messages from what the encoders see of each agent, ``(..., N, features)``."""
        if not self.communicates:
            empty = features.new_zeros(*features.shape[:-1], 0)
            return Communication(empty, empty, None)
        encoder = self.target["encoder"] if target else self.encoder
        aggregator = self.target["aggregator"] if target else self.aggregator
        lead = features.shape[:-2]  # (B,), or (B, T) for whole episodes
        m = encoder(self._with_id(features.reshape(-1, *features.shape[-2:]) if len(lead) > 1 else features))
        if noise_std > 0:
            m = m + noise_std * th.randn_like(m)  # Algorithm 1, line 5
        m_agg, alpha = aggregator(m)  # line 6
        if self.messages_zeroed:
            m_agg = th.zeros_like(m_agg)
        if len(lead) > 1:
            return Communication(*(None if x is None else x.reshape(*lead, *x.shape[1:]) for x in (m, m_agg, alpha)))
        return Communication(m, m_agg, alpha)

    def score_spread(self, messages: th.Tensor) -> th.Tensor | None:
        """How far the online attention's scores of ``messages`` ``(..., N, D)`` spread over each
        receiver's senders (``AttentionAggregator.score_spread``), ``(...)``; ``None`` without attention."""
        if not isinstance(self.aggregator, AttentionAggregator):
            return None
        return self.aggregator.score_spread(messages.reshape(-1, *messages.shape[-2:])).view(messages.shape[:-2])

    def act(
        self, features: th.Tensor, m_agg: th.Tensor, target: bool = False, perturbation: ParameterNoise | None = None
    ) -> th.Tensor:
        """``a_i = pi_i(o_i, m_i^agg)`` ``(..., N, a_max)``, zero on padded entries (Figure 1b);
        with ``perturbation``, each env's perturbed actor (``features`` ``(n_envs, N, ...)``)."""
        inputs = self._with_id(features, m_agg)
        actions = (self.target["actor"] if target else self.actor)(inputs)
        return actions if perturbation is None else perturbation.act(inputs, unperturbed=actions)

    def perturbed_modules(self) -> dict[str, nn.Module]:
        """What parameter noise perturbs: every module between the observation and the action
        (the messages are computed apart, unperturbed)."""
        return {"actor": self.actor}

    def act_and_pre_tanh(self, features: th.Tensor, m_agg: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """As :meth:`act` (online actors), with the pre-tanh outputs ``x``, ``a = tanh(x)``."""
        return self.actor.act_and_pre_tanh(self._with_id(features, m_agg))

    def critic_view(self, o: th.Tensor, s: th.Tensor) -> th.Tensor:
        """What each agent's critic sees of the step: ``o_i`` ``(..., N, d)``, and with
        ``critic_state`` the global state ``s`` ``(..., S)`` beside it ``(..., N, d + S)``."""
        if not self.critic_state:
            return o
        return th.cat([o, s.unsqueeze(-2).expand(*o.shape[:-1], -1)], dim=-1)

    def q_values(
        self, o: th.Tensor, a: th.Tensor, m_agg: th.Tensor, target: bool = False, twin: bool = False
    ) -> th.Tensor:
        """``Q_i(o_i, a_i, m_i^agg)`` ``(B, N)`` (Figure 1c); ``twin``: the second critic's. ``o`` is
        what :meth:`critic_view` gives (``o_i``, with ``s`` where the critics see the state)."""
        name = "critic_2" if twin else "critic"
        return (self.target[name] if target else getattr(self, name))(self._with_id(o, a, m_agg))

    def mix(self, q: th.Tensor, state: th.Tensor, target: bool = False, twin: bool = False) -> th.Tensor:
        """``Q_tot = f_s(Q_1, ..., Q_N)`` ``(B, 1)`` (Figure 1d); ``twin``: the second mixer."""
        name = "mixer_2" if twin else "mixer"
        if self.state_norm is not None:
            state = self.state_norm(state)
        return (self.target[name] if target else getattr(self, name))(q, state)

    @contextlib.contextmanager
    def zeroed_messages(self) -> Iterator[None]:
        """Within the block every receiver gets ``m_i^agg = 0``: what the actors do without the
        messages, for measuring what the messages are worth (training is not affected outside)."""
        self.messages_zeroed = True
        try:
            yield
        finally:
            self.messages_zeroed = False

    # ------------------------------------------------------------------ SB3 hooks

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        noise = 0.0 if deterministic else self.message_noise_std
        communication = self.communicate(observation, noise)
        o, _ = self.split(observation)
        return self.act(o, communication.aggregated)

    def explore(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        perturbation: ParameterNoise | None = None,
    ) -> tuple[np.ndarray, np.ndarray, Any]:
        """Actions, the aggregated messages they were chosen from (with message noise), and the
        actors' state after this step: what collection stores (Algorithm 1, lines 5-9); action
        noise is added by the algorithm. MLP actors keep no state (``None``).

        :param state: the actors' state before this step, as this method last returned it
        :param episode_start: which envs begin an episode at this step
        :param perturbation: the actors' parameter noise, if any (the messages are unperturbed)
        """
        self.set_training_mode(False)
        obs, _ = self.obs_to_tensor(observation)
        with th.no_grad():
            communication = self.communicate(obs, self.message_noise_std)
            o, _ = self.split(obs)
            actions = self.act(o, communication.aggregated, perturbation=perturbation)
        return actions.cpu().numpy(), communication.aggregated.cpu().numpy(), None

    def continue_with(self, state: Any, actions: np.ndarray) -> Any:
        """The actors' state once ``actions`` (noise and warm-up included) were taken: MLP actors keep none."""
        return state

    def set_training_mode(self, mode: bool) -> None:
        # SB3 switches modes on every collection step and every update; walking the module tree
        # each time costs more than a small update. No layer here behaves differently in the two
        # modes, so the tree is walked only when a subclass adds one that does.
        if self._mode_dependent:
            self.train(mode)
        self.training = mode


def check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")


class RecurrentCCFPGPolicy(CCFPGPolicy):
    """CCFPG over trajectories, the paper's predator-prey setup (Table 1: RNN(64) actor).

    A GRU per agent (one set of parameters, agent id in the input) turns
    ``tau_i = (o_0, a_0, ..., o_t)`` into ``h_i``, which feeds both the actor head and the message
    encoder, so messages are computed from the trajectory (section 4). The critics stay
    ``Q_i(o_i, a_i, m_i^agg)``, as FACMAC's.

    Prediction follows SB3's recurrent API (as sb3-contrib's ``RecurrentPPO``):
    ``action, state = predict(obs, state, episode_start, deterministic)``, where ``state`` is
    ``(h, last action)`` per env and agent, and rows with ``episode_start`` restart from zeros.

    :param rnn_hidden_dim: H, the GRU's width (the paper's 64)
    :param kwargs: as :class:`CCFPGPolicy`; ``net_arch["actor"]`` is the head after the GRU
        (``[]``: one linear layer, as FACMAC)
    """

    def __init__(self, *args: Any, rnn_hidden_dim: int = 64, **kwargs: Any):
        self.rnn_hidden_dim = rnn_hidden_dim
        if kwargs.get("share_parameters", True) is False:
            raise ValueError(
                "the recurrent policy shares one GRU across agents (with their ids); drop share_parameters"
            )
        super().__init__(*args, **kwargs)

    def _build_representation(self) -> dict[str, nn.Module]:
        ids = self.n_agents if self.agent_id else 0
        self.trajectory = TrajectoryEncoder(self.obs_dim + self.action_width + ids, self.rnn_hidden_dim)
        self.features_dim = self.rnn_hidden_dim
        return {"trajectory": self.trajectory}

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "rnn_hidden_dim": self.rnn_hidden_dim}

    def initial_state(self, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
        """Zero hidden states ``(n_envs, N, H)`` and last actions ``(n_envs, N, a_max)``."""
        return (
            np.zeros((n_envs, self.n_agents, self.rnn_hidden_dim), dtype=np.float32),
            np.zeros((n_envs, self.n_agents, self.action_width), dtype=np.float32),
        )

    def unroll(
        self, o: th.Tensor, prev_actions: th.Tensor, h0: th.Tensor | None = None, target: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """``h`` over whole sequences: ``o`` ``(B, T, N, d)``, ``a_{t-1}`` ``(B, T, N, a_max)``."""
        trajectory = self.target["trajectory"] if target else self.trajectory
        return trajectory(self._with_id(o, prev_actions), h0)

    def step(
        self,
        obs: PyTorchObs,
        hidden: th.Tensor,
        prev_action: th.Tensor,
        noise_std: float = 0.0,
        perturbation: ParameterNoise | None = None,
    ) -> tuple[th.Tensor, Communication, th.Tensor]:
        """One env step for a batch of envs: actions, communication and the next hidden state.
        With ``perturbation`` the actions come from the perturbed GRU and head, the messages and
        the hidden state returned from the unperturbed GRU."""
        o, _ = self.split(obs)
        h, h_next = self.unroll(o[:, None], prev_action[:, None], hidden)
        communication = self.communicate_from(h[:, 0], noise_std)
        if perturbation is None:
            return self.act(h[:, 0], communication.aggregated), communication, h_next
        unperturbed = self.act(h[:, 0], communication.aggregated)
        h_perturbed = perturbation.trajectory("trajectory", self._with_id(o[:, None], prev_action[:, None]))
        actions = perturbation.act(self._with_id(h_perturbed, communication.aggregated), unperturbed=unperturbed)
        return actions, communication, h_next

    def perturbed_modules(self) -> dict[str, nn.Module]:
        """The GRU and the head after it: the encoders read the unperturbed GRU."""
        return {"trajectory": self.trajectory, "actor": self.actor}

    def communicate(self, obs, noise_std: float = 0.0, target: bool = False, state=None) -> Communication:
        """As :meth:`CCFPGPolicy.communicate`, from ``state`` (default: an episode's first step)."""
        if not isinstance(obs["obs"], th.Tensor):
            obs, _ = self.obs_to_tensor(obs)
        hidden, last = self._state_tensors(state, obs["obs"].shape[0])
        o, _ = self.split(obs)
        h, _ = self.unroll(o[:, None], last[:, None], hidden, target=target)
        return self.communicate_from(h[:, 0], noise_std, target)

    def explore(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        perturbation: ParameterNoise | None = None,
    ) -> tuple[np.ndarray, np.ndarray, Any]:
        """As :meth:`CCFPGPolicy.explore`, stepping every env's GRU: ``state`` holds one hidden
        state and last action per env and agent, restarted where an episode begins (all of them
        without a state). With ``perturbation`` the actions come from the perturbed GRU and head
        (:meth:`step`), the messages and the returned state from the unperturbed GRU."""
        self.set_training_mode(False)
        obs, _ = self.obs_to_tensor(observation)
        actions, communication, h_next, last = self._step_from(
            obs, state, episode_start, self.message_noise_std, perturbation
        )
        return actions.cpu().numpy(), communication.aggregated.cpu().numpy(), (h_next.cpu().numpy(), last)

    def continue_with(self, state: Any, actions: np.ndarray) -> Any:
        """The trajectory goes on with the action actually taken (noise and warm-up included)."""
        return state[0], actions.astype(np.float32)

    def _step_from(
        self,
        obs: PyTorchObs,
        state: Any,
        episode_start: Any,
        noise_std: float,
        perturbation: ParameterNoise | None = None,
    ) -> tuple[th.Tensor, Communication, th.Tensor, np.ndarray]:
        """One step of every env from ``state`` (an episode's start where ``None``), restarting the
        envs flagged in ``episode_start``: actions, communication, the next hidden states and the
        last actions the step started from."""
        n = obs["obs"].shape[0]
        hidden, last = self.initial_state(n) if state is None else self._checked_state(state, n)
        if episode_start is not None:
            if np.size(episode_start) != n:
                raise ValueError(f"episode_start must hold one flag per env ({n}), got shape {np.shape(episode_start)}")
            restart = np.asarray(episode_start, dtype=bool).reshape(n)
            hidden[restart], last[restart] = 0.0, 0.0
        with th.no_grad():
            actions, communication, h_next = self.step(
                obs, *self._state_tensors((hidden, last), n), noise_std, perturbation
            )
        return actions, communication, h_next, last

    def _checked_state(self, state: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``state`` as ``predict`` returned it for ``n`` envs, or an error saying what it must be."""
        want = [(n, self.n_agents, self.rnn_hidden_dim), (n, self.n_agents, self.action_width)]
        got = [np.shape(x) for x in state] if isinstance(state, (tuple, list)) else [np.shape(state)]
        if got != want:
            raise ValueError(
                f"state must be what predict returned for these {n} env(s): the actors' hidden states and last "
                f"actions, of shapes {want}; got shapes {got} (None starts every env's episode)"
            )
        return np.array(state[0], dtype=np.float32), np.array(state[1], dtype=np.float32)

    def _state_tensors(self, state, n: int) -> tuple[th.Tensor, th.Tensor]:
        hidden, last = self.initial_state(n) if state is None else state
        return th.as_tensor(hidden, device=self.device), th.as_tensor(last, device=self.device)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):  # type: ignore[override]
        self.set_training_mode(False)
        obs, vectorized = self.obs_to_tensor(observation)
        noise = 0.0 if deterministic else self.message_noise_std
        actions, _, h_next, _ = self._step_from(obs, state, episode_start, noise)
        actions_np = actions.cpu().numpy()
        out = actions_np.reshape((-1, *self.action_space.shape))
        return (out if vectorized else out[0]), (h_next.cpu().numpy(), actions_np)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        hidden, last = self._state_tensors(None, observation["obs"].shape[0])
        noise = 0.0 if deterministic else self.message_noise_std
        return self.step(observation, hidden, last, noise)[0]
