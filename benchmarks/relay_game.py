"""Does the communication select its sender? The relay game, method by method.

    python benchmarks/relay_game.py                        # every setting, seeds 0 and 1
    python benchmarks/relay_game.py --settings ccfpg,facmac --seeds 0
    python benchmarks/relay_game.py --private uniform      # private real values instead of bits
    python benchmarks/relay_game.py --private uniform --agents 6   # more senders than D = 3

``ccfpg_envs.RelayGame(N)`` (``--agents``, default 4): every agent sees a private bit (``--private
uniform``: a value drawn from U(-1, 1)) and must output the value of the next agent. Without
messages the best team return is 0.75 (uniform: 0.917); relaying perfectly gives 1.0. Bits
superpose: senders that tag their bit with their id let a receiver decode its sender's from a
uniform average of the messages, so on bits a high return does not show an attention that selects.
Real values superpose too while there are no more senders than message dimensions: with 4 agents
each receiver's 3 senders can each write along a direction of their own in D = 3, and a uniform
average keeps all three values apart. With ``--agents 6`` five real values do not fit an average of
3 dimensions, and only there does picking the sender pay. Each setting trains with the paper's
settings for an unregistered env (the recipe ``paper``: 10,000 random warm-up steps, so the
``--steps`` all act randomly and updates start at step 1,000), changed by the setting's own
arguments (``ccfpg-state_critics_dot``: the library's defaults for an unregistered env today), and the relay
test's small networks (actor and critic 64x64, encoder 32), then plays 200 greedy episodes. The
table gives the greedy return, the same with every ``m_agg`` set to zero (what the messages are
worth), the attention's mean weight on the sender each receiver needs (1/3 when uniform) and its
entropy (ln 3 = 1.099 when uniform; with N agents 1 / (N - 1) and ln(N - 1)), and the listening
share (``sb3_ccfpg.common.aggregator.listening_shares``: the needed sender's share of the Jacobian
of ``m_i^agg`` with respect to the messages, 1 / (N - 1) when the receiver's aggregate depends on
its senders alike, 1 when only on the needed one; for the attention only, since a concatenation
passes every sender on alike by construction), and the critic fit (``critic_fit``: the correlation
of Q_tot with the team reward on fresh games played with random actions; 1 for critics that know the
game, whose action-gradients then point where the reward's do; empty for rows from before it),
and the listening share receiver by receiver (agent 0 first; the mean of two seeds can hide that
some receivers pick their sender and others average; empty for rows from before it).

Rows are appended to ``relay_game.csv`` as runs finish, and a game, setting and seed already there
is not run again: an interrupted call resumes. ``relay_game.md`` is remade from the CSV each time.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

REPO_ROOT = Path(__file__).resolve().parents[1]
SMALL = {"net_arch": {"actor": [64, 64], "critic": [64, 64], "encoder": [32]}}

#: name -> (registered algorithm, its settings)
SETTINGS: dict[str, tuple[str, dict]] = {
    "ccfpg": ("ccfpg", {}),
    "ccfpg-trainable": ("ccfpg", {"recipe": "trainable"}),
    "ccfpg-comm_eps": ("ccfpg", {"comm_adam_eps": 1e-8}),
    "ccfpg-init_gain_3": ("ccfpg", {"attention_init_gain": 3.0}),
    "ccfpg-comm_eps-D8": ("ccfpg", {"comm_adam_eps": 1e-8, "message_dim": 8}),
    "ccfpg-critic_state": ("ccfpg", {"critic_state": True}),
    "ccfpg-trainable-critic_state": ("ccfpg", {"recipe": "trainable", "critic_state": True}),
    "ccfpg-concat": ("ccfpg-concat", {}),
    "ccfpg-concat-critic_state": ("ccfpg-concat", {"critic_state": True}),
    "ccfpg-concat-trainable": ("ccfpg-concat", {"recipe": "trainable"}),
    "ccfpg-concat-trainable-critic_state": ("ccfpg-concat", {"recipe": "trainable", "critic_state": True}),
    "facmac": ("facmac", {}),
    "facmac-trainable": ("facmac", {"recipe": "trainable"}),
    "facmac-critic_state": ("facmac", {"critic_state": True}),
    "facmac-trainable-critic_state": ("facmac", {"recipe": "trainable", "critic_state": True}),
    # the actors start deaf to m_agg; FACMAC has no messages, so its rows are the ones above
    "ccfpg-trainable-zero_init": ("ccfpg", {"recipe": "trainable", "zero_init_messages": True}),
    "ccfpg-concat-trainable-zero_init": ("ccfpg-concat", {"recipe": "trainable", "zero_init_messages": True}),
    "ccfpg-trainable-critic_state-zero_init": (
        "ccfpg",
        {"recipe": "trainable", "critic_state": True, "zero_init_messages": True},
    ),
    "ccfpg-concat-trainable-critic_state-zero_init": (
        "ccfpg-concat",
        {"recipe": "trainable", "critic_state": True, "zero_init_messages": True},
    ),
    # the critic loss sees today's messages instead of the stored ones
    "ccfpg-trainable-recompute": ("ccfpg", {"recipe": "trainable", "recompute_messages": True}),
    "ccfpg-concat-trainable-recompute": ("ccfpg-concat", {"recipe": "trainable", "recompute_messages": True}),
    "ccfpg-recompute": ("ccfpg", {"recompute_messages": True}),
    "ccfpg-trainable-critic_state-recompute": (
        "ccfpg",
        {"recipe": "trainable", "critic_state": True, "recompute_messages": True},
    ),
    # VDN's sum instead of QMIX's state-dependent monotonic mixing
    "ccfpg-trainable-vdn": ("ccfpg", {"recipe": "trainable", "mixer": "vdn"}),
    "ccfpg-trainable-critic_state-vdn": ("ccfpg", {"recipe": "trainable", "critic_state": True, "mixer": "vdn"}),
    "ccfpg-concat-trainable-critic_state-vdn": (
        "ccfpg-concat",
        {"recipe": "trainable", "critic_state": True, "mixer": "vdn"},
    ),
    "facmac-trainable-vdn": ("facmac", {"recipe": "trainable", "mixer": "vdn"}),
    # Adam's eps 1e-8 for the critics and the actors too: the team reward moves by a few hundredths
    # with one agent's action, so its critic gradients sit under eps = 0.01 and their steps shrink
    "ccfpg-trainable-eps": ("ccfpg", {"recipe": "trainable", "adam_eps": 1e-8}),
    "ccfpg-trainable-recompute-eps": ("ccfpg", {"recipe": "trainable_recompute", "adam_eps": 1e-8}),
    "ccfpg-trainable-critic_state-recompute-eps": (
        "ccfpg",
        {"recipe": "trainable_recompute", "critic_state": True, "adam_eps": 1e-8},
    ),
    "ccfpg-concat-trainable-recompute-eps": ("ccfpg-concat", {"recipe": "trainable_recompute", "adam_eps": 1e-8}),
    "facmac-trainable-eps": ("facmac", {"recipe": "trainable", "adam_eps": 1e-8}),
    "ccfpg-trainable-critic_state-eps": ("ccfpg", {"recipe": "trainable", "critic_state": True, "adam_eps": 1e-8}),
    "ccfpg-concat-trainable-critic_state-recompute-eps": (
        "ccfpg-concat",
        {"recipe": "trainable_recompute", "critic_state": True, "adam_eps": 1e-8},
    ),
    "facmac-trainable-critic_state-eps": ("facmac", {"recipe": "trainable", "critic_state": True, "adam_eps": 1e-8}),
    "facmac-trainable-critic_state-vdn": ("facmac", {"recipe": "trainable", "critic_state": True, "mixer": "vdn"}),
    # eps 1e-8 for the critics and mixers alone, the actors at FACMAC's 0.01 (results/README.md,
    # "Recipes": which component needed it)
    "ccfpg-trainable-critic_state-recompute-critic_eps": (
        "ccfpg",
        {"recipe": "trainable_recompute", "critic_state": True, "critic_adam_eps": 1e-8},
    ),
    "ccfpg-concat-trainable-critic_state-recompute-critic_eps": (
        "ccfpg-concat",
        {"recipe": "trainable_recompute", "critic_state": True, "critic_adam_eps": 1e-8},
    ),
    "facmac-trainable-critic_state-critic_eps": (
        "facmac",
        {"recipe": "trainable", "critic_state": True, "critic_adam_eps": 1e-8},
    ),
    # the library's defaults for an unregistered env in the eighth and ninth sessions: the settings
    # of the three rows above, by name (tests/test_relay_game.py checks that they are the same)
    "ccfpg-state_critics": ("ccfpg", {"recipe": "state_critics"}),
    "ccfpg-concat-state_critics": ("ccfpg-concat", {"recipe": "state_critics"}),
    "facmac-state_critics": ("facmac", {"recipe": "state_critics"}),
    "ccfpg-trainable-recompute-critic_eps": ("ccfpg", {"recipe": "trainable_recompute", "critic_adam_eps": 1e-8}),
    # one scaled dot-product weight per pair of agents instead of the paper's element-wise score,
    # whose softmax per entry ranks the senders alike for receivers whose queries share a sign;
    # state_critics_dot is the library's default for an unregistered env since the tenth session
    "ccfpg-state_critics_dot": ("ccfpg", {"recipe": "state_critics_dot"}),
    "ccfpg-dot": ("ccfpg", {"attention_score": "dot"}),
    # room in the messages for whom they come from, and a sharper attention from the start
    "ccfpg-trainable-critic_state-recompute-critic_eps-D8": (
        "ccfpg",
        {"recipe": "trainable_recompute", "critic_state": True, "critic_adam_eps": 1e-8, "message_dim": 8},
    ),
    "ccfpg-trainable-critic_state-recompute-critic_eps-gain3": (
        "ccfpg",
        {"recipe": "trainable_recompute", "critic_state": True, "critic_adam_eps": 1e-8, "attention_init_gain": 3.0},
    ),
}
COLUMNS = [
    "private",
    "agents",
    "setting",
    "seed",
    "steps",
    "greedy_return",
    "return_m_agg_zero",
    "attention_on_needed",
    "attention_entropy",
    "listening_on_needed",
    "critic_fit",
    "listening_by_receiver",
]


def evaluate(model, private: str, episodes: int = 200, seed: int = 123) -> dict[str, float | str]:
    """Greedy return; for the attention its weight on each receiver's needed sender, its entropy
    and the needed sender's listening share."""
    from ccfpg_envs import JointView, RelayGame
    from sb3_ccfpg.common.aggregator import listening_shares, sender_entropy

    game = RelayGame(model.policy.n_agents, private)
    env = JointView(game)
    env.reset(seed=seed)
    returns, on_needed, entropy, messages = [], [], [], []
    needed = [game.needed_sender(i) for i in range(game.n_agents)]
    for _ in range(episodes):
        obs, _ = env.reset()
        action, _ = model.predict(obs, deterministic=True)
        communication = model.policy.communicate({k: v[None] for k, v in obs.items()})
        if communication.alpha is not None:
            messages.append(communication.messages)
            alpha = communication.alpha[0].detach()  # (receivers, senders, D')
            on_needed.append(float(alpha[range(game.n_agents), needed].mean()))
            entropy.append(float(sender_entropy(alpha[None])[0].mean()))
        returns.append(env.step(action)[1])
    nan = float("nan")
    listening, by_receiver = nan, ""
    if messages:
        shares = listening_shares(model.policy.aggregator, th.cat(messages))[range(game.n_agents), needed]
        listening, by_receiver = float(shares.mean()), "/".join(f"{float(x):.2f}" for x in shares)
    return {
        "greedy_return": float(np.mean(returns)),
        "attention_on_needed": float(np.mean(on_needed)) if on_needed else nan,
        "attention_entropy": float(np.mean(entropy)) if entropy else nan,
        "listening_on_needed": listening,
        "listening_by_receiver": by_receiver,
    }


