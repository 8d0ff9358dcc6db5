"""``ccfpg train | evaluate | compare``: training runs from the command line, one folder per run.

    ccfpg train --env PredatorPrey-6 --algo ccfpg --seed 0 --timesteps 300000 --log-dir runs/
    ccfpg train --env MultiAgentHalfCheetah-6x1 --algo facmac --seeds 0-2 --set gamma=0.98
    ccfpg train --resume runs/PredatorPrey-6__ccfpg__seed0
    ccfpg train --env PredatorPrey-6 --n-envs 8     # 8 episodes collected side by side

A run folder holds ``config.yaml`` (the command's settings and the resolved hyperparameters),
SB3's logs (``progress.csv`` and tensorboard events), ``checkpoints/`` (a model every
``--checkpoint-every`` steps and the newest one's replay buffer), the evaluation curve under the
paper's protocol (``evaluations.npz`` and ``.csv``) and, when the run finishes, ``model.zip``.
Bad input ends with a one-line message and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ALGOS = {
    "ccfpg": {"aggregator": "attention"},
    "ccfpg-concat": {"aggregator": "concat"},
    "facmac": {},
}
CONFIG = "config.yaml"
DEFAULT_TIMESTEPS = 300_000
CHECKPOINTS = "checkpoints"
GIF_FPS = 10  # frames per second of ``evaluate --render``: every step on predator-prey, every 2nd on HalfCheetah


class UsageError(Exception):
    """Bad input: reported in one line, exit code 2."""


def parse_seeds(text: str) -> list[int]:
    """``"0-8"`` (inclusive) or ``"0,3,5"``."""
    if re.fullmatch(r"\d+-\d+", text):
        low, high = (int(x) for x in text.split("-"))
        seeds = list(range(low, high + 1))
    elif re.fullmatch(r"\d+(,\d+)*", text):
        seeds = [int(x) for x in text.split(",")]
    else:
        raise UsageError(f"--seeds expects a range like 0-8 or a list like 0,3,5; got {text!r}")
    if not seeds:
        raise UsageError(f"--seeds {text} is an empty range; expected LOW-HIGH with LOW <= HIGH")
    return seeds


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
    """YAML 1.1 reads ``1e-3`` as a string; such a value is the float it looks like."""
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
    if not isinstance(data, dict):
        raise UsageError(f"{what} {path} must hold a mapping of names to values, got {type(data).__name__}")
    return {k: _number(v) for k, v in data.items()}


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """The hyperparameters of a new run: ``--config`` then ``--set``, checked against the algorithm."""
    settings = read_yaml(Path(args.config), "--config") if args.config else {}
    settings.update(parse_overrides(args.set))
    algorithm_kwargs(args.algo, settings)  # refuses unknown names now, not in a child process
    check_values(settings)
    return settings


def check_values(settings: dict[str, Any]) -> None:
    """Every value's type and range, as the algorithm's constructor checks them: before a run
    folder exists, in one line."""
    from sb3_ccfpg import hyperparameters

    try:
        hyperparameters.check_all(settings)
    except ValueError as error:
        raise UsageError(str(error)) from None


def check_train_args(args: argparse.Namespace) -> None:
    import ccfpg_envs

    if args.resume and (args.seeds is not None or args.set or args.config or args.n_envs is not None):
        raise UsageError("--resume continues a run as it was configured; drop --seeds, --set, --config and --n-envs")
    for name in ("timesteps", "eval_every", "eval_episodes", "checkpoint_every", "n_envs"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if not args.resume and args.env not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {args.env!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    if args.n_envs is not None and args.n_envs > 1:
        check_steps_fit_envs(args)


def check_steps_fit_envs(args: argparse.Namespace) -> None:
    """With N envs the step counter moves N at a time: every step count must be a multiple of N,
    or evaluations and the run's end land off the grid that runs are compared on."""
    from sb3_ccfpg.evaluation import eval_interval

    counts = {
        "--timesteps": args.timesteps or DEFAULT_TIMESTEPS,
        "--eval-every": args.eval_every or eval_interval(args.env),
        "--checkpoint-every": args.checkpoint_every,
    }
    for name, steps in counts.items():
        if steps % args.n_envs:
            raise UsageError(f"{name} {steps} is not a multiple of --n-envs {args.n_envs}; pick counts N divides")


