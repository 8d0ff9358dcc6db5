"""FCMNet, the CCFPG paper's on-policy communication baseline (marmotlab/FCMNet), for SB3.

>>> from sb3_ccfpg.fcmnet import FCMNet
>>> model = FCMNet("PredatorPrey-6", seed=0)
>>> model.learn(total_timesteps=100_000)
"""

from sb3_ccfpg.fcmnet.buffers import FCMNetRolloutBuffer
from sb3_ccfpg.fcmnet.fcmnet import FCMNet
from sb3_ccfpg.fcmnet.network import FCMNetwork, MessageChannels, channel_orders
from sb3_ccfpg.fcmnet.policies import FCMNetPolicy

__all__ = ["FCMNet", "FCMNetPolicy", "FCMNetRolloutBuffer", "FCMNetwork", "MessageChannels", "channel_orders"]
