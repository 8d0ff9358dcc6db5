"""Do the MuJoCo actors saturate in their first updates, and is that ours or the method's?

    python benchmarks/early_saturation.py --out results/observations

Every HalfCheetah-2x3 run of the grid gives -595 greedy returns from its first evaluation on: all
actions at +-1 (a control cost of 0.6 per step), worse than random actions (about -260). This
script trains from scratch with the MuJoCo settings (FACMAC's: 10k random steps, updates from
1,000 transitions, Adam lr 1e-3 with eps 0.01, clip 0.5, tau 0.001) and records the mean
|pre-tanh| of the actors' outputs on a replay sample every 200 updates, for

- sb3_ccfpg's CCFPG and FACMAC, with the QMIX mixer and with VDN;
- an independent FACMAC of ~60 lines written from the reference learner
  (oxwhirl/facmac ``facmac_learner.py``, MLP agent and critic, QMIX with two-layer hypernetworks),
  on the same PettingZoo env: the control that tells a bug in sb3_ccfpg from the method itself.

tanh'(x) = 1 - tanh(x)^2 is 1.8e-2 at |x| = 2.5, 1.8e-4 at 5 and 3.3e-6 at 7: past about 5 the
actor's gradient is gone, and with Adam's eps = 0.01 its steps with it. Writes
``early_saturation.csv`` and ``early_saturation.md``.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_ccfpg import registry

REPO_ROOT = Path(__file__).resolve().parents[1]

ENV_ID = "MultiAgentHalfCheetah-2x3"
WARMUP, LEARNING_STARTS, BATCH = 10_000, 1_000, 100


def sb3_ccfpg_curve(algo: str, mixer: str, updates: int, every: int, seed: int) -> list[float]:
    """Mean |pre-tanh| of the actors of sb3_ccfpg's ``algo`` (a registered name) every ``every``
    updates (the first entry: none yet)."""
    # the paper's settings, which the reference has: the task's default recipe is another
    model = registry.get(algo).make(ENV_ID, mixer=mixer, seed=seed, recipe="paper")
    model.learn(LEARNING_STARTS)
    curve = [_pre_tanh(model)]
    for _ in range(updates // every):
        model.learn(every, reset_num_timesteps=False)
        curve.append(_pre_tanh(model))
    return curve


def _pre_tanh(model) -> float:
    p = model.policy
    batch = model.replay_buffer.sample(256)
    with th.no_grad():
        o, _ = p.split(batch.observations)
        m_agg = p.communicate(batch.observations).aggregated
        pre = p.actor.mlp.net[:-1](p._with_id(o, m_agg))  # the actor without its final Tanh
    return float(pre.abs().mean())


class _MLP(nn.Sequential):
    def __init__(self, inputs: int, outputs: int, hidden: int = 400):
        super().__init__(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, outputs))  # fmt: skip


class _ReferenceQMixer(nn.Module):
    """QMIX as the reference's: abs() hypernetworks of depth 2 (embed 64), ELU, V(s)."""

    def __init__(self, n_agents: int, state_dim: int, vdn: bool, embed: int = 64):
        super().__init__()
        self.n_agents, self.embed, self.vdn = n_agents, embed, vdn
        self.hyper_w_1 = nn.Sequential(nn.Linear(state_dim, 64), nn.ReLU(), nn.Linear(64, embed * n_agents))
        self.hyper_w_final = nn.Sequential(nn.Linear(state_dim, 64), nn.ReLU(), nn.Linear(64, embed))
        self.hyper_b_1 = nn.Linear(state_dim, embed)
        self.V = nn.Sequential(nn.Linear(state_dim, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, q: th.Tensor, state: th.Tensor) -> th.Tensor:
        if self.vdn:
            return q.sum(dim=1, keepdim=True)
        w1 = th.abs(self.hyper_w_1(state)).view(-1, self.n_agents, self.embed)
        hidden = F.elu(th.bmm(q.unsqueeze(1), w1) + self.hyper_b_1(state).unsqueeze(1))
        w_final = th.abs(self.hyper_w_final(state)).view(-1, self.embed, 1)
        return (th.bmm(hidden, w_final) + self.V(state).view(-1, 1, 1)).view(-1, 1)


def reference_curve(mixer: str, updates: int, every: int, seed: int) -> list[float]:
    """The same measurement on a FACMAC written from the reference learner, nothing shared with
    sb3_ccfpg but the environment."""
    import ccfpg_envs

    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = ccfpg_envs.make_parallel(ENV_ID)
    agents = env.possible_agents
    n, obs_dim = len(agents), env.observation_space(agents[0]).shape[0]
    act_dim, state_dim = env.action_space(agents[0]).shape[0], env.state_space.shape[0]
    actor, critic = _MLP(obs_dim, act_dim), _MLP(obs_dim + act_dim, 1)
    mix = _ReferenceQMixer(n, state_dim, vdn=mixer == "vdn")
    targets = [copy.deepcopy(m) for m in (actor, critic, mix)]
    actor_opt = th.optim.Adam(actor.parameters(), lr=1e-3, eps=0.01)
    critic_params = [*critic.parameters(), *mix.parameters()]
    critic_opt = th.optim.Adam(critic_params, lr=1e-3, eps=0.01)
    steps = LEARNING_STARTS + updates
    buffer = {k: np.zeros((steps, *shape), np.float32) for k, shape in
              [("o", (n, obs_dim)), ("s", (state_dim,)), ("a", (n, act_dim)), ("r", ()), ("o2", (n, obs_dim)),
               ("s2", (state_dim,))]}  # fmt: skip

    def joint(observations) -> np.ndarray:
        return np.stack([observations[agent] for agent in agents])

    observations, _ = env.reset(seed=seed)
    o, s = joint(observations), env.state()
    curve = []
    for t in range(steps):
        a = rng.uniform(-1, 1, (n, act_dim))  # every step here is inside the 10k random warm-up
        observations, rewards, terminated, truncated, _ = env.step(dict(zip(agents, a)))
        o2, s2 = joint(observations), env.state()
        for key, value in zip(buffer, (o, s, a, rewards[agents[0]], o2, s2)):
            buffer[key][t] = value
        o, s = o2, s2
        if any(terminated.values()) or any(truncated.values()):
            observations, _ = env.reset()
            o, s = joint(observations), env.state()
        if t + 1 < LEARNING_STARTS:
            continue
        batch = {k: th.as_tensor(v[rng.integers(0, t + 1, BATCH)]) for k, v in buffer.items()}
        if (t + 1 - LEARNING_STARTS) % every == 0:
            with th.no_grad():
                curve.append(float(actor(batch["o"]).abs().mean()))  # _MLP ends before the tanh
        if t + 1 == steps:
            break
        _reference_update(actor, critic, mix, targets, actor_opt, critic_opt, critic_params, batch)
    return curve


def _reference_update(actor, critic, mix, targets, actor_opt, critic_opt, critic_params, batch) -> None:
    target_actor, target_critic, target_mix = targets

    def q_values(net, o, a):
        return net(th.cat([o, a], dim=-1)).squeeze(-1)

    with th.no_grad():
        q_next = q_values(target_critic, batch["o2"], th.tanh(target_actor(batch["o2"])))
        y = batch["r"].view(-1, 1) + 0.99 * target_mix(q_next, batch["s2"])
    critic_loss = ((mix(q_values(critic, batch["o"], batch["a"]), batch["s"]) - y) ** 2).mean()
    critic_opt.zero_grad()
    critic_loss.backward()
    nn.utils.clip_grad_norm_(critic_params, 0.5)
    critic_opt.step()
    pi = th.tanh(actor(batch["o"]))
    actor_loss = -mix(q_values(critic, batch["o"], pi), batch["s"]).mean() + (pi**2).mean() * 1e-3
    actor_opt.zero_grad()
    actor_loss.backward()
    nn.utils.clip_grad_norm_(actor.parameters(), 0.5)
    actor_opt.step()
    with th.no_grad():
        for target, online in zip(targets, (actor, critic, mix)):
            th._foreach_lerp_(list(target.parameters()), list(online.parameters()), 0.001)


def _markdown(table: pd.DataFrame) -> list[str]:
    header = ["| implementation | " + " | ".join(table.columns) + " |", "|---" + "|---:" * len(table.columns) + "|"]
    return header + [f"| {name} | " + " | ".join(f"{v:.2f}" for v in row) + " |" for name, row in table.iterrows()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=1200)
    parser.add_argument("--every", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "results" / "observations")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = {}
    for mixer in ("qmix", "vdn"):
        for algo in ("ccfpg", "facmac"):
            curve = sb3_ccfpg_curve(algo, mixer, args.updates, args.every, args.seed)
            rows[f"sb3_ccfpg {registry.label(algo)}, {mixer}"] = curve
        rows[f"reference-style FACMAC, {mixer}"] = reference_curve(mixer, args.updates, args.every, args.seed)
        print(*(f"{name}: {np.round(curve, 2).tolist()}" for name, curve in rows.items()), sep="\n", flush=True)
    table = pd.DataFrame(rows, index=[f"{k * args.every:,}" for k in range(args.updates // args.every + 1)]).T
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "early_saturation.csv", index_label="implementation")
    command = " ".join(["python benchmarks/early_saturation.py", *sys.argv[1:]])
    text = [f"Generated by `{command}` ({ENV_ID}, seed {args.seed}).", "",
            "Mean |pre-tanh| of the actors' outputs on a replay sample, after that many updates",
            "(all inside the 10k random warm-up; tanh' is 1.8e-4 at 5, 3.3e-6 at 7):", "",
            *_markdown(table)]  # fmt: skip
    (args.out / "early_saturation.md").write_text("\n".join(text) + "\n")
    print(f"wrote {args.out / 'early_saturation.md'}")


if __name__ == "__main__":
    main()
