"""Loading the per-task hyperparameters of ``presets.yml``."""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path
from typing import Any

import yaml

PRESETS_FILE = Path(__file__).with_name("presets.yml")


@cache
def _presets() -> dict[str, dict[str, Any]]:
    with PRESETS_FILE.open() as f:
        return yaml.safe_load(f)


def preset_ids() -> list[str]:
    """The env ids with a preset of their own."""
    return [key for key in _presets() if key not in ("default", "predator_prey")]


def preset_for(env_id: str | None) -> dict[str, Any]:
    """The hyperparameters for ``env_id`` (``default`` for an id without a preset)."""
    presets = _presets()
    return copy.deepcopy(presets.get(env_id, presets["default"]) if env_id else presets["default"])


def resolve(env_id: str | None, explicit: dict[str, Any]) -> dict[str, Any]:
    """The preset of ``env_id`` overridden by every explicitly passed (non-``None``) argument."""
    unknown = set(explicit) - set(preset_for(None)) - {"policy"}
    if unknown:
        raise ValueError(f"not hyperparameters of a preset: {sorted(unknown)}")
    return normalized({**preset_for(env_id), **{k: v for k, v in explicit.items() if v is not None}})


def normalized(hyperparameters: dict[str, Any]) -> dict[str, Any]:
    """YAML has no tuples: ``train_freq: [1, episode]`` becomes SB3's ``(1, "episode")``."""
    if isinstance(hyperparameters.get("train_freq"), list):
        hyperparameters = {**hyperparameters, "train_freq": tuple(hyperparameters["train_freq"])}
    return hyperparameters
