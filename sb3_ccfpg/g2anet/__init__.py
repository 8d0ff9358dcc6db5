"""G2ANet, the paper's baseline with communication among the critics."""

from sb3_ccfpg.g2anet.critic import G2ANetCritic
from sb3_ccfpg.g2anet.g2anet import G2ANet
from sb3_ccfpg.g2anet.policies import G2ANetPolicy, RecurrentG2ANetPolicy

__all__ = ["G2ANet", "G2ANetCritic", "G2ANetPolicy", "RecurrentG2ANetPolicy"]