def critic_fit(model, private: str, games: int = 1000, seed: int = 7) -> float:
    """How well the critics know the game: the correlation of Q_tot with the team reward over
    ``games`` fresh games played with uniformly random actions, as the warm-up collects them (the
    game lasts one step, so Q_tot should be the reward), the messages as today's encoders send them."""
    from ccfpg_envs import JointView, RelayGame

    env = JointView(RelayGame(model.policy.n_agents, private))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    observations, actions, rewards = [], [], []
    for _ in range(games):
        obs, _ = env.reset()
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        observations.append(obs)
        actions.append(action)
        rewards.append(env.step(action)[1])
    p = model.policy
    obs, _ = p.obs_to_tensor({key: np.stack([o[key] for o in observations]) for key in observations[0]})
    o, s = p.split(obs)
    q = p.q_values(p.critic_view(o, s), th.as_tensor(np.stack(actions)), p.communicate(obs).aggregated)
    return float(np.corrcoef(p.mix(q, s).flatten().numpy(), rewards)[0, 1])


def make_model(setting: str, env: gym.Env, seed: int) -> BaseAlgorithm:
    """The setting's model: its arguments over the paper's settings (an unregistered env's default
    recipe is another since the eighth session; the rows before it were made over the paper's)."""
    from sb3_ccfpg import registry

    algo, settings = SETTINGS[setting]
    return registry.get(algo).make(env, seed=seed, policy_kwargs=SMALL, **{"recipe": "paper", **settings})


