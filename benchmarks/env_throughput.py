"""Environment throughput: env steps per CPU-second with uniform random actions, for every registered
id, as the raw PettingZoo ParallelEnv (per-agent dict actions) and as the joint Gymnasium view SB3
consumes, side by side with FACMAC's particle env, the reference predator-prey, in the same run.

    python benchmarks/env_throughput.py [--seconds 1.0] [--rounds 7] [--ids ...]
        [--reference DIR --reference-python PYTHON]

Each side runs in its own worker process, which times itself with ``time.process_time``: the CPU
time it spent, not the wall time, which on a shared machine also counts the neighbours. Round by
round the workers take turns (ours raw, ours joint, reference), so every column sees the same
load, and each column reports the median round; "ours / ref" is the median of the per-round ratios
of the ParallelEnv column to the reference, with their range.
Every step gets fresh uniform actions in [-1, 1] (drawn 25 steps at a time), episodes reset at
their ends (25 steps for predator-prey), and the resets count.

The reference is FACMAC's ``src/envs/particle`` (github.com/oxwhirl/facmac), its 3-, 6- and
9-predator scenarios (``continuous_pred_prey_{3,6,9}a.py``; it has none for 12), configured as for
the paper's runs (``score_function="min"``, view radius 1.5). It is stepped through its own
``MultiAgentEnv`` with its own per-agent action list, while ours takes PettingZoo's per-agent
dict; FACMAC's ``Particle`` wrapper around it, which adds bookkeeping to every step, is left out,
so the reference column is the faster of the two. Its code is not part of this repository, and
it needs the 2018 gym: extract that folder anywhere (``git archive HEAD src/envs/particle`` in a
clone), then

    python -m venv /tmp/refvenv && /tmp/refvenv/bin/pip install gym==0.10.8 numpy
    python benchmarks/env_throughput.py --reference /tmp/facmac/src/envs/particle \\
        --reference-python /tmp/refvenv/bin/python

Its 6- and 9-predator scenarios import ``multiagent.core``, the module's name in OpenAI's repo;
the worker aliases it to the folder's own ``core``. Without ``--reference`` that column is blank.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import time
import types
from collections.abc import Callable
from typing import TextIO

import numpy as np

CHUNK = 25  # steps of actions drawn at once; the clock is read between chunks
#: a measured env: ``step(action) -> episode over``, ``reset(seed)``, the shape of one action array
Measured = tuple[Callable[[np.ndarray], bool], Callable[[int | None], None], tuple[int, ...]]
WARM_UP_SECONDS = 0.2
#: predator-prey ids with a scenario in the reference code
REFERENCE_SCENARIOS = {"PredatorPrey-3": 3, "PredatorPrey-6": 6, "PredatorPrey-9": 9}
REFERENCE_EPISODE = 25  # FACMAC's episode_limit for predator-prey; its MultiAgentEnv never ends one itself


# ---------------------------------------------------------------------- workers


def measure(
    step: Callable[[np.ndarray], bool],
    reset: Callable[[int | None], None],
    shape: tuple[int, ...],
    seconds: float,
    seed: int,
) -> dict[str, float]:
    """Steps and CPU seconds of ``step(action) -> episode over`` run for ``seconds`` of CPU time."""
    rng = np.random.default_rng(seed)
    reset(seed)
    steps, start = 0, time.process_time()
    while True:
        for action in rng.uniform(-1.0, 1.0, (CHUNK, *shape)).astype(np.float32):
            if step(action):
                reset(None)
        steps += CHUNK
        used = time.process_time() - start
        if used >= seconds:
            return {"steps": steps, "cpu": used}


def ours(env_id: str, view: str) -> Measured:
    """This package's env of ``env_id``: the raw ParallelEnv with per-agent dicts, or the joint view."""
    import ccfpg_envs  # only in the project's environment, not the reference's

    if view == "joint":
        joint = ccfpg_envs.make(env_id)

        def joint_step(action: np.ndarray) -> bool:
            _, _, terminated, truncated, _ = joint.step(action)
            return terminated or truncated

        return joint_step, lambda seed: joint.reset(seed=seed), joint.action_space.shape

    env = ccfpg_envs.make_parallel(env_id)
    agents = env.possible_agents

    def raw_step(action: np.ndarray) -> bool:
        env.step(dict(zip(agents, action)))
        return not env.agents

    shape = (len(agents), env.action_space(agents[0]).shape[0])
    return raw_step, lambda seed: env.reset(seed=seed), shape


