"""Continuous Predator-Prey and Multi-Agent HalfCheetah, as PettingZoo and Gymnasium environments.

``import ccfpg_envs`` registers every id of :data:`ENV_IDS` with Gymnasium (the joint view an SB3
algorithm consumes) and with PettingZoo (the parallel and AEC envs).
"""

from ccfpg_envs.joint import JointView
from ccfpg_envs.mamujoco import MaMuJoCoEnv
from ccfpg_envs.predator_prey import PredatorPreyEnv
from ccfpg_envs.registration import ENV_IDS, make, make_parallel, register_envs
from ccfpg_envs.relay import RelayGame

__all__ = [
    "ENV_IDS",
    "JointView",
    "MaMuJoCoEnv",
    "PredatorPreyEnv",
    "RelayGame",
    "make",
    "make_parallel",
    "register_envs",
]
__version__ = "0.1.0"

register_envs()
