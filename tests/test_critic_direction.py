"""The diagnostic that asks a predator-prey critic what heading for the prey is worth
(benchmarks/critic_direction.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from ccfpg_envs import PredatorPreyEnv
from sb3_ccfpg import CCFPG, FACMAC

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import critic_direction


def test_layouts_put_a_prey_near_predator_0_nearer_than_every_other_prey():
    env = PredatorPreyEnv(n_predators=12)  # four prey: other prey often start nearer and are moved
    for layout in critic_direction.layouts(env, 200, seed=1):
        offsets = layout["prey_positions"] - layout["predator_positions"][0]
        distances = np.linalg.norm(offsets, axis=1)
        assert 0.15 <= distances[0] <= 0.6
        assert (distances[1:] >= distances[0]).all()
        np.testing.assert_allclose(offsets[0] / distances[0], [np.cos(layout["angle"]), np.sin(layout["angle"])])


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A briefly trained recurrent CCFPG and an MLP FACMAC on PredatorPrey-3, saved."""
    folder = tmp_path_factory.mktemp("critic_direction")
    paths = {}
    for name, model in {
        "ccfpg": CCFPG("PredatorPrey-3", seed=0, learning_starts=50),
        "facmac": FACMAC("PredatorPrey-3", seed=0, policy="CCFPGPolicy", learning_starts=50),
    }.items():
        model.learn(150)
        model.save(folder / f"{name}.zip")
        paths[name] = folder / f"{name}.zip"
    return paths


@pytest.mark.parametrize("algo", ["ccfpg", "facmac"])
def test_the_survey_centres_each_column_over_the_eight_headings(saved, algo):
    table, cosine = critic_direction.survey(saved[algo], n_layouts=4)
    assert list(table.index) == [0, 45, 90, 135, 180, 225, 270, 315]
    assert list(table.columns) == ["critic", "policy MC", "chaser MC"]
    np.testing.assert_allclose(table.mean().to_numpy(), 0.0, atol=1e-9)
    assert -1.0 <= cosine <= 1.0


def test_heading_for_the_prey_pays_a_team_of_chasers(saved):
    # The heading is applied to predator 0's own action: under the chaser the 0° entry beats 180°.
    table, _ = critic_direction.survey(saved["facmac"], n_layouts=30)
    assert table.loc[0, "chaser MC"] > table.loc[180, "chaser MC"] + 1.0


def test_a_halfcheetah_model_is_refused(tmp_path):
    model = CCFPG("MultiAgentHalfCheetah-2x3", seed=0)
    model.save(tmp_path / "hc.zip")
    with pytest.raises(SystemExit, match="reads predator-prey runs"):
        critic_direction.survey(tmp_path / "hc.zip", n_layouts=1)