def run(setting: str, seed: int, steps: int, private: str = "bit", agents: int = 4) -> dict[str, float | str | int]:
    from ccfpg_envs import JointView, RelayGame

    game = RelayGame(agents, private)
    model = make_model(setting, JointView(game), seed)
    model.learn(steps)
    with th.no_grad():
        row = evaluate(model, private)
        row["critic_fit"] = critic_fit(model, private)
        with model.policy.zeroed_messages():
            zeroed = evaluate(model, private)["greedy_return"]
    key = {"private": private, "agents": agents, "setting": setting, "seed": seed, "steps": steps}
    return {**key, **row, "return_m_agg_zero": zeroed}


def markdown(table: pd.DataFrame) -> str:
    lines = [
        "# The relay game: does the communication select its sender?",
        "",
        "Made by `python benchmarks/relay_game.py --private <game>` (`benchmarks/relay_game.py`, its docstring "
        "says what each column is). Perfect relaying 1.0; a receiver that weighs its N - 1 senders alike "
        "has 1 / (N - 1) of the attention and of the listening share on the needed sender (4 agents: "
        "0.333, 6 agents: 0.200), and attention entropy ln(N - 1) (1.099, 1.609). Critic fit: the "
        "correlation of Q_tot with the reward on random-action games (1 for critics that know the game). "
        "Mean over seeds, then each seed.",
    ]
    columns = ("attention_on_needed", "attention_entropy", "listening_on_needed")

    def cells(row: pd.Series) -> list[str]:
        attention = not np.isnan(row.attention_on_needed)  # (a concatenation's share is 1 / (N - 1) by construction)
        shares = [number(row[c]) if attention else "—" for c in columns]
        by_receiver = row.listening_by_receiver  # NaN for rows from before it, "" for a concatenation
        by_receiver = by_receiver if isinstance(by_receiver, str) and by_receiver else "—"
        return [number(row.return_m_agg_zero), *shares, number(row.critic_fit), by_receiver]

    header = ["with m_agg = 0", "attention on the needed sender", "attention entropy"]
    header += ["listening share of the needed sender", "critic fit", "the same by receiver (first seed)"]
    return "\n".join(lines + game_sections(table, "steps", header, cells)) + "\n"


