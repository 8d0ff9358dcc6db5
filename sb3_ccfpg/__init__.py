"""CCFPG (Continuous Communication with Factorized Policy Gradients) for Stable-Baselines3.

>>> from sb3_ccfpg import CCFPG, FACMAC, FCMNet, G2ANet
>>> model = CCFPG("MultiAgentHalfCheetah-6x1", verbose=1, seed=0)
>>> model.learn(total_timesteps=200_000)

Every algorithm by name (what ``ccfpg train --algo`` and the tuner offer) is in
:mod:`sb3_ccfpg.registry`: ``registry.get("ccfpg-concat").make(env)``, ``registry.load(path)``.
"""

from sb3_ccfpg import registry
from sb3_ccfpg.buffers import CommReplayBuffer
from sb3_ccfpg.ccfpg import CCFPG
from sb3_ccfpg.evaluation import PaperEvaluation, eval_interval, greedy_returns
from sb3_ccfpg.facmac import FACMAC
from sb3_ccfpg.fcmnet import FCMNet
from sb3_ccfpg.g2anet import G2ANet
from sb3_ccfpg.policies import CCFPGPolicy, Communication
from sb3_ccfpg.presets import preset_for, preset_ids

__all__ = [
    "CCFPG",
    "FACMAC",
    "CCFPGPolicy",
    "CommReplayBuffer",
    "Communication",
    "FCMNet",
    "G2ANet",
    "PaperEvaluation",
    "eval_interval",
    "greedy_returns",
    "preset_for",
    "preset_ids",
    "registry",
]
__version__ = "0.1.0"
