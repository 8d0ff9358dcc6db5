"""Bad input to the environments: a clear error that names what was expected, nothing silent."""

from __future__ import annotations

import numpy as np
import pytest

from ccfpg_envs import predator_prey_v0


@pytest.fixture
def env():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    env.reset(seed=0)
    return env


def good_actions():
    return {f"predator_{i}": np.zeros(2, dtype=np.float32) for i in range(3)}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop("predator_1"), r"missing: \['predator_1'\], unexpected: \[\]"),
        (lambda a: a.update(predator_7=np.zeros(2)), r"missing: \[\], unexpected: \['predator_7'\]"),
        (lambda a: a.update(predator_0=np.zeros(3)), r"must have shape \(2,\)"),
        (lambda a: a.update(predator_0=np.zeros((1, 2))), r"must have shape \(2,\)"),
        (lambda a: a.update(predator_0=[0.0, [1.0, 2.0]]), r"must have shape \(2,\)"),
        (lambda a: a.update(predator_2=np.array([np.nan, 0.0])), r"NaN or infinite values for \['predator_2'\]"),
        (lambda a: a.update(predator_0=np.array([np.inf, 0.0])), r"NaN or infinite values for \['predator_0'\]"),
    ],
)
def test_bad_actions_raise_and_leave_the_world_untouched(env, change, message):
    actions = good_actions()
    change(actions)
    before = env.state().copy()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    np.testing.assert_array_equal(env.state(), before)
    env.step(good_actions())  # the episode goes on after a rejected step


def test_actions_must_be_a_dict(env):
    with pytest.raises(ValueError, match=r"must be a dict \{agent: action\}"):
        env.step(np.zeros((3, 2)))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_predators": 0}, "n_predators must be an integer >= 1, got 0"),
        ({"n_predators": 2.5}, "n_predators must be an integer >= 1"),
        ({"n_predators": 3, "n_prey": 0}, "n_prey must be an integer >= 1, got 0"),
        ({"n_landmarks": -1}, "n_landmarks must be an integer >= 0, got -1"),
        ({"predator_radius": -0.1}, "predator_radius must be a positive number, got -0.1"),
        ({"landmark_radius": 0}, "landmark_radius must be a positive number"),
        ({"view_radius": -1.5}, "view_radius must be a positive number"),
        ({"max_cycles": 0}, "max_cycles must be an integer >= 1"),
        ({"world_size": float("nan")}, "world_size must be a positive number"),
        ({"toroidal": True, "world_size": float("inf")}, "a toroidal world needs a finite world_size"),
        ({"state_mode": "global"}, r"state_mode must be one of \('concat', 'full'\)"),
        ({"render_mode": "ansi"}, r"render_mode must be None or one of \['human', 'rgb_array'\]"),
    ],
)
def test_impossible_constructor_arguments_say_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        predator_prey_v0.parallel_env(**kwargs)


def test_bad_reset_placements_are_refused():
    env = predator_prey_v0.parallel_env(n_predators=3)
    with pytest.raises(ValueError, match=r"'prey_positions' must be a finite array of shape \(1, 2\)"):
        env.reset(options={"prey_positions": [[0.0, 0.0], [1.0, 1.0]]})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"predator_positions": [[np.nan, 0.0]] * 3})


def test_unknown_reset_options_are_reported():
    env = predator_prey_v0.parallel_env(n_predators=3)
    with pytest.warns(UserWarning, match=r"ignoring unknown reset options \['prey_position'\]"):
        env.reset(options={"prey_position": [[0.0, 0.0]]})


def test_step_before_reset_is_refused():
    env = predator_prey_v0.parallel_env(n_predators=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(good_actions())
