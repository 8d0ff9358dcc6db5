"""How much of a predator's effect on the return a critic learns from predator-prey data.

    python benchmarks/critic_fit.py                     # PredatorPrey-6, noise 0.1 and 0.5, 2,000 episodes
    python benchmarks/critic_fit.py --noise 0.3 --episodes 500 --epochs 10 --out results/observations
    python benchmarks/critic_fit.py --noise uniform,linear   # random actions; a random heading per episode
    python benchmarks/critic_fit.py --noise linear_step,obs_linear   # ...redrawn each step; a random policy of o
    python benchmarks/critic_fit.py --runs RUN [RUN ...]   # learned runs: their critics, their data

``critic_direction.py`` found the learned critics blind to heading for the prey. This asks whether a
critic can see it even in the best case for its targets: data from a team that does chase, and
targets without bootstrapping.

The behaviour is the scripted chaser of ``scripted_predators.py`` (full force towards the nearest
seen prey) with Gaussian noise of std ``sigma`` on every action entry, clipped to [-1, 1] as the
env clips. Behaviours with no chaser set it apart: ``--noise uniform``, actions drawn
uniformly in [-1, 1] as a warm-up draws them; ``--noise linear``, a heading relative to the prey
drawn per predator and episode (``M u``, M random) and kept for the whole episode, with the
paper's noise (std 0.1) on top, a stand-in for exploration that perturbs the policy rather than
each action; ``linear_step``, the same heading drawn afresh every step; ``obs_linear``, a random
linear policy ``W o`` of the whole observation per episode, as a perturbation of an actor's
first layer would give. ``G_t`` is the discounted return from step t, at the task preset's
gamma.

- **The effect in the data.** The noise is drawn apart from the state, so the slope of ``G_t`` on
  the noise's component along the prey's direction ``u_i`` (the unit offset of the nearest prey
  agent i sees; steps where it sees none are left out) estimates the causal effect on the return
  of predator i's noise pushing one unit further towards its prey, with its standard error. It
  is the noise as drawn: the part the clip removes depends on the state (a heading already at the
  bound is cut most), so the action's offset from its noise-free value would confound it.
- **What critics learn of it.** Two critics of the preset's critic widths are fitted by regression
  on ``G_t`` (unbiased targets, though noisier than TD's): *independent*, ``Q(o_i, a_i) ~ G_t`` for
  every agent, and *factorised*, ``sum_i Q(o_i, a_i) ~ G_t`` (VDN). Each one's slope is
  ``dQ/da_i . u_i`` at the chaser's noise-free action ``a_i = u_i``, the gradient a deterministic
  policy gradient would follow, averaged over the steps where a prey is seen; with the mean cosine
  between ``dQ/da_i`` and ``u_i``. A critic that had learned the effect would show the data's slope
  and a cosine near 1.

With ``--runs``, the same for learned predator-prey runs (CCFPG, CCFPG w/o attention, FACMAC; their
model and the replay buffer of their last checkpoint): the slope and cosine of the run's own
``Q_tot`` in predator 0's action at its greedy joint action, in ``critic_direction.py``'s layouts,
and those of the two critics above fitted to ``G_t`` of the run's own buffer, at the buffer's
actions (the noise of the stored actions is not stored, so the buffer gives no causal slope).

The tables go to stdout, and with ``--out DIR`` to ``DIR/critic_fit.md`` (``critic_fit_runs.md``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import NamedTuple

import gymnasium
import numpy as np
import torch as th
from critic_direction import _greedy, _heading, _placement, layouts, predator_prey_model, q_tot  # benchmarks/
from scripted_predators import chase, prey_offsets
from stable_baselines3.common.save_util import load_from_pkl

import ccfpg_envs  # noqa: F401  (registers the tasks)
from ccfpg_envs import PredatorPreyEnv
from sb3_ccfpg.ccfpg import presets
from sb3_ccfpg.experiment.runs import buffer_of, checkpoints_newest_first


class Data(NamedTuple):
    """``obs`` ``(E, T, N, d)``, ``actions`` and ``u`` ``(E, T, N, 2)``, ``seen`` and ``noise_along_u``
    ``(E, T, N)``, ``rewards`` ``(E, T)``."""

    obs: np.ndarray
    actions: np.ndarray
    u: np.ndarray
    seen: np.ndarray
    noise_along_u: np.ndarray
    rewards: np.ndarray


def collect(env: PredatorPreyEnv, sigma: float, episodes: int, seed: int = 0, behaviour: str = "chaser") -> Data:
    """``episodes`` episodes of ``behaviour``, episode ``k`` from ``reset(seed=seed + k)``.

    :param sigma: the std of the Gaussian noise on every action entry (not with ``uniform``)
    :param behaviour: what the noise is added to, one of :data:`BEHAVIOURS` (``noise_along_u``
        is the noise as drawn, before the clip, which depends on the state)
    """
    rng = np.random.default_rng(seed)
    matrices = np.random.default_rng([seed, 1])  # apart: every behaviour's noise is the same draw
    obs_dim = env.observation_space(env.possible_agents[0]).shape[0]
    rows: dict[str, list[np.ndarray]] = {name: [] for name in Data._fields}
    for k in range(episodes):
        observations, _ = env.reset(seed=seed + k)
        m = matrices.normal(size=(env.n_predators, 2, 2))  # this episode's M per predator
        w = matrices.normal(scale=np.sqrt(1 / 8), size=(env.n_predators, 2, obs_dim))
        while env.agents:
            o = np.stack([observations[agent] for agent in env.possible_agents])
            u = np.stack([chase(env, o_i) for o_i in o])
            if behaviour == "linear_step":
                m = matrices.normal(size=m.shape)
            intended = _intended(behaviour, u, o, m, w)
            noise = rng.uniform(-1.0, 1.0, u.shape) if behaviour == "uniform" else rng.normal(0.0, sigma, u.shape)
            a = np.clip(intended + noise, -1.0, 1.0).astype(np.float32)
            seen = np.abs(np.stack([prey_offsets(env, o_i) for o_i in o])).sum(axis=(1, 2)) > 0
            observations, rewards, _, _, _ = env.step(dict(zip(env.possible_agents, a)))
            step = {"obs": o, "actions": a, "u": u, "seen": seen, "noise_along_u": (noise * u).sum(1)}
            for name, value in step.items():
                rows[name].append(value)
            rows["rewards"].append(np.float32(next(iter(rewards.values()))))  # the team reward
    steps = len(rows["rewards"]) // episodes
    return Data(**{name: np.array(v).reshape(episodes, steps, *np.shape(v[0])) for name, v in rows.items()})


#: behaviour -> what it is; the action is ``clip(intended + noise)``
BEHAVIOURS = {
    "chaser": "chaser",  # intended u: full force towards the nearest seen prey
    "linear": "random linear heading M u per episode",  # M, 2 x 2 of N(0, 1), per predator and episode
    "linear_step": "random linear heading M u per step",  # the same M drawn afresh every step
    "obs_linear": "random linear policy W o per episode",  # W of N(0, 1/8): entries of std about 1, as M u's
    "uniform": "uniform actions in [-1, 1]",  # the warm-up's random actions, all of them noise
}


def _intended(behaviour: str, u: np.ndarray, o: np.ndarray, m: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The noise-free action ``(N, 2)`` of ``behaviour`` at observations ``o`` and prey directions ``u``."""
    if behaviour == "chaser":
        return u
    if behaviour in ("linear", "linear_step"):
        return np.einsum("nij,nj->ni", m, u)
    if behaviour == "obs_linear":
        return np.einsum("nij,nj->ni", w, o)
    return np.zeros_like(u)