def reference(folder: str, n_predators: int) -> Measured:
    """FACMAC's particle env with ``n_predators``, loaded from its ``src/envs/particle`` folder.

    Its package ``__init__`` pulls in the rest of FACMAC (``envs.multiagentenv``, ``utils``), so the
    modules it needs are loaded one by one under their own names instead.
    """

    def load(name: str, path: str) -> types.ModuleType:
        spec = importlib.util.spec_from_file_location(name, os.path.join(folder, path))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module

    for package in ("envs", "envs.particle", "multiagent"):
        stub = types.ModuleType(package)
        stub.__path__ = [folder]
        sys.modules.setdefault(package, stub)
    core = load("envs.particle.core", "core.py")
    scenario_base = load("envs.particle.scenario", "scenario.py")
    load("envs.particle.multi_discrete", "multi_discrete.py")
    environment = load("envs.particle.environment", "environment.py")
    sys.modules["multiagent.core"], sys.modules["multiagent.scenario"] = core, scenario_base
    scenario_file = os.path.join("scenarios", f"continuous_pred_prey_{n_predators}a.py")
    scenario = load(f"facmac_pred_prey_{n_predators}a", scenario_file).Scenario()
    args = types.SimpleNamespace(agent_view_radius=1.5, score_function="min")  # FACMAC's predator-prey config
    with contextlib.redirect_stdout(io.StringIO()):  # it prints every agent's view radius and obs size
        world = scenario.make_world(args)
        env = environment.MultiAgentEnv(
            world, scenario.reset_world, scenario.reward, scenario.observation, scenario.full_observation
        )
    steps = [0]

    def step(action: np.ndarray) -> bool:
        env.step(list(action))
        steps[0] += 1
        return steps[0] % REFERENCE_EPISODE == 0

    def reset(seed: int | None) -> None:
        if seed is not None:
            np.random.seed(seed)  # the reference draws from NumPy's global generator
        steps[0] = 0
        env.reset()

    return step, reset, (env.n, world.dim_p)


def worker(side: str, folder: str | None) -> None:
    """Serve measurements, one JSON line in (``id``, ``view``, ``seconds``, ``seed``), one out."""
    replies: TextIO = sys.stdout
    sys.stdout = sys.stderr  # what the envs print must not mix with the replies
    envs: dict[tuple[str, str], Measured] = {}
    for line in sys.stdin:
        request = json.loads(line)
        key = (request["id"], request["view"])
        try:
            if key not in envs:
                if side == "reference":
                    envs[key] = reference(folder, REFERENCE_SCENARIOS[request["id"]])
                else:
                    envs[key] = ours(*key)
                measure(*envs[key], WARM_UP_SECONDS, 0)
            reply = measure(*envs[key], request["seconds"], request["seed"])
        except Exception as error:  # the parent reports it in the table instead of a figure
            reply = {"error": f"{type(error).__name__}: {error}"}
        replies.write(json.dumps(reply) + "\n")
        replies.flush()


class Worker:
    """A measuring process; ``rate`` asks it for one round."""

    def __init__(self, python: str, side: str, folder: str | None = None) -> None:
        command = [python, os.path.abspath(__file__), "--worker", side]
        if folder is not None:
            command += ["--reference", folder]
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def rate(self, env_id: str, view: str, seconds: float, seed: int) -> float | str:
        """Steps per CPU-second of one round, or the error that stopped it."""
        request = {"id": env_id, "view": view, "seconds": seconds, "seed": seed}
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            return f"worker exited with code {self.process.wait()}"
        reply = json.loads(line)
        return reply.get("error") or reply["steps"] / reply["cpu"]

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def describe(python: str) -> str:
    """Python, NumPy (and gym, where installed) versions of an interpreter."""
    probe = (
        "import sys, numpy; v = f'Python {sys.version.split()[0]}, NumPy {numpy.__version__}'\n"
        "try:\n    import gym; v += f', gym {gym.__version__}'\nexcept ImportError:\n    pass\nprint(v)"
    )
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        return subprocess.run([python, "-c", probe], capture_output=True, text=True, check=True).stdout.strip()
    return "unknown versions"


