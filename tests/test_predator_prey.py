"""Continuous Predator-Prey: the reference semantics, number by number."""

from __future__ import annotations

import copy
import pickle
import types

import numpy as np
import pytest
from reference_predator_prey import ReferenceWorld

from ccfpg_envs import predator_prey_v0
from ccfpg_envs.predator_prey import PredatorPreyEnv

FAR = 50.0  # a coordinate far enough that an entity placed there interacts with nothing


def placed(env: PredatorPreyEnv, **positions: list[list[float]]):
    """Reset ``env`` with every entity parked far apart, then the given ones placed by hand."""
    n_pred, n_prey, n_land = env.n_predators, env.n_prey, env.n_landmarks
    park = lambda n, row: [[FAR * (i + 1), FAR * row] for i in range(n)]  # noqa: E731
    options = {
        "predator_positions": park(n_pred, 1),
        "prey_positions": park(n_prey, 2),
        "landmark_positions": park(n_land, 3),
    }
    options.update(positions)
    return env.reset(seed=0, options=options)


def still(env: PredatorPreyEnv) -> dict[str, np.ndarray]:
    return {agent: np.zeros(2, dtype=np.float32) for agent in env.agents}


def full_state(env: PredatorPreyEnv) -> dict[str, np.ndarray]:
    """Positions and velocities read through the public ``state_mode="full"`` state."""
    state = env.state()
    n_mov = env.n_movable
    return {
        "pos": state[: 2 * n_mov].reshape(n_mov, 2),
        "vel": state[2 * n_mov : 4 * n_mov].reshape(n_mov, 2),
    }


@pytest.mark.parametrize(
    ("n_pred", "n_prey", "n_land", "obs_dim", "state_dim"),
    [
        (3, 1, 2, 16, 48),
        (6, 2, 4, 30, 180),
        (9, 3, 6, 44, 396),
        (12, 4, 8, 58, 696),
    ],
)
def test_entity_counts_and_dimensions_per_variant(n_pred, n_prey, n_land, obs_dim, state_dim):
    env = predator_prey_v0.parallel_env(n_predators=n_pred)
    assert (env.n_predators, env.n_prey, env.n_landmarks) == (n_pred, n_prey, n_land)
    obs, _ = env.reset(seed=0)
    assert env.agents == [f"predator_{i}" for i in range(n_pred)]
    assert all(o.shape == (obs_dim,) and o.dtype == np.float32 for o in obs.values())
    assert env.state().shape == env.state_space.shape == (state_dim,)
    assert env.action_space("predator_0").shape == (2,)


def test_concatenated_state_is_all_observations_in_agent_order():
    env = predator_prey_v0.parallel_env(n_predators=6)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(env.state(), np.concatenate([obs[a] for a in env.agents]))


