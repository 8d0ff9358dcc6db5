"""Training throughput of every registered algorithm (``sb3_ccfpg.registry``) at the paper's sizes.

    python benchmarks/train_throughput.py [--steps 100] [--rounds 3] [--threads 1]
    python benchmarks/train_throughput.py --predator-prey [--episodes 40] [--threads 1]

MuJoCo (the default):
For each algorithm and task: env steps per second of ``learn()`` once updates run (SB3's
collection plus one gradient step per env step, batch 100), next to the bare cost of the same
update: the same networks' forward and backward passes on a random batch of the same shape,
written out below with no framework around them (no buffer, no env, no logging, no callbacks).
The ratio full / bare is what the framework adds. Full and bare rounds alternate and the best
round of each counts, as timeit does. SB3's TD3 on single-agent HalfCheetah-v5 with
(400, 400) and batch 100 is measured in the same run, for orientation. The on-policy FCMNet learns
from whole rollouts (512 steps per env, then 10 epochs of minibatches): its rate is env steps per
second of ``learn()`` over whole rollouts and their updates, with no bare twin.

``--predator-prey``: the paper's recurrent protocol on PredatorPrey-6: GRU(64) actors, one update
per 25-step episode on a batch of 32 whole episodes, once the buffer holds 32 episodes;
evaluation excluded. ``--n-envs 1 8``: with one env, as the reference runs; with 8 envs stepping
side by side (SB3's ``DummyVecEnv``), whose 8 episodes end together and are followed by 8 updates,
so the ratio of updates to episodes stays the paper's. Reported as env steps per second of
``learn()``, the time of one update and of collecting one episode with updates off (best rounds),
and the update's matrix-product work (counted by ``torch.utils.flop_counter``) with the rate it
achieves. Each configuration runs twice, alternating within every round: with the fused CPU
kernels for the GRU and the attention (``sb3_ccfpg.common.kernels``) and with the same maths as PyTorch
operations (``kernels.switched_off()``), so their ratio is measured side by side.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import time

import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch.nn import functional as F

import ccfpg_envs  # noqa: F401  (registers the ids make_vec_env makes)
from sb3_ccfpg import registry
from sb3_ccfpg.common import kernels

MUJOCO_ENVS = ["MultiAgentHalfCheetah-6x1", "MultiAgentHalfCheetah-2x3"]


def learn_rate(model, steps: int) -> float:
    """Env steps per second of ``learn`` with one update per step (call after a warm-up)."""
    start, before = time.perf_counter(), model.num_timesteps
    model.learn(steps, reset_num_timesteps=False)  # whole rollouts: may run past ``steps``
    return (model.num_timesteps - before) / (time.perf_counter() - start)


def off_policy(model: BaseAlgorithm) -> bool:
    """Whether ``model`` learns from a replay buffer: SB3's base class says so for TD3 as for ours
    (the registry's ``Algorithm.off_policy`` knows only registered algorithms, not TD3)."""
    return isinstance(model, OffPolicyAlgorithm)


def warm_up(model) -> None:
    """Fill past ``learning_starts`` and warm the update path (on-policy: one rollout and its update)."""
    model.learn(model.learning_starts + 20 if off_policy(model) else model.n_steps)


def bare_update_rate(model, updates: int) -> float:
    """Updates per second of the same maths on a random batch: critic TD step, actor and
    communication step (with the same gradient clipping), soft update of every target."""
    p = model.policy
    n, d, a, s_dim, b = p.n_agents, p.obs_dim, p.action_width, p.state_dim, model.batch_size
    o, o2 = th.randn(b, n, d), th.randn(b, n, d)
    s, s2 = th.randn(b, s_dim), th.randn(b, s_dim)
    act, r, done = th.rand(b, n, a) * 2 - 1, th.randn(b, 1), th.zeros(b, 1)
    m_agg_stored = th.randn(b, n, p.aggregated_dim)
    ids = th.eye(n).expand(b, n, n)
    t = p.target
    comm = p.communicates
    online = [q for name in t for q in getattr(p, name).parameters()]
    targets = list(t.parameters())
    critic_params = [*p.critic.parameters(), *p.mixer.parameters()]
    actor_params = list(p.actor.parameters())
    comm_params = [*p.encoder.parameters(), *p.aggregator.parameters()] if comm else []

    def aggregated(obs, encoder, aggregator):
        if not comm:
            return obs.new_zeros(b, n, 0)
        return aggregator(encoder(th.cat([obs, ids], -1)))[0]

    def one_update():
        with th.no_grad():
            m2 = aggregated(o2, t["encoder"] if comm else None, t["aggregator"] if comm else None)
            a2 = t["actor"](th.cat([o2, m2, ids], -1))
            q2 = t["critic"](th.cat([o2, a2, m2, ids], -1))
            y = r + (1 - done) * 0.99 * t["mixer"](q2, s2)
        q_tot = p.mixer(p.critic(th.cat([o, act, m_agg_stored, ids], -1)), s)
        critic_loss = F.mse_loss(q_tot, y)
        p.critic_optimizer.zero_grad()
        critic_loss.backward()
        th.nn.utils.clip_grad_norm_(critic_params, 0.5, foreach=True)
        p.critic_optimizer.step()
        m = aggregated(o, p.encoder, p.aggregator)
        a_pi = p.actor(th.cat([o, m, ids], -1))
        q_pi = p.critic(th.cat([o, a_pi, m.detach(), ids], -1))
        actor_loss = -p.mixer(q_pi, s).mean() + 1e-3 * (a_pi**2).mean()
        p.actor_optimizer.zero_grad()
        if comm:
            p.comm_optimizer.zero_grad()
        actor_loss.backward()
        th.nn.utils.clip_grad_norm_(actor_params, 0.5, foreach=True)
        p.actor_optimizer.step()
        if comm:
            th.nn.utils.clip_grad_norm_(comm_params, 0.5, foreach=True)
            p.comm_optimizer.step()
        with th.no_grad():
            th._foreach_lerp_(targets, online, 0.001)

    start = time.perf_counter()
    for _ in range(updates):
        one_update()
    return updates / (time.perf_counter() - start)


def predator_prey_rows(
    episodes: int, threads: int, rounds: int, n_envs_list: list[int], algos: list[str]
) -> list[tuple]:
    """Per algorithm and number of envs: env steps/s of ``learn()``, ms per update, ms to collect
    an episode with updates off, matmul GFLOP per update (counted, not timed) and the rate the
    update achieves. With n envs, n episodes are collected side by side and n updates follow."""
    from stable_baselines3.common.env_util import make_vec_env
    from torch.utils.flop_counter import FlopCounterMode

    rows = []
    for algo, n_envs in itertools.product(algos, n_envs_list):
        name = registry.label(algo)
        model = registry.get(algo).make(
            make_vec_env("PredatorPrey-6", n_envs=n_envs, seed=0), seed=0, n_threads=threads
        )
        if not off_policy(model):  # on-policy: env steps/s over whole rollouts and their updates
            warm_up(model)
            rate = max(learn_rate(model, episodes * 25) for _ in range(rounds))
            rows.append((name, "PyTorch ops", n_envs, rate, None, None, None, None))
            continue
        model.learn(model.learning_starts + 25 * n_envs)  # past 32 episodes: updates are running
        batch = model._steps(model.replay_buffer.sample(model.batch_size))
        with FlopCounterMode(display=False) as flops:
            model._update(batch)
        gflop = flops.get_total_flops() / 1e9
        ways = {"fused": contextlib.nullcontext, "PyTorch ops": kernels.switched_off}
        if not kernels.available():
            ways = {"PyTorch ops": contextlib.nullcontext}
        times: dict[str, list[tuple[float, float, float]]] = {way: [] for way in ways}
        for round_ in range(rounds):  # alternate, in turn first, so both see the same machine load
            for way, context in list(ways.items())[:: 1 if round_ % 2 == 0 else -1]:
                with context():
                    times[way].append(recurrent_round(model, batch, episodes))
        for way, measured in times.items():
            rates, updates, collects = zip(*measured)
            rows.append((name, way, n_envs, max(rates), min(updates) * 1000, min(collects) * 1000, gflop,
                         gflop / min(updates)))  # fmt: skip
    return rows


def recurrent_round(model, batch, episodes: int) -> tuple[float, float, float]:
    """Env steps/s of ``learn()``, seconds per update and seconds to collect one episode."""
    return learn_rate(model, episodes * 25), update_seconds(model, batch, 10), collect_seconds(model, episodes)


def update_seconds(model, batch, updates: int) -> float:
    start = time.perf_counter()
    for _ in range(updates):
        model._update(batch)
    return (time.perf_counter() - start) / updates


def collect_seconds(model, episodes: int) -> float:
    """Seconds to collect one 25-step episode with updates switched off."""
    learning_starts, model.learning_starts = model.learning_starts, 10**12
    try:
        start, before = time.perf_counter(), model.num_timesteps
        model.learn(episodes * 25, reset_num_timesteps=False)  # env steps of all envs together
        return (time.perf_counter() - start) / ((model.num_timesteps - before) / 25)
    finally:
        model.learning_starts = learning_starts


def matmul_gflops() -> float:
    """What one core does on the GRU's largest product, (4800 x 192)(192 x 64), for orientation."""
    a, b = th.randn(4800, 192), th.randn(192, 64)
    a @ b
    start = time.perf_counter()
    for _ in range(50):
        a @ b
    return 50 * 2 * 4800 * 192 * 64 / (time.perf_counter() - start) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="timed env steps (= updates) per measurement")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (CCFPG's default: 1)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating full/bare rounds; the best counts")
    parser.add_argument("--envs", nargs="+", default=MUJOCO_ENVS, help="MuJoCo tasks to time")
    parser.add_argument("--predator-prey", action="store_true", help="the recurrent PredatorPrey-6 protocol")
    parser.add_argument("--episodes", type=int, default=40, help="timed episodes per round (--predator-prey)")
    parser.add_argument(
        "--n-envs", type=int, nargs="+", default=[1, 8], help="envs collecting side by side (--predator-prey)"
    )
    parser.add_argument(
        "--algos", nargs="+", default=None, choices=registry.names(),
        help="registered algorithms to time (default: every one; --predator-prey: all but ccfpg-concat)",
    )  # fmt: skip
    args = parser.parse_args()

    if args.predator_prey:
        algos = args.algos or ["ccfpg", "facmac", "g2anet", "fcmnet"]
        rows = predator_prey_rows(args.episodes, args.threads, args.rounds, args.n_envs, algos)
        command = (
            f"python benchmarks/train_throughput.py --predator-prey --episodes {args.episodes} "
            f"--threads {args.threads} --rounds {args.rounds} --n-envs {' '.join(map(str, args.n_envs))}"
        ) + (f" --algos {' '.join(args.algos)}" if args.algos else "")
        print(f"`{command}`")
        print()
        print("| PredatorPrey-6, recurrent | GRU and attention | envs | env steps/s | update (32 episodes) "
              "| collect one episode | matmul GFLOP / update | GFLOP/s in updates | vs reference |")  # fmt: skip
        print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for name, way, n_envs, rate, update_ms, collect_ms, gflop, gflops in rows:
            if update_ms is None:  # on-policy: no update per episode to time apart
                print(f"| {name} | {way} | {n_envs} | {rate:.0f} | — | — | — | — | {rate / 110:.1f}x |")
                continue
            print(f"| {name} | {way} | {n_envs} | {rate:.0f} | {update_ms:.0f} ms | {collect_ms:.1f} ms "
                  f"| {gflop:.2f} | {gflops:.0f} | {rate / 110:.1f}x |")  # fmt: skip
        print("| FACMAC reference code (issue #4) | PyTorch ops | 1 | 69-110 | 130-250 ms | 85-100 ms | — | — | 1.0x |")
        if not kernels.available():
            print("\n(The fused kernels are unavailable here: every row ran as PyTorch operations.)")
        print()
        print(f"One (4800 x 192)(192 x 64) matmul alone: {matmul_gflops():.0f} GFLOP/s on this core.")
        return

    off_policy_kwargs = dict(learning_starts=100, warmup_steps=100, buffer_size=20_000)
    rows = []
    for env_id in args.envs:
        for algorithm in map(registry.get, args.algos or registry.names()):
            kwargs = {"seed": 0, "n_threads": args.threads}
            if algorithm.off_policy:
                kwargs.update(off_policy_kwargs)
            if "recipe" in algorithm.arguments:  # the paper's networks on every task, whatever its default
                kwargs["recipe"] = "paper"
            name, model = algorithm.label, algorithm.make(env_id, **kwargs)
            warm_up(model)
            full, bare = [], []
            for _ in range(args.rounds):  # alternate, so both see the same machine load
                full.append(learn_rate(model, args.steps))
                if off_policy(model):  # an on-policy update is a different structure: no bare twin
                    bare.append(bare_update_rate(model, args.steps))
            rows.append((env_id, name, max(full), max(bare) if bare else None))
    td3 = TD3(
        "MlpPolicy", "HalfCheetah-v5", policy_kwargs={"net_arch": [400, 400]}, batch_size=100, learning_starts=100
    )
    warm_up(td3)
    td3_rate = max(learn_rate(td3, args.steps) for _ in range(args.rounds))

    command = (
        f"python benchmarks/train_throughput.py --steps {args.steps} --threads {args.threads} --rounds {args.rounds}"
    ) + (f" --envs {' '.join(args.envs)}" if args.envs != MUJOCO_ENVS else "")
    command += f" --algos {' '.join(args.algos)}" if args.algos else ""
    print(f"`{command}`")
    print()
    print("| task | algorithm | training steps/s | bare update/s | full / bare cost | vs TD3 |")
    print("|---|---|---:|---:|---:|---:|")
    for env_id, name, full, bare in rows:
        ratio = "—" if bare is None else f"{bare / full:.2f}x"
        bare_text = "—" if bare is None else f"{bare:.1f}"
        print(f"| {env_id} | {name} | {full:.1f} | {bare_text} | {ratio} | {full / td3_rate:.2f}x |")
    print(f"| HalfCheetah-v5 | SB3 TD3 (400, 400) | {td3_rate:.1f} | — | — | 1.00x |")


if __name__ == "__main__":
    main()
