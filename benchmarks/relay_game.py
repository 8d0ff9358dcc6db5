"""Does the communication select its sender? The relay game, method by method.

    python benchmarks/relay_game.py                        # every setting, seeds 0 and 1
    python benchmarks/relay_game.py --settings ccfpg,facmac --seeds 0

``ccfpg_envs.RelayGame(4)``: every agent sees a private bit and must output the bit of the next
agent. Without messages the best team return is 0.75; relaying perfectly gives 1.0; a receiver that
averages its three senders' messages uniformly can reach about 0.83 at best. Each setting trains
with the library's defaults for an unregistered env (10,000 random warm-up steps, so the
``--steps`` all act randomly and updates start at step 1,000) and the relay test's small networks
(actor and critic 64x64, encoder 32), then plays 200 greedy episodes. The table gives the greedy
return, the same with every ``m_agg`` set to zero (what the messages are worth), the attention's
mean weight on the sender each receiver needs (1/3 when uniform) and its entropy (ln 3 = 1.099
when uniform).

Rows are appended to ``relay_game.csv`` as runs finish, and a setting and seed already there is not
run again: an interrupted call resumes. ``relay_game.md`` is remade from the CSV each time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

REPO_ROOT = Path(__file__).resolve().parents[1]
SMALL = {"net_arch": {"actor": [64, 64], "critic": [64, 64], "encoder": [32]}}
NO_COMMUNICATION_OPTIMUM = 0.75

#: name -> (registered algorithm, its settings)
SETTINGS: dict[str, tuple[str, dict]] = {
    "ccfpg": ("ccfpg", {}),
    "ccfpg-trainable": ("ccfpg", {"recipe": "trainable"}),
    "ccfpg-comm_eps": ("ccfpg", {"comm_adam_eps": 1e-8}),
    "ccfpg-init_gain_3": ("ccfpg", {"attention_init_gain": 3.0}),
    "ccfpg-comm_eps-D8": ("ccfpg", {"comm_adam_eps": 1e-8, "message_dim": 8}),
    "ccfpg-critic_state": ("ccfpg", {"critic_state": True}),
    "ccfpg-concat": ("ccfpg-concat", {}),
    "ccfpg-concat-critic_state": ("ccfpg-concat", {"critic_state": True}),
    "ccfpg-concat-trainable": ("ccfpg-concat", {"recipe": "trainable"}),
    "facmac": ("facmac", {}),
    "facmac-trainable": ("facmac", {"recipe": "trainable"}),
    "facmac-critic_state": ("facmac", {"critic_state": True}),
}
COLUMNS = ["setting", "seed", "steps", "greedy_return", "return_m_agg_zero", "attention_on_needed", "attention_entropy"]


def evaluate(model, episodes: int = 200, seed: int = 123) -> dict[str, float]:
    """Greedy return, and for the attention its weight on each receiver's needed sender and entropy."""
    from ccfpg_envs import JointView, RelayGame
    from sb3_ccfpg.common.aggregator import sender_entropy

    game = RelayGame(4)
    env = JointView(game)
    env.reset(seed=seed)
    returns, on_needed, entropy = [], [], []
    needed = [game.needed_sender(i) for i in range(game.n_agents)]
    for _ in range(episodes):
        obs, _ = env.reset()
        action, _ = model.predict(obs, deterministic=True)
        communication = model.policy.communicate({k: v[None] for k, v in obs.items()})
        if communication.alpha is not None:
            alpha = communication.alpha[0].detach()  # (receivers, senders, D')
            on_needed.append(float(alpha[range(game.n_agents), needed].mean()))
            entropy.append(float(sender_entropy(alpha[None])[0].mean()))
        returns.append(env.step(action)[1])
    nan = float("nan")
    return {
        "greedy_return": float(np.mean(returns)),
        "attention_on_needed": float(np.mean(on_needed)) if on_needed else nan,
        "attention_entropy": float(np.mean(entropy)) if entropy else nan,
    }


def run(setting: str, seed: int, steps: int) -> dict[str, float | str | int]:
    from ccfpg_envs import JointView, RelayGame
    from sb3_ccfpg import registry

    algo, settings = SETTINGS[setting]
    model = registry.get(algo).make(JointView(RelayGame(4)), seed=seed, policy_kwargs=SMALL, **settings)
    model.learn(steps)
    with th.no_grad():
        row = evaluate(model)
        with model.policy.zeroed_messages():
            zeroed = evaluate(model)["greedy_return"]
    return {"setting": setting, "seed": seed, "steps": steps, **row, "return_m_agg_zero": zeroed}


def markdown(table: pd.DataFrame, command: str) -> str:
    means = table.groupby("setting", sort=False)[COLUMNS[3:]].mean()
    lines = [
        "# The relay game: does the communication select its sender?",
        "",
        f"Made by `{command}` (`benchmarks/relay_game.py`, its docstring says what each column is).",
        f"No-communication optimum {NO_COMMUNICATION_OPTIMUM}; perfect relaying 1.0; uniform attention 0.333 "
        "on the needed sender, entropy 1.099. Mean over seeds, then each seed.",
        "",
        "| setting | seeds | greedy return | with m_agg = 0 | attention on the needed sender | attention entropy |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for setting, row in means.iterrows():
        seeds = table[table.setting == setting]
        per_seed = " / ".join(f"{r:.3f}" for r in seeds.greedy_return)
        cells = [f"{row.greedy_return:.3f} ({per_seed})", f"{row.return_m_agg_zero:.3f}"]
        cells += ["—" if np.isnan(row[c]) else f"{row[c]:.3f}" for c in ("attention_on_needed", "attention_entropy")]
        lines.append(f"| {setting} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    p.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--out", type=Path, default=REPO_ROOT / "results" / "relay_game")
    args = p.parse_args(argv)
    settings = args.settings.split(",")
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        p.error(f"unknown settings {unknown}; known: {', '.join(SETTINGS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    csv = args.out / "relay_game.csv"
    table = pd.read_csv(csv) if csv.exists() else pd.DataFrame(columns=COLUMNS)
    for setting in settings:
        for seed in seeds:
            done = (table.setting == setting) & (table.seed == seed) & (table.steps == args.steps)
            if done.any():
                continue
            row = run(setting, seed, args.steps)
            print(row, flush=True)
            table = pd.concat([table, pd.DataFrame([row])[COLUMNS]], ignore_index=True)
            table.to_csv(csv, index=False)
    command = "python benchmarks/relay_game.py " + " ".join(argv if argv is not None else sys.argv[1:])
    (args.out / "relay_game.md").write_text(markdown(table, command.strip()))
    print(markdown(table, command.strip()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