def test_full_state_holds_every_position_and_velocity():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(
        env,
        predator_positions=[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]],
        prey_positions=[[0.7, 0.8]],
        predator_velocities=[[0.1, 0.0], [0.0, 0.1], [0.0, 0.0]],
        prey_velocities=[[0.2, 0.3]],
        landmark_positions=[[1.0, 1.1], [1.2, 1.3]],
    )
    state = env.state()
    assert state.shape == env.state_space.shape == (4 * 4 + 2 * 2,)
    np.testing.assert_allclose(state[:8], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8], rtol=1e-6)
    np.testing.assert_allclose(state[8:16], [0.1, 0, 0, 0.1, 0, 0, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(state[16:], [1.0, 1.1, 1.2, 1.3], rtol=1e-6)


def test_observation_layout_matches_the_reference_order():
    env = predator_prey_v0.parallel_env(n_predators=3)
    obs, _ = placed(
        env,
        predator_positions=[[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]],
        prey_positions=[[-0.5, 0.0]],
        landmark_positions=[[0.0, -0.5], [0.3, 0.3]],
        predator_velocities=[[0.1, 0.2], [0.0, 0.0], [0.0, 0.0]],
        prey_velocities=[[0.3, -0.4]],
    )
    expected = [
        0.1,
        0.2,  # own velocity
        0.0,
        0.0,  # own position
        0.0,
        -0.5,
        0.3,
        0.3,  # landmarks, relative
        0.5,
        0.0,
        0.0,
        0.5,  # other predators, relative
        -0.5,
        0.0,  # prey, relative
        0.3,
        -0.4,
    ]  # prey velocity
    np.testing.assert_allclose(obs["predator_0"], expected, atol=1e-7)


def test_entities_beyond_view_radius_are_zeroed_and_the_boundary_is_seen():
    env = predator_prey_v0.parallel_env(n_predators=3)
    obs, _ = placed(
        env,
        predator_positions=[[0.0, 0.0], [1.5, 0.0], [1.6, 0.0]],  # exactly at, and just beyond 1.5
        prey_positions=[[0.0, 1.55]],
        prey_velocities=[[0.2, 0.2]],
        landmark_positions=[[-1.4, 0.0], [-1.51, 0.0]],
    )
    o = obs["predator_0"]
    np.testing.assert_allclose(o[4:8], [-1.4, 0.0, 0.0, 0.0], atol=1e-6)  # second landmark unseen
    np.testing.assert_allclose(o[8:12], [1.5, 0.0, 0.0, 0.0], atol=1e-6)  # dist <= radius is seen
    np.testing.assert_allclose(o[12:16], 0.0)  # prey out of view: position and velocity zeroed
    # own velocity and absolute position are never masked
    far = obs["predator_2"]
    np.testing.assert_allclose(far[2:4], [1.6, 0.0], atol=1e-6)


def test_view_radius_is_configurable():
    env = predator_prey_v0.parallel_env(n_predators=3, view_radius=0.2)
    obs, _ = placed(env, predator_positions=[[0, 0], [0.19, 0], [0.21, 0]])
    np.testing.assert_allclose(obs["predator_0"][8:12], [0.19, 0.0, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize(
    ("predators", "prey", "reward"),
    [
        ([[0.0, 0.0]], [[0.1, 0.0]], 10.0),  # one pair in contact
        ([[0.0, 0.0], [0.2, 0.0]], [[0.1, 0.0]], 20.0),  # two predators on one prey
        ([[0.0, 0.0], [5.0, 5.0]], [[0.1, 0.0], [5.0, 5.1]], 20.0),  # two separate pairs
        ([[0.0, 0.0]], [[0.125, 0.0]], 0.0),  # touching exactly: not closer than 0.125
        ([[0.0, 0.0]], [[0.124, 0.0]], 10.0),
    ],
)
def test_capture_reward_counts_every_prey_predator_pair(predators, prey, reward):
    n_pred, n_prey = 3, len(prey)
    env = predator_prey_v0.parallel_env(n_predators=n_pred, n_prey=n_prey, n_landmarks=0)
    park = [[FAR * (i + 1), -FAR] for i in range(n_pred - len(predators))]
    placed(env, predator_positions=predators + park, prey_positions=prey)
    assert env.capture_reward() == reward


def test_step_reward_is_the_shared_reward_of_the_state_after_moving():
    env = predator_prey_v0.parallel_env(n_predators=3, n_prey=1, n_landmarks=0)
    # Two predators 0.13 from the prey (not touching) rush in at full speed and touch it after
    # the move: the reward is the configuration's after physics, 0 before it.
    placed(
        env,
        predator_positions=[[-0.13, 0.0], [0.13, 0.0], [FAR, FAR]],
        predator_velocities=[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]],
        prey_positions=[[0.0, 0.0]],
    )
    assert env.capture_reward() == 0.0
    actions = {"predator_0": np.array([1.0, 0.0]), "predator_1": np.array([-1.0, 0.0]), "predator_2": np.zeros(2)}
    _, rewards, _, _, _ = env.step(actions)
    assert rewards == {agent: 20.0 for agent in env.possible_agents}


def test_velocity_is_integrated_before_position_with_damping():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(env)
    actions = still(env)
    actions["predator_0"] = np.array([1.0, 0.0], dtype=np.float32)
    start = full_state(env)["pos"][0].copy()
    env.step(actions)
    s = full_state(env)
    np.testing.assert_allclose(s["vel"][0], [0.3, 0.0], atol=1e-6)  # 0 * 0.75 + 3.0 * 0.1
    np.testing.assert_allclose(s["pos"][0] - start, [0.03, 0.0], atol=1e-5)  # moved with the new velocity
    env.step(actions)
    np.testing.assert_allclose(full_state(env)["vel"][0], [0.3 * 0.75 + 0.3, 0.0], atol=1e-6)


def test_out_of_range_actions_are_clipped_like_the_reference():
    a = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    b = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(a), placed(b)
    big, unit = still(a), still(b)
    big["predator_0"], unit["predator_0"] = np.array([7.0, -3.0]), np.array([1.0, -1.0])
    a.step(big), b.step(unit)
    np.testing.assert_array_equal(a.state(), b.state())


@pytest.mark.parametrize(("index", "cap"), [(0, 1.0), (3, 1.3)])
def test_speed_is_capped_per_entity_type(index, cap):
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    vel = [[0.0, 0.0]] * 3
    prey_vel = [[0.0, 0.0]]
    if index < 3:
        vel = [[9.0, 9.0], *vel[1:]]
    else:
        prey_vel = [[9.0, -9.0]]
    placed(env, predator_velocities=vel, prey_velocities=prey_vel)
    actions = still(env)
    actions["predator_0"] = np.array([1.0, 1.0])
    env.step(actions)
    speed = np.linalg.norm(full_state(env)["vel"][index])
    assert speed == pytest.approx(cap, rel=1e-6)


def test_speed_never_exceeds_the_caps_under_random_play():
    env = predator_prey_v0.parallel_env(n_predators=6, state_mode="full")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(25):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        speed = np.linalg.norm(full_state(env)["vel"], axis=1)
        assert (speed[:6] <= 1.0 + 1e-6).all() and (speed[6:] <= 1.3 + 1e-6).all()


def test_contact_pushes_overlapping_entities_apart_symmetrically():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(env, predator_positions=[[0.0, 0.0], [0.05, 0.0], [FAR, FAR]])
    env.step(still(env))
    s = full_state(env)
    assert s["pos"][1, 0] - s["pos"][0, 0] > 0.05  # further apart than the 0.05 they started at
    np.testing.assert_allclose(s["vel"][0], -s["vel"][1], atol=1e-7)  # equal and opposite
    # penetration 0.1 -> force 100 * 0.1 = 10 per entity -> velocity 1.0 along the line of centres
    np.testing.assert_allclose(s["vel"][1], [1.0, 0.0], atol=1e-3)


def test_landmarks_are_immovable_and_push_agents_out():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(env, predator_positions=[[0.2, 0.0], [FAR, FAR], [FAR, -FAR]], landmark_positions=[[0.0, 0.0], [-FAR, 0]])
    before = env.state()[16:].copy()
    env.step(still(env))
    np.testing.assert_array_equal(env.state()[16:], before)
    assert full_state(env)["vel"][0, 0] > 0  # pushed away from the landmark at the origin


def test_prey_flees_from_its_closest_predator():
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    placed(env, predator_positions=[[-0.3, 0.0], [-2.0, 3.0], [3.0, -2.0]], prey_positions=[[0.0, 0.0]])
    for _ in range(5):
        env.step(still(env))
    s = full_state(env)
    prey, hunter = s["pos"][3], s["pos"][0]
    # Moved away along +x, the direction away from predator_0, at close to its full force (the
    # best of 100 candidates is nearly the unit vector): 0.1 + 0.175 + ... over five steps.
    assert prey[0] > 0.07 and abs(prey[1]) < prey[0] / 2
    assert np.linalg.norm(prey - hunter) > 0.37


def test_cornered_prey_with_every_candidate_blocked_stays_put():
    # A predator so large that every candidate endpoint of the prey's unit disk touches it.
    env = PredatorPreyEnv(n_predators=3, n_prey=1, n_landmarks=0, predator_radius=2.0)
    placed(env, predator_positions=[[0.0, 0.0], [FAR, FAR], [FAR, -FAR]], prey_positions=[[0.01, 0.0]])
    np.testing.assert_array_equal(env._prey_force(), [0.0])


def test_truncation_after_25_steps_without_termination():
    env = predator_prey_v0.parallel_env(n_predators=3)
    env.reset(seed=0)
    for t in range(1, 26):
        _, _, terms, truncs, _ = env.step(still(env))
        assert not any(terms.values())
        assert all(truncs.values()) == (t == 25)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_episode_length_is_configurable():
    env = predator_prey_v0.parallel_env(n_predators=3, max_cycles=3)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step(still(env))
        steps += 1
    assert steps == 3


def test_matches_the_loop_based_reference_step_by_step():
    rng = np.random.default_rng(7)
    env = predator_prey_v0.parallel_env(n_predators=6, state_mode="full")
    ref = ReferenceWorld(6, 2, 4)
    pred, prey, land = rng.uniform(-0.6, 0.6, (6, 2)), rng.uniform(-0.6, 0.6, (2, 2)), rng.uniform(-0.9, 0.9, (4, 2))
    obs, _ = env.reset(seed=1, options={"predator_positions": pred, "prey_positions": prey, "landmark_positions": land})
    ref.pos = [p.copy() for p in np.concatenate([pred, prey, land])]
    captures = 0
    for _ in range(25):
        for i, agent in enumerate(env.possible_agents):
            np.testing.assert_allclose(obs[agent], ref.observation(i), atol=1e-5)
        # Seen by the reference as they are by the env: the candidates this step will use.
        offsets = env._offsets[env._offset_cursor % len(env._offsets)]
        actions = rng.uniform(-1.2, 1.2, (6, 2))
        # Steer predators towards the prey so that contacts and captures happen.
        actions[:3] += np.sign(np.array(ref.pos[6]) - np.array(ref.pos[:3]))
        obs, rewards, _, _, _ = env.step(dict(zip(env.agents, actions)))
        expected = ref.step(actions, offsets)
        captures += expected > 0
        assert rewards["predator_0"] == expected
        np.testing.assert_allclose(full_state(env)["pos"], np.array(ref.pos[:8]), atol=1e-5)
        np.testing.assert_allclose(full_state(env)["vel"], np.array(ref.vel), atol=1e-5)
    assert captures > 0, "the scenario should exercise the reward"


def test_toroidal_world_wraps_positions_and_distances():
    env = predator_prey_v0.parallel_env(n_predators=3, toroidal=True, world_size=2.0, state_mode="full")
    obs, _ = env.reset(
        seed=0,
        options={
            "predator_positions": [[0.95, 0.0], [0.0, 0.5], [0.0, -0.5]],
            "prey_positions": [[-0.95, 0.0]],
            "landmark_positions": [[0.5, 0.9], [-0.5, -0.9]],
            "predator_velocities": [[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
        },
    )
    # the prey sits 0.1 away through the wrap, so it is adjacent, not 1.9 away
    np.testing.assert_allclose(obs["predator_0"][12:14], [0.1, 0.0], atol=1e-6)
    assert env.capture_reward() == 10.0
    env.reset(
        seed=0,
        options={
            "predator_positions": [[0.95, 0.0], [0.0, 0.5], [0.0, -0.5]],
            "prey_positions": [[-0.5, 0.0]],
            "predator_velocities": [[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
        },
    )
    actions = still(env)
    actions["predator_0"] = np.array([1.0, 0.0])
    env.step(actions)
    x = full_state(env)["pos"][:, 0]
    np.testing.assert_allclose(x[0], -0.95, atol=1e-6)  # 0.95 + 1.0 * 0.1 wrapped to the far edge


def test_seeded_resets_reproduce_trajectories():
    def rollout(seed: int) -> list[np.ndarray]:
        env = predator_prey_v0.parallel_env(n_predators=6)
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [env.state()]
        while env.agents:
            _obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
            out.append(env.state())
        return out

    first, second, other = rollout(5), rollout(5), rollout(6)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    assert not np.array_equal(first[0], other[0])


def rollout_with(step, env: PredatorPreyEnv, seed: int) -> list[np.ndarray]:
    """Observations, rewards and full states of one seeded episode, each step taken by ``step``."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [np.stack(list(obs.values()))]
    while env.agents:
        actions = rng.uniform(-1.5, 1.5, (env.n_predators, 2))  # some out of range: the clip too
        observations, reward = step(env, actions)
        out += [np.asarray(observations), np.array([reward]), env.state()]
    return out


@pytest.mark.parametrize("n_predators", [1, 3, 6])
def test_every_way_of_stepping_gives_the_same_episode_bit_for_bit(n_predators):
    def dicts(env, actions):
        obs, rewards, *_ = env.step(dict(zip(env.agents, actions)))
        return np.stack(list(obs.values())), rewards["predator_0"]

    def other_mapping(env, actions):  # not a dict: the general validation path
        obs, rewards, *_ = env.step(types.MappingProxyType(dict(zip(env.agents, actions))))
        return np.stack(list(obs.values())), rewards["predator_0"]

    def stacked(env, actions):
        obs, reward, *_ = env.step_stacked(actions)
        return obs, reward

    episodes = [
        rollout_with(step, predator_prey_v0.parallel_env(n_predators=n_predators, state_mode="full"), seed=4)
        for step in (dicts, other_mapping, stacked)
    ]
    for other in episodes[1:]:
        assert [a.tobytes() for a in episodes[0]] == [b.tobytes() for b in other]


def test_steps_leave_the_callers_actions_and_earlier_observations_alone():
    env = predator_prey_v0.parallel_env(n_predators=3)
    env.reset(seed=0)
    actions = np.array([[3.0, -2.0], [0.5, 0.5], [-1.5, 0.0]])
    first, reward, *_ = env.step_stacked(actions)
    kept = first.copy()
    np.testing.assert_array_equal(actions, [[3.0, -2.0], [0.5, 0.5], [-1.5, 0.0]])  # clipped inside, not here
    _, rewards, *_ = env.step(dict(zip(env.agents, actions)))
    np.testing.assert_array_equal(first, kept)  # a new array every step
    assert all(type(r) is float for r in [reward, *rewards.values()])


def test_huge_finite_actions_clip_like_any_other_out_of_range_action():
    a = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    b = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    a.reset(seed=2), b.reset(seed=2)
    a.step({agent: np.array([1e308, -1e308]) for agent in a.agents})  # their sum overflows; they are finite
    b.step({agent: np.array([1.0, -1.0]) for agent in b.agents})
    np.testing.assert_array_equal(a.state(), b.state())


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda env: pickle.loads(pickle.dumps(env))])
def test_a_copied_env_goes_on_exactly_as_the_original(duplicate):
    env = predator_prey_v0.parallel_env(n_predators=3, state_mode="full")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step({agent: rng.uniform(-1, 1, 2) for agent in env.agents})
    twin = duplicate(env)
    while env.agents:
        actions = {agent: rng.uniform(-1, 1, 2) for agent in env.agents}
        obs, rewards, *_ = env.step(actions)
        twin_obs, twin_rewards, *_ = twin.step(actions)
        assert rewards == twin_rewards
        assert all(np.array_equal(obs[agent], twin_obs[agent]) for agent in obs)
        np.testing.assert_array_equal(env.state(), twin.state())
    assert twin.agents == []


def test_rgb_array_render_draws_the_entities():
    env = predator_prey_v0.parallel_env(n_predators=3, render_mode="rgb_array")
    placed(
        env,
        predator_positions=[[0.0, 0.0], [0.5, 0.5], [-0.5, -0.5]],
        prey_positions=[[0.5, -0.5]],
        landmark_positions=[[-0.5, 0.5], [0.0, 1.0]],
    )
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert {(217, 64, 64), (64, 178, 89), (150, 150, 150), (240, 190, 190)} <= colours
    # the predator at the origin is drawn at the centre of the frame
    assert tuple(frame[200, 200]) == (217, 64, 64)


def test_human_render_without_a_display_fails_clearly(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="display"):
        predator_prey_v0.parallel_env(render_mode="human")


def test_render_without_a_mode_explains_how_to_get_frames():
    env = predator_prey_v0.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="rgb_array"):
        env.render()
