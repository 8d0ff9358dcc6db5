"""What every sb3_ccfpg algorithm adds to its SB3 base class, whatever the family."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_ccfpg.common import hyperparameters
from sb3_ccfpg.common.joint_view import as_joint_env, check_observation, registered_kwargs
from sb3_ccfpg.common.saves import check_saved_by


class JointViewAlgorithm:
    """Listed before SB3's base class (``class CCFPG(JointViewAlgorithm, OffPolicyAlgorithm)``):
    ``learn`` refuses a negative step count (SB3 returns silently), ``predict`` says what a
    joint-view observation is instead of failing on its shape, ``set_env`` and
    ``load(env=...)`` take what the constructor takes (ids, PettingZoo envs), and ``load``
    refuses another algorithm's save, naming the class that loads it, and the action space draws
    the warm-up's random actions from a stream of its own (:func:`action_space_seed`)."""

    #: whether this model has warned that an agent left an episode early (not saved)
    _departure_warned: bool = False

    def learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = None,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> Any:
        """SB3's ``learn``; ``log_interval`` ``None``: the base class's (4 off-policy, 1 on-policy);
        ``tb_log_name`` ``None``: the class's name."""
        total_timesteps = hyperparameters.check_total_timesteps(total_timesteps)
        interval = {} if log_interval is None else {"log_interval": log_interval}
        return super().learn(  # type: ignore[misc]
            total_timesteps=total_timesteps,
            callback=callback,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
            **interval,
        )

    def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
        """SB3's progress left, at least 0: collection in whole episodes or rollouts can run past the
        total, and a schedule read below 0 (``lambda p: 1e-3 * p``) would give a negative rate."""
        super()._update_current_progress_remaining(num_timesteps, total_timesteps)  # type: ignore[misc]
        self._current_progress_remaining = max(0.0, self._current_progress_remaining)

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        """SB3's episode statistics; and a warning, once, when an agent leaves an episode the
        others go on with (``info["active"]`` of the joint view), for what then becomes of it."""
        super()._update_info_buffer(infos, dones)  # type: ignore[misc]
        if self._departure_warned:
            return
        ended = np.zeros(len(infos), dtype=bool) if dones is None else dones
        if any(not done and not np.all(info.get("active", True)) for info, done in zip(infos, ended)):
            self._departure_warned = True  # once per model: Python's own once-per-place is reset by any filter change
            warnings.warn(
                f"{type(self).__name__}: an agent left its episode before the others; it stays in the team with zero "
                "observations (its actions are dropped): its actor, messages and Q_i still take part, as PyMARL keeps "
                "SMAC's dead agents in. Nothing here masks them (README: 'Agents that leave').",
                UserWarning,
                stacklevel=2,
            )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_departure_warned"]  # type: ignore[misc]

    def predict(
        self,
        observation: Any,
        state: tuple[Any, ...] | None = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[Any, tuple[Any, ...] | None]:
        check_observation(observation, self.observation_space)  # type: ignore[attr-defined]
        return super().predict(observation, state, episode_start, deterministic)  # type: ignore[misc]

    def set_random_seed(self, seed: int | None = None) -> None:
        super().set_random_seed(seed)  # type: ignore[misc]
        if seed is not None:
            self.action_space.seed(action_space_seed(seed))  # type: ignore[attr-defined]

    def _take_threads(self, n_threads: int | None, constructing: bool) -> None:
        """``n_threads``, applied now and saved. SB3's ``load`` constructs with
        ``_init_setup_model=False``: the save's (or load's ``n_threads=...``) then applies in
        ``_setup_model`` (:meth:`_apply_threads`), and a save without one leaves torch alone."""
        self.n_threads = n_threads if constructing else None
        self._apply_threads()

    def _check_policy_name(self, policy: Any) -> None:
        """A policy given by name is one of ``policy_aliases`` (SB3 would say only "Policy X unknown")."""
        aliases = list(self.policy_aliases)  # type: ignore[attr-defined]
        if isinstance(policy, str) and policy not in aliases:
            raise ValueError(f"policy must be one of {aliases}, got {policy!r}")

    def _apply_threads(self) -> None:
        if self.n_threads is not None:
            th.set_num_threads(self.n_threads)

    def _record_task(self, env: Any, env_id: str | None) -> None:
        """Saved with the model: the registered task (``ccfpg evaluate model.zip`` needs no
        ``--env``) and the keyword arguments its env was made with."""
        self.env_id = env_id
        self.env_kwargs = registered_kwargs(env) if env_id else None

    @classmethod
    def _wrap_env(cls, env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        return BaseAlgorithm._wrap_env(as_joint_env(env, cls.__name__)[0], verbose, monitor_wrapper)

    @classmethod
    def load(cls, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None,
             print_system_info: bool = False, force_reset: bool = True, **kwargs: Any) -> Any:  # fmt: skip
        check_saved_by(cls, path)
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)  # type: ignore[misc]


def action_space_seed(seed: int) -> int:
    """The seed of the action space for a run seeded with ``seed``: a child of ``seed``'s
    ``SeedSequence``, not ``seed`` itself.

    SB3 seeds the action space with ``seed``, and a Gymnasium or PettingZoo env reset with the same
    ``seed`` draws from the very same stream (``PCG64(SeedSequence(seed))``): the warm-up's "random"
    actions were then the env's own draws. On the relay game every agent's action equalled its
    private value, so its critics could not tell an action's effect from the observation's; on
    HalfCheetah the first steps' actions were the first reset's initial-state noise.
    """
    return int(np.random.SeedSequence(seed).spawn(1)[0].generate_state(1)[0])