def number(x: float) -> str:
    return "—" if np.isnan(x) else f"{x:.3f}"


def game_sections(
    table: pd.DataFrame, budget: str, header: list[str], cells: Callable[[pd.Series], list[str]]
) -> list[str]:
    """One table per game (private values, agents): a row per setting and ``budget`` (steps,
    updates) with its seeds' mean greedy return and each seed's, then ``cells`` of the seeds' mean
    row under ``header``."""
    from ccfpg_envs.relay import PRIVATE_VALUES

    lines = []
    for (private, agents), games in table.groupby(["private", "agents"], sort=False):
        lines += [
            "",
            f"## `--private {private} --agents {agents}`: no-communication optimum {PRIVATE_VALUES[private]:.3f}",
            "",
            f"| setting | {budget} | seeds | greedy return | " + " | ".join(header) + " |",
            "|---|---:|---|---:|" + "---:|" * len(header),
        ]
        for (setting, n), seeds in games.groupby(["setting", budget], sort=False):
            # infer_objects: rows appended to an empty table keep its object columns
            row = seeds.drop(columns=["private", "agents", "setting", "seed", budget]).infer_objects()
            numeric = row.select_dtypes("number").columns
            row = pd.concat([row[numeric].mean(), row.drop(columns=numeric).iloc[0]])  # texts: the first seed's
            per_seed = " / ".join(f"{r:.3f}" for r in seeds.greedy_return)
            returns = f"{row.greedy_return:.3f} ({per_seed})"
            lines.append(f"| {setting} | {int(n):,} | {len(seeds)} | {returns} | " + " | ".join(cells(row)) + " |")
    return lines


