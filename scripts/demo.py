"""Render one Continuous Predator-Prey episode to a GIF and a PNG strip of frames.

The predators follow a scripted chase (accelerate towards the closest prey they can see, else
drift), not a learned policy: this shows the environment until the algorithm lands.

    python scripts/demo.py --out runs/demo --predators 6 --seed 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from ccfpg_envs import predator_prey_v0


def chase(obs: np.ndarray, n_landmarks: int, n_predators: int, n_prey: int) -> np.ndarray:
    """Accelerate towards the closest visible prey (zeroed slots are out of view)."""
    start = 4 + 2 * n_landmarks + 2 * (n_predators - 1)
    prey = obs[start : start + 2 * n_prey].reshape(n_prey, 2)
    seen = np.abs(prey).sum(axis=1) > 0
    if not seen.any():
        return np.zeros(2, dtype=np.float32)
    target = prey[seen][np.argmin(np.linalg.norm(prey[seen], axis=1))]
    return (target / max(np.linalg.norm(target), 1e-6)).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--predators", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = predator_prey_v0.parallel_env(n_predators=args.predators, render_mode="rgb_array")
    obs, _ = env.reset(seed=args.seed)
    frames, team_return, captures = [env.render()], 0.0, 0
    while env.agents:
        actions = {a: chase(obs[a], env.n_landmarks, env.n_predators, env.n_prey) for a in env.agents}
        obs, rewards, *_ = env.step(actions)
        team_return += rewards["predator_0"]
        captures += rewards["predator_0"] > 0
        frames.append(env.render())

    args.out.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    gif = args.out / "predator_prey.gif"
    images[0].save(gif, save_all=True, append_images=images[1:], duration=100, loop=0)
    strip = np.concatenate([np.concatenate(frames[i : i + 5], axis=1) for i in range(0, 25, 5)], axis=0)
    png = args.out / "predator_prey.png"
    Image.fromarray(strip).resize((strip.shape[1] // 2, strip.shape[0] // 2)).save(png)
    print(
        f"PredatorPrey-{args.predators}, seed {args.seed}, scripted chase: team return {team_return:.0f} "
        f"({captures} of {len(frames) - 1} steps with a capture)"
    )
    print(f"wrote {gif} and {png} (frames 0-24, row by row)")


if __name__ == "__main__":
    main()
