"""Environment throughput: env steps per second with uniform random actions, for every registered id,
as the raw PettingZoo ParallelEnv and as the joint Gymnasium view SB3 consumes.

    python benchmarks/env_throughput.py [--seconds 1.0] [--rounds 5]

Raw and joint runs of one id alternate round by round, so both columns see the same machine load,
and the best round of each is reported, as ``timeit`` does: on a shared machine the slower rounds
measure the neighbours, not the code. Every step gets fresh uniform actions (drawn 100 steps at a
time), episodes reset at their ends, and every step counts. The reference column is FACMAC's loop-based
particle env, measured on this machine kind with uniform random actions (issue #2).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import ccfpg_envs

REFERENCE_STEPS_PER_S = {"PredatorPrey-3": 2139, "PredatorPrey-6": 704, "PredatorPrey-9": 295}


def steps_per_second(step, reset, action_shape: tuple[int, ...], seconds: float, seed: int) -> float:
    """Env steps per second of ``step(action) -> episode over`` with uniform random actions."""
    rng = np.random.default_rng(seed)
    reset(seed)
    steps, start = 0, time.perf_counter()
    while True:
        for action in rng.uniform(-1.0, 1.0, (100, *action_shape)).astype(np.float32):
            if step(action):
                reset(None)
        steps += 100
        if time.perf_counter() > start + seconds:
            return steps / (time.perf_counter() - start)


def raw_rate(env_id: str, seconds: float, seed: int) -> float:
    env = ccfpg_envs.make_parallel(env_id)
    agents = env.possible_agents

    def step(action: np.ndarray) -> bool:
        env.step(dict(zip(agents, action)))
        return not env.agents

    shape = (len(agents), env.action_space(agents[0]).shape[0])
    rate = steps_per_second(step, lambda s: env.reset(seed=s), shape, seconds, seed)
    env.close()
    return rate


def joint_rate(env_id: str, seconds: float, seed: int) -> float:
    env = ccfpg_envs.make(env_id)

    def step(action: np.ndarray) -> bool:
        _, _, terminated, truncated, _ = env.step(action)
        return terminated or truncated

    rate = steps_per_second(step, lambda s: env.reset(seed=s), env.action_space.shape, seconds, seed)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.0, help="length of one measured round")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--ids", nargs="*", default=list(ccfpg_envs.ENV_IDS))
    args = parser.parse_args()

    raw_rate(args.ids[0], args.seconds, 0)  # warm-up: caches, allocator and CPU clock settle first
    rows = []
    for env_id in args.ids:
        raw, joint = [], []
        for round_ in range(args.rounds):
            raw.append(raw_rate(env_id, args.seconds, round_))
            joint.append(joint_rate(env_id, args.seconds, round_))
        rows.append((env_id, max(raw), max(joint)))

    print(f"`python benchmarks/env_throughput.py --seconds {args.seconds} --rounds {args.rounds}`")
    print()
    header = ["env", "agents", "raw ParallelEnv steps/s", "µs/step", "joint view steps/s", "view overhead"]
    print("| " + " | ".join([*header, "reference", "raw / ref"]) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for env_id, raw, joint in rows:
        n_agents = ccfpg_envs.make_parallel(env_id).max_num_agents
        ref = REFERENCE_STEPS_PER_S.get(env_id)
        ref_cols = f"{ref:,} | {raw / ref:.1f}x" if ref else "— | —"
        print(
            f"| {env_id} | {n_agents} | {raw:,.0f} | {1e6 / raw:.1f} | {joint:,.0f} | "
            f"{raw / joint - 1:+.1%} | {ref_cols} |"
        )


if __name__ == "__main__":
    main()
