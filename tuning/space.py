"""The search space of ``tuning/search.py``: what Optuna varies, and over which ranges.

Every name is an argument of the algorithms of ``sb3_ccfpg.registry`` (so the best trial's
parameters are a YAML that ``CCFPG(..., **params)`` and ``ccfpg train --config`` accept); what an
algorithm does not have (its registry entry's ``absent``: FACMAC has no message dimension) is
never searched for it, nor a name only another algorithm has (G2ANet's ``critic_attention_dim``).
The default space is the paper's hand-tuned quantities (section 5.3): the message dimension D and
the three learning rates (FCMNet, which has neither: ``ON_POLICY_DEFAULT``). ``OPTIONAL`` holds
what ``--tune`` can add. A YAML file (``--space space.yaml``) edits either::

    message_dim: {type: int, low: 1, high: 12}
    actor_lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
    batch_size: {type: categorical, choices: [16, 32, 64]}
    comm_lr: null            # not searched: the preset's value is used
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import optuna

from sb3_ccfpg.ccfpg.presets import recipe_names


@dataclass(frozen=True)
class Param:
    """One searched argument: ``int``/``float`` over [low, high] (``log`` for log-uniform) or
    ``categorical`` over ``choices``."""

    type: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.type not in ("int", "float", "categorical"):
            raise ValueError(f"type must be int, float or categorical, got {self.type!r}")
        if self.type == "categorical":
            if not self.choices:
                raise ValueError("a categorical parameter needs a non-empty list of choices")
        elif self.low is None or self.high is None or not self.low <= self.high:
            raise ValueError(f"an {self.type} parameter needs low <= high, got low={self.low} high={self.high}")
        elif self.log and self.low <= 0:
            raise ValueError(f"a log-uniform parameter needs low > 0, got {self.low}")

    def suggest(self, trial: optuna.Trial, name: str) -> Any:
        if self.type == "int":
            return trial.suggest_int(name, int(self.low), int(self.high), log=self.log)
        if self.type == "float":
            return trial.suggest_float(name, float(self.low), float(self.high), log=self.log)
        return trial.suggest_categorical(name, list(self.choices))

    def check_rule(self, name: str) -> None:
        """Raise ``ValueError`` unless every value it can draw passes ``name``'s rule (the one the
        constructor applies): a range's ends (each rule is an interval), or each choice."""
        from sb3_ccfpg.common import hyperparameters

        cast = {"int": int, "float": float}.get(self.type)
        for value in list(self.choices) if cast is None else [cast(self.low), cast(self.high)]:
            try:
                hyperparameters.check(name, value)
            except ValueError as error:
                raise ValueError(f"--space {name}: it can draw {value!r}, but {error}") from None

    def to_dict(self) -> dict[str, Any]:
        if self.type == "categorical":
            return {"type": "categorical", "choices": list(self.choices)}
        return {"type": self.type, "low": self.low, "high": self.high, "log": self.log}


LEARNING_RATE = Param("float", 1e-4, 3e-2, log=True)  # brackets both presets: 1e-3 (MuJoCo), 1e-2 (predator-prey)

#: searched by default: D (the paper's Figures 7/8 go from 1 to 8) and the learning rates
DEFAULT = {
    "message_dim": Param("int", 1, 8),
    "actor_lr": LEARNING_RATE,
    "critic_lr": LEARNING_RATE,
    "comm_lr": LEARNING_RATE,
}

#: searched by default for the on-policy FCMNet, which the paper trains with its authors' settings
#: (no hand-tuned quantities to search): PPO's step size and entropy bonus, around the authors' values
ON_POLICY_DEFAULT = {
    "learning_rate": Param("float", 3e-5, 3e-3, log=True),
    "ent_coef": Param("float", 1e-4, 5e-2, log=True),
}

