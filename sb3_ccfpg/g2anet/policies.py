"""G2ANet's policies: FACMAC's actors (MLP or recurrent, no messages) with G2ANet's critics."""

from __future__ import annotations

from typing import Any

from torch import nn

from sb3_ccfpg.ccfpg.policies import CCFPGPolicy, RecurrentCCFPGPolicy
from sb3_ccfpg.g2anet.critic import G2ANetCritic


class _G2ANetCritics:
    """What G2ANet changes in a FACMAC policy: every critic (twin included) is a :class:`G2ANetCritic`.

    :param critic_attention_dim: d, the width of the critic's hard and soft attention
    :param gumbel_temperature: the temperature of the hard attention's straight-through gradient
    """

    def __init__(self, *args: Any, critic_attention_dim: int = 32, gumbel_temperature: float = 1.0, **kwargs: Any):
        # set before the parent builds the networks, which reads them in _make_critic
        self.critic_attention_dim, self.gumbel_temperature = critic_attention_dim, gumbel_temperature
        super().__init__(*args, **kwargs)
        names = [name for name in ("critic", "critic_2") if name in self.target]
        self._g2anet_critics = [*(getattr(self, name) for name in names), *(self.target[name] for name in names)]

    def set_training_mode(self, mode: bool) -> None:
        # The critics sample the hard attention in training mode only, and they are the only
        # modules whose mode matters: switch them, not the whole tree (SB3 calls this every step).
        super().set_training_mode(mode)
        for critic in self._g2anet_critics:
            critic.train(mode)

    def _make_critic(self, in_features: int) -> nn.Module:
        return G2ANetCritic(
            self.n_agents,
            in_features,
            self.net_arch["critic"],
            self.share_parameters,
            self.critic_layer_norm,
            self.critic_attention_dim,
            self.gumbel_temperature,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            **super()._get_constructor_parameters(),
            "critic_attention_dim": self.critic_attention_dim,
            "gumbel_temperature": self.gumbel_temperature,
        }


class G2ANetPolicy(_G2ANetCritics, CCFPGPolicy):
    """FACMAC's MLP actors ``a_i = pi_i(o_i)`` and G2ANet's critics, mixed by QMIX (or VDN)."""


class RecurrentG2ANetPolicy(_G2ANetCritics, RecurrentCCFPGPolicy):
    """FACMAC's recurrent actors (a GRU over ``tau_i``) and G2ANet's critics, mixed by QMIX (or VDN)."""
