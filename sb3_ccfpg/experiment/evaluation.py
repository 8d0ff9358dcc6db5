"""The paper's evaluation protocol as an SB3 callback.

"We pause training every fixed number of timesteps (2000 timesteps for Continuous Predator-Prey
and 4000 timesteps for MAMuJoCo) and run a fixed number of evaluation episodes (10) with each
agent performing action selection greedily" (section 5).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor

from sb3_ccfpg.common.joint_view import registered_id

#: env steps between evaluations, by task family (the paper's protocol)
EVAL_INTERVALS = {"PredatorPrey": 2000, "MultiAgentHalfCheetah": 4000}
CSV_FIELDS = ["timesteps", "mean", "std", "min", "max", "episodes"]
#: ``diagnostics.csv``: at each evaluation, the greedy return with m_agg = 0 and what the last
#: update logged under ``train/`` (empty where it does not apply, e.g. no attention)
DIAGNOSTIC_FIELDS = [
    "timesteps", "return", "return_messages_zeroed", "actions_at_bounds", "pre_tanh_abs", "attention_entropy",
    "message_norm", "encoder_moved", "aggregator_moved", "message_staleness",
]  # fmt: skip


def eval_interval(env_id: str | None) -> int:
    """The paper's evaluation interval for ``env_id`` (4,000 steps for any other env)."""
    family = (env_id or "").split("-")[0]
    return EVAL_INTERVALS.get(family, 4000)


def _monitored(eval_env: Any) -> Any:
    """``eval_env`` under a Monitor: episode returns as the env gives them, whatever wraps it."""
    if isinstance(eval_env, gymnasium.Env) and not is_wrapped(eval_env, Monitor):
        return Monitor(eval_env)
    return eval_env


def greedy_returns(model: Any, eval_env: Any, n_episodes: int = 10, messages_zeroed: bool = False) -> np.ndarray:
    """The returns of ``n_episodes`` greedy episodes of ``model`` in ``eval_env``: one evaluation
    of the paper's protocol, as :class:`PaperEvaluation` makes it, for callers that drive training
    themselves (the tuner).

    :param messages_zeroed: no agent receives a message (``m_agg = 0``; FCMNet: no channel state
        from the agents before it), so what the messages are worth is the difference; needs a model
        that communicates
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    if messages_zeroed:
        if not communicates(model):
            raise ValueError(f"{type(model).__name__} sends no messages: there are none to set to zero")
        with model.policy.zeroed_messages():
            return greedy_returns(model, eval_env, n_episodes)
    returns, _ = evaluate_policy(
        model, _monitored(eval_env), n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True,
        warn=False,
    )  # fmt: skip
    return np.asarray(returns, dtype=float)


def communicates(model: Any) -> bool:
    """Whether ``model`` sends messages (CCFPG, CCFPG w/o attention, FCMNet; not FACMAC, G2ANet)."""
    return bool(getattr(model.policy, "communicates", False))


class PaperEvaluation(EvalCallback):
    """Every ``every_steps`` env steps, ``n_episodes`` greedy episodes in a separate env.

    Counts env steps (all training envs together), not callback calls, so the interval does not
    depend on the number of envs. Writes SB3's ``evaluations.npz`` and an ``evaluations.csv``
    (timestep, mean, std, min, max, episodes) to ``run_dir``; when these already exist (a resumed
    run) the curve continues where it stopped.

    :param eval_env: the evaluation env (not the training env)
    :param run_dir: folder of the run
    :param every_steps: env steps between evaluations (default: the paper's for ``env_id``)
    :param n_episodes: greedy episodes per evaluation
    :param env_id: the task, for the default interval (``None``: the id ``eval_env`` was made from)
    :param zeroed_env: a second evaluation env: with it, each evaluation also runs the greedy
        episodes with every ``m_agg`` set to 0 there, and ``diagnostics.csv`` records that return
        beside the training diagnostics (a separate env, so the paper's evaluation episodes stay
        those it would be without)
    """

    def __init__(
        self,
        eval_env: Any,
        run_dir: str | Path,
        every_steps: int | None = None,
        n_episodes: int = 10,
        env_id: str | None = None,
        verbose: int = 0,
        zeroed_env: Any = None,
    ):
        super().__init__(
            _monitored(eval_env), n_eval_episodes=n_episodes, eval_freq=0, log_path=str(run_dir), verbose=verbose
        )
        self.every_steps = every_steps or eval_interval(env_id or registered_id(eval_env))
        if self.every_steps < 1:
            raise ValueError(f"every_steps must be >= 1, got {self.every_steps}")
        self.run_dir = Path(run_dir)
        self.csv_path = self.run_dir / "evaluations.csv"
        self.diagnostics_path = self.run_dir / "diagnostics.csv"
        self.zeroed_env = zeroed_env
        self._next_eval = self.every_steps
        self._load_previous()

    def _load_previous(self) -> None:
        npz = self.run_dir / "evaluations.npz"
        if npz.exists():
            data = np.load(npz)
            self.evaluations_timesteps = [int(t) for t in data["timesteps"]]
            self.evaluations_results = [list(r) for r in data["results"]]
            self.evaluations_length = [list(r) for r in data["ep_lengths"]]

    def _init_callback(self) -> None:
        super()._init_callback()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        done = self.evaluations_timesteps[-1] if self.evaluations_timesteps else 0
        self._next_eval = (max(done, self.model.num_timesteps) // self.every_steps + 1) * self.every_steps

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next_eval:
            return True
        while self._next_eval <= self.num_timesteps:
            self._next_eval += self.every_steps
        self.eval_freq = 1  # EvalCallback evaluates when n_calls % eval_freq == 0
        try:
            continue_training = super()._on_step()
        finally:
            self.eval_freq = 0
        self._append_csv(self.evaluations_timesteps[-1], self.evaluations_results[-1])
        if self.zeroed_env is not None:
            self._append_diagnostics(self.evaluations_timesteps[-1], self.evaluations_results[-1])
        return continue_training

    def _append_diagnostics(self, timestep: int, returns: list[float]) -> None:
        zeroed = (
            greedy_returns(self.model, self.zeroed_env, self.n_eval_episodes, messages_zeroed=True).mean()
            if communicates(self.model)
            else None
        )
        logged = getattr(self.model, "last_diagnostics", {})
        row = {"timesteps": timestep, "return": float(np.mean(returns)), "return_messages_zeroed": zeroed, **logged}
        new = not self.diagnostics_path.exists() or self.diagnostics_path.stat().st_size == 0
        fields = DIAGNOSTIC_FIELDS
        if not new:  # a run resumed by a later version keeps the columns its file started with
            with self.diagnostics_path.open() as f:
                fields = f.readline().strip().split(",")
        with self.diagnostics_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fields, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _append_csv(self, timestep: int, returns: list[float]) -> None:
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(CSV_FIELDS)
            r = np.asarray(returns, dtype=float)
            writer.writerow([timestep, r.mean(), r.std(), r.min(), r.max(), len(r)])
