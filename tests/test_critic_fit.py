"""What benchmarks/critic_fit.py measures: the heading's effect in the data, and critics' slopes."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch as th

from ccfpg_envs import PredatorPreyEnv
from sb3_ccfpg import CCFPG

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import critic_direction
import critic_fit
import scripted_predators


def test_discounted_returns_run_to_the_episode_end():
    rewards = np.array([[1.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(critic_fit.discounted(rewards, 0.5), [[1.5, 1.0, 2.0], [0.0, 0.0, 0.0]])


def test_the_causal_slope_recovers_a_known_effect_with_its_error():
    rng = np.random.default_rng(0)
    x = rng.normal(size=20_000)
    y = 2.0 * x + rng.normal(scale=3.0, size=x.size) + 5.0
    slope, se = critic_fit.causal_slope(x, y)
    assert abs(slope - 2.0) < 4 * se
    assert se == pytest.approx(3.0 / np.sqrt(x.size), rel=0.05)


def test_without_noise_the_behaviour_is_the_chaser():
    env = PredatorPreyEnv(n_predators=3)
    data = critic_fit.collect(env, sigma=0.0, episodes=2)
    assert data.obs.shape == (2, 25, 3, 16) and data.rewards.shape == (2, 25)
    np.testing.assert_allclose(data.actions, data.u, atol=1e-6)
    assert not data.noise_along_u.any()
    returns = [scripted_predators.play(env, "chase", seed) for seed in range(2)]
    np.testing.assert_allclose(data.rewards.sum(1), returns)


def test_the_prey_direction_is_recorded_where_a_prey_is_seen():
    env = PredatorPreyEnv(n_predators=3)
    data = critic_fit.collect(env, sigma=0.3, episodes=3, seed=7)
    norms = np.linalg.norm(data.u[data.seen], axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)  # unit offsets of the nearest seen prey
    unclipped = np.abs(data.actions).max(-1) < 1  # where the clip did not act, the noise is a - u
    noise = data.actions - data.u
    np.testing.assert_allclose(data.noise_along_u[unclipped], (noise * data.u).sum(-1)[unclipped], atol=1e-6)
    clipped = np.abs(data.actions).max(-1) == 1  # the drawn noise, not what the clip left of it
    assert clipped.any() and not np.allclose(data.noise_along_u[clipped], (noise * data.u).sum(-1)[clipped])


def test_uniform_actions_are_all_noise_and_no_chase():
    env = PredatorPreyEnv(n_predators=3)
    data = critic_fit.collect(env, 0.1, episodes=4, seed=3, behaviour="uniform")
    a = data.actions.reshape(-1)
    assert a.min() >= -1.0 and a.max() <= 1.0 and abs(a.mean()) < 0.1
    assert a.std() == pytest.approx(1 / np.sqrt(3), abs=0.05)  # U(-1, 1), not the chaser's unit steps
    np.testing.assert_allclose(data.noise_along_u, (data.actions * data.u).sum(-1), atol=1e-6)


def test_a_linear_heading_is_kept_for_the_episode_and_redrawn_for_the_next():
    env = PredatorPreyEnv(n_predators=3)
    data = critic_fit.collect(env, 1e-9, episodes=2, seed=5, behaviour="linear")
    seen, u, a = data.seen, data.u, data.actions
    for k in range(2):  # one M per predator and episode: a = M u wherever it is not clipped
        for i in range(3):
            rows = seen[k, :, i] & (np.abs(a[k, :, i]).max(-1) < 1)
            if rows.sum() >= 2:
                m, *_ = np.linalg.lstsq(u[k, rows, i], a[k, rows, i], rcond=None)
                np.testing.assert_allclose(u[k, rows, i] @ m, a[k, rows, i], atol=1e-5)
    assert not np.allclose(data.actions[0], data.actions[1])
    table = critic_fit.markdown([critic_fit.survey(3, ("linear", 0.1), episodes=2, epochs=1)], "cmd")
    assert "| random linear heading M u per episode, noise std 0.1 |" in table


def test_a_heading_drawn_per_step_changes_every_step_and_obs_linear_is_linear_in_o():
    env = PredatorPreyEnv(n_predators=3)
    step = critic_fit.collect(env, 1e-9, episodes=1, seed=5, behaviour="linear_step")
    rows = step.seen[0, :, 0] & (np.abs(step.actions[0, :, 0]).max(-1) < 1)
    if rows.sum() >= 3:  # no single M fits them all
        m, *_ = np.linalg.lstsq(step.u[0, rows, 0], step.actions[0, rows, 0], rcond=None)
        assert not np.allclose(step.u[0, rows, 0] @ m, step.actions[0, rows, 0], atol=1e-3)
    policy = critic_fit.collect(env, 1e-9, episodes=1, seed=5, behaviour="obs_linear")
    inside = np.abs(policy.actions[0, :, 1]).max(-1) < 1
    w, *_ = np.linalg.lstsq(policy.obs[0, inside, 1], policy.actions[0, inside, 1], rcond=None)
    np.testing.assert_allclose(policy.obs[0, inside, 1] @ w, policy.actions[0, inside, 1], atol=1e-4)


def test_every_behaviour_adds_the_same_noise():
    env = PredatorPreyEnv(n_predators=3)
    chaser, linear = (critic_fit.collect(env, 0.3, 2, seed=1, behaviour=b) for b in ("chaser", "linear"))
    # the first step's noise along u is the same draw projected on the same directions
    np.testing.assert_allclose(chaser.noise_along_u[:, 0], linear.noise_along_u[:, 0], atol=1e-6)


def test_the_table_names_each_behaviour():
    fits = {f"{critic}_{what}": 0.0 for critic in ("independent", "factorised") for what in ("slope", "cos")}
    row = {"behaviour": critic_fit.describe("uniform", 0.1), "return": 1.0, "slope": 0.5, "se": 0.1, **fits}
    assert "| uniform actions in [-1, 1] | 1.0 | 0.50 ± 0.10 |" in critic_fit.markdown([row], "cmd")
    assert critic_fit.describe("chaser", 0.3) == "chaser, noise std 0.3"


def test_a_critic_linear_in_the_action_has_its_weights_as_slope():
    net = th.nn.Linear(4 + 2, 1)
    with th.no_grad():
        net.weight.copy_(th.tensor([[9.0, -9.0, 9.0, -9.0, 3.0, 4.0]]))
    u = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
    slope, cos = critic_fit.critic_slope(net, np.random.default_rng(0).normal(size=(3, 4)), u)
    assert slope == pytest.approx((3.0 + 4.0 + 5.0) / 3)
    assert cos == pytest.approx((0.6 + 0.8 + 1.0) / 3)


def test_both_critics_fit_on_the_data_and_give_a_finite_slope():
    env = PredatorPreyEnv(n_predators=3)
    data = critic_fit.collect(env, sigma=0.5, episodes=4)
    returns = critic_fit.discounted(data.rewards, 0.85)
    for factorised in (False, True):
        net = critic_fit.fit_critic(data, returns, factorised, [8], epochs=1)
        slope, cos = critic_fit.critic_slope(net, data.obs[data.seen], data.u[data.seen])
        assert np.isfinite(slope) and -1.0 <= cos <= 1.0


@pytest.mark.parametrize(
    "args", [["--noise", "0"], ["--noise", "x"], ["--noise", "0.1,unif"], ["--episodes", "1"], ["--epochs", "0"]]
)
def test_bad_arguments_exit_2(args, capsys):
    with pytest.raises(SystemExit) as exit_info:
        critic_fit.main(args)
    assert exit_info.value.code == 2
    assert "--" in capsys.readouterr().err


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A briefly trained recurrent CCFPG on PredatorPrey-3, saved as a run folder with its buffer."""
    folder = tmp_path_factory.mktemp("critic_fit_run")
    model = CCFPG("PredatorPrey-3", seed=0, learning_starts=50)
    model.learn(150)
    model.save(folder / "model.zip")
    model.save(folder / "checkpoints" / "rl_model_150_steps.zip")  # as SB3's CheckpointCallback names them
    model.save_replay_buffer(folder / "checkpoints" / "rl_model_replay_buffer_150_steps.pkl")
    return folder, model


