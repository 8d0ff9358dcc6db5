"""One Gymnasium view of a whole team: any PettingZoo ``ParallelEnv`` as a single ``gymnasium.Env``.

SB3 algorithms consume one observation, one action and one reward per step. :class:`JointView`
stacks the team into that shape:

- observation: ``Dict(obs=Box(N * d_max), state=Box(S))``. ``obs`` holds the N agents'
  observations in ``possible_agents`` order, each zero-padded to the widest one (``d_max``) and
  flattened row-major: ``obs.reshape(N, d_max)`` recovers the ``(N, d_max)`` stack. It is stored
  flat because SB3's ``check_env`` warns on any 2-D observation. ``state`` is the env's
  ``state()`` where it has a ``state_space``, else the concatenated (unpadded) observations.
- action: ``Box(-1, 1, (N, a_max))``; row ``i`` is agent ``i``'s action in ``[-1, 1]``, rescaled
  to the agent's own bounds, and entries past the agent's own width are padding and ignored.
- reward: the team reward as a float; terminated/truncated from the agents; the per-agent infos
  under ``info["agents"]`` and which agents are still acting under ``info["active"]``.

An env may offer a fast path, ``step_stacked(actions)``: actions as one ``(N, a_max)`` array in
the agents' own bounds, returning ``(observations (N, d_max) zero-padded, team reward,
terminated, truncated, per-agent infos)`` for a team whose agents all act until the episode ends.
This package's envs do; the view uses it while every agent is live and the per-agent dicts
otherwise. Either way the result is the same.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ccfpg_envs._spaces import FLOAT32_MAX

TEAM_REWARDS = ("shared", "sum", "mean")
STATE_SOURCES = ("auto", "env", "concat")


class JointView(gymnasium.Env):
    """Wrap a PettingZoo ``ParallelEnv`` with Box spaces into one ``gymnasium.Env``.

    :param env: the parallel env (not reset yet, or reset: it is reset again by :meth:`reset`)
    :param team_reward: ``"shared"`` (every agent gets the same reward; an error otherwise),
        ``"sum"`` or ``"mean"`` of the agents' rewards
    :param state: ``"auto"`` (the env's ``state()`` if it declares a ``state_space``, else the
        concatenated observations; an env with ``state()`` but no ``state_space`` is refused),
        ``"env"`` or ``"concat"``
    """

    def __init__(self, env: Any, team_reward: str = "shared", state: str = "auto") -> None:
        if team_reward not in TEAM_REWARDS:
            raise ValueError(f"team_reward must be one of {TEAM_REWARDS}, got {team_reward!r}")
        if state not in STATE_SOURCES:
            raise ValueError(f"state must be one of {STATE_SOURCES}, got {state!r}")
        self.par_env = env
        self.possible_agents = list(getattr(env, "possible_agents", []))
        if not self.possible_agents:
            raise TypeError(f"JointView needs a PettingZoo ParallelEnv with possible_agents, got {type(env).__name__}")
        obs_spaces = [env.observation_space(a) for a in self.possible_agents]
        act_spaces = [env.action_space(a) for a in self.possible_agents]
        _require_boxes(obs_spaces, act_spaces, self.possible_agents)
        self.team_reward = team_reward
        self.n_agents = len(self.possible_agents)
        self.obs_dims = [int(np.prod(s.shape)) for s in obs_spaces]
        self.action_dims = [int(np.prod(s.shape)) for s in act_spaces]
        self.obs_width, self.action_width = max(self.obs_dims), max(self.action_dims)
        self._uniform_obs = len(set(self.obs_dims)) == 1
        self._uniform_actions = len(set(self.action_dims)) == 1
        self._act_shapes = [s.shape for s in act_spaces]
        self._act_low, self._act_half_range, self._identity_scale = _padded_action_bounds(act_spaces, self.action_width)
        self._use_env_state = _use_env_state(env, state)

        self.observation_space = spaces.Dict(
            {"obs": _padded_obs_box(obs_spaces, self.obs_width), "state": self._state_box(obs_spaces)}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (self.n_agents, self.action_width), np.float32)
        self.metadata = {
            "render_modes": list(getattr(env, "metadata", {}).get("render_modes", [])),
            "render_fps": getattr(env, "metadata", {}).get("render_fps", 30),
        }
        self.render_mode = getattr(env, "render_mode", None)
        self._stacked = callable(getattr(env, "step_stacked", None))
        self._agent_index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self._all_true = np.ones(self.n_agents, dtype=bool)
        self._active, self._all_active = np.zeros(self.n_agents, dtype=bool), False
        self._finished = True
        self._identify(team_reward, state)

    def _identify(self, team_reward: str, state: str) -> None:
        """``registered_id`` and ``spec``: which registered id this view is, and made with what
        (as ``gymnasium.make`` records it), where the env is one of this package's; lets
        algorithms find the id's preset, and a saved model its env."""
        from ccfpg_envs.registration import identify, spec_of

        found = identify(self.par_env)
        if found:
            view = {"team_reward": team_reward} if team_reward != "shared" else {}
            view.update({"state": state} if state != "auto" else {})
            self.spec = spec_of(found[0], {**found[1], **view})

    @property
    def registered_id(self) -> str | None:
        """The registered id this view is (its spec's), ``None`` for any other env."""
        return self.spec.id if self.spec is not None else None

    @property
    def max_episode_steps(self) -> int | None:
        """The env's episode length limit (its ``max_cycles``), where it has one."""
        return getattr(self.par_env, "max_cycles", None)

    # ------------------------------------------------------------------ Gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        observations, infos = self.par_env.reset(seed=seed, options=options)
        self._track_live_agents()
        self._finished = False
        return self._joint_observation(observations), {"agents": infos, "active": self._active.copy()}

    def step(self, action: np.ndarray):
        if self._finished:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        joint = self._scaled(action)
        if self._stacked and self._all_active:
            # Fast path of this package's envs: arrays in and out, no per-agent dicts.
            stacked, reward, terminated, truncated, infos = self.par_env.step_stacked(joint)
            reward = reward * self.n_agents if self.team_reward == "sum" else reward
            self._finished = terminated or truncated
            self._track_live_agents()
            observation = self._stacked_observation(stacked)
        else:
            observations, rewards, terminations, truncations, infos = self.par_env.step(self._agent_actions(joint))
            reward = self._team_reward(rewards)
            self._track_live_agents()
            ended = sum(terminations[a] or truncations.get(a, False) for a in terminations)
            self._finished = not self.par_env.agents or ended == len(terminations)
            terminated = self._finished and all(terminations.values())
            truncated = self._finished and not terminated
            observation = self._joint_observation(observations)
        return observation, reward, terminated, truncated, {"agents": infos, "active": self._active.copy()}

    def render(self) -> Any:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()

    # ------------------------------------------------------------------ conversions

    def _track_live_agents(self) -> None:
        live = self.par_env.agents
        self._all_active = len(live) == self.n_agents
        if self._all_active:
            self._active = self._all_true
        else:
            alive = set(live)
            self._active = np.array([agent in alive for agent in self.possible_agents], dtype=bool)

    def _scaled(self, action: Any) -> np.ndarray:
        """Validate a joint action and rescale each row from [-1, 1] to its agent's bounds."""
        joint = np.asarray(action, dtype=np.float64)
        if joint.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} (agents x widest action), got {joint.shape}"
            )
        if not np.isfinite(joint).all():
            bad = [a for a, row in zip(self.possible_agents, joint) if not np.isfinite(row).all()]
            raise ValueError(f"action must be finite; got NaN or infinite values for {bad}")
        if self._identity_scale:
            return joint
        return self._act_low + (joint + 1.0) * self._act_half_range

    def _agent_actions(self, joint: np.ndarray) -> dict[str, np.ndarray]:
        """Split a rescaled joint action into the live agents' actions, dropping the padding."""
        if self._uniform_actions and self._all_active:
            return dict(zip(self.possible_agents, joint.reshape(self.n_agents, *self._act_shapes[0])))
        index = self._agent_index
        return {
            agent: joint[index[agent], : self.action_dims[index[agent]]].reshape(self._act_shapes[index[agent]])
            for agent in self.par_env.agents
        }

    def _stacked_observation(self, stacked: np.ndarray) -> dict[str, np.ndarray]:
        """The joint observation from an env's own ``(N, widest)`` zero-padded stack."""
        stacked = np.asarray(stacked, dtype=np.float32)
        if self._use_env_state:
            state = np.asarray(self.par_env.state(), dtype=np.float32).reshape(-1)
        else:
            state = np.concatenate([stacked[i, :d] for i, d in enumerate(self.obs_dims)])
        return {"obs": stacked.reshape(-1), "state": state}

    def _joint_observation(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Stack the observations the env returned; an agent without one (it left) is zeros.

        Agents that end the episode with this step still return their final observation, which
        is kept: SB3 bootstraps truncated episodes from it.
        """
        if self._uniform_obs and all(agent in observations for agent in self.possible_agents):
            rows = [np.ravel(observations[a]) for a in self.possible_agents]
            flat = np.concatenate(rows).astype(np.float32, copy=False)
        else:
            padded = np.zeros((self.n_agents, self.obs_width), dtype=np.float32)
            rows = []
            for i, agent in enumerate(self.possible_agents):
                row = np.ravel(observations[agent]) if agent in observations else np.zeros(self.obs_dims[i])
                padded[i, : self.obs_dims[i]] = row
                rows.append(row)
            flat = padded.reshape(-1)
        if self._use_env_state:
            state = np.asarray(self.par_env.state(), dtype=np.float32).reshape(-1)
        else:
            state = np.concatenate(rows).astype(np.float32, copy=False)
        return {"obs": flat, "state": state}

    def _team_reward(self, rewards: dict[str, Any]) -> float:
        values = [float(r) for r in rewards.values()]
        if not values:
            return 0.0
        if self.team_reward == "sum":
            return sum(values)
        if self.team_reward == "mean":
            return sum(values) / len(values)
        if any(v != values[0] for v in values):
            raise ValueError(
                f"team_reward='shared' needs one reward for the whole team, got {rewards}; "
                "make the view as JointView(env, team_reward='sum') or 'mean' (for a registered id: "
                "ccfpg_envs.make(id, team_reward='sum')) to combine individual rewards"
            )
        return values[0]

    def _state_box(self, obs_spaces: list[spaces.Box]) -> spaces.Box:
        if self._use_env_state:
            state_space = self.par_env.state_space
            return _float32_box(np.ravel(state_space.low), np.ravel(state_space.high))
        low = np.concatenate([np.ravel(s.low) for s in obs_spaces])
        high = np.concatenate([np.ravel(s.high) for s in obs_spaces])
        return _float32_box(low, high)


def _use_env_state(env: Any, state: str) -> bool:
    """Whether the view's ``state`` is the env's ``state()``: refuses an env whose ``state()`` would
    be passed over for want of a ``state_space`` (its shape), or that ``state="env"`` cannot use."""
    name, has_space, defines = type(env).__name__, hasattr(env, "state_space"), _defines_state(env)
    if state == "env" and not (has_space and defines):
        lacks = " and no ".join(part for part, has in (("state()", defines), ("state_space", has_space)) if not has)
        raise ValueError(f'state="env" needs an env with state() and a state_space; {name} has no {lacks}')
    if state == "auto" and defines != has_space:
        raise ValueError(
            f"{name} defines state() but no state_space, so its state's shape is unknown: declare "
            "state_space (a Box), or pass state='concat' for the concatenated observations instead"
            if defines
            else f"{name} declares a state_space but no state() (PettingZoo's default raises): define "
            "state(), or pass state='concat' for the concatenated observations instead"
        )
    return state == "env" or (state == "auto" and has_space)


def _defines_state(env: Any) -> bool:
    """Whether the env or one of its wrappers implements ``state()``: not PettingZoo's default,
    which raises, nor a wrapper's, which only asks the env inside."""
    from pettingzoo.utils import conversions, wrappers
    from pettingzoo.utils.env import AECEnv, ParallelEnv

    passing_on = {
        ParallelEnv.state, AECEnv.state, wrappers.BaseParallelWrapper.state, wrappers.BaseWrapper.state,
        conversions.aec_to_parallel_wrapper.state, conversions.parallel_to_aec_wrapper.state,
        conversions.turn_based_aec_to_parallel_wrapper.state,
    }  # fmt: skip
    levels, level = [], env
    while level is not None and all(level is not seen for seen in levels):
        levels.append(level)
        level = getattr(level, "env", None) or getattr(level, "aec_env", None)  # the env a wrapper holds
    levels.append(getattr(env, "unwrapped", env))  # the innermost, for a wrapper that keeps it by another name
    return any(callable(m) and m not in passing_on for m in (getattr(type(lv), "state", None) for lv in levels))


def _require_boxes(obs_spaces: list[Any], act_spaces: list[Any], agents: list[str]) -> None:
    for agent, obs_space, act_space in zip(agents, obs_spaces, act_spaces):
        if not isinstance(obs_space, spaces.Box):
            raise TypeError(f"JointView needs Box observation spaces; {agent!r} has {obs_space}")
        if not isinstance(act_space, spaces.Box):
            raise TypeError(f"JointView needs Box (continuous) action spaces; {agent!r} has {act_space}")
        if not (np.isfinite(act_space.low).all() and np.isfinite(act_space.high).all()):
            raise ValueError(f"JointView needs bounded action spaces to rescale [-1, 1]; {agent!r} has {act_space}")


def _float32_box(low: np.ndarray, high: np.ndarray) -> spaces.Box:
    """A float32 Box; unbounded entries get the float32 extremes.

    Every finite float32 observation lies inside, and the bounds stay finite, which Gymnasium's
    checker asks of an observation space.
    """
    low = np.clip(np.asarray(low, dtype=np.float64), -FLOAT32_MAX, FLOAT32_MAX).astype(np.float32)
    high = np.clip(np.asarray(high, dtype=np.float64), -FLOAT32_MAX, FLOAT32_MAX).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def _padded_obs_box(obs_spaces: list[spaces.Box], width: int) -> spaces.Box:
    """Each agent's bounds, padded; a padded entry (always 0) gets its column's hull over agents."""
    low = np.full((len(obs_spaces), width), np.nan)
    high = np.full((len(obs_spaces), width), np.nan)
    for i, space in enumerate(obs_spaces):
        low[i, : space.low.size] = np.ravel(space.low)
        high[i, : space.high.size] = np.ravel(space.high)
    column_low = np.minimum(np.nanmin(low, axis=0), 0.0)
    column_high = np.maximum(np.nanmax(high, axis=0), 0.0)
    low = np.where(np.isnan(low), column_low, low)
    high = np.where(np.isnan(high), column_high, high)
    return _float32_box(low.reshape(-1), high.reshape(-1))


def _padded_action_bounds(act_spaces: list[spaces.Box], width: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """Per-entry lower bound and half range, so that ``low + (a + 1) * half_range`` rescales."""
    low = -np.ones((len(act_spaces), width))
    high = np.ones((len(act_spaces), width))
    for i, space in enumerate(act_spaces):
        low[i, : space.low.size] = np.ravel(space.low)
        high[i, : space.high.size] = np.ravel(space.high)
    identity = bool((low == -1.0).all() and (high == 1.0).all())
    return low, (high - low) / 2.0, identity
