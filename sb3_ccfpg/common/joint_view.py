"""The joint view every algorithm trains on, and what they read of it: a PettingZoo ParallelEnv
wrapped in ``ccfpg_envs.JointView`` (Dict observation ``obs``/``state``, Box action ``(N, a_max)``,
the team reward), or a registered id, a joint-view Gymnasium env or a VecEnv of them."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv


def joint_view_dims(
    observation_space: spaces.Space, action_space: spaces.Space, algorithm: str = "CCFPG"
) -> tuple[int, int, int, int]:
    """``(N, d, a_max, S)`` of a joint view's spaces, or an error saying what ``algorithm`` needs."""
    needs = (
        f"{algorithm} needs a multi-agent joint view: a Dict observation with 'obs' (the N agents' observations, "
        "zero-padded and flattened) and 'state', and a Box action of shape (N, a_max); wrap a PettingZoo "
        "ParallelEnv with ccfpg_envs.JointView"
    )
    if not isinstance(observation_space, spaces.Dict) or not {"obs", "state"} <= set(observation_space.spaces):
        raise TypeError(f"{needs}; got observation space {observation_space}")
    if not all(isinstance(observation_space[k], spaces.Box) for k in ("obs", "state")):
        raise TypeError(f"{needs}; 'obs' and 'state' must be Box spaces, got {observation_space}")
    if not isinstance(action_space, spaces.Box):
        raise TypeError(f"{algorithm} needs continuous (Box) actions; got {action_space}")
    if len(action_space.shape) != 2:
        raise TypeError(f"{needs}; got action space of shape {action_space.shape}")
    n_agents, action_width = action_space.shape
    if n_agents < 2:
        raise ValueError(f"{algorithm} needs at least 2 agents, a team to communicate in; this env has {n_agents}")
    obs_size = int(np.prod(observation_space["obs"].shape))
    if obs_size % n_agents:
        raise TypeError(f"{needs}; 'obs' has {obs_size} entries, not a multiple of N = {n_agents}")
    return n_agents, obs_size // n_agents, action_width, int(np.prod(observation_space["state"].shape))


def as_joint_env(env: Any, algorithm: str = "CCFPG") -> tuple[Any, str | None]:
    """The env as SB3 should receive it, and the id whose preset applies (if any); an env that is
    no joint view fails with what ``algorithm`` needs."""
    if env is None:
        return None, None
    if isinstance(env, str):
        if env.endswith("Policy"):  # SB3's order, TD3("MlpPolicy", env)
            raise ValueError(
                f"{env!r} is a policy's name given as the env: {algorithm} takes the env first, "
                f"{algorithm}(env, policy={env!r}), where SB3's algorithms take the policy first"
            )
        import ccfpg_envs  # noqa: F401  (registers the package's ids with Gymnasium)

        env_id = env.split(":")[-1]
        env = gymnasium.make(env)
    else:
        if is_parallel_env(env):
            from ccfpg_envs import JointView

            env = JointView(env)  # which knows the id of a PettingZoo env of ccfpg_envs
        env_id = registered_id(env)
    joint_view_dims(env.observation_space, env.action_space, algorithm)
    return env, env_id


def check_observation(observation: Any, space: gymnasium.spaces.Dict) -> None:
    """A joint-view observation, one or a batch, or an error saying what ``predict`` expects."""
    expected = (
        f"predict expects a joint-view observation: a dict with 'obs' of shape {space['obs'].shape} and 'state' of "
        f"shape {space['state'].shape}, or a batch of them (a leading n_envs axis), as the env's reset and step give"
    )
    if not isinstance(observation, dict) or set(observation) != {"obs", "state"}:
        got = f"a dict with keys {sorted(observation)}" if isinstance(observation, dict) else type(observation).__name__
        shape = getattr(observation, "shape", None)
        raise ValueError(f"{expected}; got {got}" + (f" of shape {shape}" if shape is not None else ""))
    for key in ("obs", "state"):
        shape, want = np.shape(observation[key]), space[key].shape
        if tuple(shape[-len(want) :]) != want or len(shape) not in (len(want), len(want) + 1):
            raise ValueError(f"{expected}; got '{key}' of shape {shape}")


def registered_id(env: Any) -> str | None:
    """The registered id an env was made from (a VecEnv's first env's), if any."""
    try:
        if isinstance(env, VecEnv):
            ids = env.get_attr("registered_id")
            spec = env.get_attr("spec")[0]
            return ids[0] or (spec.id if spec is not None else None)
        spec = getattr(env, "spec", None)
        if spec is not None:
            return spec.id
        return env.get_wrapper_attr("registered_id") if isinstance(env, gymnasium.Env) else None
    except AttributeError:
        return None


def registered_kwargs(env: Any) -> dict[str, Any] | None:
    """The keyword arguments a registered id's env was made with (``max_cycles=10``, ...), as its
    spec holds them, but how it renders (``{}``: the id's defaults; ``None``: no spec, an env made
    by hand)."""
    try:
        spec = env.get_attr("spec")[0] if isinstance(env, VecEnv) else getattr(env, "spec", None)
    except AttributeError:
        return None
    if spec is None:
        return None
    return {name: value for name, value in spec.kwargs.items() if name not in ("env_id", "render_mode")}


def is_parallel_env(env: Any) -> bool:
    return not isinstance(env, (gymnasium.Env, VecEnv)) and hasattr(env, "possible_agents")


def max_episode_steps(env: Any) -> int:
    """The longest episode of a joint view (its env's ``max_cycles``), for the episode buffer."""
    try:
        steps = (
            env.get_attr("max_episode_steps")
            if isinstance(env, VecEnv)
            else [env.get_wrapper_attr("max_episode_steps")]
        )
    except AttributeError:
        steps = [None]
    if None in steps:
        raise ValueError(
            "the recurrent policy stores whole episodes and needs the env's longest episode: give the joint "
            "view's env a max_cycles attribute, or use policy='CCFPGPolicy'"
        )
    return int(max(steps))


def action_dims(env: Any) -> list[int] | None:
    """Each agent's real action width, from a ``JointView`` (None: every entry is real)."""
    if env is None:
        return None
    try:
        dims = env.get_attr("action_dims")[0] if isinstance(env, VecEnv) else env.get_wrapper_attr("action_dims")
    except AttributeError:
        return None
    return list(dims)
