"""Multi-Agent HalfCheetah over gymnasium-robotics' MaMuJoCo: partitions, observations, state,
frames on a headless machine, and no noise from the libraries under it."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from ccfpg_envs import mamujoco_v0, rendering

# What decides MuJoCo's OpenGL backend: the fresh interpreters below start with none of them set,
# so that the automatic choice is what gets tested.
GL_VARIABLES = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
EGL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"


@pytest.fixture(scope="module")
def cheetah_6x1():
    env = mamujoco_v0.parallel_env(agent_conf="6x1")
    yield env
    env.close()


@pytest.mark.parametrize(("conf", "n_agents", "obs_dim", "act_dim"), [("2x3", 2, 3, 3), ("6x1", 6, 1, 1)])
def test_partitions_and_the_papers_observation_setting(conf, n_agents, obs_dim, act_dim):
    env = mamujoco_v0.parallel_env(agent_conf=conf)
    obs, _ = env.reset(seed=0)
    assert env.agents == [f"agent_{i}" for i in range(n_agents)]
    assert all(o.shape == (obs_dim,) and o.dtype == np.float32 for o in obs.values())
    assert all(env.action_space(a).shape == (act_dim,) for a in env.agents)
    assert env.state_space.shape == env.state().shape == (17,)
    assert env.state().dtype == np.float32
    env.close()


def test_each_agent_sees_only_its_own_joint_positions():
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    qpos = env.single_agent_env.unwrapped.data.qpos
    # HalfCheetah qpos: rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot; the
    # library lists an agent's joints foot first.
    np.testing.assert_allclose(obs["agent_0"], qpos[[5, 4, 3]], rtol=1e-6)
    np.testing.assert_allclose(obs["agent_1"], qpos[[8, 7, 6]], rtol=1e-6)
    env.close()


def test_the_librarys_richer_observations_stay_reachable():
    env = mamujoco_v0.parallel_env(agent_conf="6x1", observation="library")
    assert [env.observation_space(a).shape[0] for a in env.possible_agents] == [9, 9, 8, 9, 9, 8]
    env.close()
    # positions only, out to the neighbouring joint across the torso (bthigh <-> fthigh)
    env = mamujoco_v0.parallel_env(agent_conf="2x3", agent_obsk=1)
    assert [env.observation_space(a).shape[0] for a in env.possible_agents] == [4, 4]
    env.close()


def test_actions_drive_the_partitioned_joints(cheetah_6x1):
    env = cheetah_6x1
    env.reset(seed=0)
    actions = {a: np.zeros(1, dtype=np.float32) for a in env.agents}
    actions["agent_4"] = np.ones(1, dtype=np.float32)  # fshin
    env.step(actions)
    ctrl = env.single_agent_env.unwrapped.data.ctrl
    np.testing.assert_array_equal(ctrl, [0, 0, 0, 0, 1, 0])


def test_team_reward_is_forward_velocity_minus_control_cost(cheetah_6x1):
    env = cheetah_6x1
    env.reset(seed=0)
    actions = {a: np.full(1, 0.5, dtype=np.float32) for a in env.agents}
    _, rewards, _, _, infos = env.step(actions)
    info = infos["agent_0"]
    expected = info["x_velocity"] - 0.1 * 6 * 0.25
    assert len(set(rewards.values())) == 1
    assert rewards["agent_0"] == pytest.approx(expected)
    assert infos["agent_0"] is not infos["agent_1"]  # each agent owns its info dict


def test_truncates_at_1000_steps_and_then_refuses_to_step():
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    env.reset(seed=0)
    zero = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    steps, truncs = 0, {}
    while env.agents:
        _, _, terms, truncs, _ = env.step(zero)
        steps += 1
        assert not any(terms.values())
    assert steps == 1000 and all(truncs.values())
    assert env.possible_agents == ["agent_0", "agent_1"]  # not emptied along with agents
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zero)
    env.reset(seed=1)
    assert env.agents == env.possible_agents
    env.close()


def test_max_cycles_sets_the_time_limit():
    env = mamujoco_v0.parallel_env(agent_conf="6x1", max_cycles=7)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(1, dtype=np.float32) for a in env.agents})
        steps += 1
    assert steps == 7
    env.close()


def test_seeded_resets_reproduce_trajectories():
    def rollout() -> list[np.ndarray]:
        env = mamujoco_v0.parallel_env(agent_conf="2x3")
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        states = [env.state()]
        for _ in range(20):
            env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})
            states.append(env.state())
        env.close()
        return states

    assert all(np.array_equal(a, b) for a, b in zip(rollout(), rollout()))


def test_other_scenarios_pass_through_the_adapter():
    env = mamujoco_v0.parallel_env(scenario="Swimmer", agent_conf="2x1")
    obs, _ = env.reset(seed=0)
    assert len(obs) == 2 and env.state_space.shape == env.state().shape
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"agent_conf": "3x2"}, r"agent_conf for HalfCheetah must be one of \['2x3', '6x1'\]"),
        ({"scenario": "Cheetah"}, "scenario must be one of"),
        ({"observation": "full"}, r"observation must be one of \['paper', 'library'\]"),
        ({"max_cycles": 0}, "max_cycles must be an integer >= 1"),
    ],
)
def test_impossible_arguments_say_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mamujoco_v0.parallel_env(**kwargs)


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ({"agent_0": np.zeros(3)}, r"missing: \['agent_1'\]"),
        ({"agent_0": np.zeros(3), "agent_1": np.zeros(2)}, "must have shape"),
        ({"agent_0": np.zeros(3), "agent_1": np.array([0, np.nan, 0])}, r"NaN or infinite values for \['agent_1'\]"),
    ],
)
def test_bad_actions_never_reach_the_physics(actions, message):
    env = mamujoco_v0.parallel_env(agent_conf="2x3")
    env.reset(seed=0)
    before = env.state()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    np.testing.assert_array_equal(env.state(), before)
    env.close()


def _run_fresh(code: str, tmp_path: Path) -> tuple[subprocess.CompletedProcess, dict]:
    """Run ``code`` in a fresh, headless interpreter in an empty folder; its JSON result and output."""
    cwd, cache, result = tmp_path / "cwd", tmp_path / "cache", tmp_path / "result.json"
    cwd.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in GL_VARIABLES and k != "PYTHONWARNINGS"}
    env["XDG_CACHE_HOME"] = str(cache)
    done = subprocess.run(
        [sys.executable, "-c", code, str(result)], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done, json.loads(result.read_text())


def _offscreen_gl_or_skip() -> None:
    if sys.platform.startswith("linux") and not any(map(rendering.offscreen_gl_available, ("egl", "osmesa"))):
        if os.environ.get("CCFPG_REQUIRE_OFFSCREEN_GL") == "1":
            pytest.fail(f"neither EGL nor OSMesa loads; {rendering.offscreen_gl_install_hint()}")
        pytest.skip(f"no offscreen OpenGL here; {rendering.offscreen_gl_install_hint()}")


RENDER = """
import json, os, sys
import numpy as np
import ccfpg_envs

