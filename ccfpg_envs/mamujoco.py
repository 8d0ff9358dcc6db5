"""Multi-Agent MuJoCo (HalfCheetah 2x3 and 6x1 by default) over ``gymnasium_robotics.mamujoco_v1``.

The library's parallel env is close to what the paper used, but it lacks a ``state_space``,
returns float64, keeps stepping after the time limit (with ``agents == []``), and shares one
``agents`` list object with ``possible_agents``. This adapter fixes those, defaults to the paper's
observation setting (each agent sees only the positions of its own joints), and validates
actions before they reach the physics. Any other MaMuJoCo scenario and partition passes through.

Rendering offscreen (``"rgb_array"``, ``"depth_array"``) picks an OpenGL backend that needs no
display (:func:`ccfpg_envs.rendering.choose_offscreen_gl`). What the libraries would print on every
env (gymnasium-robotics' Adroit notice, MuJoCo's ``settotalmass`` deprecation) is kept quiet, and
MuJoCo's log file goes to a cache folder instead of the working directory.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ccfpg_envs._actions import check_stacked, concat_actions, stack_actions
from ccfpg_envs._spaces import unbounded_box
from ccfpg_envs.rendering import choose_offscreen_gl, display_available, offscreen_gl_failure

OBSERVATION_SETTINGS = {
    # The paper, sections 5.2-5.3: "each agent can observe only the positions of its own body parts".
    "paper": {"agent_obsk": 0, "local_categories": [["qpos"]], "global_categories": ()},
    # gymnasium-robotics' own defaults: neighbours at distance 1, qpos+qvel, root globals.
    "library": {"agent_obsk": 1, "local_categories": None, "global_categories": None},
}
KNOWN_PARTITIONS = {"HalfCheetah": ("2x3", "6x1")}
OFFSCREEN_RENDER_MODES = ("rgb_array", "depth_array")
_UNSET: Any = object()
# The start of the deprecation MuJoCo 4 warns of when it compiles Gymnasium's HalfCheetah XML.
_SETTOTALMASS_DEPRECATION = "compiler attribute 'settotalmass' is deprecated"
logger = logging.getLogger(__name__)


#: the camera of the scenario's model that follows the robot, rendered unless the user names one
TRACKING_CAMERAS = {"HalfCheetah": "track"}


class MaMuJoCoEnv(ParallelEnv):
    """A MaMuJoCo task as a PettingZoo ``ParallelEnv`` with a global state.

    :param scenario: the MuJoCo task (``"HalfCheetah"``, ``"Ant"``, ...)
    :param agent_conf: the partition of joints into agents (``"2x3"``, ``"6x1"`` for HalfCheetah)
    :param observation: ``"paper"`` (own joints' positions only) or ``"library"`` (the
        library's defaults); ``agent_obsk``, ``local_categories`` and ``global_categories``
        override single fields of the chosen setting
    :param agent_obsk: graph distance of the joints an agent observes
    :param local_categories: per distance, the observed quantities (``[["qpos"]]``, ...)
    :param global_categories: quantities of the global (root) nodes every agent observes
    :param max_cycles: steps before truncation (the underlying env's time limit)
    :param render_mode: as the underlying Gymnasium MuJoCo env; ``"rgb_array"`` and
        ``"depth_array"`` work without a display (EGL or OSMesa), ``"human"`` needs one; HalfCheetah
        is seen through its model's tracking camera unless ``camera_id``/``camera_name`` says otherwise
    :param gym_kwargs: passed to the underlying Gymnasium MuJoCo env
    """

    metadata = {"name": "mamujoco_v0", "render_modes": ["human", "rgb_array", "depth_array"], "is_parallelizable": True}

    def __init__(
        self,
        scenario: str = "HalfCheetah",
        agent_conf: str = "6x1",
        observation: str = "paper",
        agent_obsk: int | None = _UNSET,
        local_categories: list[list[str]] | None = _UNSET,
        global_categories: tuple[str, ...] | None = _UNSET,
        max_cycles: int = 1000,
        render_mode: str | None = None,
        **gym_kwargs: Any,
    ) -> None:
        if observation not in OBSERVATION_SETTINGS:
            raise ValueError(f"observation must be one of {list(OBSERVATION_SETTINGS)}, got {observation!r}")
        if isinstance(max_cycles, bool) or not isinstance(max_cycles, (int, np.integer)) or max_cycles < 1:
            raise ValueError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
        if render_mode == "human" and not display_available():
            raise ValueError('render_mode="human" needs a display and none is set (DISPLAY); use "rgb_array"')
        # Before the library env exists, so that the first `import mujoco` already sees the backend.
        self._offscreen_gl = choose_offscreen_gl() if render_mode in OFFSCREEN_RENDER_MODES else None
        self._rendered = False
        setting = dict(OBSERVATION_SETTINGS[observation])
        for key, value in [
            ("agent_obsk", agent_obsk),
            ("local_categories", local_categories),
            ("global_categories", global_categories),
        ]:
            if value is not _UNSET:
                setting[key] = value
        if observation == "paper" and local_categories is _UNSET and setting["agent_obsk"]:
            # positions only, at every graph distance the agent observes
            setting["local_categories"] = [["qpos"]] * (setting["agent_obsk"] + 1)
        if (
            render_mode is not None
            and scenario in TRACKING_CAMERAS
            and not {"camera_id", "camera_name"} & set(gym_kwargs)
        ):
            # Gymnasium's default for these is a free camera fixed on the start (its default camera
            # config overrides the model's own camera): a running cheetah leaves the picture
            gym_kwargs = {**gym_kwargs, "camera_name": TRACKING_CAMERAS[scenario]}
        self._env = _make_library_env(scenario, agent_conf, setting, max_cycles, render_mode, gym_kwargs)
        self.scenario, self.agent_conf, self.max_cycles = scenario, agent_conf, max_cycles
        self.render_mode = render_mode
        # the physics' frame rate (1 / dt), for video writers and GIFs
        self.metadata = {**type(self).metadata, "render_fps": self.single_agent_env.metadata.get("render_fps")}
        self.possible_agents = list(self._env.possible_agents)
        self.agents: list[str] = []
        self.observation_spaces = {
            agent: unbounded_box(self._env.observation_space(agent).shape) for agent in self.possible_agents
        }
        self.action_spaces = {agent: self._env.action_space(agent) for agent in self.possible_agents}
        self._obs_dims = [self.observation_spaces[a].shape[0] for a in self.possible_agents]
        self._action_dims = [self.action_spaces[a].shape[0] for a in self.possible_agents]
        self._uniform_actions = len(set(self._action_dims)) == 1
        # Where each agent's action entries go in the single-agent action vector, and where each
        # entry of the padded (N, widest) stack comes from in the concatenated actions.
        self._action_index = np.array(
            [node.act_ids for partition in self._env.agent_action_partitions for node in partition]
        )
        width = max(self._action_dims)
        self._stacked_action_index = np.concatenate([np.arange(d) + i * width for i, d in enumerate(self._action_dims)])
        self._global_action = np.zeros(self.single_agent_env.action_space.shape, dtype=np.float64)
        self.state_space = unbounded_box(self._env.state().shape)
        self._obs_index = _verified_observation_index(self._env, self._obs_dims)
        self._observation = np.zeros((len(self.possible_agents), max(self._obs_dims)), dtype=np.float32)
        self._state = np.zeros(self.state_space.shape, dtype=np.float32)

    @property
    def single_agent_env(self) -> Any:
        """The single-agent Gymnasium MuJoCo env the team drives (``.unwrapped.data`` is the physics)."""
        return self._env.single_agent_env

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        single_obs, info = self.single_agent_env.reset(seed=seed, options=options)
        self.agents = self.possible_agents[:]
        self._observe(single_obs)
        return self._observation_dict(), {agent: dict(info) for agent in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        agents = self.agents
        if self._uniform_actions:
            flat = stack_actions(actions, agents, self._action_dims[0]).reshape(-1)
        else:
            flat = concat_actions(actions, agents, self._action_dims)
        reward, terminated, truncated, info = self._advance(flat)
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        return self._observation_dict(), rewards, terminations, truncations, {a: dict(info) for a in agents}

    def step_stacked(self, actions: np.ndarray):
        """Step with all agents' actions as one zero-padded ``(N, widest action)`` array.

        ``JointView``'s fast path; entries past an agent's own action width are ignored.

        :return: observations ``(N, widest observation)`` zero-padded, team reward, terminated,
            truncated, infos
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        agents = self.agents
        stacked = check_stacked(actions, agents, max(self._action_dims))
        reward, terminated, truncated, info = self._advance(stacked.reshape(-1)[self._stacked_action_index])
        return self._observation, reward, terminated, truncated, {a: dict(info) for a in agents}

    def _advance(self, flat_action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        """Step the physics with the agents' concatenated, validated actions."""
        global_action = self._global_action.copy()
        global_action[self._action_index] = flat_action
        single_obs, reward, terminated, truncated, info = self.single_agent_env.step(global_action)
        self._observe(single_obs)
        if terminated or truncated:
            self.agents = []
        return float(reward), bool(terminated), bool(truncated) and not terminated, info

    def _observe(self, single_obs: np.ndarray) -> None:
        """Cut the agents' observations (zero-padded rows) and the state out of the physics."""
        self._state = single_obs.astype(np.float32)
        if self._obs_index is not None:
            self._observation = np.append(self._state, np.float32(0.0))[self._obs_index]
            return
        observation = np.zeros_like(self._observation)
        for i, obs in enumerate(self._env._get_obs().values()):
            observation[i, : obs.size] = obs
        self._observation = observation

    def _observation_dict(self) -> dict[str, np.ndarray]:
        rows = self._observation
        return {agent: rows[i, :d] for i, (agent, d) in enumerate(zip(self.possible_agents, self._obs_dims))}

    def state(self) -> np.ndarray:
        return self._state.copy()

    def render(self) -> np.ndarray | None:
        if self._offscreen_gl is None or self._rendered:
            return self._env.render()
        # The first frame creates the GL context: where the backend chosen for the user lacks a
        # piece (Mesa's driver, say), say which packages provide it rather than only what broke.
        try:
            frame = self._env.render()
        except Exception as error:
            raise RuntimeError(offscreen_gl_failure(self._offscreen_gl, error)) from error
        self._rendered = True
        return frame

    def close(self) -> None:
        self._env.close()


def _verified_observation_index(library_env: Any, obs_dims: list[int]) -> np.ndarray | None:
    """Where each agent's observation sits in the single-agent observation, when provably so.

    The library builds every agent's observation node by node on each step, which costs more than
    the physics. For the categories the single-agent observation contains, the library also
    knows each entry's index in it (``observation_factorization``); the index is only trusted
    after it reproduced the library's own observations on random physics states. The result is
    padded to the widest agent with the index one past the end (a zero appended at run time).

    :return: an ``(N, widest)`` index array, or ``None`` to build observations the library's way
    """
    import mujoco

    factorization = library_env.observation_factorization
    if factorization is None:
        return None
    agents = library_env.possible_agents
    env = library_env.single_agent_env.unwrapped
    size = env.observation_space.shape[0]
    index = np.full((len(agents), max(obs_dims)), size)
    for i, agent in enumerate(agents):
        if len(factorization[agent]) != obs_dims[i]:
            return None
        index[i, : obs_dims[i]] = factorization[agent]
    rng = np.random.default_rng(0)
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    try:
        for _ in range(3):
            env.data.qpos[:] = rng.normal(size=qpos.shape)
            env.data.qvel[:] = rng.normal(size=qvel.shape)
            mujoco.mj_forward(env.model, env.data)
            single = np.append(env._get_obs(), 0.0)
            for i, obs in enumerate(library_env._get_obs().values()):
                if not np.array_equal(single[index[i, : obs.size]], obs):
                    return None
    finally:
        env.data.qpos[:], env.data.qvel[:] = qpos, qvel
        mujoco.mj_forward(env.model, env.data)
    return index


def _make_library_env(
    scenario: str,
    agent_conf: str,
    setting: dict[str, Any],
    max_cycles: int,
    render_mode: str | None,
    gym_kwargs: dict[str, Any],
) -> Any:
    # Imported here: gymnasium_robotics is slow to import, and predator-prey users never need it.
    with _adroit_notice_hidden():
        from gymnasium_robotics.envs.multiagent_mujoco import mujoco_multi
        from gymnasium_robotics.envs.multiagent_mujoco.obsk import get_parts_and_edges

    scenarios = [*mujoco_multi._MUJOCO_GYM_ENVIROMENTS, "ManySegmentAnt", "ManySegmentSwimmer", "CoupledHalfCheetah"]
    if scenario not in scenarios:
        raise ValueError(f"scenario must be one of {scenarios}, got {scenario!r}")
    try:
        get_parts_and_edges(scenario, agent_conf)
    except Exception as error:  # the library raises a bare Exception for an unknown partition
        known = KNOWN_PARTITIONS.get(scenario)
        allowed = f"one of {list(known)}" if known else "a partition gymnasium-robotics defines for it"
        raise ValueError(f"agent_conf for {scenario} must be {allowed}, got {agent_conf!r} ({error})") from None
    _keep_mujoco_log_out_of_the_working_directory()
    with _mujoco_warnings_logged():
        return mujoco_multi.MultiAgentMujocoEnv(
            scenario, agent_conf, render_mode=render_mode, max_episode_steps=max_cycles, **setting, **gym_kwargs
        )


@contextlib.contextmanager
def _adroit_notice_hidden() -> Iterator[None]:
    """Keep gymnasium-robotics from printing its Adroit notice while it is first imported.

    gymnasium-robotics (1.2.1 to 1.4.2) prints, not warns, to stderr at import that the dense
    AdroitHand rewards changed, reading the text from farama-notifications' table: the notice
    concerns envs this project never makes. Only the Adroit entries leave the table, and only for
    the import; anything else the import prints still shows.
    """
    try:
        from farama_notifications import notifications

        table = notifications.get("gymnasium_robotics")
    except Exception:  # no table, or another shape of it: nothing to hide
        table = None
    if not isinstance(table, dict):
        yield
        return
    hidden = {version: text for version, text in table.items() if isinstance(text, str) and "AdroitHand" in text}
    for version in hidden:
        del table[version]
    try:
        yield
    finally:
        table.update(hidden)


@contextlib.contextmanager
def _mujoco_warnings_logged() -> Iterator[None]:
    """Route MuJoCo's warnings to this module's logger while the library env compiles its model.

    Gymnasium's HalfCheetah XML sets ``settotalmass``, which MuJoCo 4 deprecates, so by default
    every env prints the deprecation and appends it to ``MUJOCO_LOG.TXT``. A copy of the XML
    without the attribute, its masses rescaled after compiling (``mj_setTotalmass``, which gives
    the same model), would avoid it, but would fork an asset that is Gymnasium's to update. The
    deprecation is logged at debug level; any other warning at warning level, or handed to a
    warning handler installed before.
    """
    import mujoco

    previous = mujoco.get_mju_user_warning()

    def handle(message: str) -> None:
        if message.startswith(_SETTOTALMASS_DEPRECATION):
            logger.debug("MuJoCo: %s", message)
        elif previous is not None:
            previous(message)
        else:
            logger.warning("MuJoCo: %s", message)

    mujoco.set_mju_user_warning(handle)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


@functools.cache
def _keep_mujoco_log_out_of_the_working_directory() -> None:
    """Point MuJoCo's log file into a cache folder, where it is still the default ``MUJOCO_LOG.TXT``.

    MuJoCo appends each warning and error to that file in whatever the working directory is,
    which would leave it in the user's folders; the console messages stay as they are. The
    folder is ``$XDG_CACHE_HOME/ccfpg_envs``, else ``~/.cache/ccfpg_envs``; where it cannot be
    made, MuJoCo writes no log file.
    """
    import mujoco

    if not hasattr(mujoco, "MjLogConfig"):  # MuJoCo before the configurable log: nothing to point
        return
    config = mujoco.MjLogConfig.get()
    if config.logfile != "MUJOCO_LOG.TXT":  # a path the user chose
        return
    try:
        folder = Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "ccfpg_envs"
        folder.mkdir(parents=True, exist_ok=True)
        logfile = str(folder.resolve() / "MUJOCO_LOG.TXT")
    except (OSError, RuntimeError):  # RuntimeError: no home directory to expand
        logfile = ""
    if logfile and len(logfile.encode()) < 1024:  # MuJoCo keeps the path in a char[1024]
        config.logfile = logfile
    else:
        config.logto_file = False
    config.set()
