"""The fused CPU kernels compute what PyTorch computes, and everything works without them."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import torch as th

from sb3_ccfpg.common import kernels
from sb3_ccfpg.common.aggregator import AttentionAggregator, sender_entropy
from sb3_ccfpg.common.trajectory import TrajectoryEncoder

needs_kernels = pytest.mark.skipif(
    not kernels.available() and os.environ.get("CCFPG_REQUIRE_KERNELS") != "1",
    reason="the fused kernels are not available here (no C compiler, or SB3_CCFPG_KERNELS=0)",
)


def test_the_kernels_build_where_ci_requires_them():
    if os.environ.get("CCFPG_REQUIRE_KERNELS") != "1":
        pytest.skip("CCFPG_REQUIRE_KERNELS is not set")
    kernels.require()


def _torch_only(monkeypatch):
    monkeypatch.setattr(kernels, "_switched_off", True)


def _grads_of(module: th.nn.Module, *inputs: th.Tensor, fused: bool, monkeypatch, use=None) -> list[th.Tensor]:
    """Outputs and the gradients of a loss that weighs every entry of the outputs it uses (all, or
    those numbered in ``use``) differently; on the fused path the kernels must have run."""
    calls = []
    with monkeypatch.context() as m:
        if fused:
            for name in ("gru", "attention_forward"):
                m.setattr(kernels, name, _counted(getattr(kernels, name), calls))
        else:
            _torch_only(m)
        module.zero_grad()
        inputs = tuple(x.detach().requires_grad_() for x in inputs)
        outputs = [y for y in module(*inputs) if y is not None and y.requires_grad]
        used = outputs if use is None else [outputs[i] for i in use]
        loss = sum((y * th.linspace(-1, 2, y.numel()).view_as(y)).sum() for y in used)
        loss.backward()
    assert bool(calls) == fused, "the fused path must run the kernels, the PyTorch path none"
    grads = [x.grad for x in inputs] + [p.grad.clone() for p in module.parameters()]
    return [y.detach() for y in outputs] + grads


def _counted(function, calls: list):
    def counted(*args, **kwargs):
        calls.append(function.__name__)
        return function(*args, **kwargs)

    return counted


@needs_kernels
@pytest.mark.parametrize(
    ("batch", "steps", "with_h0", "use"),
    [(4, 25, False, None), (3, 1, True, None), (2, 7, True, None), (4, 6, True, [0]), (4, 6, True, [1])],
    ids=["25-steps", "1-step", "7-steps", "h-only-as-in-training", "last-h-only"],
)
def test_the_fused_gru_equals_nn_gru_forward_and_backward(monkeypatch, batch, steps, with_h0, use):
    th.manual_seed(steps)
    encoder = TrajectoryEncoder(in_features=11, hidden_dim=16)
    inputs = [th.randn(batch, steps, 3, 11)] + ([th.randn(batch, 3, 16)] if with_h0 else [])
    fused = _grads_of(encoder, *inputs, fused=True, monkeypatch=monkeypatch, use=use)
    reference = _grads_of(encoder, *inputs, fused=False, monkeypatch=monkeypatch, use=use)
    assert len(fused) == len(reference) == 2 + len(inputs) + 6  # h, h_last, inputs, 6 parameters
    for ours, theirs in zip(fused, reference):
        th.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)


def test_the_fused_gru_refuses_what_it_cannot_read_and_copes_with_a_strided_bias():
    th.manual_seed(0)
    gru, x = th.nn.GRU(4, 4), th.randn(3, 2, 4)
    weights = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0)
    with pytest.raises(ValueError, match=r"kernels\.gru takes float32 CPU tensors"):
        kernels.gru(x.double(), None, *weights, gru.bias_hh_l0)
    if not kernels.available():
        return
    spaced = th.zeros(24)
    spaced[::2] = gru.bias_hh_l0.detach()
    out, _ = kernels.gru(x, None, *weights, spaced[::2])  # b_hh with a stride of 2
    th.testing.assert_close(out, gru(x)[0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    ("argument", "bad", "wanted"), [("weight_hh", (16, 4), (12, 4)), ("bias_hh", (8,), (12,)), ("h0", (1, 4), (2, 4))]
)
def test_the_fused_gru_names_the_shape_it_needs_instead_of_reading_past_a_buffer(argument, bad, wanted):
    gru, x = th.nn.GRU(4, 4), th.randn(3, 2, 4)
    arguments = {"x": x, "h0": None, "weight_ih": gru.weight_ih_l0, "weight_hh": gru.weight_hh_l0}
    arguments |= {"bias_ih": gru.bias_ih_l0, "bias_hh": gru.bias_hh_l0, argument: th.zeros(bad)}
    with pytest.raises(ValueError, match=re.escape(f"kernels.gru: {argument} must have shape {wanted}, got {bad}")):
        kernels.gru(**arguments)


@needs_kernels
def test_the_attention_entry_points_refuse_shapes_and_dtypes_they_cannot_read():
    q = th.randn(2, 3, 4)
    with pytest.raises(ValueError, match=r"attention_forward: k must have shape \(2, 3, 4\), got \(2, 3, 2\)"):
        kernels.attention_forward(q, th.randn(2, 3, 2), q)
    with pytest.raises(ValueError, match="attention_forward takes float32 CPU tensors"):
        kernels.attention_forward(q.double(), q.double(), q.double())
    u, alpha = kernels.attention_forward(q, q, q)
    with pytest.raises(ValueError, match=r"attention_backward: alpha must have shape \(2, 3, 3, 4\)"):
        kernels.attention_backward(q, q, q, u, alpha[:, :2], u)
    with pytest.raises(ValueError, match=r"sender_entropy: alpha must be \(\.\.\., N, N, D'\)"):
        kernels.sender_entropy(th.rand(2, 3, 4, 5))
    with pytest.raises(ValueError, match="sender_entropy takes float32 CPU tensors"):
        kernels.sender_entropy(alpha.double())


@needs_kernels
def test_an_empty_batch_goes_through_the_fused_gru_as_through_nn_gru():
    encoder = TrajectoryEncoder(in_features=5, hidden_dim=8)
    x = th.randn(0, 6, 3, 5, requires_grad=True)
    h, h_last = encoder(x)
    with kernels.switched_off():
        h_torch, h_last_torch = encoder(x)
    assert h.shape == h_torch.shape == (0, 6, 3, 8) and h_last.shape == h_last_torch.shape
    h.sum().backward()
    assert x.grad.shape == x.shape


@pytest.fixture
def two_threads():
    before = th.get_num_threads()
    th.set_num_threads(2)
    yield
    th.set_num_threads(before)


@needs_kernels
def test_the_kernels_split_over_threads_compute_the_same(monkeypatch, two_threads):
    """Shapes past the kernels' PARALLEL_MIN (4,096 elements), where rows go to both threads and
    the bias gradients are summed over fixed blocks of rows."""
    th.manual_seed(1)
    encoder = TrajectoryEncoder(in_features=9, hidden_dim=64)
    inputs = (th.randn(32, 5, 3, 9), th.randn(32, 3, 64))  # 96 rows x 64
    for ours, theirs in zip(
        _grads_of(encoder, *inputs, fused=True, monkeypatch=monkeypatch),
        _grads_of(encoder, *inputs, fused=False, monkeypatch=monkeypatch),
    ):
        th.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)
    aggregator = AttentionAggregator(4, message_dim=3, attention_dim=16)
    messages = th.randn(64, 4, 3)  # 64 x 4 x 16
    for ours, theirs in zip(
        _grads_of(aggregator, messages, fused=True, monkeypatch=monkeypatch),
        _grads_of(aggregator, messages, fused=False, monkeypatch=monkeypatch),
    ):
        th.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)


@needs_kernels
def test_the_fused_gru_without_gradients_equals_the_one_with():
    th.manual_seed(0)
    encoder = TrajectoryEncoder(in_features=5, hidden_dim=8)
    inputs, h0 = th.randn(2, 6, 4, 5), th.randn(2, 4, 8)
    h, h_last = encoder(inputs, h0)
    with th.no_grad():
        h_no_grad, h_last_no_grad = encoder(inputs, h0)
    assert th.equal(h.detach(), h_no_grad) and th.equal(h_last.detach(), h_last_no_grad)
    h_no_grad[:, -1] += 1  # the last step's h and h_last are two tensors, as nn.GRU returns them
    assert th.equal(h_last_no_grad, h_last.detach())


@needs_kernels
@pytest.mark.parametrize("n_agents", [2, 3, 6])
def test_the_fused_attention_equals_the_pytorch_one(monkeypatch, n_agents):
    th.manual_seed(n_agents)
    aggregator = AttentionAggregator(n_agents, message_dim=3, attention_dim=8)
    messages = 3 * th.randn(5, n_agents, 3)
    fused = _grads_of(aggregator, messages, fused=True, monkeypatch=monkeypatch)
    reference = _grads_of(aggregator, messages, fused=False, monkeypatch=monkeypatch)
    for ours, theirs in zip(fused, reference):
        th.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)
    with th.no_grad():
        _, alpha = aggregator(messages)
    with monkeypatch.context() as m, th.no_grad():
        _torch_only(m)
        _, alpha_reference = aggregator(messages)
        entropy_reference = sender_entropy(alpha_reference)
    th.testing.assert_close(alpha, alpha_reference)
    th.testing.assert_close(sender_entropy(alpha), entropy_reference)
    th.testing.assert_close(sender_entropy(alpha.view(5, 1, *alpha.shape[1:])), entropy_reference[:, None])
    assert entropy_reference.shape == (5, n_agents, 8) and (entropy_reference > 0).any() == (n_agents > 2)
    assert (alpha.diagonal(dim1=1, dim2=2) == 0).all()  # a receiver never attends to itself


@needs_kernels
def test_the_fused_attention_shifts_scores_beyond_what_exp_can_hold(monkeypatch):
    """Scores in the hundreds (exp overflows float32 past 88): the softmax must subtract each
    receiver's largest score first, as PyTorch's does."""
    th.manual_seed(0)
    aggregator = AttentionAggregator(4, message_dim=3, attention_dim=8)
    with th.no_grad():
        aggregator.w_q.weight.mul_(40)
        aggregator.w_k.weight.mul_(40)
    messages = th.randn(6, 4, 3)
    with th.no_grad():
        q, k = aggregator.w_q(messages), aggregator.w_k(messages)
        assert (q.unsqueeze(2) * k.unsqueeze(1)).abs().max() > 200
    fused = _grads_of(aggregator, messages, fused=True, monkeypatch=monkeypatch)
    reference = _grads_of(aggregator, messages, fused=False, monkeypatch=monkeypatch)
    assert all(t.isfinite().all() for t in fused)
    for ours, theirs in zip(fused, reference):
        th.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-4)


def test_the_attention_needs_two_agents_and_the_entropy_keeps_nan():
    with pytest.raises(ValueError, match="the attention needs 2 agents or more"):
        AttentionAggregator(1, message_dim=2, attention_dim=4)(th.zeros(3, 1, 2))
    alpha = th.full((1, 3, 3, 2), 0.5)
    alpha[0, 0, 1, 0] = float("nan")
    entropy = sender_entropy(alpha)
    with kernels.switched_off():
        assert th.equal(entropy.isnan(), sender_entropy(alpha).isnan())
    assert entropy[0, 0, 0].isnan() and not entropy[0, 1].isnan().any()


@needs_kernels
def test_the_bias_gradients_have_the_same_bits_on_every_run_and_thread_count(two_threads):
    """Summed over fixed blocks of rows in a fixed order, not in whatever order threads finish."""
    th.manual_seed(0)
    gru, x = th.nn.GRU(64, 64), th.randn(25, 192, 64)
    weights = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)

    def bias_grads(threads: int) -> tuple[th.Tensor, th.Tensor]:
        th.set_num_threads(threads)
        out, _ = kernels.gru(x, None, *weights)
        return th.autograd.grad(out.sum(), weights[2:])

    first = bias_grads(2)
    for threads in (2, 2, 2, 1):
        assert all(th.equal(a, b) for a, b in zip(bias_grads(threads), first))


def test_only_float32_cpu_tensors_take_the_kernels_outside_switched_off():
    assert not kernels.applies(th.zeros(2, dtype=th.float64))
    assert kernels.applies(th.zeros(2)) == kernels.available()
    with kernels.switched_off():
        assert not kernels.applies(th.zeros(2))
    assert kernels.applies(th.zeros(2)) == kernels.available()


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter; the kernels on unless ``env`` says otherwise, whatever the
    suite itself runs with."""
    inherited = {k: v for k, v in os.environ.items() if k != "SB3_CCFPG_KERNELS"}
    return subprocess.run(
        [sys.executable, "-W", "always::RuntimeWarning", "-c", code],
        env={**inherited, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


TRAIN_WITHOUT_KERNELS = """
import torch as th
from sb3_ccfpg.common import kernels
from sb3_ccfpg.common.trajectory import TrajectoryEncoder
h, _ = TrajectoryEncoder(3, 4)(th.randn(2, 5, 2, 3))
h.sum().backward()
print("available", kernels.available(), "h", tuple(h.shape))
"""


def test_switched_off_the_same_maths_runs_in_pytorch_without_a_warning(tmp_path):
    result = _python(TRAIN_WITHOUT_KERNELS, SB3_CCFPG_KERNELS="0", SB3_CCFPG_CACHE=str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "available False h (2, 5, 2, 4)" in result.stdout
    assert "RuntimeWarning" not in result.stderr
    assert not list(tmp_path.iterdir())  # nothing was compiled


def test_a_failing_compiler_falls_back_with_a_warning_that_says_why(tmp_path):
    result = _python(TRAIN_WITHOUT_KERNELS, CC="false", SB3_CCFPG_CACHE=str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "available False" in result.stdout
    assert "fused CPU kernels are unavailable (false failed on kernels.c" in result.stderr
    assert re.search(r"<string>:\d+: RuntimeWarning: sb3_ccfpg's fused", result.stderr)  # at the caller's line
    missing = _python(TRAIN_WITHOUT_KERNELS, CC="no-such-compiler", SB3_CCFPG_CACHE=str(tmp_path))
    assert "no C compiler: 'no-such-compiler' is not on PATH" in missing.stderr


@needs_kernels
def test_the_library_is_built_once_and_then_loaded_from_the_cache(tmp_path):
    first = _python("from sb3_ccfpg.common import kernels; kernels.require()", SB3_CCFPG_CACHE=str(tmp_path))
    assert first.returncode == 0, first.stderr
    (built,) = tmp_path.glob("kernels-*.so")
    stamp = built.stat().st_mtime_ns
    second = _python("from sb3_ccfpg.common import kernels; kernels.require()", SB3_CCFPG_CACHE=str(tmp_path))
    assert second.returncode == 0, second.stderr
    assert list(tmp_path.glob("kernels-*")) == [built] and built.stat().st_mtime_ns == stamp  # not rebuilt


@needs_kernels
def test_a_damaged_cached_library_is_built_again_and_cc_may_carry_flags(tmp_path):
    require = "from sb3_ccfpg.common import kernels; kernels.require()"
    assert _python(require, SB3_CCFPG_CACHE=str(tmp_path), CC="cc -Wall").returncode == 0
    (built,) = tmp_path.glob("kernels-*.so")
    built.write_bytes(b"not a library")
    again = _python(require, SB3_CCFPG_CACHE=str(tmp_path), CC="cc -Wall")
    assert again.returncode == 0, again.stderr
    assert built.read_bytes() != b"not a library"
