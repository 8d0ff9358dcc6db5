"""CCFPG: Continuous Communication with Factorized Policy Gradients, as an SB3 off-policy algorithm.

SB3 runs collection, the replay buffer, logging, callbacks and saving; this file adds what the
paper changes: messages recorded with each transition (Algorithm 1, line 9), the factorised TD
loss (Eq. 1), and one actor loss whose gradient reaches the actors (Eq. 3) and, through the
aggregator, every sender's encoder (Eq. 5).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import (
    ActionNoise,
    NormalActionNoise,
    OrnsteinUhlenbeckActionNoise,
    VectorizedActionNoise,
)
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import FloatSchedule, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv

from sb3_ccfpg.ccfpg import presets
from sb3_ccfpg.ccfpg.policies import CCFPGPolicy, Communication, RecurrentCCFPGPolicy, check_choice
from sb3_ccfpg.common import hyperparameters
from sb3_ccfpg.common.aggregator import sender_entropy
from sb3_ccfpg.common.algorithm import JointViewAlgorithm
from sb3_ccfpg.common.buffers import CommReplayBuffer, EpisodeReplayBuffer
from sb3_ccfpg.common.joint_view import action_dims, as_joint_env, max_episode_steps
from sb3_ccfpg.common.param_noise import ParameterNoise
from sb3_ccfpg.common.steps import Steps, mean_over_steps, steps_of

_DEFAULT_NOISE = "default"


class CCFPG(JointViewAlgorithm, OffPolicyAlgorithm):
    """Continuous Communication with Factorized Policy Gradients.

    Every hyperparameter left at ``None`` takes the value of the env's preset (``presets.yml``:
    the paper's Table 1 per task, else the MuJoCo settings); explicit arguments always win.

    :param env: a registered id (``"PredatorPrey-6"``, ``"MultiAgentHalfCheetah-6x1"``, or any
        Gymnasium id of a joint view), a joint-view ``gymnasium.Env``, a ``VecEnv`` of them, or a
        PettingZoo ``ParallelEnv`` with Box spaces (wrapped in ``ccfpg_envs.JointView``)
    :param policy: ``"CCFPGPolicy"`` (MLP actors), ``"RecurrentPolicy"`` (GRU actors trained on
        whole episodes from an episode replay buffer; the predator-prey presets' choice) or a
        subclass
    :param aggregator: ``"attention"`` (CCFPG) or ``"concat"`` (CCFPG w/o attention)
    :param mixer: ``"qmix"`` or ``"vdn"``
    :param message_dim: D, the width of a message
    :param attention_dim: D', the width of the attention's values and weights
    :param actor_lr: learning rate of the actors (float or schedule)
    :param critic_lr: learning rate of the critics and the mixer
    :param comm_lr: learning rate of the encoders and the aggregator
    :param buffer_size: replay buffer size, in transitions (episodes with ``RecurrentPolicy``,
        predator-prey's preset)
    :param learning_starts: transitions collected before the first update
    :param warmup_steps: steps of uniformly random actions at the start
    :param batch_size: transitions per update (whole episodes with ``RecurrentPolicy``)
    :param tau: soft target update coefficient
    :param gamma: discount factor
    :param train_freq: update every ``train_freq`` steps (or ``(n, "episode")``)
    :param gradient_steps: updates per ``train_freq`` (0: none; -1: one per env step collected, as SB3)
    :param action_noise: exploration noise on actions; ``"default"`` is N(0, ``action_noise_std``),
        correlated over steps as ``action_noise_correlation`` says; ``None`` none
    :param action_noise_std: std of the default action noise
    :param action_noise_correlation: rho, the default noise's correlation from one step to the next:
        0 draws it afresh every step (the paper); above 0 it is an Ornstein-Uhlenbeck process (SB3's,
        ``theta = 1 - rho``, ``dt = 1``) whose steady std stays ``action_noise_std``, restarting at 0
        with every episode (a departure: exploration that keeps one heading for about 1 / (1 - rho)
        steps)
    :param param_noise_distance: noise on the actors' parameters while collecting, drawn once per
        episode and scaled so that the perturbed actions lie this RMS distance from the unperturbed
        (Plappert et al., 2018; :mod:`sb3_ccfpg.common.param_noise`), on top of the action noise;
        0: none (the paper). A departure: exploration that keeps a state-dependent deviation for a
        whole episode, where action noise is drawn afresh every step
    :param message_noise_std: std of the Gaussian noise on messages while collecting
    :param recipe: a named set of the training settings below (``presets.yml``, ``recipes``):
        ``"paper"`` (the paper's and FACMAC's settings, unchanged) or another of
        ``presets.recipe_names()`` (departures, README's "Recipes"); default: the task's own
        (``state_critics`` on both HalfCheetah tasks, ``state_critics_dot`` on an env without a
        preset, else ``paper``)
    :param action_l2: weight of ``mean(a^2)``, ``a`` the tanh output, in the actor loss (FACMAC's 1e-3)
    :param pre_tanh_l2: weight of ``mean(x^2)``, ``x`` the actors' pre-tanh output, in the actor loss
        (MADDPG's code; 0 in the paper). Its gradient does not vanish where tanh saturates
    :param attention_score_l2: weight of the attention scores' mean squared spread over each
        receiver's senders (``W_Q m^i * W_K m^j``, or the dot product, centred over ``j != i``) in
        the actor loss; 0 in the paper. A departure: as ``pre_tanh_l2`` keeps tanh out of
        saturation, this keeps the softmax out of it, where ``alpha`` sits on one sender and the
        others' scores get no gradient. Its gradient trains the encoders and the attention's
        ``W_Q``, ``W_K``; nothing without attention, nor with two agents (one sender each)
    :param adam_eps: Adam's eps for every component (FACMAC's 0.01)
    :param comm_adam_eps: Adam's eps for the encoders and the aggregator only (0: as ``adam_eps``).
        Their gradients reach them through actors and attention, orders of magnitude below the
        actors' own, and an eps of 0.01 scales such steps down by as much
    :param critic_adam_eps: Adam's eps for the critics and mixers only (0: as ``adam_eps``). With
        eps 0.01 a critic that sees the state does not fit the relay game; at predator-prey's
        learning rate of 0.01, eps 1e-8 lets the critics stop the actors (results/README.md)
    :param attention_init_gain: the attention's four matrices start at ``nn.Linear``'s init times this
    :param attention_score: ``"elementwise"`` (the paper: ``alpha_ij = softmax_j(W_Q m^i * W_K m^j)``,
        one softmax per entry of D') or ``"dot"`` (a departure: one weight per pair of agents,
        ``softmax_j(W_Q m^i . W_K m^j / sqrt(D'))``, shared by the D' entries). On each entry the
        paper's score ranks the senders alike for every receiver whose query has the same sign,
        so it cannot send each receiver to a sender of its own; the dot product can
        (:class:`~sb3_ccfpg.common.aggregator.DotProductAttentionAggregator`)
    :param max_grad_norm: gradient-norm clip of every component (FACMAC's 0.5)
    :param critic_layer_norm: a LayerNorm after every hidden layer of the critics
    :param critic_state: each agent's critic also sees the global state, ``Q_i(o_i, s, a_i, m_i^agg)``:
        a departure from the paper (its critics see ``o_i``, the mixer ``s``). Without it a critic
        knows of the other agents only what the aggregated messages tell, so it cannot say that
        the messages should tell more (``benchmarks/relay_game.py``)
    :param recompute_messages: the critics' loss (Eq. 1) sees ``m_i^agg`` as today's encoders and
        aggregator make it from the stored observations, instead of as stored at collection
        (Algorithm 1, line 9). A departure: the stored messages come from encoders of many ages, so
        a critic fitted to them reads today's messages, which the actor loss gives it, with a
        decoding that no encoder uses any more
    :param zero_init_messages: the actors' first-layer weights on ``m_i^agg`` start at 0, so every
        actor starts as FACMAC's and the messages enter its input as far as the actor loss pulls
        them in (a departure, as zero-initialised residual branches). Those weights get a
        gradient at once; the encoders and the aggregator get theirs once the weights have moved
    :param n_critics: 1 (the paper), or 2: twin critics, each with its own mixer, and y of Eq. 1
        from the smaller of their target Q_tot (TD3's clipped double Q); the actors follow the first
    :param mixer_state_norm: QMIX's hypernetworks see the state normalised by running statistics
        of the states collected (HalfCheetah's velocities otherwise set the mixing weights' scale)
    :param policy_delay: critic updates per update of actors and encoders (TD3's delay; 1 in the
        paper); the target networks move on those updates only
    :param target_noise: std of the Gaussian noise on the target actions of Eq. 1, clipped to
        ``target_noise_clip`` (TD3's target smoothing; 0 in the paper)
    :param target_noise_clip: the clip of that noise
    :param n_threads: torch threads (``torch.set_num_threads``, process-wide) or ``None`` to
        leave torch's setting; 1 is fastest for these network sizes on few cores, and stays fast
        beside other busy processes
    :param policy_kwargs: extra policy arguments (``net_arch``, ``share_parameters``, ``agent_id``,
        ``mixer_embed_dim``, ``hypernet_layers``, ``optimizer_kwargs`` ...), over the preset's
    :param learning_rate: not taken (SB3's one rate): CCFPG has Table 1's rates ``actor_lr`` and
        ``critic_lr`` (``comm_lr`` for the encoders and aggregator); a value raises ``TypeError``
        that says so, where Python's would only say the name is unexpected
    """

    #: arguments of SB3's algorithms that this one refuses, each with what to pass instead
    #: (the registry keeps them out of the settings the CLI and the tuner accept)
    refused_arguments: ClassVar[dict[str, str]] = {
        "learning_rate": "has two learning rates (Table 1): pass actor_lr and critic_lr instead of "
        "learning_rate (and CCFPG's comm_lr for the encoders and aggregator)",
    }
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "CCFPGPolicy": CCFPGPolicy,
        "MlpPolicy": CCFPGPolicy,
        "MultiInputPolicy": CCFPGPolicy,  # SB3's name for Dict observations, as the joint view's
        "RecurrentPolicy": RecurrentCCFPGPolicy,
    }
    policy: CCFPGPolicy
    replay_buffer: ReplayBuffer

    def __init__(
        self,
        env: GymEnv | str | Any,
        policy: str | type[CCFPGPolicy] | None = None,
        aggregator: str = "attention",
        mixer: str = "qmix",
        message_dim: int | None = None,
        attention_dim: int | None = None,
        actor_lr: float | Schedule | None = None,
        critic_lr: float | Schedule | None = None,
        comm_lr: float | Schedule | None = None,
        buffer_size: int | None = None,
        learning_starts: int | None = None,
        warmup_steps: int | None = None,
        batch_size: int | None = None,
        tau: float | None = None,
        gamma: float | None = None,
        train_freq: int | tuple[int, str] | None = None,
        gradient_steps: int | None = None,
        action_noise: ActionNoise | str | None = _DEFAULT_NOISE,
        action_noise_std: float | None = None,
        action_noise_correlation: float | None = None,
        param_noise_distance: float | None = None,
        message_noise_std: float | None = None,
        recipe: str | None = None,
        action_l2: float | None = None,
        pre_tanh_l2: float | None = None,
        attention_score_l2: float | None = None,
        adam_eps: float | None = None,
        comm_adam_eps: float | None = None,
        critic_adam_eps: float | None = None,
        attention_init_gain: float | None = None,
        attention_score: str | None = None,
        max_grad_norm: float | None = None,
        critic_layer_norm: bool | None = None,
        critic_state: bool | None = None,
        zero_init_messages: bool | None = None,
        recompute_messages: bool | None = None,
        n_critics: int | None = None,
        mixer_state_norm: bool | None = None,
        policy_delay: int | None = None,
        target_noise: float | None = None,
        target_noise_clip: float | None = None,
        n_threads: int | None = 1,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        learning_rate: None = None,
        _init_setup_model: bool = True,
    ):
        if learning_rate is not None:
            raise TypeError(f"{type(self).__name__} {self.refused_arguments['learning_rate']}")
        check_choice("aggregator", aggregator, self._aggregators())
        check_choice("mixer", mixer, ("qmix", "vdn"))
        seed = hyperparameters.plain(seed)
        hyperparameters.check_all(
            {"n_threads": n_threads, "stats_window_size": stats_window_size, "verbose": verbose, "seed": seed,
             "action_noise": action_noise, **(policy_kwargs or {})}
        )  # fmt: skip
        self._take_threads(n_threads, _init_setup_model)
        env, env_id = as_joint_env(env, type(self).__name__)
        explicit = hyperparameters.plain_all(dict(
            message_dim=message_dim, attention_dim=attention_dim, actor_lr=actor_lr, critic_lr=critic_lr,
            comm_lr=comm_lr, buffer_size=buffer_size, learning_starts=learning_starts, warmup_steps=warmup_steps,
            batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps,
            action_noise_std=action_noise_std, action_noise_correlation=action_noise_correlation,
            param_noise_distance=param_noise_distance, message_noise_std=message_noise_std, policy=policy,
            recipe=recipe, action_l2=action_l2, pre_tanh_l2=pre_tanh_l2, attention_score_l2=attention_score_l2,
            adam_eps=adam_eps, comm_adam_eps=comm_adam_eps,
            critic_adam_eps=critic_adam_eps, attention_init_gain=attention_init_gain, attention_score=attention_score,
            max_grad_norm=max_grad_norm, critic_layer_norm=critic_layer_norm, critic_state=critic_state,
            zero_init_messages=zero_init_messages, recompute_messages=recompute_messages,
            n_critics=n_critics, mixer_state_norm=mixer_state_norm, policy_delay=policy_delay,
            target_noise=target_noise, target_noise_clip=target_noise_clip,
        ))  # fmt: skip
        hp = presets.resolve(env_id, explicit)
        hyperparameters.check_all({k: v for k, v in hp.items() if k != "mlp_policy"})
        self._check_policy_name(hp["policy"])  # as resolved from the presets
        policy = self.policy_aliases.get(hp["policy"], hp["policy"])
        self.recurrent = isinstance(policy, type) and issubclass(policy, RecurrentCCFPGPolicy)
        mlp_overrides = hp.pop("mlp_policy", {})
        if not self.recurrent:  # a preset's episode-based settings do not fit MLP actors
            hp.update({k: v for k, v in presets.normalized(mlp_overrides).items() if explicit.get(k) is None})
        #: the update schedule in episodes, as given (saved): ``load`` fits it to another number of envs
        self.episode_protocol = (
            {"train_freq": hp["train_freq"], "gradient_steps": hp["gradient_steps"]}
            if self.recurrent and isinstance(hp["train_freq"], tuple) and hp["train_freq"][1] == "episode"
            else None
        )
        if self.recurrent:
            self._fit_episodes_to_envs(env, hp, verbose)
        self.algorithm = type(self).__name__  # saved with the model: load() checks it
        self._record_task(env, env_id)
        self.hyperparameters = json.loads(json.dumps(hp, default=repr))  # as resolved, JSON-shaped as saved
        self.aggregator, self.mixer = aggregator, mixer
        self.recipe, self.warmup_steps = hp["recipe"], hp["warmup_steps"]
        self.action_l2, self.pre_tanh_l2, self.max_grad_norm = hp["action_l2"], hp["pre_tanh_l2"], hp["max_grad_norm"]
        self.attention_score_l2 = hp["attention_score_l2"]
        self.policy_delay, self.recompute_messages = hp["policy_delay"], hp["recompute_messages"]
        self.target_noise, self.target_noise_clip = hp["target_noise"], hp["target_noise_clip"]
        self.param_noise_distance = hp["param_noise_distance"]
        self.param_noise_scale: float | None = None  # sigma of the parameter noise, as adapted (saved)
        self.actor_lr_schedule = FloatSchedule(hp["actor_lr"]) if not callable(hp["actor_lr"]) else hp["actor_lr"]
        self.comm_lr_schedule = FloatSchedule(hp["comm_lr"]) if not callable(hp["comm_lr"]) else hp["comm_lr"]
        if action_noise == _DEFAULT_NOISE:
            action_noise = self._default_noise(env, hp["action_noise_std"], hp["action_noise_correlation"])
        policy_kwargs = self._policy_kwargs(env, hp, policy_kwargs or {})
        buffer_class, buffer_kwargs = self._replay_buffer(env, hp, aggregator)
        super().__init__(
            policy,
            env,
            learning_rate=hp["critic_lr"],
            buffer_size=hp["buffer_size"],
            learning_starts=hp["learning_starts"],
            batch_size=hp["batch_size"],
            tau=hp["tau"],
            gamma=hp["gamma"],
            train_freq=hp["train_freq"],
            gradient_steps=hp["gradient_steps"],
            action_noise=action_noise,
            replay_buffer_class=buffer_class,
            replay_buffer_kwargs=buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(gymnasium.spaces.Box,),
            support_multi_env=True,
        )
        self._last_aggregated: np.ndarray | None = None
        self._recurrent_state: Any = None  # the actors' state while collecting (GRU actors only)
        self._episode_start: np.ndarray | None = None
        #: the encoders' and aggregator's weights before the first update (saved with the model)
        self.communication_start: dict[str, np.ndarray] | None = None
        self._last_update_stats: dict[str, float] = {}
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ construction helpers

    @staticmethod
    def _aggregators() -> tuple[str, ...]:
        return ("attention", "concat")

    @staticmethod
    def _fit_episodes_to_envs(env: Any, hp: dict[str, Any], verbose: int) -> None:
        """One update per episode with several envs: SB3 counts episodes with one env only.

        With N envs stepping together through episodes of T steps, N episodes end every T steps:
        ``(k, "episode")`` becomes ``(k * T, "step")`` with N times the gradient steps (-1, one
        update per step collected, stays -1).
        """
        n_envs = env.num_envs if isinstance(env, VecEnv) else 1
        freq, per_episode = hp["train_freq"], hp["gradient_steps"]
        if n_envs == 1 or not (isinstance(freq, tuple) and freq[1] == "episode"):
            return
        steps = max_episode_steps(env)
        # -1 (as many updates as steps collected) needs no scaling: the steps are all the envs'
        hp["train_freq"], hp["gradient_steps"] = (
            (freq[0] * steps, "step"),
            per_episode * n_envs if per_episode >= 0 else -1,
        )
        if verbose >= 1:
            print(f"{n_envs} envs: training every {freq[0] * steps} steps, {hp['gradient_steps']} updates each")

    def _refit_episodes_to_envs(self) -> None:
        """The per-episode schedule fitted to the envs the model now has: ``load(path, env)`` with
        another number of envs than the save's gets one update per episode still (a save from
        before the schedule was kept trains as saved)."""
        protocol = getattr(self, "episode_protocol", None)
        if protocol is None or self.env is None:
            return
        hp = {"train_freq": tuple(protocol["train_freq"]), "gradient_steps": protocol["gradient_steps"]}
        self._fit_episodes_to_envs(self.env, hp, verbose=0)
        self.train_freq, self.gradient_steps = hp["train_freq"], hp["gradient_steps"]
        if getattr(self, "hyperparameters", None):  # the record says what it trains with now
            self.hyperparameters = {**self.hyperparameters, **json.loads(json.dumps(hp))}

    def _reschedule(self, train_freq: Any, gradient_steps: Any) -> None:
        """The update schedule ``load`` was given, in place of the saved per-episode one that
        :meth:`_setup_model` fitted to the envs (either argument ``None``: the saved one's)."""
        protocol = self.episode_protocol or {}
        freq = protocol["train_freq"] if train_freq is None else train_freq
        freq = tuple(freq) if isinstance(freq, list) else freq
        steps = protocol["gradient_steps"] if gradient_steps is None else gradient_steps
        per_episode = isinstance(freq, tuple) and freq[1] == "episode"
        self.episode_protocol = {"train_freq": freq, "gradient_steps": steps} if per_episode else None
        self.train_freq, self.gradient_steps = freq, steps
        self._refit_episodes_to_envs()
        self._convert_train_freq()

    @staticmethod
    def _default_noise(env: Any, std: float, correlation: float = 0.0) -> ActionNoise | None:
        if env is None:
            return None
        shape = env.action_space.shape
        mean, sigma = np.zeros(shape, dtype=np.float32), np.full(shape, std, dtype=np.float32)
        if correlation == 0:
            return NormalActionNoise(mean, sigma)
        theta = 1.0 - correlation
        # x' = (1 - theta) x + sigma_ou e has the steady std sigma_ou / sqrt(1 - rho^2): scaled back to std
        return OrnsteinUhlenbeckActionNoise(mean, sigma * np.sqrt(1.0 - correlation**2), theta=theta, dt=1.0)

    def _policy_kwargs(self, env: Any, hp: dict[str, Any], user: dict[str, Any]) -> dict[str, Any]:
        kwargs = dict(
            aggregator=self.aggregator,
            mixer=self.mixer,
            net_arch=hp["net_arch"],
            message_dim=hp["message_dim"],
            attention_dim=hp["attention_dim"],
            mixer_embed_dim=hp["mixer_embed_dim"],
            hypernet_layers=hp["hypernet_layers"],
            message_noise_std=hp["message_noise_std"],
            actor_lr=self.actor_lr_schedule(1.0),
            comm_lr=self.comm_lr_schedule(1.0),
            action_dims=action_dims(env),
            critic_layer_norm=hp["critic_layer_norm"],
            critic_state=hp["critic_state"],
            n_critics=hp["n_critics"],
            mixer_state_norm=hp["mixer_state_norm"],
            comm_eps=hp["comm_adam_eps"] or None,
            critic_eps=hp["critic_adam_eps"] or None,
            attention_init_gain=hp["attention_init_gain"],
            attention_score=hp["attention_score"],
            zero_init_messages=hp["zero_init_messages"],
            optimizer_kwargs={"eps": hp["adam_eps"], "foreach": True},  # foreach: one kernel per group
        )
        if self.recurrent:
            kwargs["rnn_hidden_dim"] = hp["rnn_hidden_dim"]
        return hyperparameters.merge_policy_kwargs(kwargs, user)

    def _replay_buffer(
        self, env: Any, hp: dict[str, Any], aggregator: str
    ) -> tuple[type[ReplayBuffer] | None, dict[str, Any] | None]:
        """The replay buffer's class and arguments: whole episodes for GRU actors, transitions with
        the aggregated messages otherwise (SB3's own buffer where there are none)."""
        if self.recurrent:
            buffer_class: type[ReplayBuffer] | None = EpisodeReplayBuffer
        else:
            buffer_class = CommReplayBuffer if aggregator != "none" else None
        if env is None or buffer_class is None:  # env None: loading, the arguments come with the save
            return buffer_class, None
        n_agents = env.action_space.shape[0]
        per_agent = {"attention": hp["message_dim"], "concat": (n_agents - 1) * hp["message_dim"], "none": 0}
        kwargs: dict[str, Any] = {"aggregated_dim": n_agents * per_agent[aggregator]}
        if self.recurrent:
            kwargs["max_episode_steps"] = max_episode_steps(env)
        return buffer_class, kwargs

    # ------------------------------------------------------------------ collection (Algorithm 1, lines 5-9)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # SB3's version asks predict() for the action; CCFPG also needs the aggregated messages of
        # the very same forward pass (same message noise), to store them with the transition.
        perturbation = None
        if self._param_noise is not None and self.num_timesteps >= self.warmup_steps:
            perturbation = self._param_noise
            perturbation.redraw(n_envs, self._episode_start)  # one draw per env and episode
        actions, m_agg, self._recurrent_state = self.policy.explore(  # lines 5-7, before action noise
            self._last_obs, self._recurrent_state, self._episode_start, perturbation
        )
        if perturbation is not None:
            self.param_noise_scale = perturbation.scale
        if self.num_timesteps < self.warmup_steps:
            actions = np.array([self.action_space.sample() for _ in range(n_envs)])
        elif action_noise is not None:
            actions = np.clip(actions + action_noise(), -1.0, 1.0)
        actions = actions * self._action_mask  # padding carries nothing
        self._last_aggregated = m_agg.reshape(n_envs, -1)
        self._recurrent_state = self.policy.continue_with(self._recurrent_state, actions)
        return actions, actions  # the joint view's actions live in [-1, 1]: no rescaling

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:  # type: ignore[override]
        if isinstance(replay_buffer, (CommReplayBuffer, EpisodeReplayBuffer)):
            replay_buffer.stage_messages(self._last_aggregated)  # line 9: (o, m^agg, a, r, o')
        if self.policy.state_norm is not None:  # statistics of the states stored, which the mixer sees
            self.policy.state_norm.update(th.as_tensor(self._last_obs["state"], device=self.device))
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._episode_start = np.asarray(dones, dtype=bool).copy()

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        envs_reset = reset_num_timesteps or self._last_obs is None  # what SB3 does next
        self._check_episode_length()
        noise = self.action_noise
        if isinstance(noise, VectorizedActionNoise) and self.env is not None and noise.n_envs != self.env.num_envs:
            self.action_noise = noise.base_noise  # SB3 vectorises it again for the envs there are now
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if envs_reset:  # fresh episodes: fresh trajectories, and no half-collected episode goes on
            self._recurrent_state, self._episode_start = None, None
            if isinstance(self.replay_buffer, EpisodeReplayBuffer):
                self.replay_buffer.discard_open_episodes()
        return result

    def _check_episode_length(self) -> None:
        """The episode buffer's slots are as long as the episodes of the env the model was made
        with; an env given since (``load(env=...)``, ``set_env``) must not run longer."""
        limit = (self.replay_buffer_kwargs or {}).get("max_episode_steps")
        if not self.recurrent or limit is None or self.env is None:
            return
        steps = max_episode_steps(self.env)
        if steps > limit:
            raise ValueError(
                f"this model stores episodes of up to {limit} steps, as long as those of the env it was made with, "
                f"and this env's episodes run to {steps}: train it on an env with episodes of {limit} steps at most "
                f"(ccfpg_envs.make(id, max_cycles={limit})), or make a new model for this one"
            )

    def collect_rollouts(
        self, env, callback, train_freq, replay_buffer, action_noise=None, learning_starts=0, log_interval=None
    ):  # type: ignore[override]
        result = super().collect_rollouts(
            env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
        )
        if not result.continue_training:
            # SB3 returns right after the env step when a callback stops training, without storing
            # that transition: the open episodes now have a gap. Drop them, and reset the envs on
            # the next learn() (_last_obs=None) so trajectories restart cleanly.
            if isinstance(replay_buffer, EpisodeReplayBuffer):
                replay_buffer.discard_open_episodes()
            self._last_obs = None
        return result

    # ------------------------------------------------------------------ updates (Algorithm 1, lines 12-27)

    def _setup_model(self) -> None:
        self._apply_threads()
        if self.recurrent and self._vec_normalize_env is not None:
            raise ValueError(
                "the recurrent policy stores whole episodes, which its replay buffer does not normalise: drop "
                "VecNormalize, or use policy='CCFPGPolicy' (transitions, which SB3's normalisation takes)"
            )
        self._refit_episodes_to_envs()
        super()._setup_model()
        policy = self.policy
        self._action_mask = policy.actor.action_mask.cpu().numpy()  # hoisted out of every collection step
        self._param_noise = None
        if getattr(self, "param_noise_distance", 0.0):  # a save from before the setting has none
            self._param_noise = ParameterNoise(
                policy.perturbed_modules(), self.param_noise_distance, scale=self.param_noise_scale, seed=self.seed
            )
        self._online = [q for name in policy.target for q in getattr(policy, name).parameters()]
        self._targets = list(policy.target.parameters())

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.critic_optimizer)
        progress = self._current_progress_remaining
        update_learning_rate(self.policy.actor_optimizer, self.actor_lr_schedule(progress))
        self.logger.record("train/actor_learning_rate", self.actor_lr_schedule(progress))  # SB3's: the critics'
        if self.policy.comm_optimizer is not None:
            update_learning_rate(self.policy.comm_optimizer, self.comm_lr_schedule(progress))
            self.logger.record("train/comm_learning_rate", self.comm_lr_schedule(progress))
        if self.communication_start is None:  # before the first update: the weights diagnostics compare with
            self.communication_start = self._communication_weights()
        stats: dict[str, list[th.Tensor]] = {}
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            for key, value in self._update(self._steps(batch)).items():
                stats.setdefault(key, []).append(value)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        diagnostics = {key: th.stack(values).mean().item() for key, values in stats.items()}
        for key, value in diagnostics.items():
            self.logger.record(f"train/{key}", value)
        self._last_update_stats.update(diagnostics)  # with policy_delay, the actors' from their last update
        if self._param_noise is not None and self.param_noise_scale is not None:
            self.logger.record("train/param_noise_scale", self.param_noise_scale)
            self.logger.record("train/param_noise_distance", self._param_noise.last_distance)

    @property
    def last_diagnostics(self) -> dict[str, float]:
        """What the last ``train()`` logged under ``train/`` (means over its updates), with how far
        the encoders and the aggregator have moved now."""
        moved = {f"{name}_moved": value for name, value in self.communication_moved().items()}
        return {**self._last_update_stats, **moved}

    def dump_logs(self) -> None:
        # the weights' moves are read here, when the logger writes, not after every update: a
        # copy of every communication weight per env step would be work nobody reads
        for name, value in self.communication_moved().items():
            self.logger.record(f"train/{name}_moved", value)
        super().dump_logs()

    def _actors_turn(self) -> bool:
        """Whether this update trains actors and encoders (every ``policy_delay``-th, TD3's delay)."""
        return self._n_updates % self.policy_delay == 0

    def _steps(self, batch: Any) -> Steps:
        p = self.policy
        return steps_of(batch, p.n_agents, p.obs_dim, p.state_dim, p.action_width)

    def _update(self, x: Steps) -> dict[str, th.Tensor]:
        """One update of every component on a batch of (episodes, steps)."""
        p = self.policy
        actors_turn = self._actors_turn()
        # one pass of today's networks serves both losses: the critic step changes none of them
        today = self._today(x, grad=actors_turn) if actors_turn or self._recomputes else None
        critic_loss, q, q_tot = self._critic_loss(x, today)
        self._step(critic_loss, "critic_loss", p.critic_optimizer)
        stats = self._critic_diagnostics(critic_loss, q, q_tot, x.mask)
        if not actors_turn:
            return stats
        with self._critics_frozen():
            actor_loss, comm, a_pi, pre_tanh = self._actor_loss(x, today)
            self._step(actor_loss, "actor_loss", *self._actor_optimizers())
        with th.no_grad():  # line 27, every component: target <- (1 - tau) target + tau online
            th._foreach_lerp_(self._targets, self._online, self.tau)
        return {
            **stats,
            **self._actor_diagnostics(actor_loss, comm, a_pi, pre_tanh, x.mask, self._critic_messages(x, today)),
        }

    def _features(self, x: Steps, target: bool = False) -> th.Tensor:
        """What the actors and encoders see of each agent at every step ``(E, T, N, F)``: ``o_t``,
        or with GRU actors ``h_t``, their summary of ``tau_t``; ``target``: at ``t + 1``, from the
        target networks (for y)."""
        if x.history is None:
            return x.o_next if target else x.o
        o_all, prev = x.history
        if target:
            return self.policy.unroll(o_all, prev, target=True)[0][:, 1:]
        return self.policy.unroll(o_all[:, :-1], prev[:, :-1])[0]

    @th.no_grad()
    def _td_target(self, x: Steps) -> th.Tensor:
        """``y = r + gamma (1 - terminated) Q_tot^-(s', {Q_i^-(o'_i, mu_i^-(tau'_i, m'^agg_i))})`` (Eq. 1)."""
        p = self.policy
        features_next = self._features(x, target=True)
        m_agg_next = p.communicate_from(features_next, target=True).aggregated
        a_next = self._target_actions(features_next, m_agg_next)
        o_next = p.critic_view(x.o_next, x.s_next)
        q_tot_next = self._target_q_tot(
            lambda twin: self._mix_steps(p.q_values(o_next, a_next, m_agg_next, True, twin), x.s_next, True, twin)
        )
        return x.rewards + (1.0 - x.terminated) * self.gamma * q_tot_next

    def _target_q_tot(self, q_tot_of: Any) -> th.Tensor:
        """The target Q_tot of y: the first critic's, or with twin critics the smaller of the two."""
        q_tot = q_tot_of(False)
        return th.minimum(q_tot, q_tot_of(True)) if self.policy.n_critics == 2 else q_tot

    def _target_actions(self, features: th.Tensor, m_agg: th.Tensor) -> th.Tensor:
        """``mu_i^-(features_i, m_i^agg)`` for y; with ``target_noise``, TD3's clipped smoothing noise."""
        p = self.policy
        a = p.act(features, m_agg, target=True)
        if self.target_noise > 0:
            noise = (th.randn_like(a) * self.target_noise).clamp_(-self.target_noise_clip, self.target_noise_clip)
            a = (a + noise).clamp_(-1.0, 1.0) * p.actor.action_mask
        return a

    @property
    def _recomputes(self) -> bool:
        return self.recompute_messages and self.policy.communicates

    def _today(self, x: Steps, grad: bool) -> tuple[th.Tensor, Communication]:
        """What the online actors and encoders see of every step, and today's messages from it."""
        with th.set_grad_enabled(grad):
            features = self._features(x)
            return features, self.policy.communicate_from(features)

    def _critic_loss(
        self, x: Steps, today: tuple[th.Tensor, Communication] | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Eq. 1 over the real steps (padding masked out), every component's target network for y;
        the loss, Q and Q_tot. Critics see the messages stored at collection, or with
        ``recompute_messages`` those of today's encoders (from ``today``, else computed here)."""
        p = self.policy
        y = self._td_target(x)
        o = p.critic_view(x.o, x.s)
        m_agg = self._critic_messages(x, today)
        q = p.q_values(o, x.a, m_agg)
        q_tot = self._mix_steps(q, x.s)
        loss = mean_over_steps((q_tot - y) ** 2, x.mask)  # Eq. 1
        if p.n_critics == 2:
            q_tot_2 = self._mix_steps(p.q_values(o, x.a, m_agg, twin=True), x.s, twin=True)
            loss = loss + mean_over_steps((q_tot_2 - y) ** 2, x.mask)
        return loss, q, q_tot

    def _critic_messages(self, x: Steps, today: tuple[th.Tensor, Communication] | None = None) -> th.Tensor:
        """``m_i^agg`` of the critic loss: as stored (Algorithm 1, line 9), or recomputed by the
        online encoders and aggregator (no noise, detached: the TD loss trains neither)."""
        if not self._recomputes:
            return x.m_agg
        return (today or self._today(x, grad=False))[1].aggregated.detach()

    def _actor_loss(
        self, x: Steps, today: tuple[th.Tensor, Communication] | None = None
    ) -> tuple[th.Tensor, Communication, th.Tensor, th.Tensor]:
        """Eq. 3 and 5 over the real steps; the loss, the communication, the actions and their
        pre-tanh values.

        Messages are recomputed with the current encoders and all agents' actions come from the
        current policy; -Q_tot's gradient reaches pi_i through Q_i and f_s (Eq. 3) and every sender
        j's encoder through the aggregator and pi_i (Eq. 5). The critic sees the messages detached:
        encoders learn only through what the actors do. ``today``: :meth:`_today` with gradients,
        where the update has it already.
        """
        p = self.policy
        features, comm = today or self._today(x, grad=True)
        a_pi, pre_tanh = p.act_and_pre_tanh(features, comm.aggregated)
        q_pi = p.q_values(p.critic_view(x.o, x.s), a_pi, comm.aggregated.detach())
        per_step = -self._mix_steps(q_pi, x.s) + self.action_l2 * self._action_sq(a_pi)  # Eq. 2-3, 5
        if self.pre_tanh_l2 > 0:
            per_step = per_step + self.pre_tanh_l2 * self._action_sq(pre_tanh)
        spread = p.score_spread(comm.messages) if self.attention_score_l2 > 0 else None
        if spread is not None:
            per_step = per_step + self.attention_score_l2 * spread
        return mean_over_steps(per_step, x.mask), comm, a_pi, pre_tanh

    def _mix_steps(self, q: th.Tensor, state: th.Tensor, target: bool = False, twin: bool = False) -> th.Tensor:
        """Q_tot for every (episode, step): ``q`` ``(E, T, N)``, ``state`` ``(E, T, S)`` -> ``(E, T)``."""
        p = self.policy
        return p.mix(q.reshape(-1, p.n_agents), state.reshape(-1, p.state_dim), target, twin).view(q.shape[:2])

    def _action_sq(self, actions: th.Tensor) -> th.Tensor:
        """Mean squared action (or pre-tanh value) over the agents' real entries (padding excluded)."""
        return self._real_mean(actions**2)

    def _real_mean(self, x: th.Tensor) -> th.Tensor:
        """Mean over the agents' real action entries of ``x`` ``(..., N, a_max)``, zero on padding."""
        return x.sum(dim=(-2, -1)) / self.policy.actor.action_mask.sum()

    def _step(self, loss: th.Tensor, name: str, *optimizers: th.optim.Optimizer) -> None:
        if not th.isfinite(loss):
            raise FloatingPointError(
                f"{name} became {loss.item()} at update {self._n_updates}: training stopped before the "
                "networks were corrupted; lower the learning rates or check the rewards for NaN/inf"
            )
        for optimizer in optimizers:
            optimizer.zero_grad()
        loss.backward()
        for optimizer in optimizers:
            params = [q for group in optimizer.param_groups for q in group["params"]]
            th.nn.utils.clip_grad_norm_(params, self.max_grad_norm, foreach=True)
            optimizer.step()

    def _actor_optimizers(self) -> list[th.optim.Optimizer]:
        p = self.policy
        return [p.actor_optimizer] + ([p.comm_optimizer] if p.comm_optimizer is not None else [])

    @contextlib.contextmanager
    def _critics_frozen(self) -> Iterator[None]:
        """The actor loss trains actors and encoders only (Eq. 3, 5): with the critics and the mixer
        out of its graph, its backward pass skips their weight gradients, which no one would use."""
        frozen = self.policy.critics_and_mixers()
        for module in frozen:
            module.requires_grad_(False)
        try:
            yield
        finally:
            for module in frozen:
                module.requires_grad_(True)

    # ------------------------------------------------------------------ diagnostics (logged under train/)

    @staticmethod
    def _masked_mean(x: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
        """The mean of ``x``; with whole episodes (``x`` ``(E, T, ...)``, ``mask`` ``(E, T)``) over
        the real steps only: a weighted mean, cheaper than gathering those steps."""
        x = x.detach()
        return mean_over_steps(x if mask is None else x.reshape(*mask.shape, -1).mean(dim=-1), mask)

    def _mean_norm(self, x: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
        """The mean over (real steps and) agents of ``||x||`` along its last dimension."""
        return self._masked_mean(x.norm(dim=-1), mask)

    def _critic_diagnostics(
        self, critic_loss: th.Tensor, q: th.Tensor, q_tot: th.Tensor, mask: th.Tensor | None = None
    ) -> dict[str, th.Tensor]:
        return {
            "critic_loss": critic_loss.detach(),
            "q_abs_mean": self._masked_mean(q.abs(), mask),
            "q_tot_mean": self._masked_mean(q_tot, mask),
        }

    def _actor_diagnostics(
        self,
        actor_loss: th.Tensor,
        comm: Communication,
        a_pi: th.Tensor,
        pre_tanh: th.Tensor,
        mask: th.Tensor | None = None,
        fitted: th.Tensor | None = None,
    ) -> dict[str, th.Tensor]:
        """The actor loss, and what says whether actors and messages still learn: the share of the
        greedy actions' real entries at the bounds (``|a| > 0.99``, where tanh passes under 2% of
        the gradient), the mean ``|x|`` before tanh, message norms and attention entropies.

        ``message_staleness``: ``mean ||m_fitted - m_today|| / mean ||m_today||`` between the
        ``m_i^agg`` the critic loss fitted Q_i on (``fitted``: as stored at collection, or today's
        with ``recompute_messages``, where it is 0) and those the actor loss queries Q_i with. The
        stored ones carry collection's message noise, so with encoders that never moved it is
        above 0 still (``message_staleness()``'s ``noise_floor`` measures how far)."""
        real = self.policy.actor.action_mask.bool()
        at_bounds = self._real_mean(((a_pi.detach().abs() > 0.99) & real).float())
        stats = {
            "actor_loss": actor_loss.detach(),
            "actions_at_bounds": self._masked_mean(at_bounds, mask),
            "pre_tanh_abs": self._masked_mean(self._real_mean(pre_tanh.detach().abs()), mask),
        }
        if comm.messages.shape[-1] > 0:
            stats["message_norm"] = self._mean_norm(comm.messages, mask)
        if comm.aggregated.shape[-1] > 0 and fitted is not None:
            today = comm.aggregated.detach()
            distance = self._mean_norm(fitted.detach() - today, mask)
            stats["message_staleness"] = distance / self._mean_norm(today, mask).clamp_min(1e-12)
        if comm.alpha is not None:
            stats["attention_entropy"] = self._masked_mean(sender_entropy(comm.alpha.detach()), mask)
        return stats

    def _communication_weights(self) -> dict[str, np.ndarray] | None:
        p = self.policy
        if p.encoder is None:
            return None
        modules = {"encoder": p.encoder, "aggregator": p.aggregator}
        return {name: _flat(module) for name, module in modules.items() if list(module.parameters())}

    def message_staleness(self, n_batches: int = 20) -> dict[str, float]:
        """How far the ``m_i^agg`` stored in the replay buffer, on which Algorithm 1's critic loss
        fits ``Q_i`` (line 9), are from those today's encoders and aggregator send for the same
        steps: ``mean ||m_stored - m_today|| / mean ||m_today||`` over ``n_batches`` batches drawn
        from the buffer, with both mean norms, and ``noise_floor``, the same ratio for messages
        today's encoders would send with collection's noise (``message_noise_std``): what the
        staleness would be if the encoders had not moved. Draws from numpy's global generator (the
        batches, as SB3's sampling) and torch's (the noise): seed both to repeat a measurement, and
        do not call it from a callback of a run that must stay reproducible.

        :param n_batches: batches of ``batch_size`` drawn from the buffer (at least 1)
        :raises ValueError: ``n_batches`` below 1, a model that sends no messages, or an empty buffer
        """
        if isinstance(n_batches, bool) or not isinstance(n_batches, int) or n_batches < 1:
            raise ValueError(f"n_batches must be an integer >= 1, got {n_batches!r}")
        if not self.policy.communicates:
            raise ValueError(f"{type(self).__name__} sends no messages: there are none to be stale")
        if self.replay_buffer is None or self.replay_buffer.size() == 0:
            raise ValueError("the replay buffer is empty: train the model or load_replay_buffer() first")
        distance, noise, stored, today = [], [], [], []
        with th.no_grad():
            for _ in range(n_batches):
                x = self._steps(self.replay_buffer.sample(self.batch_size, env=self._vec_normalize_env))
                features, comm = self._today(x, grad=False)
                m_noisy = self.policy.communicate_from(features, self.policy.message_noise_std).aggregated
                distance.append(self._mean_norm(x.m_agg - comm.aggregated, x.mask))
                noise.append(self._mean_norm(m_noisy - comm.aggregated, x.mask))
                stored.append(self._mean_norm(x.m_agg, x.mask))
                today.append(self._mean_norm(comm.aggregated, x.mask))
        d, f, s, t = (th.stack(values).mean().item() for values in (distance, noise, stored, today))
        t_safe = max(t, 1e-12)
        return {"staleness": d / t_safe, "noise_floor": f / t_safe, "stored_norm": s, "today_norm": t}

    def communication_moved(self) -> dict[str, float]:
        """``||theta - theta_0|| / ||theta_0||`` of the encoders and the aggregator since the first
        update (empty without communication; the concat aggregator has no weights)."""
        if not self.communication_start:
            return {}
        now = self._communication_weights()
        moved = {}
        for name, start in self.communication_start.items():
            moved[name] = float(np.linalg.norm(now[name] - start) / max(np.linalg.norm(start), 1e-12))
        return moved

    # ------------------------------------------------------------------ SB3 plumbing

    def _excluded_save_params(self) -> list[str]:
        transient = ["_online", "_targets", "_action_mask", "_last_aggregated", "_recurrent_state", "_episode_start"]
        transient.append("_param_noise")  # remade from param_noise_distance and param_noise_scale
        return [*super()._excluded_save_params(), *transient]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.actor_optimizer", "policy.critic_optimizer"]
        if self.policy.comm_optimizer is not None:
            state_dicts.append("policy.comm_optimizer")
        return state_dicts, []

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """SB3's, refusing a buffer this model cannot add to (kept as it was then): one saved by
        another algorithm or message width, or a transition buffer of another number of envs."""
        own = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj)
        buffer = self.replay_buffer
        problem = self._foreign_buffer(buffer)
        if problem:
            self.replay_buffer = own
            raise ValueError(f"{path}: {problem}")
        if isinstance(buffer, EpisodeReplayBuffer) and buffer.n_envs != self.n_envs:  # loaded with other envs
            buffer.collect_with(self.n_envs)

    def _foreign_buffer(self, buffer: Any) -> str | None:
        width = (self.replay_buffer_kwargs or {}).get("aggregated_dim", 0)
        stored = getattr(buffer, "aggregated_dim", 0)
        other_class = self.replay_buffer_class is not None and type(buffer) is not self.replay_buffer_class
        if stored != width or other_class:
            return (
                f"a {type(buffer).__name__} of {stored} message entries per step, where this {type(self).__name__} "
                f"stores {width} in a {getattr(self.replay_buffer_class, '__name__', 'DictReplayBuffer')}: "
                "saved by another algorithm or message dimension"
            )
        if not isinstance(buffer, EpisodeReplayBuffer) and buffer.n_envs != self.n_envs:
            return f"saved with {buffer.n_envs} env(s), and this model steps {self.n_envs}: load it with as many envs"
        return None

    @classmethod
    def load(
        cls, path, env=None, device="auto", custom_objects=None, print_system_info=False, force_reset=True, **kwargs
    ):  # type: ignore[override]
        """SB3's ``load``, whose ``kwargs`` change the model as it loads; the learning rates are
        Table 1's here (``actor_lr``, ``critic_lr``, ``comm_lr``: floats or schedules), and
        ``train_freq``/``gradient_steps`` replace a recurrent model's per-episode schedule too."""
        if kwargs.get("learning_rate") is not None:
            raise TypeError(f"{cls.__name__} {cls.refused_arguments['learning_rate']}")
        hyperparameters.check_all(hyperparameters.plain_all(kwargs))
        rates = {name: kwargs.pop(name) for name in ("actor_lr", "critic_lr", "comm_lr") if name in kwargs}
        if "critic_lr" in rates:
            kwargs["learning_rate"] = rates["critic_lr"]  # SB3's lr_schedule is the critics' (constructor's too)
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        for name in ("actor_lr", "comm_lr"):  # read at every update, as the constructor's
            if name in rates:
                setattr(model, f"{name}_schedule", rates[name] if callable(rates[name]) else FloatSchedule(rates[name]))
        if model.episode_protocol is not None and {"train_freq", "gradient_steps"} & set(kwargs):
            model._reschedule(kwargs.get("train_freq"), kwargs.get("gradient_steps"))
        if model.hyperparameters:  # the record says what it trains with now
            changed = {k: v for k, v in kwargs.items() if k in model.hyperparameters and k != "learning_rate"}
            given = {**rates, **changed}
            model.hyperparameters = {**model.hyperparameters, **json.loads(json.dumps(given, default=repr))}
        # A setting the save does not hold (saved before recipes, or before the setting existed) was
        # trained with the paper's value: it must not come from a task's present default recipe.
        saved = model.hyperparameters or {}
        paper = presets.resolve(None, {"recipe": "paper"})
        for name in ("recipe", *_LATER_SETTINGS):
            if "recipe" not in saved or name not in saved:
                setattr(model, name, paper[name])
        return model


#: the algorithm's own settings (not the policy's) that later versions added to the saves
_LATER_SETTINGS = (
    "pre_tanh_l2",
    "policy_delay",
    "target_noise",
    "target_noise_clip",
    "recompute_messages",
    "param_noise_distance",
    "attention_score_l2",
)


def _flat(module: th.nn.Module) -> np.ndarray:
    return th.nn.utils.parameters_to_vector(module.parameters()).detach().cpu().numpy().copy()
