"""The paper's evaluation protocol as a callback."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

import ccfpg_envs
from sb3_ccfpg import CCFPG
from sb3_ccfpg.experiment.evaluation import PaperEvaluation, eval_interval


def test_the_papers_intervals():
    assert eval_interval("PredatorPrey-6") == 2000 and eval_interval("MultiAgentHalfCheetah-2x3") == 4000


def test_the_interval_defaults_to_the_papers_for_the_task_the_eval_env_was_made_from(tmp_path):
    assert PaperEvaluation(ccfpg_envs.make("PredatorPrey-3"), tmp_path).every_steps == 2000
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")])
    assert PaperEvaluation(vec, tmp_path).every_steps == 2000
    assert (
        PaperEvaluation(ccfpg_envs.make("PredatorPrey-3"), tmp_path, env_id="MultiAgentHalfCheetah-2x3").every_steps
        == 4000
    )
    unregistered = ccfpg_envs.JointView(ccfpg_envs.RelayGame())
    assert PaperEvaluation(unregistered, tmp_path).every_steps == 4000  # no registered task: 4,000


def test_evaluations_follow_env_steps_whatever_the_number_of_envs(tmp_path):
    vec = DummyVecEnv([lambda: ccfpg_envs.make("PredatorPrey-3")] * 2)
    model = CCFPG(vec, policy="CCFPGPolicy", learning_starts=1000, seed=0)
    evaluation = PaperEvaluation(ccfpg_envs.make("PredatorPrey-3"), tmp_path, every_steps=100, n_episodes=3)
    model.learn(400, callback=evaluation)
    data = np.load(tmp_path / "evaluations.npz")
    assert data["timesteps"].tolist() == [100, 200, 300, 400]  # env steps: 50 calls each with two envs
    assert data["results"].shape == (4, 3) and (data["ep_lengths"] == 25).all()
    rows = [line.split(",") for line in (tmp_path / "evaluations.csv").read_text().splitlines()[1:]]
    for row, returns in zip(rows, data["results"]):
        assert float(row[1]) == np.mean(returns) and float(row[3]) == returns.min() and float(row[4]) == returns.max()


def test_the_ablation_reads_the_diagnostics_a_resumed_run_made_again(tmp_path):
    """Runs resumed before ``--resume`` trimmed ``diagnostics.csv`` hold the abandoned steps' rows
    too (here 300, from before a resume at 200): the row made again is the one that counts."""
    import yaml

    from sb3_ccfpg.experiment import ablation, analysis

    (tmp_path / "config.yaml").write_text(yaml.safe_dump({"env": "PredatorPrey-6", "algo": "ccfpg", "seed": 0}))
    steps = [100, 200, 300, 400]
    rows = ["timesteps,mean,std,min,max,episodes"] + [f"{t},{t / 100},0,0,0,1" for t in steps]
    (tmp_path / "evaluations.csv").write_text("\n".join(rows) + "\n")
    diagnostics = ["timesteps,return,return_messages_zeroed,actions_at_bounds"]
    diagnostics += ["100,1,1,0.1", "200,2,2,0.2", "300,3,3,0.9", "300,3,3,0.3", "400,4,4,0.4"]
    (tmp_path / "diagnostics.csv").write_text("\n".join(diagnostics) + "\n")
    run = analysis.load_run(tmp_path)
    assert ablation.load_diagnostics(run)["actions_at_bounds"].tolist() == [0.1, 0.2, 0.3, 0.4]
    row = ablation.ablation_table({"arm": [run]}, last=4, after=100).iloc[0]
    assert row["max_at_bounds_after"] == 0.4 and row["final_return_messages_zeroed"] == 2.5  # not 0.9, not 3.0
