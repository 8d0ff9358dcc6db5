"""The main job, short: train CCFPG on Continuous Predator-Prey and show what it learned.

    python scripts/demo.py --out runs/demo [--env PredatorPrey-6] [--timesteps 10000] [--seed 0]

Trains with the task's preset, evaluating 10 greedy episodes every 1,000 steps (SB3's
EvalCallback), then writes to ``--out``:

- ``learning_curve.png``: mean greedy return (min-max band of the 10 episodes) against env steps, with
  the return of uniformly random actions for reference;
- ``evaluations.npz``: the curve's numbers, as SB3's EvalCallback writes them;
- ``predator_prey.gif`` and ``predator_prey.png``: one greedy episode of the trained model;
- ``model.zip``: the trained model (``CCFPG.load``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from PIL import Image
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import ccfpg_envs
from sb3_ccfpg import CCFPG


def seeded_env(env_id: str, seed: int) -> Monitor:
    """An evaluation env whose episodes are reproducible: seeded once, then its own generator."""
    env = Monitor(ccfpg_envs.make(env_id))
    env.reset(seed=seed)
    return env


def random_return(env_id: str, episodes: int, seed: int) -> float:
    env = ccfpg_envs.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for i in range(episodes):
        env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def render_episode(model: CCFPG, env_id: str, seed: int, out: Path) -> float:
    view = ccfpg_envs.make(env_id, render_mode="rgb_array")
    obs, _ = view.reset(seed=seed)
    frames, total, done = [view.render()], 0.0, False
    # the recurrent actor's state goes on from step to step, as in evaluate_policy's episodes
    state, episode_start = None, np.ones(1, dtype=bool)
    while not done:
        action, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        episode_start = np.zeros(1, dtype=bool)
        obs, reward, terminated, truncated, _ = view.step(action)
        total += reward
        done = terminated or truncated
        frames.append(view.render())
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out / "predator_prey.gif", save_all=True, append_images=images[1:], duration=100, loop=0)
    strip = np.concatenate([np.concatenate(frames[i : i + 5], axis=1) for i in range(0, 25, 5)], axis=0)
    Image.fromarray(strip).resize((strip.shape[1] // 2, strip.shape[0] // 2)).save(out / "predator_prey.png")
    return total


def plot(evaluations: Path, baseline: float, env_id: str, out: Path) -> None:
    data = np.load(evaluations)
    steps, results = data["timesteps"], data["results"]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, results.mean(axis=1), marker="o", label="CCFPG: mean of 10 greedy episodes")
    ax.fill_between(steps, results.min(axis=1), results.max(axis=1), alpha=0.2, label="min-max of the 10")
    ax.axhline(baseline, color="grey", linestyle="--", label="uniform random actions")
    ax.set(xlabel="env steps", ylabel="episode return", title=f"CCFPG on {env_id}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--env", default="PredatorPrey-6", choices=[i for i in ccfpg_envs.ENV_IDS if "Predator" in i])
    parser.add_argument("--timesteps", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    model = CCFPG(args.env, seed=args.seed)
    evaluation = EvalCallback(
        seeded_env(args.env, args.seed + 1), eval_freq=1000, n_eval_episodes=10, log_path=str(args.out), verbose=0
    )
    model.learn(args.timesteps, callback=evaluation)
    model.save(args.out / "model")
    minutes = (time.perf_counter() - start) / 60

    baseline = random_return(args.env, 50, seed=1000)
    plot(args.out / "evaluations.npz", baseline, args.env, args.out)
    final, _ = evaluate_policy(model, seeded_env(args.env, args.seed + 2), n_eval_episodes=50)
    episode = render_episode(model, args.env, args.seed, args.out)
    print(f"CCFPG on {args.env}, {args.timesteps} steps in {minutes:.1f} min (seed {args.seed})")
    print(f"greedy return over 50 episodes: {final:.1f}   uniform random actions: {baseline:.1f}")
    print(f"wrote {args.out}/learning_curve.png, evaluations.npz, model.zip, and one greedy episode")
    print(f"(return {episode:.0f}) as predator_prey.gif / predator_prey.png")


if __name__ == "__main__":
    main()