def cpu_name() -> str:
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as cpuinfo:
        for line in cpuinfo:
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


# ---------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.0, help="CPU seconds of one round of one column")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--ids", nargs="*", help="registered ids (default: all)")
    parser.add_argument("--reference", help="FACMAC's src/envs/particle folder; without it, no reference column")
    parser.add_argument("--reference-python", default=sys.executable, help="an interpreter with gym==0.10.8")
    parser.add_argument("--worker", choices=["ours", "reference"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.reference)
        return
    import ccfpg_envs  # not at the top: the reference's worker runs this file without the package

    ids = args.ids or list(ccfpg_envs.ENV_IDS)
    folder = os.path.abspath(args.reference) if args.reference else None

    own = Worker(sys.executable, "ours")
    ref = Worker(args.reference_python, "reference", folder) if folder else None
    rows = []
    for env_id in ids:
        columns: dict[str, list[float | str]] = {"raw": [], "joint": [], "ref": []}
        measured_ref = ref is not None and env_id in REFERENCE_SCENARIOS
        for round_ in range(args.rounds):
            columns["raw"].append(own.rate(env_id, "raw", args.seconds, round_))
            columns["joint"].append(own.rate(env_id, "joint", args.seconds, round_))
            if measured_ref:
                columns["ref"].append(ref.rate(env_id, "raw", args.seconds, round_))
        rows.append((env_id, columns, measured_ref))
    own.close()
    if ref is not None:
        ref.close()

    command = ["python", "benchmarks/env_throughput.py", *sys.argv[1:]]
    print(f"`{shlex.join(command)}`")
    print()
    print(f"All columns measured in this run, on one machine: {cpu_name()}, {os.cpu_count()} logical CPUs.")
    print(f"Ours: {describe(sys.executable)}.", end=" ")
    print(f"Reference: {describe(args.reference_python)}." if ref else "Reference: not run (no --reference).")
    print(f"Median of {args.rounds} rounds of {args.seconds:g} CPU-second per column, the columns taking turns.")
    print()
    header = ["env", "agents", "ParallelEnv steps/CPU-s", "µs/step", "joint view steps/CPU-s", "view overhead"]
    print("| " + " | ".join([*header, "reference steps/CPU-s", "ours / ref"]) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for env_id, columns, measured_ref in rows:
        n_agents = ccfpg_envs.make_parallel(env_id).max_num_agents
        own_errors = [value for value in columns["raw"] + columns["joint"] if isinstance(value, str)]
        ref_errors = [value for value in columns["ref"] if isinstance(value, str)]
        if own_errors:
            print(f"| {env_id} | {n_agents} | failed: {own_errors[0]} | " + " | ".join(["—"] * 5) + " |")
            continue
        raw, joint = statistics.median(columns["raw"]), statistics.median(columns["joint"])
        cells = [f"{raw:,.0f}", f"{1e6 / raw:.1f}", f"{joint:,.0f}", f"{raw / joint - 1:+.1%}"]
        if ref_errors:
            cells += [f"failed: {ref_errors[0]}", "—"]
        elif measured_ref:
            ratios = [r / f for r, f in zip(columns["raw"], columns["ref"])]
            spread = f"{min(ratios):.1f} to {max(ratios):.1f}"
            cells += [f"{statistics.median(columns['ref']):,.0f}", f"{statistics.median(ratios):.1f}x ({spread})"]
        elif ref is not None and env_id.startswith("PredatorPrey"):
            cells += ["no scenario", "—"]
        else:
            cells += ["—", "—"]
        print(f"| {env_id} | {n_agents} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
