"""What a predator-prey return means: scripted predators beside the learned ones.

    python benchmarks/scripted_predators.py                    # PredatorPrey-3/6/9/12, 100 episodes
    python benchmarks/scripted_predators.py --predators 6 --episodes 20

Three fixed policies play the registered predator-prey tasks under the paper's protocol (25-step
episodes, the team return summed over the episode), each episode ``k`` from ``reset(seed=k)``:

- ``still``: every predator outputs 0 (prey that spawn in contact are the only reward);
- ``random``: actions uniform in [-1, 1]^2, from a generator seeded with the episode's seed;
- ``chase``: each predator accelerates at full force towards the nearest prey it sees (its
  observation's prey offsets; a prey beyond the view radius reads as 0 and is skipped), and
  towards the origin when it sees none. No learning, no communication, no coordination.

The table gives the mean return and its standard error over the episodes. It sets the learned
returns of ``results/README.md`` (and the paper's Table 2) on a scale: what a policy that only
reads its own observation can reach.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from ccfpg_envs import PredatorPreyEnv

POLICIES = ("still", "random", "chase")


def prey_offsets(env: PredatorPreyEnv, observation: np.ndarray) -> np.ndarray:
    """The ``(n_prey, 2)`` offsets of the prey in one predator's observation (0 where unseen).

    The observation's order (``PredatorPreyEnv``): own velocity, own position, the landmarks'
    offsets, the other predators' offsets, the prey's offsets, the prey's velocities.
    """
    start = 4 + 2 * env.n_landmarks + 2 * (env.n_predators - 1)
    return observation[start : start + 2 * env.n_prey].reshape(env.n_prey, 2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-8)


def chase(env: PredatorPreyEnv, observation: np.ndarray) -> np.ndarray:
    """Full force towards the nearest seen prey; towards the origin when none is seen."""
    offsets = prey_offsets(env, observation)
    distance = np.linalg.norm(offsets, axis=1)
    seen = np.flatnonzero(distance > 0)
    if seen.size == 0:
        return _unit(-observation[2:4])
    return _unit(offsets[seen[np.argmin(distance[seen])]])


def play(env: PredatorPreyEnv, policy: str, seed: int) -> float:
    """One episode from ``reset(seed=seed)``; the team return."""
    rng = np.random.default_rng(seed)
    observations, _ = env.reset(seed=seed)
    total = 0.0
    while env.agents:
        if policy == "still":
            actions = {agent: np.zeros(2, np.float32) for agent in env.agents}
        elif policy == "random":
            actions = {agent: rng.uniform(-1, 1, 2).astype(np.float32) for agent in env.agents}
        else:
            actions = {agent: chase(env, observations[agent]).astype(np.float32) for agent in env.agents}
        observations, rewards, _, _, _ = env.step(actions)
        total += next(iter(rewards.values()))  # the team reward, the same for every predator
    return total


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predators", default="3,6,9,12", help="comma-separated predator counts")
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args(argv)
    counts = [int(n) for n in args.predators.split(",")]
    if args.episodes < 2:
        parser.error(f"--episodes must be at least 2 (a standard error needs two), got {args.episodes}")

    print(f"`python benchmarks/scripted_predators.py --predators {args.predators} --episodes {args.episodes}`\n")
    print("| task | " + " | ".join(POLICIES) + " |")
    print("|---|" + "---:|" * len(POLICIES))
    for n in counts:
        # PredatorPrey-N's entities (ccfpg_envs.registration): N // 3 prey, twice as many landmarks.
        env = PredatorPreyEnv(n_predators=n)
        cells = []
        for policy in POLICIES:
            returns = np.array([play(env, policy, seed) for seed in range(args.episodes)])
            se = returns.std(ddof=1) / math.sqrt(len(returns))
            cells.append(f"{returns.mean():.1f} ± {se:.1f}")
        print(f"| PredatorPrey-{n} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