def test_the_buffer_gives_its_stored_episodes(run):
    _, model = run
    buffer = model.replay_buffer
    data = critic_fit.buffer_data(buffer, PredatorPreyEnv(n_predators=3))
    assert data.obs.shape == (6, 25, 3, 16) and data.actions.shape == (6, 25, 3, 2)
    np.testing.assert_array_equal(data.obs[2, 7].reshape(-1), buffer.episodes["observations"]["obs"][2, 7])
    np.testing.assert_array_equal(data.actions[2, 7].reshape(-1), buffer.episodes["actions"][2, 7])
    np.testing.assert_allclose(np.linalg.norm(data.u[data.seen], axis=-1), 1.0, atol=1e-5)
    assert np.isnan(data.noise_along_u).all()  # the buffer does not hold the noise


def test_the_latest_buffer_is_the_last_checkpoints(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    for steps in (900, 10_000, 2_000):
        (tmp_path / "checkpoints" / f"rl_model_{steps}_steps.zip").touch()
        (tmp_path / "checkpoints" / f"rl_model_replay_buffer_{steps}_steps.pkl").touch()
    (tmp_path / "checkpoints" / "rl_model_20000_steps.zip").touch()  # a newer model without its buffer
    assert critic_fit.latest_buffer(tmp_path).name == "rl_model_replay_buffer_10000_steps.pkl"
    with pytest.raises(SystemExit, match="no replay buffer"):
        critic_fit.latest_buffer(tmp_path / "checkpoints")


def test_a_runs_own_critic_slope_is_q_tots_derivative_in_predator_0s_action(run):
    _, model = run
    slope, cosine = critic_fit.own_critic_gradient(model, "PredatorPrey-3", n_layouts=1)
    env = gymnasium.make("PredatorPrey-3").unwrapped
    layout = critic_direction.layouts(env.par_env, 1)[0]
    obs, _ = env.reset(seed=0, options=critic_direction._placement(layout))
    greedy, _ = critic_direction._greedy(model, obs, None)
    u, eps = critic_direction._heading(layout["angle"]), 1e-3
    ahead, behind = greedy.copy(), greedy.copy()
    ahead[0] += eps * u
    behind[0] -= eps * u
    difference = critic_direction._critic_q_tot(model, obs, ahead) - critic_direction._critic_q_tot(model, obs, behind)
    assert slope == pytest.approx(difference / (2 * eps), rel=0.05, abs=1e-4)
    assert -1.0 <= cosine <= 1.0


def test_the_runs_table_has_a_row_per_run(run, capsys):
    folder, _ = run
    critic_fit.main(["--runs", str(folder), "--epochs", "1", "--layouts", "2"])
    out = capsys.readouterr().out
    assert "its own critic" in out and str(folder) in out


def test_a_halfcheetah_run_is_refused(tmp_path):
    CCFPG("MultiAgentHalfCheetah-2x3", seed=0).save(tmp_path / "model.zip")
    with pytest.raises(SystemExit, match="predator-prey"):
        critic_fit.survey_run(tmp_path, epochs=1, n_layouts=1)
