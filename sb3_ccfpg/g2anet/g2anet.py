"""G2ANet as the paper uses it: "the critics of agents are communicated through a graph neural
network", with FACMAC's actors, networks of FACMAC's size, Adam and the same learning rates."""

from __future__ import annotations

from typing import Any, ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_ccfpg.ccfpg.facmac import FACMAC
from sb3_ccfpg.common import hyperparameters
from sb3_ccfpg.g2anet.policies import G2ANetPolicy, RecurrentG2ANetPolicy, _G2ANetCritics

#: G2ANet's own hyperparameters and their defaults (the attention width of the issue and of the
#: public network; the straight-through temperature chosen in :class:`~sb3_ccfpg.g2anet.critic.G2ANetCritic`)
G2ANET_DEFAULTS = {"critic_attention_dim": 32, "gumbel_temperature": 1.0}


class G2ANet(FACMAC):
    """G2ANet (Liu et al., AAAI 2020) in its critic form (GA-AC), the paper's baseline with
    communication among the critics: FACMAC's deterministic actors act on their own observations
    (no messages at execution); each agent's critic ``Q_i`` attends to the other agents'
    ``(o_j, a_j)`` through a hard then a soft attention (:class:`~sb3_ccfpg.g2anet.critic.G2ANetCritic`).

    The ``Q_i`` are mixed by QMIX (``mixer="vdn"``: summed), and trained with FACMAC's losses,
    presets and recipes, as the paper trains every method in its comparison; G2ANet's own paper
    trains one critic per agent on the team reward instead, which a mixer that sums (VDN) comes
    closest to here.

    :param critic_attention_dim: d, the width of the critic's attention (32)
    :param gumbel_temperature: the temperature of the hard attention's straight-through gradient (1)
    :param kwargs: as :class:`~sb3_ccfpg.FACMAC`
    """

    without_messages: ClassVar[str] = (
        "sends no messages between actors (its critics' attention width is critic_attention_dim)"
    )
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "CCFPGPolicy": G2ANetPolicy,  # the name the presets give MLP actors
        "MlpPolicy": G2ANetPolicy,
        "MultiInputPolicy": G2ANetPolicy,
        "G2ANetPolicy": G2ANetPolicy,
        "RecurrentPolicy": RecurrentG2ANetPolicy,
    }

    def __init__(
        self,
        env: Any,
        policy: Any = None,
        critic_attention_dim: int | None = None,
        gumbel_temperature: float | None = None,
        **kwargs: Any,
    ):
        given = hyperparameters.plain_all(
            {"critic_attention_dim": critic_attention_dim, "gumbel_temperature": gumbel_temperature}
        )
        hyperparameters.check_all(given)
        own = {name: G2ANET_DEFAULTS[name] if value is None else value for name, value in given.items()}
        self.critic_attention_dim, self.gumbel_temperature = own["critic_attention_dim"], own["gumbel_temperature"]
        if isinstance(policy, type) and not issubclass(policy, _G2ANetCritics):
            names = list(self.policy_aliases)
            raise TypeError(f"G2ANet needs a policy with G2ANet's critics, got {policy.__name__}; use one of {names}")
        super().__init__(env, policy, **kwargs)
        self.hyperparameters = {**self.hyperparameters, **own}

    def _policy_kwargs(self, env: Any, hp: dict[str, Any], user: dict[str, Any]) -> dict[str, Any]:
        own = {"critic_attention_dim": self.critic_attention_dim, "gumbel_temperature": self.gumbel_temperature}
        return {**own, **super()._policy_kwargs(env, hp, user)}
