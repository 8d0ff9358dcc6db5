"""Small hand-made ParallelEnvs that exercise what the registered envs do not: agents of different
widths and bounds, no state(), individual rewards, an agent that leaves early, a Discrete space.
The relay game lives in ``ccfpg_envs.relay`` (``benchmarks/relay_game.py`` trains on it)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ccfpg_envs.relay import RelayGame


class HeterogeneousTeam(ParallelEnv):
    """Agent ``a`` (obs 2, action 1 in [0, 2]) and agent ``b`` (obs 3, action 2 in [-4, 4]).

    Each observation echoes the agent's last action (after rescaling by the joint view) and the step
    count, so tests can see exactly what arrived. ``b`` leaves after ``b_leaves_at`` steps when set.
    """

    metadata = {"name": "heterogeneous_team", "render_modes": []}

    def __init__(self, rewards=(1.0, 1.0), b_leaves_at: int | None = None, episode_length: int = 5) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self._obs = {"a": spaces.Box(-10, 10, (2,), np.float32), "b": spaces.Box(-10, 10, (3,), np.float32)}
        self._act = {"a": spaces.Box(0.0, 2.0, (1,), np.float32), "b": spaces.Box(-4.0, 4.0, (2,), np.float32)}
        self.rewards_per_agent, self.b_leaves_at, self.episode_length = rewards, b_leaves_at, episode_length
        self.received: list[dict[str, np.ndarray]] = []

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def reset(self, seed=None, options=None):
        self.agents, self.t = ["a", "b"], 0
        return {"a": np.zeros(2, np.float32), "b": np.zeros(3, np.float32)}, {"a": {"x": 1}, "b": {"x": 2}}

    def step(self, actions):
        self.received.append({k: np.array(v) for k, v in actions.items()})
        self.t += 1
        obs = {}
        if "a" in actions:
            obs["a"] = np.array([actions["a"][0], self.t], np.float32)
        if "b" in actions:
            obs["b"] = np.array([actions["b"][0], actions["b"][1], self.t], np.float32)
        agents = list(actions)
        rewards = dict(zip(agents, [self.rewards_per_agent[self.possible_agents.index(a)] for a in agents]))
        done = self.t >= self.episode_length
        terms = {a: False for a in agents}
        if self.b_leaves_at is not None and self.t == self.b_leaves_at and "b" in agents:
            terms["b"] = True
        truncs = {a: done for a in agents}
        infos = {a: {"t": self.t} for a in agents}
        self.agents = [a for a in agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


class DiscreteTeam(HeterogeneousTeam):
    def action_space(self, agent):
        return spaces.Discrete(3)


class PrivateBitGame(RelayGame):
    """A one-step cooperative game that only communication solves.

    Each of two agents privately sees a random bit (+1 or -1) and must output the *other* agent's
    bit: team reward ``-mean_i (a_i - b_other)^2``. Without messages the best an agent can do is
    ``a = 0`` (return -1); with them, 0.
    """

    metadata = {"name": "private_bit_game", "render_modes": []}

    def __init__(self) -> None:
        super().__init__(2)
        self.possible_agents = ["left", "right"]

    def _reward(self, actions: np.ndarray, wanted: np.ndarray) -> float:
        return float(-np.mean((actions - wanted) ** 2))
