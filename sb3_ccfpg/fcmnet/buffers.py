"""FCMNet's rollout buffer: per-agent values and advantages, memory states, time-major sequences.

As sb3-contrib's ``RecurrentDictRolloutBuffer``, it stores the memory cells' states before every
step and serves minibatches of whole sequences, cut where an episode starts or the env changes,
each unrolled from the state stored at its first step. Unlike it, values, log-probabilities,
rewards, advantages and returns carry an agent axis (FCMNet's critic gives ``V_i`` per agent and
each agent has its own probability ratio, ``model.py``), and sequences come out time-major and
padded in one gather, without a Python loop over sequences.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, DictRolloutBuffer

from sb3_ccfpg.fcmnet.type_aliases import FCMNetRolloutSamples, RNNStates


class FCMNetRolloutBuffer(DictRolloutBuffer):
    """Rollout buffer of FCMNet.

    Arrays stay ``(n_steps, n_envs, ...)``; :meth:`get` reads them without reordering them.

    :param buffer_size: steps per env (``n_steps``)
    :param observation_space: the joint view's Dict observation space
    :param action_space: the joint view's ``(N, a_max)`` Box action space
    :param n_agents: N
    :param memory_dim: H, the width of the actor's and the critic's memory cells
    :param device: PyTorch device
    :param gae_lambda: GAE's lambda
    :param gamma: discount factor
    :param n_envs: number of envs
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        n_agents: int,
        memory_dim: int,
        device: th.device | str = "auto",
        gae_lambda: float = 1.0,
        gamma: float = 0.99,
        n_envs: int = 1,
    ):
        self.n_agents, self.memory_dim = n_agents, memory_dim
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda, gamma, n_envs)

    def reset(self) -> None:
        steps, envs, n = self.buffer_size, self.n_envs, self.n_agents
        self.observations = {
            key: np.zeros((steps, envs, *shape), dtype=self.observation_space[key].dtype)
            for key, shape in self.obs_shape.items()
        }
        self.actions = np.zeros((steps, envs, *self.action_space.shape), dtype=np.float32)
        self.episode_starts = np.zeros((steps, envs), dtype=np.float32)
        for name in ("rewards", "values", "log_probs", "advantages", "returns"):
            setattr(self, name, np.zeros((steps, envs, n), dtype=np.float32))
        # the memories (h, c) of actor and critic before each step
        self.memory = {
            name: np.zeros((steps, envs, n, self.memory_dim), dtype=np.float32)
            for name in ("pi_h", "pi_c", "vf_h", "vf_c")
        }
        BaseBuffer.reset(self)

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
        memory: RNNStates,
    ) -> None:
        """One step of every env.

        :param obs: the observations the actions were chosen from
        :param action: ``(n_envs, N, a_max)``, as sampled (before clipping to the bounds)
        :param reward: ``(n_envs, N)``: the team reward for each agent (with the bootstrap of a
            truncated episode, from each agent's own ``V_i``)
        :param episode_start: ``(n_envs,)``
        :param value: ``V_i`` ``(n_envs, N)``
        :param log_prob: ``log pi(a_i)`` ``(n_envs, N)``
        :param memory: the memories the step started from (before any episode-start reset)
        """
        for key in self.observations:
            self.observations[key][self.pos] = np.asarray(obs[key]).reshape(self.n_envs, *self.obs_shape[key])
        self.actions[self.pos] = np.asarray(action).reshape(self.actions.shape[1:])
        self.rewards[self.pos] = np.asarray(reward)
        self.episode_starts[self.pos] = np.asarray(episode_start)
        self.values[self.pos] = value.detach().cpu().numpy()
        self.log_probs[self.pos] = log_prob.detach().cpu().numpy()
        for name, x in zip(("pi_h", "pi_c", "vf_h", "vf_c"), (*memory.pi, *memory.vf)):
            self.memory[name][self.pos] = x.detach().cpu().numpy()
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        """GAE(lambda) for every agent from its own ``V_i`` (the authors' ``runner.py``).

        :param last_values: ``V_i`` ``(n_envs, N)`` of the observations after the last step
        :param dones: ``(n_envs,)`` whether the last step ended an episode
        """
        next_values = last_values.detach().cpu().numpy().reshape(self.n_envs, self.n_agents)
        next_non_terminal = 1.0 - np.asarray(dones, dtype=np.float32)
        last_gae_lam = np.zeros((self.n_envs, self.n_agents), dtype=np.float32)
        for step in reversed(range(self.buffer_size)):
            if step < self.buffer_size - 1:
                next_non_terminal = 1.0 - self.episode_starts[step + 1]
                next_values = self.values[step + 1]
            keep = next_non_terminal[:, None]  # one episode flag per env, for all its agents
            delta = self.rewards[step] + self.gamma * next_values * keep - self.values[step]
            last_gae_lam = delta + self.gamma * self.gae_lambda * keep * last_gae_lam
            self.advantages[step] = last_gae_lam
        self.returns = self.advantages + self.values

    def get(self, batch_size: int | None = None) -> Generator[FCMNetRolloutSamples, None, None]:  # type: ignore[override]
        """Minibatches of about ``batch_size`` steps, as sb3-contrib's recurrent buffers cut them.

        The steps, env after env, are rotated by a random offset and cut into consecutive slices
        of ``batch_size``; each slice splits into sequences where an episode starts or the env
        changes.
        """
        assert self.full, "the rollout buffer must be full before sampling from it"
        total = self.buffer_size * self.n_envs
        batch_size = total if batch_size is None else batch_size
        order = np.roll(np.arange(total), -np.random.randint(total))  # env-major: k = env * n_steps + t
        for start in range(0, total, batch_size):
            yield self._get_samples(order[start : start + batch_size])

    def _get_samples(self, batch_inds: np.ndarray, env: None = None) -> FCMNetRolloutSamples:  # type: ignore[override]
        """The sequences of the steps ``batch_inds`` (env-major flat indices, consecutive but for
        the wrap from the last env's last step to the first env's first), time-major and padded."""
        envs, steps = np.divmod(batch_inds, self.buffer_size)
        starts = self.episode_starts[steps, envs].astype(bool) | (steps == 0)  # (steps == 0): the env changes
        starts[0] = True
        seq = np.cumsum(starts) - 1  # each step's sequence
        first = np.flatnonzero(starts)  # each sequence's first step within the batch
        t = np.arange(len(batch_inds)) - first[seq]  # each step's place in its sequence
        length, n_seq = int(t.max()) + 1, len(first)
        # (L, n_seq) indices into the buffer; padding repeats a real step and is masked out
        step_at = np.full((length, n_seq), steps[0])
        env_at = np.full((length, n_seq), envs[0])
        step_at[t, seq], env_at[t, seq] = steps, envs
        mask = np.zeros((length, n_seq), dtype=np.float32)
        mask[t, seq] = 1.0

        def gather(x: np.ndarray) -> th.Tensor:
            return self.to_torch(x[step_at, env_at])

        s0, e0 = steps[first], envs[first]
        memory = {name: self.to_torch(x[s0, e0]) for name, x in self.memory.items()}
        return FCMNetRolloutSamples(
            observations={key: gather(obs) for key, obs in self.observations.items()},
            actions=gather(self.actions),
            old_values=gather(self.values),
            old_log_prob=gather(self.log_probs),
            advantages=gather(self.advantages),
            returns=gather(self.returns),
            memory=RNNStates((memory["pi_h"], memory["pi_c"]), (memory["vf_h"], memory["vf_c"])),
            episode_starts=self.to_torch(self.episode_starts[step_at, env_at] * mask),
            mask=self.to_torch(mask),
        )
