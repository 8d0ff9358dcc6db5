"""FACMAC: CCFPG's machinery with communication off (factorised critics, QMIX, shared actors)."""

from __future__ import annotations

from typing import Any, ClassVar

from sb3_ccfpg.ccfpg.ccfpg import CCFPG

#: CCFPG's arguments that FACMAC does not have (``sb3_ccfpg.registry`` lists them as absent)
COMMUNICATION_ARGS = frozenset(
    {
        "aggregator",
        "message_dim",
        "attention_dim",
        "comm_lr",
        "comm_adam_eps",
        "attention_init_gain",
        "attention_score",
        "attention_score_l2",
        "message_noise_std",
        "zero_init_messages",
        "recompute_messages",
    }
)


class FACMAC(CCFPG):
    """FACMAC (Peng et al.), the paper's baseline: CCFPG without messages.

    Takes CCFPG's arguments except the communication ones; the presets are CCFPG's.
    """

    #: what the error for a communication argument says this algorithm lacks (after its name)
    without_messages: ClassVar[str] = "has no communication"

    def __init__(self, env: Any, policy: Any = None, **kwargs: Any):
        given = sorted(name for name in COMMUNICATION_ARGS if kwargs.get(name) is not None)
        if given:
            raise TypeError(
                f"{type(self).__name__} {self.without_messages}, so {given} do not apply; use CCFPG for messages"
            )
        super().__init__(env, policy, aggregator="none", **kwargs)

    @staticmethod
    def _aggregators() -> tuple[str, ...]:
        return ("none",)
