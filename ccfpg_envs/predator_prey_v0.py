"""PettingZoo entry points of Continuous Predator-Prey, in PettingZoo's module convention.

>>> from ccfpg_envs import predator_prey_v0
>>> env = predator_prey_v0.parallel_env(n_predators=6)   # ParallelEnv
>>> aec = predator_prey_v0.env(n_predators=6)            # AEC, order-enforced
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import aec_wrapper_fn

from ccfpg_envs.predator_prey import PredatorPreyEnv

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs: Any) -> PredatorPreyEnv:
    """Continuous Predator-Prey as a ``ParallelEnv``; keyword arguments as :class:`PredatorPreyEnv`."""
    env = PredatorPreyEnv(**kwargs)
    env.made_with = (__name__, dict(kwargs))  # lets a joint view find the registered id it is
    return env


raw_env = parallel_env
env = aec_wrapper_fn(parallel_env)
