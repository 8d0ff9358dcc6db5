"""Continuous Predator-Prey: the particle-world task of FACMAC that the CCFPG paper trains on.

Every number defaults to the reference implementation (FACMAC's ``envs/particle``, described
number by number in the project's ``shared/reference/predator-prey.md``): entity sizes, forces,
damping, the prey's sampled "min" heuristic, the +10 per (prey, predator) contact team reward,
the view-radius observation and 25-step truncation.

The whole world is simulated at once in NumPy. Positions and velocities are stored as complex
numbers (``x + iy``): a pairwise difference is then one broadcast subtraction, a distance one
``abs``, and ``view(np.float64)`` turns an array of 2-D vectors back into the interleaved
``(x, y)`` layout of the observation for free. No step loops over entities.

A step is a few dozen NumPy calls on arrays of a few dozen elements, so what it costs is mostly
per call, not per element: every intermediate lives in a buffer allocated once and written in
place, every slice of one is a view taken once, and the observation is one gather from a buffer
that holds the pairwise offsets, velocities and positions side by side.
"""

from __future__ import annotations

import math
import operator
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

STATE_MODES = ("concat", "full")
_OFFSET_BATCH = 25  # steps of prey candidates drawn at once: one reference episode
_PREDATOR_RGB = (217, 64, 64)
_PREY_RGB = (64, 178, 89)
_LANDMARK_RGB = (150, 150, 150)
_VIEW_RGB = (240, 190, 190)

