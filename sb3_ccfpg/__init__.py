"""CCFPG (Continuous Communication with Factorized Policy Gradients) for Stable-Baselines3.

>>> from sb3_ccfpg import CCFPG, FACMAC, FCMNet, G2ANet
>>> model = CCFPG("MultiAgentHalfCheetah-6x1", verbose=1, seed=0)
>>> model.learn(total_timesteps=200_000)

Every algorithm by name (what ``ccfpg train --algo`` and the tuner offer) is in
:mod:`sb3_ccfpg.registry`: ``registry.get("ccfpg-concat").make(env)``, ``registry.load(path)``.
"""

import sys

from sb3_ccfpg import registry
from sb3_ccfpg.ccfpg import policies as _policies
from sb3_ccfpg.ccfpg.ccfpg import CCFPG
from sb3_ccfpg.ccfpg.facmac import FACMAC
from sb3_ccfpg.ccfpg.policies import CCFPGPolicy, Communication
from sb3_ccfpg.ccfpg.presets import preset_for, preset_ids
from sb3_ccfpg.common import buffers as _buffers
from sb3_ccfpg.common.buffers import CommReplayBuffer
from sb3_ccfpg.experiment.evaluation import PaperEvaluation, eval_interval, greedy_returns
from sb3_ccfpg.fcmnet import FCMNet
from sb3_ccfpg.g2anet import G2ANet

# SB3 pickles a model's policy and replay-buffer classes by module path: models saved before the
# algorithms had folders of their own name these two, which are now where they moved to.
sys.modules.setdefault("sb3_ccfpg.policies", _policies)
sys.modules.setdefault("sb3_ccfpg.buffers", _buffers)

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
