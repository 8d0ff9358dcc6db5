"""Validation of the per-agent action dicts every ParallelEnv of this package receives.

Both environments share one contract: an action for every live agent and nothing else, of the
agent's own shape, finite. Anything else is a ``ValueError`` that names what was expected, so a
bad action never reaches the physics.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def stack_actions(actions: Mapping[str, Any], agents: Sequence[str], action_dim: int) -> np.ndarray:
    """Stack the actions of ``agents`` (all of width ``action_dim``) into one float64 array.

    :param actions: the dict passed to ``step``
    :param agents: the live agents, in order
    :param action_dim: the width every agent's action must have
    :return: an array of shape ``(len(agents), action_dim)``
    :raises ValueError: on a missing or unknown agent, a wrong shape, or a NaN/infinite value
    """
    _require_mapping(actions, agents)
    try:
        stacked = np.array([actions[agent] for agent in agents], dtype=np.float64)
    except KeyError:
        stacked = None
    except (TypeError, ValueError):
        stacked = np.empty(0)
    if stacked is None or len(actions) != len(agents):
        _raise_agent_mismatch(actions, agents)
    if stacked.shape != (len(agents), action_dim):
        _raise_shape_mismatch(actions, agents, (action_dim,))
    if not np.isfinite(stacked).all():
        bad = [agent for agent, row in zip(agents, stacked) if not np.isfinite(row).all()]
        raise ValueError(f"actions must be finite; got NaN or infinite values for {bad}")
    return stacked


def check_stacked(actions: Any, agents: Sequence[str], action_dim: int) -> np.ndarray:
    """Validate actions already stacked as one ``(len(agents), action_dim)`` array.

    :raises ValueError: on a wrong shape or a NaN/infinite value
    """
    stacked = np.asarray(actions, dtype=np.float64)
    if stacked.shape != (len(agents), action_dim):
        raise ValueError(f"stacked actions must have shape {(len(agents), action_dim)}, got {stacked.shape}")
    if not np.isfinite(stacked).all():
        bad = [agent for agent, row in zip(agents, stacked) if not np.isfinite(row).all()]
        raise ValueError(f"actions must be finite; got NaN or infinite values for {bad}")
    return stacked


def concat_actions(actions: Mapping[str, Any], agents: Sequence[str], action_dims: Sequence[int]) -> np.ndarray:
    """Concatenate the actions of agents whose widths differ into one float64 vector.

    :param actions: the dict passed to ``step``
    :param agents: the live agents, in order
    :param action_dims: the width of each agent's action, aligned with ``agents``
    :return: an array of shape ``(sum(action_dims),)``
    :raises ValueError: as :func:`stack_actions`
    """
    _require_mapping(actions, agents)
    if len(actions) != len(agents) or any(agent not in actions for agent in agents):
        _raise_agent_mismatch(actions, agents)
    parts = []
    for agent, dim in zip(agents, action_dims):
        try:
            part = np.asarray(actions[agent], dtype=np.float64)
        except (TypeError, ValueError):
            part = np.empty(0)
        if part.shape != (dim,):
            _raise_shape_mismatch(actions, agents, None, action_dims)
        parts.append(part)
    flat = np.concatenate(parts)
    if not np.isfinite(flat).all():
        bad = [agent for agent, part in zip(agents, parts) if not np.isfinite(part).all()]
        raise ValueError(f"actions must be finite; got NaN or infinite values for {bad}")
    return flat


def _require_mapping(actions: Any, agents: Sequence[str]) -> None:
    if not isinstance(actions, Mapping):
        kind = type(actions).__name__
        raise ValueError(f"actions must be a dict {{agent: action}} for agents {list(agents)}, got {kind}")


def _raise_agent_mismatch(actions: Mapping[str, Any], agents: Sequence[str]) -> None:
    missing = [agent for agent in agents if agent not in actions]
    unknown = [key for key in actions if key not in agents]
    raise ValueError(
        f"actions must hold exactly one action for each live agent {list(agents)}; "
        f"missing: {missing}, unexpected: {unknown}"
    )


def _raise_shape_mismatch(
    actions: Mapping[str, Any],
    agents: Sequence[str],
    shape: tuple[int, ...] | None,
    action_dims: Sequence[int] | None = None,
) -> None:
    got = {agent: _shape(actions[agent]) for agent in agents}
    expected = shape if action_dims is None else {a: (d,) for a, d in zip(agents, action_dims)}
    raise ValueError(f"each agent's action must have shape {expected}; got shapes {got}")


def _shape(value: Any) -> tuple[int, ...] | str:
    try:
        return np.shape(value)
    except ValueError:
        return "ragged"
