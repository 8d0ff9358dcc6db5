"""A game only communication solves, with several senders: every receiver needs one particular other agent's bit."""

from __future__ import annotations

import numpy as np
import pytest

from ccfpg_envs import JointView, RelayGame
from sb3_ccfpg import CCFPG, FACMAC

SMALL = {"net_arch": {"actor": [64, 64], "critic": [64, 64], "encoder": [32]}}
NO_COMMUNICATION_OPTIMUM = 0.75  # every a_i = 0: 1 - E[(0 - b)^2] / 4


def greedy_return(model, game: RelayGame | None = None, episodes: int = 200) -> float:
    env = JointView(game or RelayGame(4))
    env.reset(seed=123)
    total = 0.0
    for _ in range(episodes):
        obs, _ = env.reset()
        action, _ = model.predict(obs, deterministic=True)
        total += env.step(action)[1]
    return total / episodes


def test_the_relay_game_rewards_relaying_and_nothing_else():
    game = RelayGame(4)
    obs, _ = game.reset(seed=0)
    bits = np.array([obs[a][0] for a in game.possible_agents])
    relay = {a: np.array([bits[game.needed_sender(i)]]) for i, a in enumerate(game.possible_agents)}
    assert game.step(relay)[1]["agent_0"] == 1.0
    game.reset(seed=0)
    silent = {a: np.zeros(1) for a in game.possible_agents}
    assert game.step(silent)[1]["agent_0"] == NO_COMMUNICATION_OPTIMUM
    game.reset(seed=0)
    own = {a: np.array([bits[i]]) for i, a in enumerate(game.possible_agents)}  # its own bit: no help on average
    assert game.step(own)[1]["agent_0"] == pytest.approx(1 - np.mean((bits - np.roll(bits, -1)) ** 2) / 4)


def test_private_real_values_have_the_stated_optimum_without_messages():
    game = RelayGame(4, private="uniform")
    silent = {a: np.zeros(1) for a in game.possible_agents}
    values, rewards = [], []
    for seed in range(2000):
        obs, _ = game.reset(seed=seed)
        values += [obs[a][0] for a in game.possible_agents]
        rewards.append(game.step(silent)[1]["agent_0"])
    assert len(set(values)) == len(values) and min(values) > -1 and max(values) < 1  # real values, not bits
    assert np.mean(rewards) == pytest.approx(game.no_communication_optimum, abs=0.005)  # 1 - E[b^2] / 4
    assert game.no_communication_optimum == pytest.approx(1 - 1 / 12)


def test_an_unknown_private_value_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match=r"private must be one of \['bit', 'uniform'\], got 'gaussian'"):
        RelayGame(4, private="gaussian")


@pytest.mark.slow
def test_concatenated_messages_relay_and_no_messages_cannot():
    # library defaults for an unregistered env (10,000 random warm-up steps cover the one-step game),
    # smaller networks so the test takes a minute
    relaying = CCFPG(JointView(RelayGame(4)), aggregator="concat", seed=0, policy_kwargs=SMALL)
    relaying.learn(6000)
    silent = FACMAC(JointView(RelayGame(4)), seed=0, policy_kwargs=SMALL)
    silent.learn(6000)
    assert greedy_return(relaying) > 0.85  # well above what no agent can do alone
    assert greedy_return(silent) < NO_COMMUNICATION_OPTIMUM + 0.02


@pytest.mark.slow
def test_with_the_library_defaults_attended_messages_relay():
    # With the paper's critics Q_i(o_i, a_i, m_i^agg), a critic knows of b_{i+1} only what the
    # aggregated messages already tell, and CCFPG stays under the no-communication optimum
    # (benchmarks/relay_game.py). An unregistered env's default recipe, state_critics, gives every
    # critic the state: it knows the game, and its gradient teaches the messages (Eq. 5).
    model = CCFPG(JointView(RelayGame(4)), seed=0, policy_kwargs=SMALL)
    assert model.recipe == "state_critics_dot" and model.policy.critic_state
    model.learn(6000)
    assert greedy_return(model) > 0.85
    with model.policy.zeroed_messages():
        assert greedy_return(model) < NO_COMMUNICATION_OPTIMUM  # the return is the messages' doing


def attention_on_needed_sender(model, game: RelayGame, episodes: int = 100) -> np.ndarray:
    """Each receiver's mean attention weight (over episodes and the D' entries) on its needed sender."""
    env = JointView(game)
    env.reset(seed=321)
    needed = [game.needed_sender(i) for i in range(game.n_agents)]
    weights = []
    for _ in range(episodes):
        obs, _ = env.reset()
        alpha = model.policy.communicate({k: v[None] for k, v in obs.items()}).alpha[0].mean(dim=-1)
        weights.append(alpha[range(game.n_agents), needed].numpy())
    return np.mean(weights, axis=0)


@pytest.mark.slow
def test_with_the_library_defaults_each_receiver_attends_mostly_to_the_sender_it_needs():
    # Six agents with real private values: five senders do not fit a 3-dimensional average, so a
    # receiver relays well only by picking its sender. An unregistered env's default recipe,
    # state_critics_dot, scores sender j by W_Q m^i . W_K m^j, a direction of each receiver's own;
    # the paper's element-wise score cannot pick (tests/test_ccfpg.py), and FACMAC has nothing to relay.
    game = RelayGame(6, private="uniform")
    model = CCFPG(JointView(game), seed=0, policy_kwargs=SMALL)
    assert model.recipe == "state_critics_dot"
    model.learn(6000)
    assert greedy_return(model, game) > game.no_communication_optimum + 0.05
    on_needed = attention_on_needed_sender(model, game)
    assert on_needed.mean() > 0.5 and (on_needed > 0.5).sum() >= 4  # 1/5 each when weighing alike
    silent = FACMAC(JointView(game), seed=0, policy_kwargs=SMALL)
    silent.learn(6000)
    assert greedy_return(silent, game) < game.no_communication_optimum + 0.01
