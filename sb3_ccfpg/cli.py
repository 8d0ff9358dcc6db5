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

This module parses the commands; :mod:`sb3_ccfpg.experiment.runs` makes, continues and reads the run folders
(the tuner and ``benchmarks/reproduce.py`` call it too), and ``--algo`` offers the algorithms of
:mod:`sb3_ccfpg.registry`.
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

from sb3_ccfpg import registry

# The run-folder machinery lives in sb3_ccfpg.experiment.runs; checkpoint_step, make_model, resumable_checkpoint,
from sb3_ccfpg.experiment import runs

# run_name and trim_evaluations stay importable from here, as before it moved.
from sb3_ccfpg.experiment.runs import (  # noqa: F401
    DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_TIMESTEPS,
    UsageError,
    checkpoint_step,
    make_model,
    parse_overrides,
    read_yaml,
    resumable_checkpoint,
    run_name,
    trim_evaluations,
)

GIF_FPS = 10  # frames per second of ``evaluate --render``: every step on predator-prey, every 2nd on HalfCheetah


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
    repeated = sorted({seed for seed in seeds if seeds.count(seed) > 1})
    if repeated:  # two processes would write one run folder
        raise UsageError(f"--seeds {text} names seed(s) {repeated} more than once; list each seed once")
    return seeds


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """The hyperparameters of a new run: ``--config`` then ``--set``, checked against the algorithm."""
    settings = read_yaml(Path(args.config), "--config") if args.config else {}
    settings.update(parse_overrides(args.set))
    runs.check_settings(args.algo, settings)  # refuses unknown names and bad values now, not in a child process
    return settings


#: ``train``'s options that a new run takes from the command line and a resumed one from its
#: config, with their defaults: the parser's default is ``None``, so that ``--resume`` can tell
#: an option given (refused: it would be ignored) from one left out
TRAIN_DEFAULTS: dict[str, Any] = {
    "env": "PredatorPrey-6",
    "algo": "ccfpg",
    "seed": 0,
    "log_dir": "runs",
    "eval_episodes": 10,
    "checkpoint_every": DEFAULT_CHECKPOINT_EVERY,
}


def check_train_args(args: argparse.Namespace) -> None:
    """Refuse what ``train`` would ignore or fail on later, then fill in the defaults."""
    import ccfpg_envs

    configured = [*TRAIN_DEFAULTS, "eval_every", "seeds", "config", "n_envs"]
    given = [f"--{name.replace('_', '-')}" for name in configured if getattr(args, name) is not None]
    given += ["--set"] if args.set else []
    if args.resume and given:
        raise UsageError(f"--resume continues a run as it was configured; drop {', '.join(given)}")
    if args.seeds is not None and args.seed is not None:
        raise UsageError("--seed and --seeds both given; pass one")
    for name, default in TRAIN_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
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
    from sb3_ccfpg.experiment.evaluation import eval_interval

    counts = {
        "--timesteps": args.timesteps or DEFAULT_TIMESTEPS,
        "--eval-every": args.eval_every or eval_interval(args.env),
        "--checkpoint-every": args.checkpoint_every,
    }
    for name, steps in counts.items():
        if steps % args.n_envs:
            raise UsageError(f"{name} {steps} is not a multiple of --n-envs {args.n_envs}; pick counts N divides")


def train(args: argparse.Namespace) -> Path:
    """One run; returns its folder."""
    if args.resume:
        return runs.resume(Path(args.resume), args.timesteps)
    config = runs.new_config(
        args.env, args.algo, args.seed, timesteps=args.timesteps, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every, n_envs=args.n_envs,
        settings=settings_of(args),
    )  # fmt: skip
    return runs.start(config, args.log_dir)


def train_seeds(args: argparse.Namespace) -> None:
    """Several seeds as parallel processes, at most one per core at a time."""
    seeds = parse_seeds(args.seeds)
    settings_of(args)  # bad settings fail here, once, with exit code 2
    if not registry.known_everywhere(args.algo):
        raise UsageError(
            f"--algo {args.algo} is registered in this process only, and --seeds trains each seed in a process of its "
            f"own, which would not know it: register it through the {registry.ENTRY_POINTS!r} entry point "
            "(README: 'Your own algorithm'), or train one --seed per call"
        )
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
    model_path, env_id = runs.find_model(Path(args.target), args.env)
    if env_id not in ccfpg_envs.ENV_IDS:
        raise UsageError(f"unknown env {env_id!r}; registered ids are {list(ccfpg_envs.ENV_IDS)}")
    # the env as it was made for training (max_cycles=10, ...), where the model says so
    env_kwargs = runs.saved_field(model_path, "env_kwargs") if env_id == runs.saved_env_id(model_path) else None
    env_kwargs = env_kwargs or {}
    model = runs.load_model(model_path)
    try:
        model.set_env(ccfpg_envs.make(env_id, **env_kwargs))
    except (ValueError, AssertionError):
        raise UsageError(f"{model_path} was not trained on {env_id}: its spaces differ") from None
    env = Monitor(ccfpg_envs.make(env_id, **env_kwargs))
    env.reset(seed=args.seed)
    try:
        returns = greedy_returns(model, env, args.episodes, messages_zeroed=args.messages_zeroed)
    except ValueError:  # greedy_returns refuses a model without messages to set to zero
        name = type(model).__name__
        raise UsageError(f"{model_path} is a {name} model: it sends no messages to set to zero") from None
    # one episode has no standard error: "—", as `ccfpg compare` writes it
    se = f"{returns.std(ddof=1) / np.sqrt(len(returns)):.2f}" if len(returns) > 1 else "—"
    zeroed = ", messages zeroed" if args.messages_zeroed else ""
    episodes = f"{len(returns)} greedy episode{'s' if len(returns) > 1 else ''}"
    summary = f"{returns.mean():.2f} ± {se} (mean ± standard error, {episodes}{zeroed})"
    made_with = "".join(f", {name}={value!r}" for name, value in sorted(env_kwargs.items()))
    print(f"{model_path} on {env_id}{f' ({made_with[2:]})' if made_with else ''}: {summary}")
    if args.render:
        _render_gif(model, env_id, args.seed, Path(args.render), env_kwargs)