def fill(table: pd.DataFrame, csv: Path, keys: Iterable[tuple], train: Callable[..., dict]) -> pd.DataFrame:
    """``train(*key)`` for each key (the values of the table's first columns: private values, agents,
    setting, seed, budget) not in ``table`` yet, each row written to ``csv`` as soon as it is there."""
    for key in keys:
        key_columns = list(table.columns[: len(key)])
        if (table[key_columns] == pd.Series(key, index=key_columns)).all(axis=1).any():
            continue
        row = train(*key)
        print(row, flush=True)
        table = pd.concat([table, pd.DataFrame([row])[table.columns]], ignore_index=True)
        table.to_csv(csv, index=False)
    return table


def agent_count(text: str) -> int:
    """``--agents``: N, an integer of 2 or more (each receiver needs a sender)."""
    if not text.isdigit() or int(text) < 2:
        raise argparse.ArgumentTypeError(
            f"must be an integer of 2 or more (each receiver needs a sender), got {text!r}"
        )
    return int(text)


def read_table(csv: Path, columns: list[str] = COLUMNS) -> pd.DataFrame:
    """The CSV so far, in ``columns``; rows from before ``--private`` and the listening share are bit
    games without it, rows from before ``--agents`` games of 4 agents."""
    if not csv.exists():
        return pd.DataFrame(columns=columns)
    table = pd.read_csv(csv)
    if "private" not in table:
        table.insert(0, "private", "bit")
    if "agents" not in table:
        table.insert(1, "agents", 4)
    for column in ("listening_on_needed", "critic_fit", "listening_by_receiver"):  # rows from before them
        if column not in table:
            table[column] = float("nan")
    return table[columns]


def main(argv: list[str] | None = None) -> int:
    from ccfpg_envs.relay import PRIVATE_VALUES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    p.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--private", choices=list(PRIVATE_VALUES), default="bit", help="what each agent privately sees")
    p.add_argument("--agents", type=agent_count, default=4, help="N, 2 or more")
    p.add_argument("--out", type=Path, default=REPO_ROOT / "results" / "relay_game")
    args = p.parse_args(argv)
    settings = args.settings.split(",")
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        p.error(f"unknown settings {unknown}; known: {', '.join(SETTINGS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    csv = args.out / "relay_game.csv"
    table = read_table(csv)
    keys = [(args.private, args.agents, setting, seed, args.steps) for setting in settings for seed in seeds]
    table = fill(table, csv, keys, lambda private, n, setting, seed, steps: run(setting, seed, steps, private, n))
    table.to_csv(csv, index=False)  # in today's columns, also where nothing was run
    (args.out / "relay_game.md").write_text(markdown(table))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