#: added by ``--tune NAME[,NAME]``; batch sizes count episodes under the recurrent setup
OPTIONAL = {
    "tau": Param("float", 1e-3, 5e-2, log=True),
    "action_noise_std": Param("float", 0.05, 0.5),
    "action_noise_correlation": Param("float", 0.0, 0.95),
    "param_noise_distance": Param("float", 0.0, 2.0),  # 2: the width of the action range [-1, 1]
    "attention_dim": Param("categorical", choices=(8, 16, 32, 64)),
    "batch_size": Param("categorical", choices=(64, 100, 256)),
    # the recipes' ingredients (sb3_ccfpg/ccfpg/presets.yml): how the networks are trained
    # every recipe of presets.yml, read from it; a study that tuned it before a recipe
    # was added cannot be resumed with the new one among the choices (Optuna's categorical is fixed)
    "recipe": Param("categorical", choices=tuple(recipe_names())),
    "pre_tanh_l2": Param("float", 1e-4, 1e-1, log=True),
    "action_l2": Param("float", 1e-4, 1e-1, log=True),
    # brackets the ablation's weights: from 1e-3 the attention stays uniform on PredatorPrey-6
    "attention_score_l2": Param("float", 1e-6, 1e-2, log=True),
    "adam_eps": Param("float", 1e-8, 1e-2, log=True),
    "comm_adam_eps": Param("float", 1e-8, 1e-2, log=True),
    "critic_adam_eps": Param("float", 1e-8, 1e-2, log=True),
    "mixer_state_norm": Param("categorical", choices=(False, True)),
    "attention_init_gain": Param("float", 0.5, 4.0, log=True),
    "attention_score": Param("categorical", choices=("elementwise", "dot")),
    "critic_layer_norm": Param("categorical", choices=(False, True)),
    "critic_state": Param("categorical", choices=(False, True)),
    "zero_init_messages": Param("categorical", choices=(False, True)),
    "recompute_messages": Param("categorical", choices=(False, True)),
    "n_critics": Param("categorical", choices=(1, 2)),
    "policy_delay": Param("categorical", choices=(1, 2, 3)),
    "target_noise": Param("float", 0.0, 0.3),
    "target_noise_clip": Param("float", 0.1, 1.0),
    "max_grad_norm": Param("float", 0.05, 50.0, log=True),  # brackets FACMAC's 0.5 and FCMNet's 20
    # G2ANet's critic (refused for the algorithms that have none)
    "critic_attention_dim": Param("categorical", choices=(16, 32, 64)),
    "gumbel_temperature": Param("float", 0.1, 2.0, log=True),
    # FCMNet's PPO
    "clip_range": Param("float", 0.1, 0.3),
    "gae_lambda": Param("float", 0.9, 0.99),
    "n_steps": Param("categorical", choices=(128, 256, 512)),
}
EPISODE_BATCH_SIZES = Param("categorical", choices=(16, 32, 64))


def build(
    algo: str,
    recurrent: bool,
    tune: list[str] | None = None,
    overrides: dict[str, Any] | None = None,
    fixed: dict[str, Any] | None = None,
) -> dict[str, Param]:
    """The space for one study.

    :param algo: a registered algorithm (``sb3_ccfpg.registry.names()``); what it does not have is dropped
    :param recurrent: whether the task trains on episodes (batch sizes then count episodes)
    :param tune: names from ``OPTIONAL`` to search as well
    :param overrides: a ``--space`` YAML mapping: a name to a parameter spec, or to ``None`` to drop it
    :param fixed: ``--set`` values, which are not searched
    """
    optional = {**OPTIONAL, **({"batch_size": EPISODE_BATCH_SIZES} if recurrent else {})}
    unknown = sorted(set(tune or ()) - set(optional))
    if unknown:
        raise ValueError(f"--tune: unknown parameters {unknown}; choose from {sorted(optional)}")
    space = {**DEFAULT, **ON_POLICY_DEFAULT, **{name: optional[name] for name in tune or ()}}
    for name, spec in (overrides or {}).items():
        if spec is None:
            space.pop(name, None)
        elif isinstance(spec, dict):
            try:
                space[name] = Param(**{k: _yaml_value(k, v) for k, v in spec.items()})
            except TypeError as error:
                raise ValueError(f"--space {name}: {error}; expected keys type, low, high, log, choices") from None
        else:
            raise ValueError(f"--space {name}: expected a mapping like {{type: int, low: 1, high: 8}} or null")
    from sb3_ccfpg import registry

    unknown = sorted(set(space) - set().union(*(a.arguments for a in registry.algorithms())))
    if unknown:
        raise ValueError(f"--space: no registered algorithm has {unknown}")
    spec = registry.get(algo)  # one space file serves every algorithm: what this one lacks is left out
    chosen = {name: param for name, param in space.items() if name in spec.arguments and name not in (fixed or {})}
    for name, param in chosen.items():  # before a study exists: its space cannot change afterwards
        param.check_rule(name)
    return chosen


def _yaml_value(key: str, value: Any) -> Any:
    if key == "choices":
        return tuple(value)
    if key in ("low", "high") and isinstance(value, str):
        return float(value)  # YAML 1.1 reads 1e-4 as a string
    return value


def suggest(trial: optuna.Trial, space: dict[str, Param]) -> dict[str, Any]:
    """One point of ``space``, as keyword arguments of the algorithm."""
    return {name: param.suggest(trial, name) for name, param in space.items()}