def _render_gif(model, env_id: str, seed: int, out: Path, env_kwargs: dict[str, Any]) -> None:
    from PIL import Image

    import ccfpg_envs

    try:  # MuJoCo envs check for offscreen GL when they are made
        view = ccfpg_envs.make(env_id, render_mode="rgb_array", **env_kwargs)
    except RuntimeError as error:
        _no_gif(env_id, error)
        return
    try:
        obs, _ = view.reset(seed=seed)
        try:
            frames = [view.render()]
        except Exception as error:
            _no_gif(env_id, error)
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
    print(f"wrote {out} (an episode of {t} steps, {len(frames)} frames drawn)")


def _no_gif(env_id: str, error: Exception) -> None:
    """The env's own message says what is missing (MuJoCo: the GL packages to install)."""
    reason = str(error).splitlines()[0] if str(error) else type(error).__name__
    print(f"no GIF: {env_id} cannot render here ({reason})", file=sys.stderr)


def compare(args: argparse.Namespace) -> None:
    """The paper's curves and tables for every run under the given paths."""
    from sb3_ccfpg.experiment import analysis

    if args.last < 1:
        raise UsageError(f"--last must be >= 1, got {args.last}")
    try:
        skipped: list[str] = []
        found = analysis.find_runs(args.paths, skipped)
        for note in skipped:
            print(f"ccfpg compare: skipped {note.split(';')[0]}", file=sys.stderr)
        written = analysis.write_report(found, args.out, last=args.last)
        for run in analysis.short_runs(found, args.last):
            print(f"ccfpg compare: {run.path} has {len(run.curve)} evaluations, fewer than --last {args.last}: "
                  "its final return averages all of them", file=sys.stderr)  # fmt: skip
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
    t.add_argument("--env", help=f"a registered id (default {TRAIN_DEFAULTS['env']})")
    t.add_argument("--algo", choices=registry.names(),
                   help=", ".join(f"{a.name}: {a.label}" for a in registry.algorithms()))  # fmt: skip
    t.add_argument("--seed", type=int, help="the run's seed (default 0)")
    t.add_argument("--seeds", help="several seeds in parallel processes: 0-8 or 0,3,5")
    t.add_argument("--jobs", type=int, help="parallel seeds at once (default: the number of cores)")
    t.add_argument("--timesteps", type=int, help=f"total env steps (default {DEFAULT_TIMESTEPS:,})")
    t.add_argument("--log-dir", help="where run folders go (default runs)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a hyperparameter override")
    t.add_argument("--config", help="a YAML file of hyperparameters (e.g. the tuner's best.yaml)")
    t.add_argument("--resume", metavar="RUN_DIR", help="continue a stopped run from its latest checkpoint")
    t.add_argument("--eval-every", type=int, help="env steps between evaluations (default: the paper's)")
    t.add_argument("--eval-episodes", type=int, help="greedy episodes per evaluation (default 10)")
    t.add_argument(
        "--checkpoint-every", type=int, help=f"env steps between checkpoints (default {DEFAULT_CHECKPOINT_EVERY:,})"
    )
    t.add_argument(
        "--n-envs",
        type=int,
        help="envs collecting side by side (default 1); recurrent models keep one update per episode",
    )
    e = commands.add_parser("evaluate", help="greedy returns of a trained model")
    e.add_argument("target", metavar="RUN_DIR_or_MODEL")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--env", help="the env id (only for a model file saved without its task, by an early version)")
    e.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    e.add_argument("--render", metavar="OUT.gif", help="also write a GIF of one greedy episode")
    e.add_argument(
        "--messages-zeroed",
        action="store_true",
        help="every receiver gets m_agg = 0 (FCMNet: no agent gets its channels' state): what the messages are worth",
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
