"""Does a trained predator-prey critic know that heading for the prey pays?

    python benchmarks/critic_direction.py runs/reproduce/ablation_paper/PredatorPrey-6__ccfpg__seed0
    python benchmarks/critic_direction.py RUN [RUN ...] --layouts 100 --out results/observations

A scripted chaser (``benchmarks/scripted_predators.py``) returns about 290 on PredatorPrey-6
where the learned policies return 10 to 20. This asks the critic of each run (a run folder, its
``model.zip`` or newest checkpoint, or a model file of CCFPG, CCFPG w/o attention or FACMAC) what
it believes predator 0's heading is worth, and sets that beside what the heading is worth:

- ``--layouts`` layouts in which predator 0's nearest prey lies at a distance drawn from
  U(0.15, 0.6) in a uniformly drawn direction (every other entity placed as ``reset`` places it);
- for each of 8 headings of predator 0, measured from the direction of that prey (0° = straight
  at it), a unit action for predator 0 and every other predator's greedy action:
  - ``critic``: ``Q_tot``, what the critics and the mixer say the joint action is worth (the
    heading enters through ``Q_0(o_0, a_0, m_0^agg)`` alone; the mixer is monotonic in it);
  - ``policy MC``: the discounted return (the run's gamma) of the episode that follows, the
    heading for one step and then the run's greedy policy, from the same seed for every heading;
  - ``chaser MC``: the same with every predator chasing (``scripted_predators.chase``) after it;
- ``greedy cos``: the mean cosine between predator 0's greedy action and the prey's direction
  (1: straight at it; 0: as random directions are).

Each column is centred on its mean over the headings. A critic that knows the game ranks the
headings as the policy's own Monte Carlo returns do; ``toward - away`` is the 0° entry minus the
180° one. Writes ``critic_direction.csv`` and ``.md`` to ``--out`` when given. It reads runs that
are not committed (checkpoints), so it is the record of what was checked, remade on a machine that
holds them.
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pandas as pd
import torch as th
from scripted_predators import chase  # benchmarks/, beside this file

import ccfpg_envs  # noqa: F401  (registers the tasks)
from sb3_ccfpg.experiment.runs import find_model, load_model

HEADINGS = np.arange(8) * (2 * np.pi / 8)  # from the prey's direction, counter-clockwise


def layouts(env, n: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``reset`` options: predator 0's nearest prey (prey 0) near it, the rest as ``reset`` draws."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        predators = rng.uniform(-1, 1, (env.n_predators, 2))
        prey = rng.uniform(-1, 1, (env.n_prey, 2))
        angle, distance = rng.uniform(0, 2 * np.pi), rng.uniform(0.15, 0.6)
        prey[0] = predators[0] + distance * np.array([np.cos(angle), np.sin(angle)])
        # No other prey nearer to predator 0 than prey 0: a nearer one moves out along its bearing.
        offsets = prey[1:] - predators[0]
        norms = np.maximum(np.linalg.norm(offsets, axis=1, keepdims=True), 1e-8)
        prey[1:] = np.where(norms < distance, predators[0] + (distance + 0.5) * offsets / norms, prey[1:])
        out.append({"predator_positions": predators, "prey_positions": prey, "angle": angle})
    return out


def _heading(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)], dtype=np.float32)


def _greedy(model, obs, state):
    """The greedy joint action ``(N, 2)`` and the next recurrent state."""
    action, state = model.predict(obs, state=state, deterministic=True)
    return np.asarray(action, dtype=np.float32).reshape(-1, 2), state


def q_tot(model, obs, a: th.Tensor) -> th.Tensor:
    """``Q_tot`` ``(1,)`` of the joint action ``a`` ``(1, N, 2)`` at one joint observation, with the
    messages as the encoders make them (differentiable in ``a``)."""
    policy = model.policy
    tensors, _ = policy.obs_to_tensor(obs)
    o, s = policy.split(tensors)
    with th.no_grad():
        m_agg = policy.communicate(tensors).aggregated
    return policy.mix(policy.q_values(policy.critic_view(o, s), a, m_agg), s)[0]


def _critic_q_tot(model, obs, action: np.ndarray) -> float:
    """``Q_tot`` of a joint action at an episode's first step (the critic's estimate of the
    discounted return, in the units of the Monte Carlo returns)."""
    with th.no_grad():
        return float(q_tot(model, obs, th.as_tensor(action.reshape(1, model.policy.n_agents, -1), dtype=th.float32)))


def _rollout(env, layout, seed: int, first: np.ndarray, then, gamma: float, state) -> float:
    """Discounted return from the layout: ``first`` (a joint action) for one step, then ``then``."""
    obs, _ = env.reset(seed=seed, options=_placement(layout))
    total, discount = 0.0, 1.0
    action = first
    while True:
        obs, reward, terminated, truncated, _ = env.step(action)
        total += discount * reward
        discount *= gamma
        if terminated or truncated:
            return total
        action, state = then(obs, state)


def _went_on(model, state, joint: np.ndarray):
    """The recurrent state after a step whose action was ``joint``, not the greedy one."""
    if state is None:
        return None
    return model.policy.continue_with(state, joint.reshape(1, model.policy.n_agents, -1))


def _placement(layout) -> dict[str, np.ndarray]:
    return {k: v for k, v in layout.items() if k != "angle"}


def predator_prey_model(target: Path):
    """The model of a predator-prey run (CCFPG, CCFPG w/o attention or FACMAC) and its env id; a
    one-line exit for any other."""
    model_path, env_id = find_model(target)
    if not env_id.startswith("PredatorPrey"):
        raise SystemExit(f"{target}: trained on {env_id}; this diagnostic reads predator-prey runs")
    model = load_model(model_path)
    if not hasattr(model.policy, "q_values"):
        raise SystemExit(f"{target}: a {type(model).__name__} model; this reads CCFPG, CCFPG w/o attention and FACMAC")
    return model, env_id


def survey(target: Path, n_layouts: int) -> tuple[pd.DataFrame, float]:
    """Per heading, the centred critic value and Monte Carlo returns; and the greedy cosine."""
    model, env_id = predator_prey_model(target)
    env = gymnasium.make(env_id).unwrapped
    raw = env.par_env
    policy, gamma = functools.partial(_greedy, model), float(model.gamma)

    def chasers(obs, state):
        o = obs["obs"].reshape(raw.n_predators, -1)
        return np.stack([chase(raw, row) for row in o]).astype(np.float32), state

    rows, cosines = [], []
    for k, layout in enumerate(layouts(raw, n_layouts)):
        obs, _ = env.reset(seed=k, options=_placement(layout))
        greedy, state_after = policy(obs, None)
        a0 = greedy[0]
        cosines.append(float(a0 @ _heading(layout["angle"]) / max(np.linalg.norm(a0), 1e-8)))
        for h in HEADINGS:
            joint = greedy.copy()
            joint[0] = _heading(layout["angle"] + h)
            rows.append(
                {
                    "heading": round(float(np.degrees(h))),
                    "critic": _critic_q_tot(model, obs, joint),
                    "policy MC": _rollout(env, layout, k, joint, policy, gamma, _went_on(model, state_after, joint)),
                    "chaser MC": _rollout(env, layout, k, joint, chasers, gamma, None),
                }
            )
    table = pd.DataFrame(rows).groupby("heading")[["critic", "policy MC", "chaser MC"]].mean()
    return table - table.mean(), float(np.mean(cosines))


def _markdown(table: pd.DataFrame) -> str:
    header = "| heading | " + " | ".join(table.columns) + " |\n|---:|" + "---:|" * len(table.columns)
    body = [f"| {h}° | " + " | ".join(f"{v:.3f}" for v in row) + " |" for h, row in zip(table.index, table.values)]
    return "\n".join([header, *body])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--layouts", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.layouts < 1:
        parser.error(f"--layouts must be at least 1, got {args.layouts}")
    frames, lines = (
        [],
        [f"`python benchmarks/critic_direction.py {' '.join(map(str, args.runs))} --layouts {args.layouts}`", ""],
    )
    for run in args.runs:
        table, cosine = survey(run, args.layouts)
        frames.append(table.assign(run=str(run)).reset_index())
        gap = table.loc[0] - table.loc[180]
        lines += [
            f"### {run}",
            "",
            f"greedy cos {cosine:.3f}; toward - away: critic {gap['critic']:.3f}, policy MC {gap['policy MC']:.2f}, "
            f"chaser MC {gap['chaser MC']:.2f}",
            "",
            _markdown(table),
            "",
        ]
    print("\n".join(lines))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        pd.concat(frames).to_csv(args.out / "critic_direction.csv", index=False)
        (args.out / "critic_direction.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