def discounted(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = sum_k gamma^k r_{t+k}`` to the episode's end, for ``rewards`` ``(E, T)``."""
    returns = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[0], dtype=rewards.dtype)
    for t in range(rewards.shape[1] - 1, -1, -1):
        running = rewards[:, t] + gamma * running
        returns[:, t] = running
    return returns


def causal_slope(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The least-squares slope of ``y`` on ``x`` and its standard error."""
    x, y = x - x.mean(), y - y.mean()
    slope = float((x * y).sum() / (x * x).sum())
    residual = y - slope * x
    return slope, float(math.sqrt((residual**2).sum() / (len(x) - 2) / (x * x).sum()))


def data_effect(data: Data, returns: np.ndarray) -> tuple[float, float]:
    """The causal slope of ``G_t`` on each predator's noise along ``u_i``, pooled over predators."""
    per_agent = np.broadcast_to(returns[..., None], data.seen.shape)
    return causal_slope(data.noise_along_u[data.seen], per_agent[data.seen])


def _critic(inputs: int, widths: list[int]) -> th.nn.Sequential:
    layers: list[th.nn.Module] = []
    for width in widths:
        layers += [th.nn.Linear(inputs, width), th.nn.ReLU()]
        inputs = width
    return th.nn.Sequential(*layers, th.nn.Linear(inputs, 1))


def fit_critic(
    data: Data, returns: np.ndarray, factorised: bool, widths: list[int], epochs: int, seed: int = 0
) -> th.nn.Sequential:
    """A critic ``Q(o_i, a_i)`` fitted to ``G_t``, alone per agent or summed over agents (VDN)."""
    th.manual_seed(seed)
    x = th.as_tensor(np.concatenate([data.obs, data.actions], axis=-1), dtype=th.float32)
    x = x.reshape(-1, *x.shape[2:])  # (E * T, N, d + 2)
    y = th.as_tensor(returns.reshape(-1), dtype=th.float32)
    if not factorised:  # every agent's row its own sample of G_t
        x, y = x.reshape(-1, 1, x.shape[-1]), y.repeat_interleave(data.obs.shape[2])
    net = _critic(x.shape[-1], widths)
    optimizer = th.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(epochs):
        for batch in th.randperm(len(y)).split(1024):
            loss = ((net(x[batch]).squeeze(-1).sum(-1) - y[batch]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return net


def critic_slope(
    net: th.nn.Module, obs: np.ndarray, u: np.ndarray, actions: np.ndarray | None = None
) -> tuple[float, float]:
    """The mean of ``dQ/da . u`` and of ``cos(dQ/da, u)`` at ``a = actions`` (default ``a = u``),
    over rows of ``obs`` ``(n, d)``."""
    o, direction = th.as_tensor(obs, dtype=th.float32), th.as_tensor(u, dtype=th.float32)
    a = (direction if actions is None else th.as_tensor(actions, dtype=th.float32)).clone().requires_grad_(True)
    (gradient,) = th.autograd.grad(net(th.cat([o, a], dim=-1)).sum(), a)
    return _along(gradient, direction)


def _along(gradient: th.Tensor, direction: th.Tensor) -> tuple[float, float]:
    along = (gradient * direction).sum(-1)
    cosine = along / gradient.norm(dim=-1).clamp_min(1e-12)
    return float(along.mean()), float(cosine.mean())


def buffer_data(buffer, env: PredatorPreyEnv) -> Data:
    """The stored episodes of a run's :class:`~sb3_ccfpg.common.buffers.EpisodeReplayBuffer` as
    :class:`Data` (``noise_along_u`` NaN: the buffer holds only the noisy actions)."""
    count = buffer.buffer_size if buffer.full else buffer.pos
    steps = buffer.max_episode_steps
    if count < 2 or (buffer.lengths[:count] != steps).any():
        raise SystemExit(f"the replay buffer holds {count} episodes, not all of {steps} steps: nothing to fit")
    n = env.n_predators
    obs = buffer.episodes["observations"]["obs"][:count, :steps].reshape(count, steps, n, -1)
    flat = obs.reshape(-1, obs.shape[-1])
    offsets = np.stack([prey_offsets(env, o) for o in flat])
    return Data(
        obs=obs,
        actions=buffer.episodes["actions"][:count].reshape(count, steps, n, -1),
        u=np.stack([chase(env, o) for o in flat]).reshape(count, steps, n, 2),
        seen=(np.abs(offsets).sum(axis=(1, 2)) > 0).reshape(count, steps, n),
        noise_along_u=np.full((count, steps, n), np.nan),
        rewards=buffer.episodes["rewards"][:count].astype(np.float32),
    )


def latest_buffer(run: Path) -> Path:
    """The replay buffer of a run's newest checkpoint that has one."""
    for checkpoint in checkpoints_newest_first(run):
        if buffer_of(checkpoint).exists():
            return buffer_of(checkpoint)
    raise SystemExit(f"{run}: no replay buffer in checkpoints/ (runs save one with each checkpoint)")


def own_critic_gradient(model, env_id: str, n_layouts: int) -> tuple[float, float]:
    """Slope and cosine of the model's ``Q_tot`` in predator 0's action, towards its nearest prey,
    at the greedy joint action in ``critic_direction.py``'s layouts."""
    env = gymnasium.make(env_id).unwrapped
    gradients, directions = [], []
    for k, layout in enumerate(layouts(env.par_env, n_layouts)):
        obs, _ = env.reset(seed=k, options=_placement(layout))
        greedy, _ = _greedy(model, obs, None)
        a = th.as_tensor(greedy.reshape(1, model.policy.n_agents, -1), dtype=th.float32).requires_grad_(True)
        (gradient,) = th.autograd.grad(q_tot(model, obs, a).sum(), a)
        gradients.append(gradient[0, 0])
        directions.append(th.as_tensor(_heading(layout["angle"])))
    return _along(th.stack(gradients), th.stack(directions))


def survey_run(run: Path, epochs: int, n_layouts: int) -> dict[str, float | str]:
    """One row of the runs' table."""
    model, env_id = predator_prey_model(run)
    data = buffer_data(load_from_pkl(latest_buffer(run)), gymnasium.make(env_id).unwrapped.par_env)
    row: dict[str, float | str] = {"run": str(run), "return": float(data.rewards.sum(1).mean())}
    row["own_slope"], row["own_cos"] = own_critic_gradient(model, env_id, n_layouts)
    returns = discounted(data.rewards, float(model.gamma))
    widths = list(model.policy.net_arch["critic"])
    obs, u, actions = data.obs[data.seen], data.u[data.seen], data.actions[data.seen]
    for name, factorised in (("independent", False), ("factorised", True)):
        net = fit_critic(data, returns, factorised, widths, epochs)
        row[f"{name}_slope"], row[f"{name}_cos"] = critic_slope(net, obs, u, actions)
    return row


def survey(n_predators: int, behaviour: tuple[str, float], episodes: int, epochs: int) -> dict[str, float | str]:
    """One row of the table: the data's effect and what each critic makes of it (``behaviour``:
    :func:`collect`'s, with its noise std)."""
    hp = presets.resolve(f"PredatorPrey-{n_predators}", {})
    kind, sigma = behaviour
    data = collect(PredatorPreyEnv(n_predators=n_predators), sigma, episodes, behaviour=kind)
    returns = discounted(data.rewards, hp["gamma"])
    slope, se = data_effect(data, returns)
    row: dict[str, float | str] = {
        "behaviour": describe(kind, sigma),
        "return": float(data.rewards.sum(1).mean()),
        "slope": slope,
        "se": se,
    }
    obs, u = data.obs[data.seen], data.u[data.seen]
    for name, factorised in (("independent", False), ("factorised", True)):
        net = fit_critic(data, returns, factorised, hp["net_arch"]["critic"], epochs)
        row[f"{name}_slope"], row[f"{name}_cos"] = critic_slope(net, obs, u)
    return row


def describe(kind: str, sigma: float) -> str:
    return BEHAVIOURS[kind] + ("" if kind == "uniform" else f", noise std {sigma:g}")


def markdown(rows: list[dict[str, float | str]], command: str) -> str:
    lines = [
        f"`{command}`",
        "",
        "| behaviour | its return | effect in the data (dG/du) | independent critic: slope, cos "
        "| factorised critic: slope, cos |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['behaviour']} | {r['return']:.1f} | {r['slope']:.2f} ± {r['se']:.2f} "
            f"| {r['independent_slope']:.2f}, {r['independent_cos']:.2f} "
            f"| {r['factorised_slope']:.2f}, {r['factorised_cos']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def markdown_runs(rows: list[dict[str, float | str]], command: str) -> str:
    lines = [
        f"`{command}`",
        "",
        "| run | its data's return | its own critic: slope, cos | independent critic fitted to its data: slope, cos "
        "| factorised critic fitted to its data: slope, cos |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        cells = [f"{r[f'{name}_slope']:.3f}, {r[f'{name}_cos']:.2f}" for name in ("own", "independent", "factorised")]
        lines.append(f"| {r['run']} | {r['return']:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predators", type=int, default=6, choices=(3, 6, 9, 12))
    parser.add_argument(
        "--noise",
        default="0.1,0.5",
        help="comma-separated stds of the chaser's action noise, or behaviours without a chaser (noise std 0.1): "
        + ", ".join(f"'{k}' ({v})" for k, v in BEHAVIOURS.items() if k != "chaser"),
    )
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=30, help="passes of each critic's fit over the data")
    parser.add_argument("--runs", nargs="+", type=Path, default=None, help="learned predator-prey runs instead")
    parser.add_argument("--layouts", type=int, default=100, help="layouts for a run's own critic (--runs)")
    parser.add_argument("--out", type=Path, default=None, help="folder for critic_fit.md (critic_fit_runs.md)")
    args = parser.parse_args(argv)
    try:
        behaviours = [_behaviour(token.strip()) for token in args.noise.split(",")]
    except ValueError:
        parser.error(f"--noise must be comma-separated numbers or behaviours {OTHERS}, got {args.noise!r}")
    if any(not math.isfinite(s) or s <= 0 for _, s in behaviours):  # no noise, no effect to measure
        parser.error(f"--noise must hold finite stds > 0 or behaviours {OTHERS}, got {args.noise!r}")
    if args.episodes < 2 or args.epochs < 1 or args.layouts < 1:
        parser.error(
            f"--episodes must be >= 2, --epochs and --layouts >= 1, got {args.episodes}, {args.epochs}, {args.layouts}"
        )
    th.set_num_threads(1)  # small networks: more threads only contend with other jobs
    if args.runs is not None:
        command = f"python benchmarks/critic_fit.py --epochs {args.epochs} --layouts {args.layouts} --runs " + " ".join(
            map(str, args.runs)
        )
        _write(markdown_runs([survey_run(r, args.epochs, args.layouts) for r in args.runs], command), args.out, "_runs")
        return
    command = (
        f"python benchmarks/critic_fit.py --predators {args.predators} --noise {args.noise.replace(' ', '')}"
        f" --episodes {args.episodes} --epochs {args.epochs}"
    )
    rows = [survey(args.predators, behaviour, args.episodes, args.epochs) for behaviour in behaviours]
    _write(markdown(rows, command), args.out)


OTHERS = [k for k in BEHAVIOURS if k != "chaser"]


def _behaviour(token: str) -> tuple[str, float]:
    """A ``--noise`` entry as :func:`collect`'s behaviour and noise std."""
    if token in OTHERS:
        return token, 0.1  # uniform draws no Gaussian noise
    return "chaser", float(token)


def _write(table: str, out: Path | None, suffix: str = "") -> None:
    print(table)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / f"critic_fit{suffix}.md").write_text(table)


if __name__ == "__main__":
    main()
