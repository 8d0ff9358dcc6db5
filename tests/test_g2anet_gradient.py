"""What benchmarks/g2anet_gradient.py compares: the soft attention before the fix that bounded
its exp has today's forward values everywhere, and today's gradient wherever every receiver keeps
its top-scoring sender; it differs only in the two cases the fix changed, which it counts."""

from __future__ import annotations

import sys
from pathlib import Path

import torch as th

from sb3_ccfpg.g2anet import G2ANetCritic

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import g2anet_gradient

N = 4


def _attention(net: G2ANetCritic, e: th.Tensor, w_hard: th.Tensor, before: bool):
    w_hard = w_hard.clone().requires_grad_(True)
    if before:
        x, w_soft = g2anet_gradient.soft_attention_before(net, e, w_hard)
    else:
        x, w_soft = net.soft_attention(e, w_hard)
    x.sum().backward()
    return x.detach(), w_soft.detach(), w_hard.grad


def _setup():
    th.manual_seed(0)
    net = G2ANetCritic(N, 7, [16, 16], shared=True, attention_dim=8)
    e = net.embedding(th.randn(32, N, 7)).detach()
    scores = net.attention_scores(e)
    return net, e, scores


def test_the_formula_before_the_fix_agrees_where_the_top_sender_is_kept():
    net, e, scores = _setup()
    top = scores == scores.amax(-1, keepdim=True)
    w_hard = (top | (th.rand(scores.shape) < 0.5)).float()  # the top sender kept, the others at random
    today, before = _attention(net, e, w_hard, False), _attention(net, e, w_hard, True)
    for a, b in zip(today, before):
        assert th.allclose(a, b, atol=1e-6)


def test_it_differs_in_the_gradient_alone_where_nobody_is_kept_and_counts_that_case():
    net, e, scores = _setup()
    w_hard = th.ones_like(scores)
    w_hard[:4] = 0.0  # 4 batch rows keep nobody
    today, before = _attention(net, e, w_hard, False), _attention(net, e, w_hard, True)
    assert th.equal(today[0], before[0]) and th.equal(today[1], before[1])
    assert not th.allclose(today[2][:4], before[2][:4]) and th.allclose(today[2][4:], before[2][4:])
    counts = {"receivers": 0, "none kept": 0, "dropped above kept": 0}
    with g2anet_gradient.counting_cases(counts):
        net.soft_attention(e, w_hard)
    assert counts == {"receivers": 32 * N, "none kept": 4 * N, "dropped above kept": 0}


def test_it_counts_a_receiver_that_drops_a_sender_above_the_ones_it_keeps():
    net, e, scores = _setup()
    w_hard = th.ones_like(scores)
    top = scores[0, 0].argmax()
    w_hard[0, 0, top] = 0.0  # receiver 0 of row 0 drops its top sender, keeping the others
    counts = {"receivers": 0, "none kept": 0, "dropped above kept": 0}
    with g2anet_gradient.counting_cases(counts):
        net.soft_attention(e, w_hard)
    assert counts["dropped above kept"] == 1 and counts["none kept"] == 0
