"""Can CCFPG's networks select a sender at all? The relay game learned by regression, without RL.

    python benchmarks/relay_supervised.py                  # both games, each setting, seeds 0 and 1
    python benchmarks/relay_supervised.py --private uniform --settings paper --seeds 0
    python benchmarks/relay_supervised.py --private uniform --agents 6   # more senders than D = 3

``benchmarks/relay_game.py`` trains the methods by reinforcement learning: the messages learn only
through what the critic says of the actions (Eq. 5). This takes the same policy, built by the
same call (``registry.get("ccfpg").make(JointView(RelayGame(N, private)), ...)``, the relay
benchmark's small networks and the setting's arguments), and trains its encoder, attention and
actor end to end on the answer itself: ``a_i`` regressed onto ``b_{i+1}`` (mean squared error)
with the policy's own optimisers (the setting's learning rates and Adam eps), for ``--updates``
batches of 256 fresh games. If the attention selects here and not in the relay benchmark, the
architecture can select and what fails is the reinforcement signal that reaches it.

Per setting and seed: the greedy return on 200 games (the relay benchmark's evaluation), the
attention's mean weight on the needed sender, its entropy, and the needed sender's listening share
(``sb3_ccfpg.common.aggregator.listening_shares``). ``relay_supervised.csv`` is resumable;
``relay_supervised.md`` is remade from it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from relay_game import REPO_ROOT, SMALL, agent_count, evaluate, fill, game_sections, number, read_table

#: name -> the CCFPG arguments of the relay benchmark's settings of the same name (over the paper's
#: settings, as there: an unregistered env's default recipe is another)
SETTINGS: dict[str, dict] = {
    "paper": {"recipe": "paper"},  # Adam eps 0.01 everywhere, as FACMAC
    "comm_eps": {"recipe": "paper", "comm_adam_eps": 1e-8},
    "trainable": {"recipe": "trainable"},
}
COLUMNS = ["private", "agents", "setting", "seed", "updates", "greedy_return", "attention_on_needed"]
COLUMNS += ["attention_entropy", "listening_on_needed"]
BATCH = 256


def run(setting: str, seed: int, updates: int, private: str, agents: int = 4) -> dict[str, float | str | int]:
    from ccfpg_envs import JointView, RelayGame
    from ccfpg_envs.relay import draw_private_values
    from sb3_ccfpg import registry

    game = RelayGame(agents, private)
    model = registry.get("ccfpg").make(JointView(game), seed=seed, policy_kwargs=SMALL, **SETTINGS[setting])
    p = model.policy
    needed = [game.needed_sender(i) for i in range(game.n_agents)]
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        b = th.as_tensor(draw_private_values(private, rng, (BATCH, game.n_agents, 1)))
        a = p.act(b, p.communicate_from(b).aggregated)  # o_i = b_i: the agents' whole observation
        loss = (a - b[:, needed]).pow(2).mean()
        for optimizer in (p.actor_optimizer, p.comm_optimizer):
            optimizer.zero_grad()
        loss.backward()
        for optimizer in (p.actor_optimizer, p.comm_optimizer):
            optimizer.step()
    with th.no_grad():
        row = evaluate(model, private)
    return {"private": private, "agents": agents, "setting": setting, "seed": seed, "updates": updates, **row}


def markdown(table: pd.DataFrame) -> str:
    lines = [
        "# The relay game learned by regression: can CCFPG's networks select a sender?",
        "",
        "Made by `python benchmarks/relay_supervised.py --private <game>` (its docstring says what is "
        "trained and measured). Perfect relaying 1.0; weighing the N - 1 senders alike gives 1 / (N - 1) "
        "of the attention and of the listening share on the needed sender (4 agents: 0.333, 6 agents: "
        "0.200) and entropy ln(N - 1) (1.099, 1.609). Mean over seeds, then each seed.",
    ]
    header = ["attention on the needed sender", "attention entropy", "listening share of the needed sender"]
    columns = ("attention_on_needed", "attention_entropy", "listening_on_needed")
    return (
        "\n".join(lines + game_sections(table, "updates", header, lambda row: [number(row[c]) for c in columns])) + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    from ccfpg_envs.relay import PRIVATE_VALUES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    p.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    p.add_argument("--updates", type=int, default=5000, help="as many as the relay benchmark's 6,000 steps make")
    p.add_argument("--private", choices=list(PRIVATE_VALUES), help="one game (default: both)")
    p.add_argument("--agents", type=agent_count, default=4, help="N, 2 or more")
    p.add_argument("--out", type=Path, default=REPO_ROOT / "results" / "relay_game")
    args = p.parse_args(argv)
    settings = args.settings.split(",")
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        p.error(f"unknown settings {unknown}; known: {', '.join(SETTINGS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    csv = args.out / "relay_supervised.csv"
    table = read_table(csv, COLUMNS)
    games = [args.private] if args.private else list(PRIVATE_VALUES)
    keys = [(g, args.agents, setting, seed, args.updates) for g in games for setting in settings for seed in seeds]
    table = fill(table, csv, keys, lambda g, n, setting, seed, updates: run(setting, seed, updates, g, n))
    table.to_csv(csv, index=False)  # in today's columns, also where nothing was run
    (args.out / "relay_supervised.md").write_text(markdown(table))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
