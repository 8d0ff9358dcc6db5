"""CCFPG and FACMAC: one family (FACMAC is CCFPG's machinery without messages), their policies,
networks and per-task presets."""

from sb3_ccfpg.ccfpg.ccfpg import CCFPG
from sb3_ccfpg.ccfpg.facmac import FACMAC
from sb3_ccfpg.ccfpg.policies import CCFPGPolicy, Communication, RecurrentCCFPGPolicy

__all__ = ["CCFPG", "FACMAC", "CCFPGPolicy", "Communication", "RecurrentCCFPGPolicy"]
