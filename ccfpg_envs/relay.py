"""The relay game: a one-step test of whether learned communication selects its sender."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class RelayGame(ParallelEnv):
    """A one-step game in which every receiver needs one particular sender's private bit.

    Each of ``n_agents`` agents privately sees a random bit ``b_i`` (+1 or -1) and must output the
    bit of agent ``(i + 1) mod N``: team reward ``1 - mean_i (a_i - b_{i+1})^2 / 4``. Without
    messages the best an agent can do is ``a_i = 0`` (reward 0.75); perfect relaying gives 1.0.
    Averaging the other agents' messages uniformly is not enough: the receiver has to pick its
    sender, which is what an attention that selects does. The state is every bit.

    A diagnostic of communication, not one of the paper's tasks (so not in :data:`ENV_IDS`):
    ``JointView(RelayGame(4))`` is its joint view; ``benchmarks/relay_game.py`` trains the methods
    on it.

    :param n_agents: N (2 or more)
    """

    metadata = {"name": "relay_game", "render_modes": []}

    def __init__(self, n_agents: int = 4) -> None:
        if n_agents < 2:
            raise ValueError(f"the relay game needs 2 agents or more (each receiver needs a sender), got {n_agents}")
        self.n_agents = n_agents
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self._obs = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._act = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.state_space = spaces.Box(-1.0, 1.0, (n_agents,), np.float32)
        self.max_cycles = 1
        self._rng = np.random.default_rng()
        self._bits = np.ones(n_agents, dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs

    def action_space(self, agent: str) -> spaces.Box:
        return self._act

    def state(self) -> np.ndarray:
        return self._bits.copy()

    def _reward(self, actions: np.ndarray, wanted: np.ndarray) -> float:
        return float(1.0 - np.mean((actions - wanted) ** 2) / 4.0)

    def needed_sender(self, receiver: int) -> int:
        """The agent whose bit ``receiver`` must output."""
        return (receiver + 1) % self.n_agents

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = self.possible_agents[:]
        self._bits = self._rng.choice([-1.0, 1.0], size=self.n_agents).astype(np.float32)
        return {a: self._bits[i : i + 1].copy() for i, a in enumerate(self.agents)}, {a: {} for a in self.agents}

    def step(self, actions):
        a = np.array([actions[agent][0] for agent in self.possible_agents])
        reward = self._reward(a, np.roll(self._bits, -1))
        obs = {agent: self._bits[i : i + 1].copy() for i, agent in enumerate(self.agents)}
        agents, self.agents = self.agents, []
        return (
            obs,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, True),
            dict.fromkeys(agents, False),
            {a: {} for a in agents},
        )
