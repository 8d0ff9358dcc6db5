"""A replay buffer that also records the aggregated messages (Algorithm 1, line 9).

``(o, m^agg, a, r, o')`` is stored per transition: the critic is trained on the message each agent
actually received when it acted, noise included.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize


class CommReplayBufferSamples(NamedTuple):
    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    dones: th.Tensor
    rewards: th.Tensor
    aggregated_messages: th.Tensor
    discounts: th.Tensor | None = None


class CommReplayBuffer(DictReplayBuffer):
    """SB3's ``DictReplayBuffer`` plus one ``(N * M)`` row of aggregated messages per transition.

    The algorithm stages the messages of the step about to be stored (``stage_messages``) before
    SB3's collection loop calls ``add``, so the loop itself stays SB3's.

    :param aggregated_dim: N * M, the width of one transition's aggregated messages
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        aggregated_dim: int = 0,
    ):
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs,
            optimize_memory_usage,
            handle_timeout_termination,
        )
        self.aggregated_dim = aggregated_dim
        self.aggregated_messages = np.zeros((self.buffer_size, self.n_envs, aggregated_dim), dtype=np.float32)
        self._staged: np.ndarray | None = None

    def stage_messages(self, aggregated: np.ndarray) -> None:
        """Hold the ``(n_envs, ...)`` aggregated messages of the next ``add``."""
        self._staged = np.asarray(aggregated, dtype=np.float32).reshape(self.n_envs, self.aggregated_dim)

    def add(self, obs, next_obs, action, reward, done, infos: list[dict[str, Any]]) -> None:  # type: ignore[override]
        if self._staged is None:
            raise RuntimeError(
                "CommReplayBuffer.add() needs the step's aggregated messages: call stage_messages() first"
            )
        self.aggregated_messages[self.pos] = self._staged
        self._staged = None
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> CommReplayBufferSamples:  # type: ignore[override]
        # DictReplayBuffer draws the env index of each sample inside _get_samples; drawing it here
        # instead, with the same generator call, lets the messages come from the same transitions.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        obs = self._normalize_obs({k: o[batch_inds, env_indices, :] for k, o in self.observations.items()}, env)
        next_obs = self._normalize_obs(
            {k: o[batch_inds, env_indices, :] for k, o in self.next_observations.items()}, env
        )
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        rewards = self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)
        return CommReplayBufferSamples(
            observations={k: self.to_torch(v) for k, v in obs.items()},
            actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations={k: self.to_torch(v) for k, v in next_obs.items()},
            dones=self.to_torch(dones).reshape(-1, 1),
            rewards=self.to_torch(rewards),
            aggregated_messages=self.to_torch(self.aggregated_messages[batch_inds, env_indices]),
        )
