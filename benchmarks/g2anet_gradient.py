"""How far G2ANet's critic gradient moved when its soft attention's ``exp`` was bounded (commit
28e39c1), measured on finished runs: the runs trained before it used the earlier formula.

    python benchmarks/g2anet_gradient.py RUN_DIR [RUN_DIR ...] [--batches 20] [--at STEPS]

For each run: its final model (``--at``: its checkpoint of that step) and its last replay
buffer; on ``--batches`` batches of the run's size, the critic loss's gradient (Eq. 1, every
critic parameter) with today's soft attention and with the formula before the fix
(:func:`soft_attention_before`), from the same Gumbel noise. Printed: the cosine between the two
gradients and the norm of their difference relative to the earlier one (means over the batches),
the same relative difference for the hard stage's parameters alone (its GRU and logits: the only
ones whose gradient the fix changes directly, and Adam scales each parameter's step by its own
gradient), and how often the two cases the fix changed occur in the batches' critic passes: a
receiver that keeps nobody, and one that drops a sender scoring above every sender it keeps.
Forward values are the same, so the losses agree (checked: they are equal on every batch). The
checkpoints are not committed: the command reruns on the machine that trained the runs.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import torch as th
from stable_baselines3.common.utils import set_random_seed
from torch.nn import functional as F

from sb3_ccfpg.experiment import runs
from sb3_ccfpg.g2anet import G2ANetCritic


def soft_attention_before(self: G2ANetCritic, e: th.Tensor, w_hard: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """G2ANet's soft attention as it was before 28e39c1: shifted by the largest kept score (0
    for a receiver that keeps nobody, divided by 1 then), ``exp`` uncapped."""
    scores, v_j = self.attention_scores(e), F.relu(self.w_v(e))[:, self.senders]
    kept_max = scores.detach().masked_fill(w_hard.detach() == 0, float("-inf")).amax(dim=-1, keepdim=True)
    weights = w_hard * th.exp(scores - th.nan_to_num(kept_max, neginf=0.0))
    total = weights.sum(dim=-1, keepdim=True)
    w_soft = weights / th.where(total > 0, total, th.ones_like(total))
    return (w_soft.unsqueeze(-1) * v_j).sum(dim=2), w_soft


@contextlib.contextmanager
def counting_cases(counts: dict[str, int]) -> Iterator[None]:
    """Count, in every soft attention called inside, the receivers of each case the fix changed."""
    today = G2ANetCritic.soft_attention

    def counted(self: G2ANetCritic, e: th.Tensor, w_hard: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        with th.no_grad():
            scores, kept = self.attention_scores(e), w_hard != 0
            some_kept = kept.any(dim=-1)
            kept_max = scores.masked_fill(~kept, float("-inf")).amax(dim=-1)
            above = (scores.masked_fill(kept, float("-inf")).amax(dim=-1) > kept_max) & some_kept
            counts["receivers"] += kept.shape[0] * kept.shape[1]
            counts["none kept"] += int((~some_kept).sum())
            counts["dropped above kept"] += int(above.sum())
        return today(self, e, w_hard)

    with _soft_attention_replaced(counted):
        yield


def formula_before() -> contextlib.AbstractContextManager[None]:
    """Inside, G2ANet's soft attention is :func:`soft_attention_before`."""
    return _soft_attention_replaced(soft_attention_before)


@contextlib.contextmanager
def _soft_attention_replaced(method: Callable[..., tuple[th.Tensor, th.Tensor]]) -> Iterator[None]:
    """``G2ANetCritic.soft_attention`` is ``method`` inside, today's again after."""
    today = G2ANetCritic.soft_attention
    G2ANetCritic.soft_attention = method
    try:
        yield
    finally:
        G2ANetCritic.soft_attention = today


