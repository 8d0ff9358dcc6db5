"""Continuous Predator-Prey: the particle-world task of FACMAC that the CCFPG paper trains on.

Every number defaults to the reference implementation (FACMAC's ``envs/particle``, described
number by number in the project's ``shared/reference/predator-prey.md``): entity sizes, forces,
damping, the prey's sampled "min" heuristic, the +10 per (prey, predator) contact team reward,
the view-radius observation and 25-step truncation.

The whole world is simulated at once in NumPy. Positions and velocities are stored as complex
numbers (``x + iy``): a pairwise difference is then one broadcast subtraction, a distance one
``abs``, and ``view(np.float64)`` turns an array of 2-D vectors back into the interleaved
``(x, y)`` layout of the observation for free. No step loops over entities.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ccfpg_envs._actions import check_stacked, stack_actions
from ccfpg_envs._spaces import unbounded_box
from ccfpg_envs.rendering import Canvas, HumanWindow, display_available

# Reference constants (the FACMAC particle world).
DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
PREDATOR_ACCEL = 3.0
PREDATOR_MAX_SPEED = 1.0
PREY_MAX_SPEED = 1.3
CAPTURE_REWARD = 10.0
PREY_CANDIDATES = 100
BLOCKED_SCORE = -9_999_999.0

STATE_MODES = ("concat", "full")
_OFFSET_BATCH = 25  # steps of prey candidates drawn at once: one reference episode
_PREDATOR_RGB = (217, 64, 64)
_PREY_RGB = (64, 178, 89)
_LANDMARK_RGB = (150, 150, 150)
_VIEW_RGB = (240, 190, 190)


class PredatorPreyEnv(ParallelEnv):
    """Predators (the learning agents) chase scripted prey around landmarks on a plane.

    :param n_predators: number of learning predators (the agents)
    :param n_prey: number of scripted prey; default ``max(1, n_predators // 3)``
    :param n_landmarks: number of immovable landmarks; default ``2 * n_prey``
    :param view_radius: entities farther than this are zeroed out of an observation
        (``inf`` for full observability)
    :param max_cycles: the episode is truncated after this many steps
    :param toroidal: wrap the world (the paper's prose) instead of the reference's unbounded plane;
        positions wrap and every distance is the shortest wrapped one
    :param world_size: side length of the toroidal world, centred at the origin
    :param state_mode: ``"concat"`` (the reference: all predators' observations concatenated) or
        ``"full"`` (positions and velocities of every predator and prey, landmark positions)
    :param predator_radius: radius of a predator
    :param prey_radius: radius of a prey
    :param landmark_radius: radius of a landmark
    :param render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (needs a display)
    """

    metadata = {
        "name": "predator_prey_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        n_predators: int = 3,
        n_prey: int | None = None,
        n_landmarks: int | None = None,
        view_radius: float = 1.5,
        max_cycles: int = 25,
        toroidal: bool = False,
        world_size: float = 2.0,
        state_mode: str = "concat",
        predator_radius: float = 0.075,
        prey_radius: float = 0.05,
        landmark_radius: float = 0.2,
        render_mode: str | None = None,
    ) -> None:
        n_prey = max(1, n_predators // 3) if n_prey is None and _is_int(n_predators) else n_prey
        n_landmarks = 2 * n_prey if n_landmarks is None and _is_int(n_prey) else n_landmarks
        _check_count("n_predators", n_predators, minimum=1)
        _check_count("n_prey", n_prey, minimum=1)
        _check_count("n_landmarks", n_landmarks, minimum=0)
        _check_count("max_cycles", max_cycles, minimum=1)
        for name, value in [
            ("view_radius", view_radius),
            ("world_size", world_size),
            ("predator_radius", predator_radius),
            ("prey_radius", prey_radius),
            ("landmark_radius", landmark_radius),
        ]:
            _check_positive(name, value)
        if toroidal and not np.isfinite(world_size):
            raise ValueError(f"a toroidal world needs a finite world_size, got {world_size!r}")
        if state_mode not in STATE_MODES:
            raise ValueError(f"state_mode must be one of {STATE_MODES}, got {state_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ValueError(f"render_mode must be None or one of {modes}, got {render_mode!r}")
        if render_mode == "human" and not display_available():
            raise ValueError('render_mode="human" needs a display and none is set (DISPLAY); use "rgb_array"')

        self.n_predators, self.n_prey, self.n_landmarks = n_predators, n_prey, n_landmarks
        self.n_movable = n_predators + n_prey
        self.n_entities = self.n_movable + n_landmarks
        self.view_radius = float(view_radius)
        self.max_cycles = max_cycles
        self.toroidal = bool(toroidal)
        self.world_size = float(world_size)
        self.state_mode = state_mode
        self.render_mode = render_mode

        radius = np.repeat([predator_radius, prey_radius, landmark_radius], [n_predators, n_prey, n_landmarks])
        self.radius = radius.astype(np.float64)
        self.capture_distance = float(predator_radius + prey_radius)
        self._max_speed = np.repeat([PREDATOR_MAX_SPEED, PREY_MAX_SPEED], [n_predators, n_prey])
        self._contact_distance = self.radius[: self.n_movable, None] + self.radius[None, :]
        self._scaled_contact_distance = self._contact_distance / CONTACT_MARGIN
        # A floor on pair distances: +inf on the self-pairs zeroes their contact force without a
        # mask, and a tiny one elsewhere keeps two coincident centres from dividing by zero.
        self._distance_floor = np.full((self.n_movable, self.n_entities), 1e-12)
        self._distance_floor[np.arange(self.n_movable), np.arange(self.n_movable)] = np.inf
        self._prey_index = np.arange(n_prey)
        # The per-predator table that ``_observe`` fills and gathers the observations from.
        self._table = np.zeros((n_predators, self.n_entities + n_prey + 2), dtype=np.complex128)
        self._table_parts = {
            "relative": self._table[:, : self.n_entities],
            "prey_velocity": self._table[:, self.n_entities : -2],
            "own_velocity": self._table[:, -2],
            "own_position": self._table[:, -1],
        }
        self._obs_index = self._observation_gather_index()

        self.possible_agents = [f"predator_{i}" for i in range(n_predators)]
        self.agents: list[str] = []
        self.obs_dim = 2 * self._obs_index.shape[1]
        obs_space = unbounded_box((self.obs_dim,))
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_spaces = {agent: obs_space for agent in self.possible_agents}
        self.action_spaces = {agent: act_space for agent in self.possible_agents}
        state_dim = n_predators * self.obs_dim if state_mode == "concat" else 4 * self.n_movable + 2 * n_landmarks
        self.state_space = unbounded_box((state_dim,))

        self._rng = np.random.default_rng()
        self._offsets = np.zeros((0, n_prey, PREY_CANDIDATES), dtype=np.complex128)
        self._offset_cursor = 0
        self._position = np.zeros(self.n_entities, dtype=np.complex128)
        self._velocity = np.zeros(self.n_movable, dtype=np.complex128)
        self._delta = np.zeros((self.n_movable, self.n_entities), dtype=np.complex128)
        self._distance = np.zeros((self.n_movable, self.n_entities))
        self._observation = np.zeros((n_predators, self.obs_dim), dtype=np.float32)
        self._steps = 0
        self._window: HumanWindow | None = None

    # ------------------------------------------------------------------ PettingZoo API

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: agents uniform in [-1, 1]^2, landmarks in [-0.9, 0.9]^2, at rest.

        :param seed: seeds the env's own generator (initial positions and the prey heuristic)
        :param options: optionally place entities by hand, each an ``(n, 2)`` array:
            ``predator_positions``, ``prey_positions``, ``landmark_positions``,
            ``predator_velocities``, ``prey_velocities``
        """
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        agents_xy = self._rng.uniform(-1.0, 1.0, (self.n_movable, 2))
        landmarks_xy = self._rng.uniform(-0.9, 0.9, (self.n_landmarks, 2))
        position = np.concatenate([agents_xy, landmarks_xy]).view(np.complex128)[:, 0]
        velocity = np.zeros(self.n_movable, dtype=np.complex128)
        self._place(options or {}, position, velocity)
        self._position = self._wrap(position) if self.toroidal else position
        self._velocity = velocity
        self._draw_offsets()
        self._steps = 0
        self.agents = self.possible_agents[:]
        self._observe()
        if self.render_mode == "human":
            self.render()
        return dict(zip(self.agents, self._observation)), {agent: {} for agent in self.agents}

    def _place(self, options: dict[str, Any], position: np.ndarray, velocity: np.ndarray) -> None:
        slots = {
            "predator_positions": (position, slice(0, self.n_predators)),
            "prey_positions": (position, slice(self.n_predators, self.n_movable)),
            "landmark_positions": (position, slice(self.n_movable, self.n_entities)),
            "predator_velocities": (velocity, slice(0, self.n_predators)),
            "prey_velocities": (velocity, slice(self.n_predators, self.n_movable)),
        }
        unknown = sorted(set(options) - set(slots))
        if unknown:
            # PettingZoo's API lets callers pass options an env does not know; say so, don't fail.
            warnings.warn(f"ignoring unknown reset options {unknown}; this env reads {list(slots)}", stacklevel=3)
        for key, value in options.items():
            if key not in slots:
                continue
            target, rows = slots[key]
            xy = np.asarray(value, dtype=np.float64)
            xy = xy.reshape(0, 2) if xy.size == 0 else xy
            count = rows.stop - rows.start
            if xy.shape != (count, 2) or not np.isfinite(xy).all():
                raise ValueError(f"reset option {key!r} must be a finite array of shape ({count}, 2), got {xy.shape}")
            target[rows] = xy[:, 0] + 1j * xy[:, 1]

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        agents = self.agents
        reward, truncated = self._advance(stack_actions(actions, agents, 2))
        observations = dict(zip(agents, self._observation))
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        return observations, rewards, terminations, truncations, {agent: {} for agent in agents}

    def step_stacked(self, actions: np.ndarray):
        """Step with all predators' actions as one ``(n_predators, 2)`` array (``JointView``'s fast path).

        :return: observations ``(n_predators, obs_dim)``, team reward, terminated, truncated, infos
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        agents = self.agents
        reward, truncated = self._advance(check_stacked(actions, agents, 2))
        return self._observation, reward, False, truncated, {agent: {} for agent in agents}

    def _advance(self, action: np.ndarray) -> tuple[float, bool]:
        """One world step under validated predator actions; returns the team reward and truncation."""
        action = np.minimum(np.maximum(action, -1.0), 1.0)  # out-of-range actions clip, as the reference's
        # Velocity change of this step, force (unit mass) times dt: contacts, actions, prey heuristic.
        dv = self._contact_force() * DT
        dv[: self.n_predators] += action.view(np.complex128)[:, 0] * (PREDATOR_ACCEL * DT)
        dv[self.n_predators :] += self._prey_force() * DT
        self._integrate(dv)
        reward = self._observe()
        self._steps += 1
        truncated = self._steps >= self.max_cycles
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return reward, truncated

    def state(self) -> np.ndarray:
        if self.state_mode == "concat":
            return self._observation.reshape(-1).copy()
        return np.concatenate(
            [
                self._position[: self.n_movable].view(np.float64),
                self._velocity.view(np.float64),
                self._position[self.n_movable :].view(np.float64),
            ]
        ).astype(np.float32)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            raise ValueError('render() needs a render_mode; construct the env with render_mode="rgb_array" or "human"')
        frame = self._draw_frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            self._window = HumanWindow(self.metadata["name"])
        self._window.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    # ------------------------------------------------------------------ physics

    def _wrap(self, z: np.ndarray) -> np.ndarray:
        """Positions into the torus, or differences into the shortest wrapped vectors."""
        half = self.world_size / 2.0
        xy = (np.asarray(z, dtype=np.complex128).view(np.float64) + half) % self.world_size - half
        return xy.view(np.complex128)

    def _prey_force(self) -> np.ndarray:
        """The reference's "min" heuristic: flee along the best of 100 sampled unit-disk offsets.

        A candidate endpoint within capture distance of any predator is blocked; the others score
        their distance to the predator currently closest to the prey. The best offset is the
        force itself (no acceleration factor), zero when every candidate is blocked.
        """
        if self._offset_cursor == len(self._offsets):
            self._draw_offsets()
        offset = self._offsets[self._offset_cursor]  # (prey, candidate)
        self._offset_cursor += 1
        predator_from_prey = self._delta[self.n_predators :, : self.n_predators]  # (prey, predator)
        # endpoint - predator = offset - (predator - prey)
        endpoint_offset = offset[:, None, :] - predator_from_prey[:, :, None]
        endpoint_distance = np.abs(self._wrap(endpoint_offset) if self.toroidal else endpoint_offset)
        closest = self._distance[self.n_predators :, : self.n_predators].argmin(axis=1)
        blocked = endpoint_distance.min(axis=1) < self.capture_distance  # (prey, candidate)
        # distance of every candidate to its prey's closest predator: one row per prey
        to_closest = endpoint_distance.reshape(-1, PREY_CANDIDATES)[closest + self._prey_index * self.n_predators]
        score = np.where(blocked, BLOCKED_SCORE, to_closest)
        best = score.argmax(axis=1) + self._prey_index * PREY_CANDIDATES  # flat index of each prey's best
        return offset.take(best) * (score.take(best) >= 0.0)

    def _draw_offsets(self) -> None:
        """Draw the heuristic's candidate offsets for the next steps in one batch.

        The draws do not depend on the state, so sampling them for many steps at once changes
        nothing in distribution and saves most of the heuristic's per-step cost.
        """
        draws = self._rng.random((2, _OFFSET_BATCH, self.n_prey, PREY_CANDIDATES))
        radius = np.sqrt(draws[0])  # radius sqrt(U), angle U(0, 2pi): uniform over the unit disk
        # float32 trigonometry is several times faster here; rounding a uniform random angle to
        # 4e-7 rad leaves its distribution as it was.
        angle = (draws[1] * (2.0 * np.pi)).astype(np.float32)
        xy = np.empty((*radius.shape, 2))
        np.multiply(radius, np.cos(angle), out=xy[..., 0])
        np.multiply(radius, np.sin(angle), out=xy[..., 1])
        self._offsets = xy.view(np.complex128)[..., 0]
        self._offset_cursor = 0

    def _contact_force(self) -> np.ndarray:
        """Soft contact of every movable entity with every other entity (softplus penetration).

        The force on ``a`` from ``b`` is ``CONTACT_FORCE * k * softplus((r_a + r_b - d) / k)``
        along ``p_a - p_b``; ``self._delta`` holds ``p_b - p_a``, hence the minus sign.
        """
        distance = np.maximum(self._distance, self._distance_floor)  # self-pairs become +inf
        penetration = np.logaddexp(0.0, self._scaled_contact_distance - distance * (1.0 / CONTACT_MARGIN))
        return (self._delta * (penetration / distance)).sum(axis=1) * (-CONTACT_FORCE * CONTACT_MARGIN)

    def _integrate(self, dv: np.ndarray) -> None:
        """Damp, accelerate, cap the speed, then move: velocity first, then position."""
        velocity = self._velocity * (1.0 - DAMPING) + dv
        velocity *= self._max_speed / np.maximum(np.abs(velocity), self._max_speed)
        self._velocity = velocity
        movable = self._position[: self.n_movable]  # a view: landmarks never move
        movable += velocity * DT
        if self.toroidal:
            movable[:] = self._wrap(movable)

    # ------------------------------------------------------------------ observations

    def _observation_gather_index(self) -> np.ndarray:
        """Flat index into ``self._table`` of each observation slot, one row per predator.

        The table has one row per predator: ``[relative position of every entity (E),
        velocity of every prey (n_prey), own velocity, own position]``, each masked by the view
        radius where the reference masks it.
        """
        n_pred, n_mov, n_ent = self.n_predators, self.n_movable, self.n_entities
        own_velocity, own_position = n_ent + self.n_prey, n_ent + self.n_prey + 1
        rows = []
        for i in range(n_pred):
            rows.append(
                [
                    own_velocity,
                    own_position,
                    *range(n_mov, n_ent),  # landmarks
                    *(j for j in range(n_mov) if j != i),  # other predators, then prey
                    *range(n_ent, n_ent + self.n_prey),  # prey velocities
                ]
            )
        return np.array(rows) + np.arange(n_pred)[:, None] * self._table.shape[1]

    def _observe(self) -> float:
        """Refresh every predator's observation; return the team reward of the current state.

        Also caches the pairwise offsets of every movable entity to every entity, which the next
        step's contact forces and prey heuristic use: positions do not change in between.
        """
        position, velocity, n_pred = self._position, self._velocity, self.n_predators
        delta = position - position[: self.n_movable, None]  # (movable, entity): p_entity - p_movable
        if self.toroidal:
            delta = self._wrap(delta)
        distance = np.abs(delta)
        self._delta, self._distance = delta, distance
        visible = distance[:n_pred] <= self.view_radius
        table = self._table_parts
        np.multiply(delta[:n_pred], visible, out=table["relative"])
        np.multiply(velocity[n_pred:], visible[:, n_pred : self.n_movable], out=table["prey_velocity"])
        table["own_velocity"][:] = velocity[:n_pred]
        table["own_position"][:] = position[:n_pred]
        self._observation = self._table.ravel().take(self._obs_index).view(np.float64).astype(np.float32)
        return self.capture_reward()

    def capture_reward(self) -> float:
        """The team reward of the current configuration: +10 per (prey, predator) pair in contact.

        ``step`` returns this value after moving; two predators touching one prey earn 20.
        """
        n_pred = self.n_predators
        contacts = self._distance[:n_pred, n_pred : self.n_movable] < self.capture_distance
        return CAPTURE_REWARD * np.count_nonzero(contacts)

    # ------------------------------------------------------------------ rendering

    def _draw_frame(self, size: int = 400) -> np.ndarray:
        xy = self._position.view(np.float64).reshape(-1, 2)
        extent = self.world_size / 2.0 if self.toroidal else max(1.5, float(np.abs(xy).max()) + 0.3)
        canvas = Canvas(size, extent)
        for x, y in xy[: self.n_predators]:
            canvas.ring(x, y, self.view_radius, _VIEW_RGB)
        colors = [_PREDATOR_RGB] * self.n_predators + [_PREY_RGB] * self.n_prey + [_LANDMARK_RGB] * self.n_landmarks
        order = [*range(self.n_movable, self.n_entities), *range(self.n_movable)]  # landmarks underneath
        for j in order:
            canvas.disc(xy[j, 0], xy[j, 1], self.radius[j], colors[j])
        return canvas.frame


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_count(name: str, value: Any, minimum: int) -> None:
    if not _is_int(value) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
