"""The scripted predators that put predator-prey's returns on a scale (benchmarks/scripted_predators.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from ccfpg_envs import PredatorPreyEnv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import scripted_predators


def test_prey_offsets_reads_the_prey_of_the_observation():
    env = PredatorPreyEnv(n_predators=6)
    prey = np.array([[0.5, 0.25], [3.0, 3.0]])  # the second is beyond the view radius of 1.5
    observations, _ = env.reset(
        seed=0,
        options={
            "predator_positions": np.arange(6)[:, None] * [0.0, -0.2],  # predator_0 at the origin
            "prey_positions": prey,
        },
    )
    np.testing.assert_allclose(scripted_predators.prey_offsets(env, observations["predator_0"]), [[0.5, 0.25], [0, 0]])


def test_the_chaser_heads_for_the_nearest_seen_prey_and_home_when_it_sees_none():
    env = PredatorPreyEnv(n_predators=3)
    observations, _ = env.reset(
        seed=0,
        options={"predator_positions": [[0.0, 0.0], [1.0, 0.0], [-1.0, -1.0]], "prey_positions": [[0.0, 0.6]]},
    )
    np.testing.assert_allclose(scripted_predators.chase(env, observations["predator_0"]), [0.0, 1.0], atol=1e-6)
    far, _ = env.reset(
        seed=0, options={"predator_positions": [[1.0, 1.0], [1.0, 0.9], [1.0, 0.8]], "prey_positions": [[-2.0, -2.0]]}
    )
    np.testing.assert_allclose(scripted_predators.chase(env, far["predator_0"]), -np.ones(2) / np.sqrt(2), atol=1e-6)


def test_chasing_earns_far_more_than_standing_still_or_acting_at_random():
    env = PredatorPreyEnv(n_predators=3)
    returns = {
        p: np.mean([scripted_predators.play(env, p, seed) for seed in range(5)]) for p in scripted_predators.POLICIES
    }
    assert returns["chase"] > 50 > max(returns["still"], returns["random"]) * 5


def test_too_few_episodes_for_a_standard_error_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        scripted_predators.main(["--episodes", "1"])
    assert exit_info.value.code == 2
    assert "--episodes must be at least 2" in capsys.readouterr().err
