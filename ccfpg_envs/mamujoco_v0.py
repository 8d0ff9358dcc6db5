"""PettingZoo entry points of Multi-Agent MuJoCo, in PettingZoo's module convention.

>>> from ccfpg_envs import mamujoco_v0
>>> env = mamujoco_v0.parallel_env(agent_conf="2x3")            # the paper's observations
>>> env = mamujoco_v0.parallel_env(agent_conf="6x1", observation="library")
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import aec_wrapper_fn

from ccfpg_envs.mamujoco import MaMuJoCoEnv

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs: Any) -> MaMuJoCoEnv:
    """A MaMuJoCo task as a ``ParallelEnv``; keyword arguments as :class:`MaMuJoCoEnv`."""
    env = MaMuJoCoEnv(**kwargs)
    env.made_with = (__name__, dict(kwargs))  # lets a joint view find the registered id it is
    return env


raw_env = parallel_env
env = aec_wrapper_fn(parallel_env)