def algorithm_kwargs(algo: str, settings: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for CCFPG/FACMAC, refusing names they do not take."""
    import inspect

    from sb3_ccfpg import CCFPG, FACMAC

    cls = FACMAC if algo == "facmac" else CCFPG
    allowed = set(inspect.signature(CCFPG.__init__).parameters) - {"self", "env", "_init_setup_model", "aggregator"}
    unknown = sorted(set(settings) - allowed)
    if unknown:
        raise UsageError(f"unknown hyperparameters {unknown}; {cls.__name__} takes {sorted(allowed)}")
    return {**ALGOS[algo], **settings}


def run_name(env_id: str, algo: str, seed: int) -> str:
    return f"{env_id}__{algo}__seed{seed}"


def train(args: argparse.Namespace) -> Path:
    """One run; returns its folder."""
    if args.resume:
        return resume(Path(args.resume), args.timesteps)
    settings = settings_of(args)
    run_dir = Path(args.log_dir) / run_name(args.env, args.algo, args.seed)
    if (run_dir / CONFIG).exists():
        raise UsageError(f"{run_dir} exists already; continue it with --resume {run_dir}, or pick another --log-dir")
    config = {
        "env": args.env,
        "algo": args.algo,
        "seed": args.seed,
        "timesteps": args.timesteps or DEFAULT_TIMESTEPS,
        "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes,
        "checkpoint_every": args.checkpoint_every,
        "n_envs": args.n_envs or 1,
        "settings": settings,
    }
    model = make_model(config, run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config["hyperparameters"] = model.hyperparameters
    (run_dir / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
    return learn(model, config, run_dir)


def make_model(config: dict[str, Any], run_dir: Path):
    import ccfpg_envs
    from sb3_ccfpg import CCFPG, FACMAC

    if config["env"] not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {config['env']!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    cls = FACMAC if config["algo"] == "facmac" else CCFPG
    kwargs = algorithm_kwargs(config["algo"], config["settings"])
    try:
        model = cls(training_env(config), seed=config["seed"], verbose=0, **kwargs)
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


def training_env(config: dict[str, Any]):
    """The run's training env: its id, or with ``n_envs`` > 1 that many copies stepping side by
    side in SB3's ``DummyVecEnv`` (one process: the networks, not the envs, take the time)."""
    n_envs = config.get("n_envs", 1)  # runs made before --n-envs existed had one env
    if n_envs == 1:
        return config["env"]
    from stable_baselines3.common.env_util import make_vec_env

    import ccfpg_envs  # noqa: F401  (registers the ids make_vec_env makes)

    return make_vec_env(config["env"], n_envs=n_envs)


def callbacks(model, config: dict[str, Any], run_dir: Path):
    from stable_baselines3.common.callbacks import CallbackList, ProgressBarCallback
    from stable_baselines3.common.monitor import Monitor

    import ccfpg_envs
    from sb3_ccfpg.checkpoints import LatestBufferCheckpoint
    from sb3_ccfpg.evaluation import PaperEvaluation

    eval_env = Monitor(ccfpg_envs.make(config["env"]))
    eval_env.reset(seed=config["seed"] + 10_000)
    zeroed_env = Monitor(ccfpg_envs.make(config["env"]))  # its own episodes: eval_env's stay the paper's
    zeroed_env.reset(seed=config["seed"] + 20_000)
    evaluation = PaperEvaluation(
        eval_env, run_dir, every_steps=config["eval_every"], n_episodes=config["eval_episodes"], env_id=config["env"],
        zeroed_env=zeroed_env,
    )  # fmt: skip
    every = max(config["checkpoint_every"] // model.n_envs, 1)
    checkpoint = LatestBufferCheckpoint(every, str(run_dir / CHECKPOINTS), save_replay_buffer=True)
    extra = [ProgressBarCallback()] if sys.stderr.isatty() else []
    return CallbackList([evaluation, checkpoint, *extra])


def learn(model, config: dict[str, Any], run_dir: Path) -> Path:
    from stable_baselines3.common.logger import configure

    progress = run_dir / "progress.csv"
    if progress.exists():  # SB3's csv logger starts its file anew: keep the part before the resume
        progress.rename(run_dir / f"progress_until_{model.num_timesteps}.csv")
    model.set_logger(configure(str(run_dir), ["csv", "tensorboard"]))
    remaining = config["timesteps"] - model.num_timesteps
    start = time.perf_counter()
    if remaining > 0:
        model.learn(remaining, callback=callbacks(model, config, run_dir), reset_num_timesteps=False)
    model.save(run_dir / "model")
    minutes = (time.perf_counter() - start) / 60
    print(f"{run_dir}: {model.num_timesteps} steps ({minutes:.1f} min this call)")
    return run_dir


def resume(run_dir: Path, timesteps: int | None = None) -> Path:
    """Continue a stopped run from its latest checkpoint: model, replay buffer, step counter.

    :param timesteps: a new total for the run (default: the one it was started with)
    """

    if not (run_dir / CONFIG).exists():
        raise UsageError(f"{run_dir} is not a run folder (no {CONFIG}); expected a folder made by ccfpg train")
    config = read_yaml(run_dir / CONFIG, "run config")
    if timesteps is not None:
        config["timesteps"] = timesteps
        (run_dir / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
    if latest_checkpoint(run_dir) is None:
        raise UsageError(f"{run_dir} has no checkpoint yet; start it again without --resume")
    model = _load_checkpoint(run_dir, config)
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


def _load_checkpoint(run_dir: Path, config: dict[str, Any]):
    """The newest checkpoint whose model and replay buffer both load: a run stopped while SB3 was
    writing one (model first, buffer second) resumes from the one before."""
    import pickle
    import zipfile

    import ccfpg_envs
    from sb3_ccfpg import CCFPG, FACMAC

    cls = FACMAC if config["algo"] == "facmac" else CCFPG
    env = training_env(config)
    env = ccfpg_envs.make(env) if isinstance(env, str) else env
    skipped = []
    for checkpoint in checkpoints_newest_first(run_dir):
        buffer = buffer_of(checkpoint)
        try:
            if not _whole_save(checkpoint):
                raise EOFError("the model zip was cut short")
            model = cls.load(checkpoint, env=env)
            if not buffer.exists():
                raise FileNotFoundError(f"no {buffer.name}")
            model.load_replay_buffer(buffer)
        except (FileNotFoundError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as error:
            skipped.append(f"{checkpoint.name} ({str(error).splitlines()[0] or type(error).__name__})")
            continue
        except ValueError as error:  # a save of another algorithm
            raise UsageError(str(error)) from None
        if skipped:
            print(f"{run_dir}: skipped incomplete checkpoints {skipped}", file=sys.stderr)
        return model
    raise UsageError(f"{run_dir}: no checkpoint with its replay buffer loads ({skipped}); cannot resume faithfully")


def resumable_checkpoint(run_dir: Path) -> Path | None:
    """The newest checkpoint that ``--resume`` can continue from: its model zip and its replay
    buffer both whole (``None``: there is none, e.g. a run stopped by a full disk mid-save)."""
    import pickle

    from stable_baselines3.common.save_util import load_from_pkl

    for checkpoint in checkpoints_newest_first(run_dir):
        buffer = buffer_of(checkpoint)
        if not (_whole_save(checkpoint) and buffer.exists()):
            continue
        try:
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
    """Drop evaluations made after the checkpoint a run resumes from: they will be made again."""
    import csv

    import numpy as np

    npz = run_dir / "evaluations.npz"
    if npz.exists():
        data = dict(np.load(npz))
        keep = data["timesteps"] <= timesteps
        np.savez(npz, **{k: v[keep] for k, v in data.items()})
    path = run_dir / "evaluations.csv"
    if path.exists():
        rows = list(csv.reader(path.open()))
        kept = [rows[0]] + [r for r in rows[1:] if int(float(r[0])) <= timesteps]
        with path.open("w", newline="") as f:
            csv.writer(f).writerows(kept)


def train_seeds(args: argparse.Namespace) -> None:
    """Several seeds as parallel processes, at most one per core at a time."""
    seeds = parse_seeds(args.seeds)
    settings_of(args)  # bad settings fail here, once, with exit code 2
    base = [sys.executable, "-m", "sb3_ccfpg", "train", "--env", args.env, "--algo", args.algo]
    base += ["--timesteps", str(args.timesteps or DEFAULT_TIMESTEPS), "--log-dir", args.log_dir]
    base += ["--eval-episodes", str(args.eval_episodes)] + (
        ["--eval-every", str(args.eval_every)] if args.eval_every else []
    )
    base += ["--checkpoint-every", str(args.checkpoint_every)] + (["--n-envs", str(args.n_envs)] if args.n_envs else [])
    base += [f"--set={s}" for s in args.set] + (["--config", args.config] if args.config else [])
    limit = max(1, min(args.jobs or os.cpu_count() or 1, len(seeds)))
    running: list[subprocess.Popen] = []
    failed = []
    for seed in seeds:
        while len(running) >= limit:
            codes = [(p, p.poll()) for p in running]  # one poll per process: no exit is missed
            failed += [p for p, code in codes if code not in (None, 0)]
            running = [p for p, code in codes if code is None]
            time.sleep(0.2)
        running.append(subprocess.Popen([*base, "--seed", str(seed)]))
    for process in running:
        if process.wait() != 0:
            failed.append(process)
    if failed:
        raise SystemExit(f"{len(failed)} of {len(seeds)} seeds failed")


def evaluate(args: argparse.Namespace) -> None:
    """Greedy returns of a trained model (mean ± standard error), optionally a GIF of an episode."""
    import numpy as np
    from stable_baselines3.common.monitor import Monitor

    import ccfpg_envs
    from sb3_ccfpg import greedy_returns

    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    model_path, env_id = _model_and_env(Path(args.target), args.env)
    if env_id not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {env_id!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    model = _load_any(model_path)
    try:
        model.set_env(ccfpg_envs.make(env_id))
    except (ValueError, AssertionError):
        raise UsageError(f"{model_path} was not trained on {env_id}: its spaces differ") from None
    env = Monitor(ccfpg_envs.make(env_id))
    env.reset(seed=args.seed)
    if args.messages_zeroed and not getattr(model.policy, "communicates", False):
        raise UsageError(f"{model_path} is a {type(model).__name__} model: it sends no messages to set to zero")
    returns = greedy_returns(model, env, args.episodes, messages_zeroed=args.messages_zeroed)
    se = returns.std(ddof=1) / np.sqrt(len(returns)) if len(returns) > 1 else float("nan")
    zeroed = ", every m_agg set to 0" if args.messages_zeroed else ""
    summary = f"{returns.mean():.2f} ± {se:.2f} (mean ± standard error, {len(returns)} greedy episodes{zeroed})"
    print(f"{model_path} on {env_id}: {summary}")
    if args.render:
        _render_gif(model, env_id, args.seed, Path(args.render))


def _model_and_env(target: Path, env_id: str | None) -> tuple[Path, str]:
    """The model to evaluate and its env: a run folder's (``config.yaml``), a folder's ``model.zip``
    (e.g. ``make demo``'s), or a model file; the env from ``--env``, the run's config, or the task
    the model was saved with."""
    if not target.exists():
        raise UsageError(f"{target} is neither a folder with a model nor a model file")
    config = read_yaml(target / CONFIG, "run config") if (target / CONFIG).exists() else {}
    model: Path | None = target
    if target.is_dir():
        model = target / "model.zip" if (target / "model.zip").exists() else latest_checkpoint(target)
        if model is None:
            raise UsageError(f"{target} has no model yet (no model.zip, no checkpoint)")
    env_id = env_id or config.get("env") or _saved_env_id(model)
    if env_id is None:
        raise UsageError(f"{model} does not say which env it was trained on: add --env with that env's id")
    return model, env_id


def _saved_env_id(model: Path) -> str | None:
    """The registered task a model was trained on, as CCFPG saves it (older saves: none)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(model) as archive:
            return json.loads(archive.read("data")).get("env_id")
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


def _load_any(path: Path):
    from sb3_ccfpg import CCFPG, FACMAC
    from sb3_ccfpg.ccfpg import _saved_algorithm

    try:
        saved = _saved_algorithm(path)
    except ValueError as error:
        raise UsageError(str(error)) from None
    classes = {"CCFPG": CCFPG, "FACMAC": FACMAC}
    if saved not in classes:
        raise UsageError(f"{path} is a {saved or 'non-sb3_ccfpg'} save; expected a CCFPG or FACMAC model")
    return classes[saved].load(path)


def _render_gif(model, env_id: str, seed: int, out: Path) -> None:
    from PIL import Image

    import ccfpg_envs

    view = ccfpg_envs.make(env_id, render_mode="rgb_array")
    try:
        obs, _ = view.reset(seed=seed)
        try:
            frames = [view.render()]
        except Exception as error:  # the env's own message says what is missing (MuJoCo: the GL packages)
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
            print(f"no GIF: {env_id} cannot render here ({reason})", file=sys.stderr)
            return
        every = max(1, round(view.metadata.get("render_fps", GIF_FPS) / GIF_FPS))  # MuJoCo: every k-th frame
        state, start, done, t = None, True, False, 0
        while not done:
            action, state = model.predict(obs, state=state, episode_start=[start], deterministic=True)
            obs, _, terminated, truncated, _ = view.step(action)
            t += 1
            if t % every == 0:
                frames.append(view.render())
            start, done = False, terminated or truncated
    finally:
        view.close()
    images = [Image.fromarray(f) for f in frames]
    out.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(out, save_all=True, append_images=images[1:], duration=1000 // GIF_FPS, loop=0)
    print(f"wrote {out} ({len(frames)} frames)")


def compare(args: argparse.Namespace) -> None:
    """The paper's curves and tables for every run under the given paths."""
    from sb3_ccfpg import analysis

    if args.last < 1:
        raise UsageError(f"--last must be >= 1, got {args.last}")
    try:
        runs = analysis.find_runs(args.paths)
        written = analysis.write_report(runs, args.out, last=args.last)
    except (ValueError, OSError) as error:
        raise UsageError(str(error).splitlines()[0]) from None
    print((Path(args.out) / "final_returns.md").read_text())
    print((Path(args.out) / "bootstrap.md").read_text())
    print(f"wrote {len(written)} files to {args.out}")


def parser() -> argparse.ArgumentParser:
    main = argparse.ArgumentParser(prog="ccfpg", description="CCFPG training runs")
    commands = main.add_subparsers(dest="command", required=True)
    t = commands.add_parser("train", help="train one run (or several seeds)", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    t.add_argument("--env", default="PredatorPrey-6")
    t.add_argument("--algo", default="ccfpg", choices=list(ALGOS))
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--seeds", help="several seeds in parallel processes: 0-8 or 0,3,5")
    t.add_argument("--jobs", type=int, help="parallel seeds at once (default: the number of cores)")
    t.add_argument("--timesteps", type=int, help=f"total env steps (default {DEFAULT_TIMESTEPS:,})")
    t.add_argument("--log-dir", default="runs")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a hyperparameter override")
    t.add_argument("--config", help="a YAML file of hyperparameters (e.g. the tuner's best.yaml)")
    t.add_argument("--resume", metavar="RUN_DIR", help="continue a stopped run from its latest checkpoint")
    t.add_argument("--eval-every", type=int, help="env steps between evaluations (default: the paper's)")
    t.add_argument("--eval-episodes", type=int, default=10)
    t.add_argument("--checkpoint-every", type=int, default=10_000, help="env steps between checkpoints")
    t.add_argument(
        "--n-envs",
        type=int,
        help="envs collecting side by side (default 1); recurrent models keep one update per episode",
    )
    e = commands.add_parser("evaluate", help="greedy returns of a trained model")
    e.add_argument("target", metavar="RUN_DIR_or_MODEL")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--env", help="the env id (needed for a bare model file)")
    e.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    e.add_argument("--render", metavar="OUT.gif", help="also write a GIF of one greedy episode")
    e.add_argument(
        "--messages-zeroed", action="store_true", help="every receiver gets m_agg = 0: what the messages are worth"
    )
    c = commands.add_parser("compare", help="curves and tables across runs (the paper's Figure 2, Tables 2-4)")
    c.add_argument("paths", nargs="+", metavar="RUNS")
    c.add_argument("--out", default="report")
    c.add_argument("--last", type=int, default=10, help="evaluations per run that make its final return")
    return main


def main(argv: list[str] | None = None) -> None:
    if hasattr(signal, "SIGPIPE") and argv is None:  # `ccfpg compare runs | head` ends quietly
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    args = parser().parse_args(argv)
    try:
        if args.command == "train":
            check_train_args(args)
            train_seeds(args) if args.seeds is not None else train(args)
        elif args.command == "evaluate":
            evaluate(args)
        else:
            compare(args)
    except UsageError as error:
        print(f"ccfpg {args.command}: {error}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