def critic_gradient(model, x, seed: int) -> tuple[float, th.Tensor, th.Tensor]:
    """The critic loss, from the Gumbel noise of ``seed``, and its gradient, flattened, over every
    critic parameter and over the hard stage's (its GRU and logits)."""
    named = dict(model.policy.named_parameters())
    in_optimizer = {id(p) for group in model.policy.critic_optimizer.param_groups for p in group["params"]}
    names = [name for name, p in named.items() if id(p) in in_optimizer]
    th.manual_seed(seed)
    loss, _, _ = model._critic_loss(x)
    grads = th.autograd.grad(loss, [named[name] for name in names], allow_unused=True)
    flat = {n: (g if g is not None else th.zeros_like(named[n])).flatten().double() for n, g in zip(names, grads)}
    hard = [g for n, g in flat.items() if ".hard_rnn." in n or ".hard_logits." in n]
    return loss.item(), th.cat(list(flat.values())), th.cat(hard)


def measure(run_dir: Path, batches: int, at: int | None) -> dict[str, float]:
    checkpoint = runs.latest_checkpoint(run_dir)
    if checkpoint is None:
        raise SystemExit(f"{run_dir}: no checkpoint (its replay buffer is needed)")
    model_path = run_dir / "model.zip" if at is None else checkpoint.with_name(f"rl_model_{at}_steps.zip")
    if not model_path.exists():
        raise SystemExit(f"{model_path} does not exist; --at takes the step of one of the run's checkpoints")
    model = runs.load_model(model_path)
    model.load_replay_buffer(runs.buffer_of(checkpoint))
    model.policy.set_training_mode(True)
    counts = {"receivers": 0, "none kept": 0, "dropped above kept": 0}
    cosines, differences, hard_differences, hard_norms = [], [], [], []
    set_random_seed(0)  # the buffer samples with NumPy's global generator, the losses' noise with torch's
    for seed in range(batches):
        x = model._steps(model.replay_buffer.sample(model.batch_size))
        with counting_cases(counts):
            loss, today, today_hard = critic_gradient(model, x, seed)
        with formula_before():
            loss_before, before, before_hard = critic_gradient(model, x, seed)
        if loss != loss_before:  # the fix changed no forward value
            raise SystemExit(f"{run_dir}: the critic losses differ ({loss} against {loss_before}) on batch {seed}")
        cosines.append(F.cosine_similarity(today, before, dim=0).item())
        differences.append(((today - before).norm() / before.norm()).item())
        hard_differences.append((today_hard - before_hard).norm().item())
        hard_norms.append(before_hard.norm().item())
    share = {name: counts[name] / counts["receivers"] for name in ("none kept", "dropped above kept")}
    mean = lambda values: sum(values) / batches  # noqa: E731
    return {
        "cosine": mean(cosines),
        "difference": mean(differences),
        "hard": _ratio(hard_differences, hard_norms),
        **share,
    }


def _ratio(differences: list[float], norms: list[float]) -> float:
    """Summed over the batches; NaN where the hard stage had no gradient at all (saturated logits)."""
    return sum(differences) / sum(norms) if sum(norms) > 0 else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument(
        "--at", type=int, default=None, help="the step of the checkpoint to measure (default: the final model)"
    )
    args = parser.parse_args()
    at = "" if args.at is None else f" --at {args.at}"
    print(f"`python benchmarks/g2anet_gradient.py {' '.join(map(str, args.run_dirs))} --batches {args.batches}{at}`\n")
    print("| run | cosine | relative difference | its hard stage's | receivers keeping nobody | "
          "dropping a sender above the kept |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    for run_dir in args.run_dirs:
        m = measure(run_dir, args.batches, args.at)
        gradients = f"{m['cosine']:.6f} | {m['difference']:.2e} | {m['hard']:.2e}"
        cases = f"{m['none kept']:.1%} | {m['dropped above kept']:.1%}"
        print(f"| {run_dir.parent.name}/{run_dir.name} | {gradients} | {cases} |")


if __name__ == "__main__":
    main()
