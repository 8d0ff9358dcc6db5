"""Run folders: one training run each, as ``ccfpg train`` makes them and the tuner and the
reproduction grid read and continue them.

A run folder ``<log_dir>/<env>__<algo>__seed<k>/`` holds ``config.yaml`` (the command's settings
and every resolved hyperparameter), SB3's logs (``progress.csv`` and tensorboard events),
``checkpoints/`` (a model every ``checkpoint_every`` steps and the newest one's replay buffer),
the evaluation curve under the paper's protocol (``evaluations.npz`` and ``.csv``,
``diagnostics.csv``) and, when the run finishes, ``model.zip``::

    from sb3_ccfpg.experiment import runs

    config = runs.new_config("PredatorPrey-6", "ccfpg", seed=0, timesteps=20_000)
    run_dir = runs.start(config, "runs")        # runs/PredatorPrey-6__ccfpg__seed0
    runs.resume(run_dir, timesteps=40_000)      # from its newest whole checkpoint

The algorithm a config names is looked up in :mod:`sb3_ccfpg.registry`. Bad input raises
:class:`UsageError` with a one-line message, before anything is written.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

CONFIG = "config.yaml"
CHECKPOINTS = "checkpoints"
DEFAULT_TIMESTEPS = 300_000
DEFAULT_CHECKPOINT_EVERY = 10_000
#: the evaluation env of a run of seed k is reset with seed k + EVAL_SEED (the messages-zeroed one
#: with k + ZEROED_SEED): its episodes are neither the training env's nor another seed's
EVAL_SEED, ZEROED_SEED = 10_000, 20_000


class UsageError(Exception):
    """Bad input: said in one line (the commands exit with code 2)."""


# ---------------------------------------------------------------------- settings


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs, values read as YAML (``0.85``, ``[1, episode]``, ``true``)."""
    overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set expects key=value, got {item!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            raise UsageError(f"--set {key}: cannot read {value!r} as a value") from None
        overrides[key] = _number(parsed)
    return overrides


def _number(value: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` as a string; such a value is the float it looks like, at any depth
    (``policy_kwargs={optimizer_kwargs: {weight_decay: 1e-5}}``)."""
    if isinstance(value, dict):
        return {k: _number(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_number(v) for v in value]
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def read_yaml(path: Path, what: str) -> dict[str, Any]:
    """A YAML mapping from ``path``, or a one-line error naming the file."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise UsageError(f"cannot read {what} {path}: {str(error).splitlines()[0]}") from None
    if data is None:
        raise UsageError(f"{what} {path} is empty; expected a mapping of names to values")
    if not isinstance(data, dict):
        raise UsageError(f"{what} {path} must hold a mapping of names to values, got {type(data).__name__}")
    return _number(data)


def algorithm_kwargs(algo: str, settings: Mapping[str, Any]) -> dict[str, Any]:
    """The constructor's keyword arguments for the registered algorithm ``algo``: its fixed ones
    and ``settings``, refusing names it does not have."""
    from sb3_ccfpg import registry

    try:
        return registry.get(algo).kwargs(settings)
    except ValueError as error:
        raise UsageError(str(error)) from None


def check_values(settings: Mapping[str, Any]) -> None:
    """Every value's type and range, as the algorithm's constructor checks them: before a run
    folder exists, in one line."""
    from sb3_ccfpg.common import hyperparameters

    try:
        hyperparameters.check_all(dict(settings))
    except ValueError as error:
        raise UsageError(str(error)) from None


def check_settings(algo: str, settings: Mapping[str, Any]) -> None:
    """Names (against the algorithm) and values (against their ranges) of a run's settings."""
    algorithm_kwargs(algo, settings)
    check_values(settings)


# ---------------------------------------------------------------------- a new run


def run_name(env_id: str, algo: str, seed: int) -> str:
    return f"{env_id}__{algo}__seed{seed}"


def new_config(
    env: str,
    algo: str,
    seed: int = 0,
    timesteps: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int = 10,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    n_envs: int | None = None,
    settings: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """What a run's ``config.yaml`` holds before it starts (:func:`start` adds the resolved
    hyperparameters).

    :param eval_every: env steps between evaluations (``None``: the paper's for the task)
    :param settings: the algorithm's arguments over its preset (``--set``, ``--config``)
    """
    return {
        "env": env,
        "algo": algo,
        "seed": seed,
        "timesteps": timesteps or DEFAULT_TIMESTEPS,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "checkpoint_every": checkpoint_every,
        "n_envs": n_envs or 1,
        "settings": dict(settings or {}),
    }


def start(config: dict[str, Any], log_dir: str | Path) -> Path:
    """Make the run folder of ``config`` under ``log_dir``, write its config and train it to the
    end; returns the folder.

    :raises UsageError: for a folder that holds a run already, or a config the algorithm refuses
        (nothing is written then)
    """
    run_dir = Path(log_dir) / run_name(config["env"], config["algo"], config["seed"])
    if (run_dir / CONFIG).exists():
        raise UsageError(f"{run_dir} exists already; continue it with --resume {run_dir}, or pick another --log-dir")
    model = make_model(config, run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config = {**config, "hyperparameters": model.hyperparameters}
    (run_dir / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
    return learn(model, config, run_dir)


def make_model(config: Mapping[str, Any], run_dir: Path):
    """The untrained model a run's config describes (its seed: the very weights the run started from)."""
    import ccfpg_envs
    from sb3_ccfpg import registry

    if config["env"] not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {config['env']!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    try:
        algorithm = registry.get(config["algo"])
        model = algorithm.make(training_env(config), seed=config["seed"], verbose=0, **config["settings"])
    except (TypeError, ValueError, AssertionError) as error:
        raise UsageError(str(error).splitlines()[0]) from None
    n_envs = config.get("n_envs", 1)
    if n_envs > 1 and not model.recurrent and "gradient_steps" not in config["settings"]:
        steps = model.gradient_steps
        raise UsageError(
            f"--n-envs {n_envs} with MLP actors: SB3 makes gradient_steps={steps} update(s) per {n_envs} env steps, "
            f"not per step; add --set gradient_steps={n_envs * steps} to keep the preset's ratio"
        )
    if n_envs > 1:  # SB3 seeds env i with seed + i: neighbouring seeds' runs would share envs
        model.env.seed(config["seed"] * n_envs)
    return model


def training_env(config: Mapping[str, Any]):
    """The run's training env: its id, or with ``n_envs`` > 1 that many copies stepping side by
    side in SB3's ``DummyVecEnv`` (one process: the networks, not the envs, take the time)."""
    n_envs = config.get("n_envs", 1)  # runs made before --n-envs existed had one env
    if n_envs == 1:
        return config["env"]
    from stable_baselines3.common.env_util import make_vec_env

    import ccfpg_envs  # noqa: F401  (registers the ids make_vec_env makes)

    return make_vec_env(config["env"], n_envs=n_envs)


def evaluation_env(env_id: str, seed: int, offset: int = EVAL_SEED):
    """The separate env a run of ``seed`` is evaluated in (under a Monitor), reset once with
    ``seed + offset``: the same episodes for ``ccfpg train`` and the tuner."""
    from stable_baselines3.common.monitor import Monitor

    import ccfpg_envs

    env = Monitor(ccfpg_envs.make(env_id))
    env.reset(seed=seed + offset)
    return env


def callbacks(model, config: Mapping[str, Any], run_dir: Path):
    """The paper's evaluations (and, in their own env, the ones with the messages zeroed), the
    checkpoints, and a progress bar on a terminal."""
    from stable_baselines3.common.callbacks import CallbackList, ProgressBarCallback

    from sb3_ccfpg.experiment.checkpoints import LatestBufferCheckpoint, RolloutCheckpoint
    from sb3_ccfpg.experiment.evaluation import PaperEvaluation

    eval_env = evaluation_env(config["env"], config["seed"])
    zeroed_env = evaluation_env(config["env"], config["seed"], ZEROED_SEED)  # its own: eval_env's stay the paper's
    evaluation = PaperEvaluation(
        eval_env, run_dir, every_steps=config["eval_every"], n_episodes=config["eval_episodes"], env_id=config["env"],
        zeroed_env=zeroed_env,
    )  # fmt: skip
    every = max(config["checkpoint_every"] // model.n_envs, 1)
    if hasattr(model, "replay_buffer"):
        checkpoint = LatestBufferCheckpoint(every, str(run_dir / CHECKPOINTS), save_replay_buffer=True)
    else:  # on-policy: a checkpoint between rollouts holds everything a resumed run needs
        checkpoint = RolloutCheckpoint(every, str(run_dir / CHECKPOINTS))
    extra = [ProgressBarCallback()] if sys.stderr.isatty() else []
    return CallbackList([evaluation, checkpoint, *extra])


def learn(model, config: Mapping[str, Any], run_dir: Path) -> Path:
    """Train ``model`` on to the config's total, logging into ``run_dir``; save ``model.zip``."""
    from stable_baselines3.common.logger import configure

    progress = run_dir / "progress.csv"
    if progress.exists():  # SB3's csv logger starts its file anew: keep the part before the resume
        progress.rename(run_dir / f"progress_until_{model.num_timesteps}.csv")
    model.set_logger(configure(str(run_dir), ["csv", "tensorboard"]))
    remaining = config["timesteps"] - model.num_timesteps
    start_time = time.perf_counter()
    if remaining > 0:
        model.learn(remaining, callback=callbacks(model, config, run_dir), reset_num_timesteps=False)
    model.save(run_dir / "model")
    minutes = (time.perf_counter() - start_time) / 60
    print(f"{run_dir}: {model.num_timesteps} steps ({minutes:.1f} min this call)")
    return run_dir


# ---------------------------------------------------------------------- resuming


def resume(run_dir: Path, timesteps: int | None = None) -> Path:
    """Continue a stopped run from its latest checkpoint: model, replay buffer, step counter.

    :param timesteps: a new total for the run (default: the one it was started with)
    """
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG).exists():
        raise UsageError(f"{run_dir} is not a run folder (no {CONFIG}); expected a folder made by ccfpg train")
    config = read_yaml(run_dir / CONFIG, "run config")
    finished = saved_field(run_dir / "model.zip", "num_timesteps")
    if finished is not None and (timesteps or config["timesteps"]) <= finished:  # nothing to add: keep its model
        raise UsageError(f"{run_dir} finished at {finished:,} steps; pass --timesteps above that to train it on")
    if latest_checkpoint(run_dir) is None:
        raise UsageError(f"{run_dir} has no checkpoint yet; start it again without --resume")
    model = _load_checkpoint(run_dir, config)
    if timesteps is not None:  # only once the run can go on: a refused resume leaves its config as it was
        config["timesteps"] = timesteps
        (run_dir / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
    trim_evaluations(run_dir, model.num_timesteps)
    return learn(model, config, run_dir)


def checkpoint_step(path: Path) -> int | None:
    """The env step of an SB3 checkpoint ``rl_model_<steps>_steps.zip`` (``None`` for another file)."""
    match = re.fullmatch(r"rl_model_(\d+)_steps\.zip", path.name)
    return int(match.group(1)) if match else None


def checkpoints_newest_first(run_dir: Path) -> list[Path]:
    found = [path for path in (run_dir / CHECKPOINTS).glob("rl_model_*_steps.zip") if checkpoint_step(path) is not None]
    return sorted(found, key=checkpoint_step, reverse=True)


def buffer_of(checkpoint: Path) -> Path:
    """The replay buffer SB3's ``CheckpointCallback`` saves beside a model checkpoint."""
    return checkpoint.with_name(f"rl_model_replay_buffer_{checkpoint_step(checkpoint)}_steps.pkl")


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = checkpoints_newest_first(run_dir)
    return found[0] if found else None


def _load_checkpoint(run_dir: Path, config: Mapping[str, Any]):
    """The newest checkpoint that continues the run faithfully (:func:`_unresumable`): a run
    stopped while SB3 was writing one (model first, buffer second) resumes from the one before."""
    import pickle
    import zipfile

    import ccfpg_envs
    from sb3_ccfpg import registry

    try:
        cls = registry.get(config["algo"]).cls
    except ValueError as error:
        raise UsageError(f"{run_dir}: {error}") from None
    env = training_env(config)
    env = ccfpg_envs.make(env) if isinstance(env, str) else env
    skipped = []
    for checkpoint in checkpoints_newest_first(run_dir):
        problem = _unresumable(checkpoint, config)
        if problem:
            skipped.append(f"{checkpoint.name} ({problem})")
            continue
        try:
            model = cls.load(checkpoint, env=env)
            if hasattr(model, "replay_buffer"):
                model.load_replay_buffer(buffer_of(checkpoint))
        except (FileNotFoundError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as error:
            skipped.append(f"{checkpoint.name} ({str(error).splitlines()[0] or type(error).__name__})")
            continue
        except ValueError as error:  # a save of another algorithm
            raise UsageError(str(error)) from None
        if skipped:
            print(f"{run_dir}: skipped incomplete checkpoints {skipped}", file=sys.stderr)
        return model
    raise UsageError(f"{run_dir}: no checkpoint continues the run faithfully ({skipped}); cannot resume")


def _unresumable(checkpoint: Path, config: Mapping[str, Any]) -> str | None:
    """Why ``checkpoint`` cannot continue its run as if it had never stopped (``None``: it can).
    An off-policy run needs the replay buffer saved with it; an on-policy one (FCMNet) a
    checkpoint between two rollouts, as :class:`~sb3_ccfpg.experiment.checkpoints.RolloutCheckpoint`
    writes them (one made mid-rollout counts steps that were never trained on)."""
    from sb3_ccfpg import registry

    if not _whole_save(checkpoint):
        return "the model zip was cut short"
    if registry.get(config["algo"]).off_policy:
        buffer = buffer_of(checkpoint)
        return None if buffer.exists() else f"no {buffer.name}"
    rollout = int(config["hyperparameters"]["n_steps"]) * config.get("n_envs", 1)
    step = checkpoint_step(checkpoint)
    return None if step % rollout == 0 else f"saved mid-rollout: step {step} is not a multiple of {rollout}"


def resumable_checkpoint(run_dir: Path) -> Path | None:
    """The newest checkpoint that ``--resume`` can continue from: whole, with its replay buffer
    whole where the algorithm has one, between rollouts where it has none (``None``: there is
    none, e.g. a run stopped by a full disk mid-save)."""
    import pickle

    from stable_baselines3.common.save_util import load_from_pkl

    config = read_yaml(run_dir / CONFIG, "run config")
    for checkpoint in checkpoints_newest_first(run_dir):
        if _unresumable(checkpoint, config):
            continue
        buffer = buffer_of(checkpoint)
        try:
            if buffer.exists():
                load_from_pkl(buffer)
        except (EOFError, pickle.UnpicklingError):
            continue
        return checkpoint
    return None


def _whole_save(path: Path) -> bool:
    """Whether an SB3 zip was written to the end: a readable archive holding its ``data``."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            return "data" in archive.namelist() and archive.testzip() is None
    except (zipfile.BadZipFile, OSError):
        return False


def trim_evaluations(run_dir: Path, timesteps: int) -> None:
    """Drop evaluations (and their diagnostics) made after the checkpoint a run resumes from: they
    will be made again."""
    import csv

    import numpy as np

    npz = run_dir / "evaluations.npz"
    if npz.exists():
        data = dict(np.load(npz))
        keep = data["timesteps"] <= timesteps
        np.savez(npz, **{k: v[keep] for k, v in data.items()})
    for path in (run_dir / "evaluations.csv", run_dir / "diagnostics.csv"):  # each row's first field: its step
        if path.exists():
            rows = list(csv.reader(path.open()))
            kept = rows[:1] + [r for r in rows[1:] if int(float(r[0])) <= timesteps]
            with path.open("w", newline="") as f:
                csv.writer(f).writerows(kept)


# ---------------------------------------------------------------------- trained models


def find_model(target: Path, env_id: str | None = None) -> tuple[Path, str]:
    """The model to evaluate and its env: a run folder's (``config.yaml``), a folder's ``model.zip``
    (e.g. ``make demo``'s), or a model file; the env from ``env_id``, the run's config, or the task
    the model was saved with."""
    target = Path(target)
    if not target.exists() and target.with_name(f"{target.name}.zip").is_file():  # SB3's load("model") form
        target = target.with_name(f"{target.name}.zip")
    if not target.exists():
        raise UsageError(f"{target} is neither a folder with a model nor a model file")
    if target.is_file() and not _whole_save(target):  # before any advice on its env
        raise UsageError(f"{target} is not a Stable-Baselines3 save (a zip holding its data)")
    config = read_yaml(target / CONFIG, "run config") if (target / CONFIG).exists() else {}
    model: Path | None = target
    if target.is_dir():
        model = target / "model.zip" if (target / "model.zip").exists() else latest_checkpoint(target)
        if model is None:
            raise UsageError(f"{target} has no model yet (no model.zip, no checkpoint)")
    env_id = env_id or config.get("env") or saved_env_id(model)
    if env_id is None:
        raise UsageError(f"{model} does not say which env it was trained on: add --env with that env's id")
    return model, env_id


def saved_env_id(model: Path) -> str | None:
    """The registered task a model was trained on, as CCFPG saves it (older saves: none)."""
    return saved_field(model, "env_id")


def saved_field(model: Path, name: str) -> Any:
    """One JSON field of an SB3 save's ``data`` (``None``: no such save or field)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(model) as archive:
            return json.loads(archive.read("data")).get(name)
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


def load_model(path: Path, env: Any = None):
    """A saved model of any registered algorithm (:func:`sb3_ccfpg.registry.load`), or a one-line
    :class:`UsageError` for a file that is not one."""
    from sb3_ccfpg import registry

    try:
        cls = registry.saved_class(path)
    except ValueError as error:
        raise UsageError(str(error)) from None
    return cls.load(path, env=env)
