"""What every hyperparameter accepts, checked in one place before anything trains.

The constructor of :class:`~sb3_ccfpg.CCFPG` checks every resolved value (an explicit argument, a
preset's or a recipe's), ``ccfpg train --set`` and ``--config`` and the tuner's ``--set`` check
theirs before a run folder or a study exists: a bad value fails at once with a message that names
the argument and what it accepts, instead of deep inside the first update.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

Check = Callable[[Any], bool]


#: what counts as an integer and as a number: Python's and numpy's (a seed or a grid value drawn
#: with numpy), never a bool
INTEGERS = (int, np.integer)
NUMBERS = (int, float, np.integer, np.floating)


def _integer(low: int, high: float = math.inf) -> tuple[Check, str]:
    bounds = f">= {low}" if high == math.inf else f"in [{low}, {high}]"
    return (lambda v: isinstance(v, INTEGERS) and not isinstance(v, bool) and low <= v <= high), f"an integer {bounds}"


def _gradient_steps() -> tuple[Check, str]:
    steps, _ = _integer(0)
    return (lambda v: steps(v) or (isinstance(v, INTEGERS) and v == -1)), (
        "an integer >= 0, or -1 (as many as the env steps collected since the last update, as SB3)"
    )


def _number(low: float, high: float = math.inf, low_open: bool = False, high_open: bool = False) -> tuple[Check, str]:
    def check(v: Any) -> bool:
        if isinstance(v, bool) or not isinstance(v, NUMBERS) or not math.isfinite(v):
            return False
        return (v > low if low_open else v >= low) and (v < high if high_open else v <= high)

    if high == math.inf:
        return check, f"a number {'>' if low_open else '>='} {low:g}"
    return check, f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _schedulable(low_open: bool) -> tuple[Check, str]:
    number, accepted = _number(0.0, low_open=low_open)
    return (lambda v: callable(v) or number(v)), f"{accepted} or a schedule (a callable of the progress left)"


def _rate() -> tuple[Check, str]:
    # 0 is allowed: a component that does not learn (a control in benchmarks and tests)
    return _schedulable(low_open=False)


def _one_of(*allowed: Any) -> tuple[Check, str]:
    return (lambda v: not isinstance(v, bool) and v in allowed), f"one of {list(allowed)}"


def _boolean() -> tuple[Check, str]:
    return (lambda v: isinstance(v, bool)), "true or false"


def _train_freq() -> tuple[Check, str]:
    steps, _ = _integer(1)

    def check(v: Any) -> bool:
        if isinstance(v, (tuple, list)):
            return len(v) == 2 and steps(v[0]) and v[1] in ("step", "episode")
        return steps(v)

    return check, 'an integer >= 1 or a pair [n, "step" | "episode"]'


def _net_arch() -> tuple[Check, str]:
    def widths(v: Any) -> bool:
        return isinstance(v, (list, tuple)) and all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in v)

    def check(v: Any) -> bool:
        return isinstance(v, dict) and set(v) <= {"actor", "critic", "encoder"} and all(map(widths, v.values()))

    return check, "a mapping of actor, critic and encoder to lists of layer widths (integers >= 1)"


def _policy() -> tuple[Check, str]:
    return (lambda v: isinstance(v, (str, type))), "a policy name or class"


def _attention_score() -> tuple[Check, str]:
    from sb3_ccfpg.common.aggregator import ATTENTION_SCORES

    return _one_of(*ATTENTION_SCORES)


def _action_noise() -> tuple[Check, str]:
    from stable_baselines3.common.noise import ActionNoise

    return (lambda v: v is None or v == "default" or isinstance(v, ActionNoise)), (
        '"default" (Gaussian, action_noise_std), null (none) or an SB3 ActionNoise'
    )


def _recipe() -> tuple[Check, str]:
    from sb3_ccfpg.ccfpg.presets import recipe_names

    names = recipe_names()
    return (lambda v: v in names), f"one of {names}"


#: name -> (check, what it accepts); every hyperparameter of a preset and of the constructor
SPEC: dict[str, tuple[Check, str]] = {
    "policy": _policy(),
    "gamma": _number(0.0, 1.0),
    "tau": _number(0.0, 1.0, low_open=True),
    "actor_lr": _rate(),
    "critic_lr": _rate(),
    "comm_lr": _rate(),
    "batch_size": _integer(1),
    "buffer_size": _integer(1),
    "learning_starts": _integer(0),
    "warmup_steps": _integer(0),
    "train_freq": _train_freq(),
    "gradient_steps": _gradient_steps(),
    "message_dim": _integer(1),
    "attention_dim": _integer(1),
    "action_noise": _action_noise(),
    "action_noise_std": _number(0.0),
    "action_noise_correlation": _number(0.0, 1.0, high_open=True),
    "param_noise_distance": _number(0.0),
    "message_noise_std": _number(0.0),
    "net_arch": _net_arch(),
    "rnn_hidden_dim": _integer(1),
    "mixer_embed_dim": _integer(1),
    "hypernet_layers": _one_of(1, 2),
    "action_l2": _number(0.0),
    "pre_tanh_l2": _number(0.0),
    "attention_score_l2": _number(0.0),
    "adam_eps": _number(0.0, low_open=True),
    "comm_adam_eps": _number(0.0),
    "critic_adam_eps": _number(0.0),
    "attention_init_gain": _number(0.0, low_open=True),
    "attention_score": _attention_score(),
    "max_grad_norm": _number(0.0, low_open=True),
    "critic_layer_norm": _boolean(),
    "critic_state": _boolean(),
    "zero_init_messages": _boolean(),
    "recompute_messages": _boolean(),
    "n_critics": _one_of(1, 2),
    "mixer_state_norm": _boolean(),
    "policy_delay": _integer(1),
    "target_noise": _number(0.0),
    "target_noise_clip": _number(0.0, low_open=True),
    # FCMNet's (the on-policy baseline; None, where it takes one, means its default and is not checked)
    "learning_rate": _rate(),
    "n_steps": _integer(1),
    "n_epochs": _integer(1),
    "gae_lambda": _number(0.0, 1.0),
    "clip_range": _schedulable(low_open=True),
    "clip_range_vf": _schedulable(low_open=True),
    "normalize_advantage": _boolean(),
    "ent_coef": _number(0.0),
    "vf_coef": _number(0.0),
    "n_channels": _integer(1),
    "channel_dim": _integer(1),
    "encoder_dim": _integer(1),
    "critic_encoder_dim": _integer(1),
    "memory_dim": _integer(1),
    "log_std_init": (_number(-math.inf)[0], "a finite number"),
    "critic_attention_dim": _integer(1),  # G2ANet's
    "gumbel_temperature": _number(0.0, low_open=True),
    "n_threads": _integer(1),
    "stats_window_size": _integer(1),
    "verbose": _integer(0, 2),
    "seed": _integer(0),
}


def check(name: str, value: Any) -> None:
    """Raise ``ValueError`` naming ``name``, what it accepts and what it got, unless ``value`` fits.

    Names without a rule (``policy_kwargs``, ``device``, ...) are left to the code that takes them.
    """
    if name == "recipe":
        rule = _recipe()
    elif name in SPEC:
        rule = SPEC[name]
    else:
        return
    accepts, accepted = rule
    if not accepts(value):
        raise ValueError(f"{name} must be {accepted}, got {value!r}")


def check_all(values: dict[str, Any], skip_none: bool = True) -> None:
    """:func:`check` every entry (``None`` means "the preset's value" and is skipped)."""
    for name, value in values.items():
        if value is None and skip_none:
            continue
        check(name, value)


def merge_policy_kwargs(ours: dict[str, Any], user: dict[str, Any]) -> dict[str, Any]:
    """A user's ``policy_kwargs`` over the algorithm's own, the mappings among them (``net_arch``,
    ``optimizer_kwargs``) merged entry by entry: ``{"optimizer_kwargs": {"weight_decay": 1e-4}}``
    keeps the Adam eps and ``foreach`` the algorithm set, where SB3's plain update would drop them.

    :raises ValueError: for Adam's eps given there: ``adam_eps`` (and the per-component eps) set
        it, and the run's hyperparameters record it
    """
    if "eps" in (user.get("optimizer_kwargs") or {}):
        raise ValueError(
            "policy_kwargs['optimizer_kwargs']['eps']: set Adam's eps with adam_eps (comm_adam_eps and "
            "critic_adam_eps for CCFPG's components), which the run's hyperparameters record"
        )
    merged = {**ours, **user}
    for name in ("net_arch", "optimizer_kwargs"):
        if isinstance(ours.get(name), dict) and isinstance(user.get(name), dict):
            merged[name] = {**ours[name], **user[name]}
    return merged


def check_total_timesteps(total_timesteps: Any) -> int:
    """What ``learn`` takes: env steps to train, an integer >= 0 (SB3 would return silently on a
    negative), or a float that is one (``1e6``, as configs write it); :return: it as an ``int``."""
    steps = total_timesteps
    whole = isinstance(steps, INTEGERS) or (isinstance(steps, NUMBERS) and math.isfinite(steps) and steps == int(steps))
    if isinstance(steps, bool) or not whole or steps < 0:
        raise ValueError(f"total_timesteps must be an integer >= 0 (env steps to train), got {total_timesteps!r}")
    return int(steps)


def plain(value: Any) -> Any:
    """A numpy scalar as the Python number it holds (anything else as it is), so that what is
    saved and written to ``config.yaml`` reads back as it was given."""
    return value.item() if isinstance(value, np.generic) else value


def plain_all(values: dict[str, Any]) -> dict[str, Any]:
    """:func:`plain` of every entry."""
    return {name: plain(value) for name, value in values.items()}