# The step's ufuncs, bound once: on arrays this small the lookup of ``np.multiply`` is a visible
# part of the call. The step passes their output as the last positional argument, which NumPy
# parses faster than ``out=``; maximum and minimum keep ``out=``, as a third positional argument
# to them is deprecated.
_abs, _add, _copysign, _divide, _less, _less_equal = np.abs, np.add, np.copysign, np.divide, np.less, np.less_equal
_logaddexp, _multiply, _subtract, _maximum, _minimum = np.logaddexp, np.multiply, np.subtract, np.maximum, np.minimum
_add_reduce, _minimum_reduce, _count_nonzero = np.add.reduce, np.minimum.reduce, np.count_nonzero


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
        self.possible_agents = [f"predator_{i}" for i in range(n_predators)]
        self.agents: list[str] = []
        self._build_buffers()
        self.obs_dim = 2 * self._obs_index.shape[1]
        obs_space = unbounded_box((self.obs_dim,))
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_spaces = {agent: obs_space for agent in self.possible_agents}
        self.action_spaces = {agent: act_space for agent in self.possible_agents}
        state_dim = n_predators * self.obs_dim if state_mode == "concat" else 4 * self.n_movable + 2 * n_landmarks
        self.state_space = unbounded_box((state_dim,))

        self._rng = np.random.default_rng()
        # The prey heuristic's candidates of the current batch of steps (see ``_draw_offsets``).
        self._candidates = np.zeros((0, n_prey, PREY_CANDIDATES + 1), dtype=np.complex128)
        self._offsets = self._candidates[..., :PREY_CANDIDATES]
        self._offset_column = self._offsets[:, :, None, :]
        self._offset_cursor = 0
        self._observation = np.zeros((n_predators, self.obs_dim), dtype=np.float32)
        self._steps = 0
        self._window: HumanWindow | None = None

    def _build_buffers(self) -> None:
        """Allocate every array a step writes, and take every view of them a step reads, once.

        Every constant operand is an array of its partner's shape too: NumPy would convert a
        Python scalar on every call, which on arrays this small is most of the call. Multiplying
        by ``c + 0j`` is what NumPy does with a real scalar and a complex array anyway.
        """
        existing = set(vars(self))
        n_pred, n_prey, n_mov, n_ent = self.n_predators, self.n_prey, self.n_movable, self.n_entities
        # One buffer, so that a single gather reads every observation slot from it: [pairwise
        # offsets (movable, entity) | velocities | applied forces | velocity changes | positions |
        # each predator's view of the entities (offsets masked by the view radius) | each
        # predator's view of the prey's velocities]. Velocities, forces and velocity changes sit
        # side by side so that one multiply scales all three (see ``_integrate``).
        sizes = [n_mov * n_ent, 3 * n_mov, n_ent, n_pred * n_ent, n_pred * n_prey]
        self._source = np.zeros(sum(sizes), dtype=np.complex128)
        self._source_starts = np.cumsum([0, *sizes[:-1]])
        parts = np.split(self._source, self._source_starts[1:])
        self._delta = parts[0].reshape(n_mov, n_ent)  # p_entity - p_movable
        self._motion = parts[1]
        self._velocity, self._force, self._velocity_change = np.split(self._motion, 3)
        self._position = parts[2]
        self._seen_offset = parts[3].reshape(n_pred, n_ent)
        self._seen_prey_velocity = parts[4].reshape(n_pred, n_prey)
        self._predator_delta = self._delta[:n_pred]
        self._prey_velocity = self._velocity[n_pred:]
        self._movable_position = self._position[:n_mov]  # landmarks never move
        self._movable_column = self._movable_position[:, None]
        self._distance = np.zeros((n_mov, n_ent))
        self._predator_distance = self._distance[:n_pred]
        # Capture compares every predator's whole (contiguous) distance row, against -inf
        # where the entity is no prey: cheaper than the strided (predator, prey) block.
        self._capture_contacts = np.zeros((n_pred, n_ent), dtype=bool)
        self._capture_threshold = np.full((n_pred, n_ent), -np.inf)
        self._capture_threshold[:, n_pred:n_mov] = self.capture_distance

        # Contacts.
        self._contact_distance = self.radius[:n_mov, None] + self.radius[None, :]
        self._scaled_contact_distance = self._contact_distance / CONTACT_MARGIN
        # A floor on pair distances: +inf on the self-pairs zeroes their contact force without a
        # mask, and a tiny one elsewhere keeps two coincident centres from dividing by zero.
        self._distance_floor = np.full((n_mov, n_ent), 1e-12)
        self._distance_floor[np.arange(n_mov), np.arange(n_mov)] = np.inf
        self._inverse_margin = np.full((n_mov, n_ent), 1.0 / CONTACT_MARGIN)
        self._pair_zeros = np.zeros((n_mov, n_ent))
        self._floored_distance = np.zeros((n_mov, n_ent))
        self._contact_weight = np.zeros((n_mov, n_ent))
        # The weights again as complex numbers w + 0j, what multiplying the complex offsets by
        # real weights would cast them to: the division writes their real parts.
        self._complex_weight = np.zeros((n_mov, n_ent), dtype=np.complex128)
        self._complex_weight_real = self._complex_weight.real
        self._pair_force = np.zeros((n_mov, n_ent), dtype=np.complex128)

        # Applied forces, [clipped predator actions | prey heuristic].
        self._action_force = self._force[:n_pred].view(np.float64).reshape(n_pred, 2)
        self._prey_slot = self._force[n_pred:]
        self._action_shape = (n_pred, 2)
        # Every predator acts in every step (the episode only ends for all of them at once).
        pick = operator.itemgetter(*self.possible_agents)
        self._pick_actions = pick if n_pred > 1 else lambda actions: (pick(actions),)
        self._action_low = np.full(self._action_shape, -1.0)
        self._action_high = np.full(self._action_shape, 1.0)

        # Integration. The factors of [velocities | forces | contact force sums]: damping; accel * dt
        # for predators' forces, dt alone for prey's (no accel); the contact force's constant.
        self._motion_scale = np.concatenate(
            [
                np.full(n_mov, 1.0 - DAMPING),
                np.repeat([PREDATOR_ACCEL * DT, DT], [n_pred, n_prey]),
                np.full(n_mov, -CONTACT_FORCE * CONTACT_MARGIN),
            ]
        ).astype(np.complex128)
        self._dt = np.full(n_mov, DT, dtype=np.complex128)
        self._max_speed = np.repeat([PREDATOR_MAX_SPEED, PREY_MAX_SPEED], [n_pred, n_prey])
        self._speed = np.zeros(n_mov)
        self._speed_factor = np.zeros(n_mov, dtype=np.complex128)  # as the contact weights, f + 0j
        self._speed_factor_real = self._speed_factor.real
        self._displacement = np.zeros(n_mov, dtype=np.complex128)

        # Prey heuristic. Candidates carry one extra column, a zero offset whose score sits
        # between a blocked candidate's (negative) and any free one's (at least the capture
        # distance): one argmax then picks the best free candidate, or no force when all are blocked.
        self._prey_index = np.arange(n_prey)
        # Row offsets of each prey in the flattened arrays; none to add with a single prey.
        self._per_prey_rows = n_prey > 1
        self._closest_row_base = self._prey_index * n_pred
        self._best_base = self._prey_index * (PREY_CANDIDATES + 1)
        self._prey_from_predator = self._distance[n_pred:n_mov, :n_pred]  # (prey, predator)
        self._predator_from_prey = self._delta[n_pred:n_mov, :n_pred][:, :, None]  # (prey, predator, 1)
        self._endpoint_offset = np.zeros((n_prey, n_pred, PREY_CANDIDATES), dtype=np.complex128)
        self._endpoint_distance = np.zeros((n_prey, n_pred, PREY_CANDIDATES))
        self._endpoint_rows = self._endpoint_distance.reshape(n_prey * n_pred, PREY_CANDIDATES)
        self._nearest_endpoint = np.zeros((n_prey, PREY_CANDIDATES))
        self._free_threshold = np.full((n_prey, PREY_CANDIDATES), self.capture_distance)
        self._score = np.zeros((n_prey, PREY_CANDIDATES + 1))
        self._score[:, PREY_CANDIDATES] = self.capture_distance / 2.0
        self._candidate_score = self._score[:, :PREY_CANDIDATES]

        # Observations: the visibility mask as complex 1 or 0, what multiplying by a boolean mask
        # would cast it to at every use.
        self._visible = np.zeros((n_pred, n_ent), dtype=np.complex128)
        self._prey_visible = self._visible[:, n_pred:n_mov]
        self._view_radius = np.full((n_pred, n_ent), self.view_radius)
        self._obs_index = self._observation_gather_index()
        self._gathered = np.zeros(self._obs_index.shape, dtype=np.complex128)
        self._gathered_xy = self._gathered.view(np.float64)
        self._buffer_names = frozenset(vars(self)) - existing

    def __getstate__(self) -> dict[str, Any]:
        # The buffers are views of one another, which pickle and deepcopy would copy apart: keep
        # the state they hold instead, and build them anew on load.
        state = {name: value for name, value in vars(self).items() if name not in self._buffer_names}
        state["_saved_motion"] = (self._position.copy(), self._velocity.copy())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        position, velocity = state.pop("_saved_motion")
        vars(self).update(state)
        self._build_buffers()
        self._position[:], self._velocity[:] = position, velocity
        self._observe()  # the pairwise offsets and distances the next step starts from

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
        if options:
            self._place(options, position, velocity)
        self._position[:] = self._wrap(position) if self.toroidal else position
        self._velocity[:] = velocity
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
        reward, truncated = self._advance(self._stack(actions))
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

    def _stack(self, actions: dict[str, Any]) -> np.ndarray:
        """The per-agent action dict as one float64 ``(n_predators, 2)`` array, validated.

        Well-formed dicts take one ``np.array`` call and a sum of Python floats (NaN or infinite
        in, not finite out); anything else goes to ``stack_actions``, which raises the error that
        names the problem (or accepts what this shortcut only doubted, such as a huge finite sum).
        """
        agents = self.agents
        if isinstance(actions, dict) and len(actions) == len(agents):
            try:
                stacked = np.array(self._pick_actions(actions), dtype=np.float64)
            except (KeyError, TypeError, ValueError):
                pass
            else:
                if stacked.shape == self._action_shape and math.isfinite(sum(stacked.ravel().tolist())):
                    return stacked
        return stack_actions(actions, agents, 2)

    def _advance(self, action: np.ndarray) -> tuple[float, bool]:
        """One world step under validated predator actions; returns the team reward and truncation."""
        # Out-of-range actions clip, as the reference's; written straight into the force buffer
        # (never into ``action``, which may be the caller's array).
        _maximum(action, self._action_low, out=self._action_force)
        _minimum(self._action_force, self._action_high, out=self._action_force)
        self._prey_force()
        self._contact_force_sum()
        self._integrate()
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
        force itself (no acceleration factor), zero when every candidate is blocked. Written into
        the prey's rows of the force buffer, and returned.
        """
        if self._offset_cursor == len(self._offsets):
            self._draw_offsets()
        cursor = self._offset_cursor
        self._offset_cursor += 1
        # endpoint - predator = offset - (predator - prey), for every (prey, predator, candidate)
        endpoint_offset = self._endpoint_offset
        _subtract(self._offset_column[cursor], self._predator_from_prey, endpoint_offset)
        if self.toroidal:
            endpoint_offset[:] = self._wrap(endpoint_offset)
        _abs(endpoint_offset, self._endpoint_distance)
        # distance of every candidate to its prey's closest predator: one row per prey
        closest = self._prey_from_predator.argmin(1)
        if self._per_prey_rows:
            _add(closest, self._closest_row_base, closest)
        to_closest = self._endpoint_rows.take(closest, 0)
        # A candidate is free where its nearest predator is at least the capture distance away:
        # there the difference is +0 or more, and copysign keeps the score; a blocked one's turns
        # negative. A free candidate is at least that far from the closest predator too, so
        # every free score lies above the zero offset's and every blocked one below.
        nearest = _minimum_reduce(self._endpoint_distance, 1, None, self._nearest_endpoint)
        _subtract(nearest, self._free_threshold, nearest)
        _copysign(to_closest, nearest, self._candidate_score)
        best = self._score.argmax(1)
        if self._per_prey_rows:
            _add(best, self._best_base, best)
        return self._candidates[cursor].take(best, out=self._prey_slot, mode="clip")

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
        self._candidates = np.zeros((_OFFSET_BATCH, self.n_prey, PREY_CANDIDATES + 1), dtype=np.complex128)
        self._offsets = self._candidates[..., :PREY_CANDIDATES]
        xy = self._offsets.view(np.float64)
        np.multiply(radius, np.cos(angle), out=xy[..., 0::2])
        np.multiply(radius, np.sin(angle), out=xy[..., 1::2])
        self._offset_column = self._offsets[:, :, None, :]  # (step, prey, 1, candidate)
        self._offset_cursor = 0

    def _contact_force_sum(self) -> None:
        """Soft contact of every movable entity with every other entity (softplus penetration).

        The force on ``a`` from ``b`` is ``CONTACT_FORCE * k * softplus((r_a + r_b - d) / k)``
        along ``p_a - p_b``; ``self._delta`` holds ``p_b - p_a``, hence the minus sign. Sums
        ``delta * softplus / d`` over ``b`` into the velocity change buffer; ``_integrate``
        applies the constant.
        """
        distance = _maximum(self._distance, self._distance_floor, out=self._floored_distance)  # self-pairs: +inf
        weight = _multiply(distance, self._inverse_margin, self._contact_weight)
        _subtract(self._scaled_contact_distance, weight, weight)
        _logaddexp(self._pair_zeros, weight, weight)  # the penetration
        _divide(weight, distance, self._complex_weight_real)
        _multiply(self._delta, self._complex_weight, self._pair_force)
        _add_reduce(self._pair_force, 1, None, self._velocity_change)

    def _integrate(self) -> None:
        """Damp, accelerate, cap the speed, then move: velocity first, then position.

        The velocity change is ``contact * dt + force * (accel * dt)``, with ``contact`` the
        constant times the pair sum: rounded as those products, in that order.
        """
        _multiply(self._motion, self._motion_scale, self._motion)
        velocity, dv, speed = self._velocity, self._velocity_change, self._speed
        _multiply(dv, self._dt, dv)
        _add(dv, self._force, dv)
        _add(velocity, dv, velocity)
        _abs(velocity, speed)
        _maximum(speed, self._max_speed, out=speed)
        _divide(self._max_speed, speed, self._speed_factor_real)
        _multiply(velocity, self._speed_factor, velocity)
        movable = self._movable_position
        _add(movable, _multiply(velocity, self._dt, self._displacement), movable)
        if self.toroidal:
            movable[:] = self._wrap(movable)

    # ------------------------------------------------------------------ observations

    def _observation_gather_index(self) -> np.ndarray:
        """Flat index into ``self._source`` of each observation slot, one row per predator.

        Per predator: own velocity, own position, then from its view the offsets of the
        landmarks, of the other predators, of the prey, and the prey's velocities.
        """
        n_pred, n_mov, n_ent = self.n_predators, self.n_movable, self.n_entities
        _, velocity, position, seen_offset, seen_prey_velocity = self._source_starts.tolist()
        rows = []
        for i in range(n_pred):
            rows.append(
                [
                    velocity + i,
                    position + i,
                    *(seen_offset + i * n_ent + j for j in range(n_mov, n_ent)),  # landmarks
                    *(seen_offset + i * n_ent + j for j in range(n_mov) if j != i),  # other predators, then prey
                    *(seen_prey_velocity + i * self.n_prey + k for k in range(self.n_prey)),
                ]
            )
        return np.array(rows)

    def _observe(self) -> float:
        """Refresh every predator's observation; return the team reward of the current state.

        Also refreshes the pairwise offsets and distances of every movable entity to every
        entity, which the next step's contact forces and prey heuristic use: positions do not
        change in between.
        """
        delta = _subtract(self._position, self._movable_column, self._delta)
        if self.toroidal:
            delta[:] = self._wrap(delta)
        _abs(delta, self._distance)
        visible = _less_equal(self._predator_distance, self._view_radius, self._visible)
        _multiply(self._predator_delta, visible, self._seen_offset)
        _multiply(self._prey_velocity, self._prey_visible, self._seen_prey_velocity)
        self._source.take(self._obs_index, out=self._gathered, mode="clip")
        self._observation = self._gathered_xy.astype(np.float32)
        return self.capture_reward()

    def capture_reward(self) -> float:
        """The team reward of the current configuration: +10 per (prey, predator) pair in contact.

        ``step`` returns this value after moving; two predators touching one prey earn 20.
        """
        contacts = _less(self._predator_distance, self._capture_threshold, self._capture_contacts)
        # int(): arithmetic on the NumPy integer count_nonzero returns is slow, and the reward a float.
        return CAPTURE_REWARD * int(_count_nonzero(contacts))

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
