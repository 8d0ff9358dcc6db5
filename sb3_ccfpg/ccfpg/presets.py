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


_NOT_TASKS = ("default", "mujoco", "predator_prey", "recipes")


def preset_ids() -> list[str]:
    """The env ids with a preset of their own."""
    return [key for key in _presets() if key not in _NOT_TASKS]


def recipe_names() -> list[str]:
    """The named recipes, ``paper`` first: sets of training settings applied over a task's preset."""
    return list(_presets()["recipes"])


def recipe(name: str) -> dict[str, Any]:
    """The settings a recipe changes (``paper``: none)."""
    recipes = _presets()["recipes"]
    if name not in recipes:
        raise ValueError(f"recipe must be one of {list(recipes)}, got {name!r}")
    return copy.deepcopy(recipes[name] or {})


def preset_for(env_id: str | None) -> dict[str, Any]:
    """The hyperparameters for ``env_id`` (``default`` for an id without a preset)."""
    presets = _presets()
    return copy.deepcopy(presets.get(env_id, presets["default"]) if env_id else presets["default"])


def resolve(env_id: str | None, explicit: dict[str, Any]) -> dict[str, Any]:
    """The preset of ``env_id``, then its recipe (``explicit["recipe"]``, else the task's own), then
    every explicitly passed (non-``None``) argument."""
    unknown = set(explicit) - set(preset_for(None)) - {"policy"}
    if unknown:
        raise ValueError(f"not hyperparameters of a preset: {sorted(unknown)}")
    given = {k: v for k, v in explicit.items() if v is not None}
    task = preset_for(env_id)
    name = given.get("recipe", task["recipe"])
    return normalized({**task, **recipe(name), **given})


def normalized(hyperparameters: dict[str, Any]) -> dict[str, Any]:
    """YAML has no tuples: ``train_freq: [1, episode]`` becomes SB3's ``(1, "episode")``."""
    if isinstance(hyperparameters.get("train_freq"), list):
        hyperparameters = {**hyperparameters, "train_freq": tuple(hyperparameters["train_freq"])}
    return hyperparameters