view = ccfpg_envs.make("MultiAgentHalfCheetah-2x3", render_mode="rgb_array")
view.reset(seed=0)
view.step(view.action_space.sample())
parallel = ccfpg_envs.make_parallel("MultiAgentHalfCheetah-2x3", render_mode="rgb_array")
parallel.reset(seed=0)
frames = {"joint view": view.render(), "parallel env": parallel.render()}
result = {
    name: {"shape": frame.shape, "dtype": str(frame.dtype), "std": float(frame.std()),
           "colours": len(np.unique(frame.reshape(-1, frame.shape[-1]), axis=0))}
    for name, frame in frames.items()
}
result["MUJOCO_GL"] = os.environ.get("MUJOCO_GL")


def cheetah_pixels(frame):  # the body's orange and brown; the floor is green, white and black
    r, g, b = (frame[..., c].astype(int) for c in range(3))
    return int(((r - b > 60) & (r > g)).sum())


import mujoco
model, data = parallel.single_agent_env.unwrapped.model, parallel.single_agent_env.unwrapped.data
result["cheetah pixels"] = [cheetah_pixels(parallel.render())]
data.qpos[0] += 20.0  # 20 m down the track, as a running cheetah gets
mujoco.mj_forward(model, data)
result["cheetah pixels"].append(cheetah_pixels(parallel.render()))
view.close(), parallel.close()
open(sys.argv[1], "w").write(json.dumps(result))
"""


@pytest.mark.slow
def test_renders_the_cheetah_headless_choosing_the_backend_itself(tmp_path):
    _offscreen_gl_or_skip()
    done, result = _run_fresh(RENDER, tmp_path)
    expected_backend = ("egl", "osmesa") if sys.platform.startswith("linux") else (None,)
    assert result.pop("MUJOCO_GL") in expected_backend
    at_start, down_the_track = result.pop("cheetah pixels")
    assert at_start > 1000 and down_the_track > 0.5 * at_start  # the camera follows the cheetah
    for name, frame in result.items():
        assert frame["shape"] == [480, 480, 3] and frame["dtype"] == "uint8", name
        # a frame of the cheetah over the chequered floor, not a blank (black or one-colour) buffer
        assert frame["std"] > 20 and frame["colours"] > 16, (name, frame)
    assert done.stdout == done.stderr == ""  # no GLFW errors: GLFW is never tried without a display
    assert not (tmp_path / "cwd" / "MUJOCO_LOG.TXT").exists()


QUIET = """
import os, sys
import mujoco
import ccfpg_envs
from ccfpg_envs import mamujoco_v0

