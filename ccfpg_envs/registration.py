"""The registered ids, with Gymnasium (joint views) and with PettingZoo (parallel and AEC envs).

Gymnasium 1.x no longer reads entry points from package metadata, so ``import ccfpg_envs``
registers everything, as gymnasium-robotics does.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import gymnasium
import pettingzoo

from ccfpg_envs.joint import JointView

#: id -> (PettingZoo module, default keyword arguments)
ENV_SPECS: dict[str, tuple[str, dict[str, Any]]] = {
    "PredatorPrey-3": ("ccfpg_envs.predator_prey_v0", {"n_predators": 3}),
    "PredatorPrey-6": ("ccfpg_envs.predator_prey_v0", {"n_predators": 6}),
    "PredatorPrey-9": ("ccfpg_envs.predator_prey_v0", {"n_predators": 9}),
    "PredatorPrey-12": ("ccfpg_envs.predator_prey_v0", {"n_predators": 12}),
    "MultiAgentHalfCheetah-2x3": ("ccfpg_envs.mamujoco_v0", {"scenario": "HalfCheetah", "agent_conf": "2x3"}),
    "MultiAgentHalfCheetah-6x1": ("ccfpg_envs.mamujoco_v0", {"scenario": "HalfCheetah", "agent_conf": "6x1"}),
}
ENV_IDS: tuple[str, ...] = tuple(ENV_SPECS)
#: keyword arguments that configure the joint view rather than the env under it
JOINT_VIEW_KWARGS = ("team_reward", "state")


def make_parallel(env_id: str, **kwargs: Any) -> pettingzoo.ParallelEnv:
    """Make the PettingZoo ``ParallelEnv`` of a registered id.

    :param env_id: one of :data:`ENV_IDS`
    :param kwargs: override the id's defaults (``view_radius=1.0``, ``observation="library"``...)
    """
    _spec(env_id)
    return pettingzoo.make("parallel", env_id, **kwargs)


def make(env_id: str, **kwargs: Any) -> JointView:
    """Make the joint Gymnasium view of a registered id (what ``gymnasium.make`` returns, unwrapped).

    Its ``spec`` is the registered one with these ``kwargs``, as ``gymnasium.make`` sets it, so
    ``gymnasium.make(view.spec)`` makes the same env again. The episode limit is the env's own
    argument (``max_cycles``, as PettingZoo's MPE), so the spec's ``max_episode_steps`` stays
    ``None`` (a ``TimeLimit`` of its own would cut an episode whose ``max_cycles`` was raised).

    :param env_id: one of :data:`ENV_IDS`
    :param kwargs: ``team_reward``/``state`` for the view, everything else for the env
    """
    _spec(env_id)
    view_kwargs = {k: kwargs.pop(k) for k in JOINT_VIEW_KWARGS if k in kwargs}
    return JointView(make_parallel(env_id, **kwargs), **view_kwargs)  # it finds its id and spec itself


def identify(par_env: Any) -> tuple[str, dict[str, Any]] | None:
    """The registered id a PettingZoo env of this package was made as (by ``pettingzoo.make``,
    :func:`make_parallel` or a ``*_v0`` module), with the keyword arguments it got beyond the id's
    own; ``None`` for any other env.

    >>> identify(predator_prey_v0.parallel_env(n_predators=6, max_cycles=10))
    ('PredatorPrey-6', {'max_cycles': 10})
    """
    module, kwargs = getattr(par_env, "made_with", (None, {}))
    parameters = inspect.signature(type(par_env).__init__).parameters
    for env_id, (id_module, defaults) in ENV_SPECS.items():
        given = {name: kwargs.get(name, parameters[name].default) for name in defaults if name in parameters}
        if id_module == module and given == defaults:
            return env_id, {k: v for k, v in kwargs.items() if k not in defaults and k != "render_mode"}
    return None


def spec_of(env_id: str, kwargs: dict[str, Any]) -> gymnasium.envs.registration.EnvSpec:
    """The Gymnasium spec of ``env_id`` made with ``kwargs``, as ``gymnasium.make`` records it."""
    return dataclasses.replace(gymnasium.spec(env_id), kwargs={"env_id": env_id, **kwargs})


def _spec(env_id: str) -> tuple[str, dict[str, Any]]:
    if env_id not in ENV_SPECS:
        raise ValueError(f"unknown env id {env_id!r}; registered ids are {list(ENV_IDS)}")
    return ENV_SPECS[env_id]


def register_envs() -> None:
    """Register every id with Gymnasium and PettingZoo (idempotent)."""
    for env_id, (module, defaults) in ENV_SPECS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="ccfpg_envs.registration:make", kwargs={"env_id": env_id})
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, entry_point=f"{module}:parallel_env", kwargs=dict(defaults))
            pettingzoo.register("aec", env_id, entry_point=f"{module}:env", kwargs=dict(defaults))
