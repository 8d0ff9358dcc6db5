"""The relay game: a one-step test of whether learned communication selects its sender."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

#: what each agent privately sees -> the best team reward without messages (``a_i = 0``)
PRIVATE_VALUES = {"bit": 0.75, "uniform": 1.0 - 1.0 / 12.0}


def draw_private_values(private: str, rng: np.random.Generator, shape: int | tuple[int, ...]) -> np.ndarray:
    """What :class:`RelayGame` draws for each agent: ``private="bit"`` +1 or -1, ``"uniform"`` U(-1, 1)."""
    if private == "bit":
        return rng.choice([-1.0, 1.0], size=shape).astype(np.float32)
    return rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)


class RelayGame(ParallelEnv):
    """A one-step game in which every receiver needs one particular sender's private value.

    Each of ``n_agents`` agents privately sees a random ``b_i`` and must output the value of agent
    ``(i + 1) mod N``: team reward ``1 - mean_i (a_i - b_{i+1})^2 / 4``. Without messages the best
    an agent can do is ``a_i = 0``; perfect relaying gives 1.0. The state is every ``b_i``.

    - ``private="bit"``: ``b_i`` is +1 or -1 (no-communication optimum 0.75). A few bits superpose
      without loss: senders that tag their bit with their id let a receiver decode its sender's
      from a uniform average, so a high return here does not need an attention that selects.
    - ``private="uniform"``: ``b_i ~ U(-1, 1)`` (optimum ``1 - 1/12``). N - 1 real values do not
      fit a D-dimensional average when ``N - 1 > D``: the receiver gains most by picking its sender.

    A diagnostic of communication, not one of the paper's tasks (so not in :data:`ENV_IDS`):
    ``JointView(RelayGame(4))`` is its joint view; ``benchmarks/relay_game.py`` trains the methods
    on it.

    :param n_agents: N (2 or more)
    :param private: ``"bit"`` or ``"uniform"``, each agent's private value
    """

    metadata = {"name": "relay_game", "render_modes": []}

    def __init__(self, n_agents: int = 4, private: str = "bit") -> None:
        if n_agents < 2:
            raise ValueError(f"the relay game needs 2 agents or more (each receiver needs a sender), got {n_agents}")
        if private not in PRIVATE_VALUES:
            raise ValueError(f"private must be one of {sorted(PRIVATE_VALUES)}, got {private!r}")
        self.n_agents, self.private = n_agents, private
        #: the best team reward without messages
        self.no_communication_optimum = PRIVATE_VALUES[private]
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
        """The agent whose value ``receiver`` must output."""
        return (receiver + 1) % self.n_agents

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = self.possible_agents[:]
        self._bits = draw_private_values(self.private, self._rng, self.n_agents)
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