for env in (mamujoco_v0.parallel_env(agent_conf="2x3"), ccfpg_envs.make("MultiAgentHalfCheetah-6x1")):
    env.reset(seed=0)
    for _ in range(10):
        if isinstance(env, ccfpg_envs.JointView):
            env.step(env.action_space.sample())
        else:
            env.step({a: env.action_space(a).sample() for a in env.agents})
    env.close()
# A warning MuJoCo prints by design, to see where its log file goes; its console copy is muted.
sys.stdout.flush(), sys.stderr.flush()
devnull = os.open(os.devnull, os.O_WRONLY)
os.dup2(devnull, 1), os.dup2(devnull, 2)
env = mamujoco_v0.parallel_env(agent_conf="2x3")
unwrapped = env.single_agent_env.unwrapped
unwrapped.data.qpos[0] = float("nan")
mujoco.mj_checkPos(unwrapped.model, unwrapped.data)
open(sys.argv[1], "w").write("{}")
"""


@pytest.mark.slow
def test_making_and_stepping_the_env_is_quiet_and_leaves_no_log_in_the_working_directory(tmp_path):
    done, _ = _run_fresh(QUIET, tmp_path)
    # neither gymnasium-robotics' AdroitHand notice nor MuJoCo's settotalmass deprecation
    assert done.stdout == done.stderr == ""
    assert list((tmp_path / "cwd").iterdir()) == []
    log = tmp_path / "cache" / "ccfpg_envs" / "MUJOCO_LOG.TXT"
    assert "QPOS" in log.read_text()


def test_the_settotalmass_deprecation_is_logged_at_debug_level(caplog):
    caplog.set_level(logging.DEBUG, logger="ccfpg_envs.mamujoco")
    mamujoco_v0.parallel_env(agent_conf="2x3").close()
    deprecations = [r for r in caplog.records if "settotalmass" in r.getMessage()]
    assert deprecations and all(r.levelno == logging.DEBUG for r in deprecations)


@pytest.fixture
def headless(monkeypatch):
    """A Linux machine with no display and no GL variables; the environment comes back afterwards."""
    if not sys.platform.startswith("linux"):
        pytest.skip("the backend is only chosen on Linux")
    monkeypatch.setattr(rendering, "_chosen_backend", None)
    with mock.patch.dict(os.environ):
        for name in GL_VARIABLES:
            os.environ.pop(name, None)
        yield


def test_without_egl_or_osmesa_the_message_names_the_debian_packages(headless, monkeypatch):
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: False)
    with pytest.raises(RuntimeError, match="no display is set") as raised:
        mamujoco_v0.parallel_env(agent_conf="2x3", render_mode="rgb_array")
    assert EGL_PACKAGES in str(raised.value) and "libosmesa6" in str(raised.value)
    assert "MUJOCO_GL" not in os.environ


def test_egl_first_then_osmesa(headless, monkeypatch):
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: backend == "osmesa")
    assert rendering.choose_offscreen_gl() == "osmesa" and os.environ["MUJOCO_GL"] == "osmesa"
    assert rendering.choose_offscreen_gl() == "osmesa"  # the earlier choice, still in force
    monkeypatch.setattr(rendering, "_chosen_backend", None)
    del os.environ["MUJOCO_GL"]
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: True)
    assert rendering.choose_offscreen_gl() == "egl"


USER_CHOICES = [
    {"MUJOCO_GL": "osmesa"},
    {"DISPLAY": ":0"},
    {"WAYLAND_DISPLAY": "wayland-0"},
    {"PYOPENGL_PLATFORM": "x11"},
]


@pytest.mark.parametrize("variables", USER_CHOICES)
def test_a_backend_display_or_platform_the_user_set_is_left_alone(headless, monkeypatch, variables):
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: pytest.fail("probed"))
    os.environ.update(variables)
    assert rendering.choose_offscreen_gl() is None
    assert {k: os.environ.get(k) for k in GL_VARIABLES if k in os.environ} == variables


def test_a_pyopengl_platform_restricts_the_choice_to_it(headless, monkeypatch):
    monkeypatch.setattr(rendering, "offscreen_gl_available", lambda backend: backend == "egl")
    os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    with pytest.raises(RuntimeError, match=r"PYOPENGL_PLATFORM=osmesa .*libosmesa6"):
        rendering.choose_offscreen_gl()


def test_human_rendering_without_a_display_says_so(headless):
    with pytest.raises(ValueError, match='render_mode="human" needs a display'):
        mamujoco_v0.parallel_env(agent_conf="2x3", render_mode="human")
