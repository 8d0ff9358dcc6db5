"""FCMNet (Wang, Sartoretti et al., AAMAS 2022), the CCFPG paper's on-policy communication baseline.

An SB3 on-policy algorithm built as sb3-contrib's ``RecurrentPPO``: collection carries the memory
cells' states and stores them with every step, and each update unrolls whole sequences from the
stored states. What FCMNet changes: the network (:mod:`sb3_ccfpg.fcmnet.network`), one value and
one probability ratio per agent with the team reward copied to every agent, and the authors' PPO
details (value clipping, half squared error, actor and critic gradients clipped apart).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import FloatSchedule, explained_variance, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_ccfpg.common import hyperparameters
from sb3_ccfpg.common.algorithm import JointViewAlgorithm
from sb3_ccfpg.common.joint_view import action_dims, as_joint_env
from sb3_ccfpg.fcmnet.buffers import FCMNetRolloutBuffer
from sb3_ccfpg.fcmnet.network import channel_orders
from sb3_ccfpg.fcmnet.policies import FCMNetPolicy
from sb3_ccfpg.fcmnet.type_aliases import RNNStates

Check = Callable[[Any], bool]

#: the authors' minibatches per epoch (``alg_parameters.py``: ``N_MINIBATCHES = 16``)
N_MINIBATCHES = 16


class FCMNet(JointViewAlgorithm, OnPolicyAlgorithm):
    """FCMNet: message channels along the team, a memory cell per agent, trained with PPO.

    Defaults are the authors' (marmotlab/FCMNet, ``alg_parameters.py`` unless said otherwise);
    their 16 envs are the caller's to give (a ``VecEnv``), their 512 steps per env are ``n_steps``.

    :param env: a registered id (``"PredatorPrey-6"``, ``"MultiAgentHalfCheetah-2x3"``), a
        joint-view ``gymnasium.Env``, a ``VecEnv`` of them, or a PettingZoo ``ParallelEnv`` with
        Box spaces (wrapped in ``ccfpg_envs.JointView``)
    :param policy: ``"FCMNetPolicy"`` or a subclass
    :param learning_rate: Adam's learning rate, float or schedule (``ACTOR_LR = CRITIC_LR = 3e-4``)
    :param n_steps: steps per env per update (``N_STEPS = 512``)
    :param batch_size: steps per minibatch; ``None``: the authors' 16 minibatches per epoch,
        ``n_steps * n_envs // 16`` (their ``MINIBATCH_SIZE``, 512 with their 16 envs)
    :param n_epochs: passes over each rollout (``N_EPOCHS = 10``)
    :param gamma: discount factor (``GAMMA = 0.99``)
    :param gae_lambda: GAE's lambda (``LAM = 0.95``)
    :param clip_range: PPO's ratio clip, float or schedule (``CLIP_RANGE = 0.2``)
    :param clip_range_vf: the clip of the value's move from its old value, float or schedule, or
        ``None`` for none (``model.py`` clips values by ``CLIP_RANGE`` too: 0.2)
    :param normalize_advantage: normalise advantages per minibatch, over steps and agents (``model.py``)
    :param ent_coef: entropy coefficient (``ENTROPY_COEF = 0.01``)
    :param vf_coef: value-loss coefficient (``VALUE_COEF = 1``)
    :param max_grad_norm: gradient-norm clip, of the actor's and the critic's gradients apart as
        their two optimisers do (``MAX_GRAD_NORM = 20``)
    :param n_channels: C, the message channels; ``None``: N, one ending at each agent (the
        authors' five channels for five agents, ``FCMNet.py``)
    :param encoder_dim: the actor's encoding Dense width (``ACTOR_LAYER1 = 128``)
    :param critic_encoder_dim: the critic's (``CRITIC_LAYER1 = 256``)
    :param channel_dim: each channel's LSTM width, the size of its messages (``ACTOR_LAYER2 = CRITIC_LAYER2 = 64``)
    :param memory_dim: the memory cell's LSTM width (the same ``ACTOR_LAYER2 = 64``)
    :param log_std_init: initial log-std of the Gaussian policy (the authors' actions are discrete;
        0, SB3's PPO default)
    :param adam_eps: Adam's eps (``model.py``: ``1e-5``)
    :param n_threads: torch threads (``torch.set_num_threads``, process-wide) or ``None`` to leave
        torch's setting
    :param policy_kwargs: extra policy arguments (``agent_id``, ``optimizer_kwargs`` ...)
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: tensorboard log folder (``None``: no tensorboard)
    :param verbose: 0, 1 or 2
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks now (SB3's ``load`` builds them later)
    """

    # SB3's names as well: there is one network, for the joint view's Dict observations
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "FCMNetPolicy": FCMNetPolicy,
        "MlpPolicy": FCMNetPolicy,
        "MultiInputPolicy": FCMNetPolicy,
    }
    policy: FCMNetPolicy
    rollout_buffer: FCMNetRolloutBuffer

    def __init__(
        self,
        env: GymEnv | str | Any,
        policy: str | type[FCMNetPolicy] = "FCMNetPolicy",
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 512,
        batch_size: int | None = None,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = 0.2,
        normalize_advantage: bool = True,
        ent_coef: float = 0.01,
        vf_coef: float = 1.0,
        max_grad_norm: float = 20.0,
        n_channels: int | None = None,
        encoder_dim: int = 128,
        critic_encoder_dim: int = 256,
        channel_dim: int = 64,
        memory_dim: int = 64,
        log_std_init: float = 0.0,
        adam_eps: float = 1e-5,
        n_threads: int | None = 1,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        settings = dict(
            learning_rate=learning_rate, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs, gamma=gamma,
            gae_lambda=gae_lambda, clip_range=clip_range, clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage, ent_coef=ent_coef, vf_coef=vf_coef, max_grad_norm=max_grad_norm,
            n_channels=n_channels, encoder_dim=encoder_dim, critic_encoder_dim=critic_encoder_dim,
            channel_dim=channel_dim, memory_dim=memory_dim, log_std_init=log_std_init, adam_eps=adam_eps,
        )  # fmt: skip
        # read from here on as Python numbers (SB3's schedules take no np.float32), never the arguments
        settings, seed = hyperparameters.plain_all(settings), hyperparameters.plain(seed)
        check_settings(settings)
        hyperparameters.check_all(
            {"n_threads": n_threads, "stats_window_size": stats_window_size, "verbose": verbose, "seed": seed}
        )
        self._check_policy_name(policy)
        self._take_threads(n_threads, _init_setup_model)
        env, env_id = as_joint_env(env, "FCMNet")
        given_channels = settings["n_channels"]  # None: one channel per agent, as the policy takes it
        if env is not None:
            n_agents = env.action_space.shape[0]  # a joint view: as_joint_env checked it
            channel_orders(n_agents, given_channels)  # n_channels in [1, N], or an error that says so
            settings["n_channels"] = n_agents if given_channels is None else given_channels
        self.algorithm = type(self).__name__  # saved with the model: load() checks it
        self._record_task(env, env_id)
        self.recurrent = True
        ours = {
            "n_channels": given_channels,
            **{name: settings[name] for name in ("encoder_dim", "critic_encoder_dim", "channel_dim", "memory_dim")},
            "log_std_init": settings["log_std_init"],
            "action_dims": action_dims(env),
            "optimizer_kwargs": {"eps": settings["adam_eps"]},
        }
        policy_kwargs = hyperparameters.merge_policy_kwargs(ours, policy_kwargs or {})
        super().__init__(
            policy,
            env,
            **{name: settings[name] for name in ("learning_rate", "n_steps", "gamma", "gae_lambda", "ent_coef")},
            vf_coef=settings["vf_coef"],
            max_grad_norm=settings["max_grad_norm"],
            use_sde=False,
            sde_sample_freq=-1,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            supported_action_spaces=(gymnasium.spaces.Box,),
        )
        #: minibatches per epoch where batch_size was left to them (saved: a load with another
        #: number of envs keeps the authors' 16, not the minibatch size)
        self.minibatches = N_MINIBATCHES if settings["batch_size"] is None else None
        if settings["batch_size"] is None and env is not None:
            settings["batch_size"] = max(1, settings["n_steps"] * self.n_envs // N_MINIBATCHES)
        self.batch_size = settings["batch_size"]
        self.n_epochs = settings["n_epochs"]
        self.clip_range = settings["clip_range"]
        self.clip_range_vf = settings["clip_range_vf"]
        self.normalize_advantage = settings["normalize_advantage"]
        self.hyperparameters = json.loads(json.dumps({"policy": policy, **settings}, default=repr))
        self._last_states: RNNStates | None = None
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._apply_threads()
        if getattr(self, "minibatches", None) and self.env is not None:  # a save from before: as saved
            self.batch_size = max(1, self.n_steps * self.n_envs // self.minibatches)
            self.hyperparameters = {**self.hyperparameters, "batch_size": self.batch_size}
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self.rollout_buffer = FCMNetRolloutBuffer(
            self.n_steps,
            self.observation_space,  # type: ignore[arg-type]
            self.action_space,  # type: ignore[arg-type]
            n_agents=self.policy.n_agents,
            memory_dim=self.policy.memory_dim,
            device=self.device,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            n_envs=self.n_envs,
        )
        self._last_states = self.policy.initial_state(self.n_envs)
        self.clip_range = FloatSchedule(self.clip_range)
        if self.clip_range_vf is not None:
            self.clip_range_vf = FloatSchedule(self.clip_range_vf)

    # ------------------------------------------------------------------ collection

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: FCMNetRolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """Fill the buffer with ``n_rollout_steps`` steps per env, carrying the memories.

        As ``RecurrentPPO.collect_rollouts``; the team reward is copied to every agent, and a
        truncated episode is bootstrapped from each agent's own ``V_i``.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        if self._last_states is None or self._last_states.pi[0].shape[0] != env.num_envs:
            self._last_states = self.policy.initial_state(env.num_envs)
        n_steps = 0
        rollout_buffer.reset()
        callback.on_rollout_start()
        states = self._last_states
        dones = self._last_episode_starts
        while n_steps < n_rollout_steps:
            with th.no_grad():
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                episode_starts = th.as_tensor(self._last_episode_starts, dtype=th.float32, device=self.device)
                actions, values, log_probs, states = self.policy(obs_tensor, states, episode_starts)
            actions = actions.cpu().numpy()
            # the Gaussian is unbounded: the env gets the action clipped, the buffer the sample
            clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += env.num_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1
            agent_rewards = np.repeat(np.asarray(rewards, dtype=np.float32)[:, None], self.policy.n_agents, axis=1)
            for idx, done in enumerate(dones):
                if (
                    done
                    and infos[idx].get("terminal_observation") is not None
                    and infos[idx].get("TimeLimit.truncated")
                ):
                    agent_rewards[idx] += self.gamma * self._terminal_values(
                        infos[idx]["terminal_observation"], states, idx
                    )
            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                agent_rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                values,
                log_probs,
                memory=self._last_states,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones
            self._last_states = states
        with th.no_grad():
            episode_starts = th.as_tensor(dones, dtype=th.float32, device=self.device)
            values = self.policy.predict_values(obs_as_tensor(new_obs, self.device), states.vf, episode_starts)  # type: ignore[arg-type]
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _terminal_values(self, terminal_obs: dict[str, np.ndarray], states: RNNStates, idx: int) -> np.ndarray:
        """``V_i`` ``(N,)`` of env ``idx``'s last observation of a truncated episode, from its critic memory."""
        obs = self.policy.obs_to_tensor(terminal_obs)[0]
        memory = (states.vf[0][idx : idx + 1], states.vf[1][idx : idx + 1])
        with th.no_grad():
            values = self.policy.predict_values(obs, memory, th.zeros(1, device=self.device))  # type: ignore[arg-type]
        return values[0].cpu().numpy()

    # ------------------------------------------------------------------ update

    def train(self) -> None:
        """PPO over the rollout, as the authors' ``model.py``, on whole sequences.

        Per agent: ratio ``exp(log pi(a_i) - log pi_old(a_i))``, clipped surrogate on ``A_i``;
        value loss ``0.5 * max((V_i - R_i)^2, (V_i^clip - R_i)^2)``; entropy bonus. Means run over
        the real steps and every agent.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        p = self.policy
        actor_params, critic_params = p.actor_parameters(), p.critic_parameters()
        stats: dict[str, list[float]] = {k: [] for k in ("pg", "value", "entropy", "clip", "kl")}
        for _ in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                values, log_prob, entropy = p.evaluate_actions(
                    data.observations, data.actions, data.memory, data.episode_starts
                )
                real = data.mask[..., None].expand_as(values) > 0.5  # real steps, every agent
                advantages = data.advantages
                if self.normalize_advantage:
                    adv = advantages[real]
                    advantages = (advantages - adv.mean()) / (adv.std(unbiased=False) + 1e-8)
                ratio = th.exp(log_prob - data.old_log_prob)
                surrogate = th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range))
                policy_loss = -surrogate[real].mean()
                value_error = (values - data.returns) ** 2
                if clip_range_vf is not None:
                    clipped = data.old_values + th.clamp(values - data.old_values, -clip_range_vf, clip_range_vf)
                    value_error = th.max(value_error, (clipped - data.returns) ** 2)
                value_loss = 0.5 * value_error[real].mean()
                entropy_loss = -entropy[real].mean()
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if not th.isfinite(loss):
                    raise FloatingPointError(
                        f"the FCMNet loss became {loss.item()} at update {self._n_updates}: training stopped before "
                        "the networks were corrupted; lower the learning rate or check the rewards for NaN/inf"
                    )
                p.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(actor_params, self.max_grad_norm)
                th.nn.utils.clip_grad_norm_(critic_params, self.max_grad_norm)
                p.optimizer.step()
                with th.no_grad():
                    log_ratio = log_prob - data.old_log_prob
                    stats["kl"].append(((th.exp(log_ratio) - 1) - log_ratio)[real].mean().item())
                    stats["clip"].append(((ratio - 1).abs() > clip_range).float()[real].mean().item())
                stats["pg"].append(policy_loss.item())
                stats["value"].append(value_loss.item())
                stats["entropy"].append(entropy_loss.item())
            self._n_updates += 1
        buffer = self.rollout_buffer
        self.logger.record("train/entropy_loss", float(np.mean(stats["entropy"])))
        self.logger.record("train/policy_gradient_loss", float(np.mean(stats["pg"])))
        self.logger.record("train/value_loss", float(np.mean(stats["value"])))
        self.logger.record("train/approx_kl", float(np.mean(stats["kl"])))
        self.logger.record("train/clip_fraction", float(np.mean(stats["clip"])))
        self.logger.record("train/loss", loss.item())
        self.logger.record(
            "train/explained_variance", float(explained_variance(buffer.values.ravel(), buffer.returns.ravel()))
        )
        self.logger.record("train/std", th.exp(p.log_std)[p.action_mask.bool()].mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)

    # ------------------------------------------------------------------ SB3 plumbing

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_last_states"]


#: FCMNet's settings whose ``None`` means a default of their own (checked as given otherwise)
_OPTIONAL = frozenset({"batch_size", "clip_range_vf", "n_channels"})


def check_settings(settings: dict[str, Any]) -> None:
    """Raise ``ValueError`` naming the first setting out of range and what it accepts (the rules
    are :mod:`sb3_ccfpg.common.hyperparameters`', which the CLI and the tuner check too)."""
    given = {name: value for name, value in settings.items() if not (value is None and name in _OPTIONAL)}
    hyperparameters.check_all(given, skip_none=False)
