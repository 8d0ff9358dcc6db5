"""A replay buffer that also records the aggregated messages (Algorithm 1, line 9).

``(o, m^agg, a, r, o')`` is stored per transition: the critic is trained on the message each agent
actually received when it acted, noise included.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, DictReplayBuffer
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


class _StagedMessages:
    """The algorithm hands over a step's aggregated messages before SB3's loop calls ``add``."""

    n_envs: int
    aggregated_dim: int
    _staged: np.ndarray | None

    def stage_messages(self, aggregated: np.ndarray) -> None:
        """Hold the ``(n_envs, ...)`` aggregated messages of the next ``add``."""
        self._staged = np.asarray(aggregated, dtype=np.float32).reshape(self.n_envs, self.aggregated_dim)


class CommReplayBuffer(_StagedMessages, DictReplayBuffer):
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


class EpisodeBatch(NamedTuple):
    """A batch of whole episodes, padded to the longest one the buffer holds.

    ``observations`` have ``T + 1`` steps (the last is the final observation); the rest ``T``.
    ``mask`` is 1 on an episode's real steps and 0 on its padding.
    """

    observations: TensorDict
    actions: th.Tensor
    rewards: th.Tensor
    terminated: th.Tensor
    mask: th.Tensor
    aggregated_messages: th.Tensor


class EpisodeReplayBuffer(_StagedMessages, DictReplayBuffer):
    """Whole episodes for recurrent training: ``buffer_size`` and batches count episodes.

    SB3's collection loop still calls ``add`` once per step; each env's episode grows in its own
    open slot and enters the buffer when it ends. Storage is ``(episodes, T_max, ...)`` with a
    padding mask. It subclasses ``DictReplayBuffer`` so that SB3's save/load of replay buffers
    accepts it, but stores episodes, not transitions.

    :param max_episode_steps: T_max, the longest episode the buffer accepts
    :param aggregated_dim: N * M, one step's aggregated messages (0 without communication)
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
        max_episode_steps: int = 25,
        aggregated_dim: int = 0,
    ):
        # BaseBuffer, not DictReplayBuffer.__init__: its per-transition arrays are not needed.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs)
        if optimize_memory_usage:
            raise ValueError("EpisodeReplayBuffer does not support optimize_memory_usage")
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.max_episode_steps, self.aggregated_dim = max_episode_steps, aggregated_dim
        self.episodes = self._episode_arrays(buffer_size)
        self.lengths = np.zeros(buffer_size, dtype=np.int64)
        self._open = self._episode_arrays(n_envs)  # the episode each env is collecting
        self._t = np.zeros(n_envs, dtype=np.int64)
        self._staged: np.ndarray | None = None

    def _episode_arrays(self, n: int) -> dict[str, Any]:
        t = self.max_episode_steps
        return {
            "observations": {k: np.zeros((n, t + 1, *s), dtype=np.float32) for k, s in self.obs_shape.items()},
            "actions": np.zeros((n, t, self.action_dim), dtype=np.float32),
            "rewards": np.zeros((n, t), dtype=np.float32),
            "terminated": np.zeros((n, t), dtype=np.float32),
            "mask": np.zeros((n, t), dtype=np.float32),
            "aggregated_messages": np.zeros((n, t, self.aggregated_dim), dtype=np.float32),
        }

    def add(self, obs, next_obs, action, reward, done, infos: list[dict[str, Any]]) -> None:  # type: ignore[override]
        envs, t = np.arange(self.n_envs), self._t
        if (t >= self.max_episode_steps).any():
            raise ValueError(f"an episode ran past max_episode_steps={self.max_episode_steps}; raise it for this env")
        episode = self._open
        for key, value in obs.items():
            episode["observations"][key][envs, t] = value
        episode["actions"][envs, t] = np.asarray(action).reshape(self.n_envs, self.action_dim)
        episode["rewards"][envs, t] = reward
        timeouts = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        ended = np.asarray(done, dtype=bool)
        terminated = ended & ~timeouts if self.handle_timeout_termination else ended
        episode["terminated"][envs, t] = terminated
        episode["mask"][envs, t] = 1.0
        if self._staged is not None:
            episode["aggregated_messages"][envs, t] = self._staged
            self._staged = None
        for e in np.flatnonzero(ended):
            for key, value in next_obs.items():
                episode["observations"][key][e, t[e] + 1] = value[e]
            self._commit(e, t[e] + 1)
        self._t = np.where(ended, 0, t + 1)

    def _commit(self, env: int, length: int) -> None:
        """Move env ``env``'s finished episode into the buffer, padding zeroed."""

        def move(source: np.ndarray, target: np.ndarray, steps: int) -> None:
            target[self.pos, :steps] = source[env, :steps]
            target[self.pos, steps:] = 0.0
            source[env] = 0.0

        for key in self._open["observations"]:
            move(self._open["observations"][key], self.episodes["observations"][key], length + 1)
        for key in ("actions", "rewards", "terminated", "mask", "aggregated_messages"):
            move(self._open[key], self.episodes[key], length)
        self.lengths[self.pos] = length
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full, self.pos = True, 0

    def collect_with(self, n_envs: int) -> None:
        """Collect from ``n_envs`` envs from now on (a model loaded with another number of envs
        than it saved): the finished episodes stay, the open ones are dropped."""
        self.n_envs = n_envs
        self._open = self._episode_arrays(n_envs)
        self._t = np.zeros(n_envs, dtype=np.int64)

    def discard_open_episodes(self) -> None:
        """Drop the episodes being collected (their envs were reset before they ended)."""
        for value in self._open.values():
            for array in value.values() if isinstance(value, dict) else [value]:
                array[:] = 0.0
        self._t[:] = 0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> EpisodeBatch:  # type: ignore[override]
        """``batch_size`` episodes drawn uniformly (with replacement) from those stored."""
        if env is not None:
            raise ValueError("EpisodeReplayBuffer does not normalise observations (VecNormalize)")
        if self.size() == 0:
            raise ValueError("no finished episode in the buffer yet")
        index = np.random.randint(0, self.size(), size=batch_size)
        steps = int(self.lengths[index].max())
        cut = lambda x, n: self.to_torch(x[index, :n])  # noqa: E731  (trim padding common to the batch)
        episodes = self.episodes
        return EpisodeBatch(
            observations={k: cut(v, steps + 1) for k, v in episodes["observations"].items()},
            actions=cut(episodes["actions"], steps),
            rewards=cut(episodes["rewards"], steps),
            terminated=cut(episodes["terminated"], steps),
            mask=cut(episodes["mask"], steps),
            aggregated_messages=cut(episodes["aggregated_messages"], steps),
        )
