"""Fused CPU kernels for the GRU and the sender attention (``kernels.c``), with PyTorch fallbacks.

The recurrent update spends most of its time in small element-wise operations (a GRU step is
about ten forward and twenty backward, the attention's softmax several passes over
``(B, N, N, D')`` tensors), each costing more to dispatch and stream through memory than to
compute. ``kernels.c`` does each step in one pass; the matrix products stay in PyTorch (its BLAS).

The C file is compiled on first use with the system's C compiler (``$CC``, else ``cc``) for this
CPU, and cached under ``$SB3_CCFPG_CACHE`` (default ``$XDG_CACHE_HOME/sb3_ccfpg``, else
``~/.cache/sb3_ccfpg``), keyed by the source, the flags, the compiler and the CPU. The kernels run
on ``torch.get_num_threads()`` threads of PyTorch's own OpenMP runtime. Without a compiler, or
with ``SB3_CCFPG_KERNELS=0``, the same maths runs as PyTorch operations: same results to float
tolerance (``tests/test_kernels.py``), slower. Only float32 tensors on CPU take the kernels;
anything else (CUDA, float64) takes PyTorch.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch as th
from torch.autograd.function import once_differentiable

SOURCE = Path(__file__).with_name("kernels.c")
FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fopenmp", "-fPIC", "-shared") + (
    ("-mprefer-vector-width=512",) if platform.machine() in ("x86_64", "AMD64") else ()  # x86's option only
)
BIAS_BLOCKS = 8  # the GRU's bias gradients are summed over this many fixed blocks of rows (kernels.c)
_FLOAT = ctypes.sizeof(ctypes.c_float)
_P, _L, _I = ctypes.c_void_p, ctypes.c_long, ctypes.c_int
_SIGNATURES = {
    "gru_step_forward": [_P] * 6 + [_L] * 2 + [_I],
    "gru_step_backward": [_P] * 10 + [_L] * 3 + [_I],
    "attention_forward": [_P] * 5 + [_L] * 3 + [_I],
    "attention_backward": [_P] * 9 + [_L] * 3 + [_I],
    "sender_entropy": [_P] * 2 + [_L] * 3 + [_I],
}


class KernelsUnavailable(RuntimeError):
    """The fused kernels could not be built or loaded here (the message says why)."""


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor()


def _cache_dir() -> Path:
    cache = os.environ.get("SB3_CCFPG_CACHE") or Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache") / "sb3_ccfpg"
    return Path(cache).expanduser()  # RuntimeError where no home directory can be found


def _build(compiler: list[str], rebuild: bool = False) -> Path:
    version = subprocess.run([*compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    key = hashlib.sha256(
        "\0".join([SOURCE.read_text(), *FLAGS, *compiler, version, _cpu_flags(), platform.machine()]).encode()
    ).hexdigest()[:16]
    target = _cache_dir() / f"kernels-{key}.so"
    if target.exists() and not rebuild:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    # built beside its final name and moved there in one step: workers starting together never
    # load a half-written library
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        built = Path(tmp) / target.name
        command = [*compiler, *FLAGS, str(SOURCE), "-o", str(built), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True, timeout=300)
        if result.returncode != 0:
            raise KernelsUnavailable(f"{' '.join(compiler)} failed on {SOURCE.name}: {result.stderr.strip()[-500:]}")
        os.replace(built, target)
    return target


def _load(compiler: list[str]) -> ctypes.CDLL:
    path = _build(compiler)
    try:
        return ctypes.CDLL(str(path))
    except OSError:  # a damaged cached copy: built again once, and a second failure is reported
        return ctypes.CDLL(str(_build(compiler, rebuild=True)))


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL | KernelsUnavailable:
    if os.environ.get("SB3_CCFPG_KERNELS", "1") == "0":
        return KernelsUnavailable("switched off by SB3_CCFPG_KERNELS=0")
    compiler = shlex.split(os.environ.get("CC") or "cc")
    if not compiler or shutil.which(compiler[0]) is None:
        return _unavailable(f"no C compiler: {os.environ.get('CC') or 'cc'!r} is not on PATH (install gcc, or set CC)")
    try:
        lib = _load(compiler)
    except (KernelsUnavailable, OSError, RuntimeError, subprocess.SubprocessError) as error:
        return _unavailable(str(error))
    for name, argtypes in _SIGNATURES.items():
        getattr(lib, name).argtypes = argtypes
    return lib


@functools.lru_cache(maxsize=1)
def _one_openmp_runtime() -> bool:
    """Whether the kernels share PyTorch's OpenMP runtime (one libgomp/libomp mapped in the process).
    A build of PyTorch with a runtime of its own would leave the kernels a second thread pool,
    which competes with PyTorch's; the kernels then stay on one thread."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return False
    return len({line.split()[-1] for line in maps.splitlines() if re.search(r"lib[gi]?omp[^/]*\.so", line)}) <= 1


def _threads() -> int:
    return th.get_num_threads() if _one_openmp_runtime() else 1


def _unavailable(reason: str) -> KernelsUnavailable:
    warnings.warn(
        f"sb3_ccfpg's fused CPU kernels are unavailable ({reason}); the GRU and the attention run as "
        "PyTorch operations instead: the same results, a slower update. Set SB3_CCFPG_KERNELS=0 to "
        "choose that without this warning.",
        RuntimeWarning,
        stacklevel=_first_frame_outside(),
    )
    return KernelsUnavailable(reason)


def _first_frame_outside() -> int:
    """The warning's stacklevel for the first caller outside sb3_ccfpg and torch."""
    inside = (str(Path(__file__).parent), str(Path(th.__file__).parent))
    level, frame = 2, sys._getframe(2)  # 1: _unavailable's caller
    while frame is not None and frame.f_code.co_filename.startswith(inside):
        level, frame = level + 1, frame.f_back
    return level


def available() -> bool:
    """Whether the fused kernels are built and loaded (building them on the first call)."""
    return not isinstance(_library(), KernelsUnavailable)


def require() -> None:
    """Raise :class:`KernelsUnavailable`, saying why, unless the fused kernels are loaded."""
    lib = _library()
    if isinstance(lib, KernelsUnavailable):
        raise KernelsUnavailable(str(lib))


_switched_off = False


@contextlib.contextmanager
def switched_off() -> Iterator[None]:
    """Inside this context every operation takes the PyTorch path (to compare, or to debug)."""
    global _switched_off
    before, _switched_off = _switched_off, True
    try:
        yield
    finally:
        _switched_off = before


def applies(*tensors: th.Tensor) -> bool:
    """Whether these tensors take the fused kernels: float32 on CPU, the kernels loaded, and not
    :func:`switched_off`."""
    if _switched_off or not all(t.device.type == "cpu" and t.dtype == th.float32 for t in tensors):
        return False
    return available()


def _ptr(t: th.Tensor) -> int:
    return t.data_ptr()


# ---------------------------------------------------------------------------- GRU over a sequence


def gru(
    x: th.Tensor,
    h0: th.Tensor | None,
    weight_ih: th.Tensor,
    weight_hh: th.Tensor,
    bias_ih: th.Tensor,
    bias_hh: th.Tensor,
) -> tuple[th.Tensor, th.Tensor]:
    """``nn.GRU`` (one layer, PyTorch's gate order and parameters) over time-major ``x`` ``(T, B, I)``
    from ``h0`` ``(B, H)`` (zeros when None): ``h`` for every step ``(T, B, H)`` and the last ``(B, H)``.
    Differentiable once in every argument; all of them float32 CPU tensors (:func:`applies`)."""
    if x.dim() != 3 or weight_hh.dim() != 2 or x.shape[0] == 0:
        raise ValueError(
            "kernels.gru takes time-major x (T, B, I) with T >= 1 and weight_hh (3H, H); "
            f"got x {tuple(x.shape)} and weight_hh {tuple(weight_hh.shape)}"
        )
    (_, rows, features), width = x.shape, weight_hh.shape[1]
    h0 = x.new_zeros(rows, width) if h0 is None else h0
    _check_shapes(
        "gru",
        h0=(h0, (rows, width)),
        weight_ih=(weight_ih, (3 * width, features)),
        weight_hh=(weight_hh, (3 * width, width)),
        bias_ih=(bias_ih, (3 * width,)),
        bias_hh=(bias_hh, (3 * width,)),
    )
    tensors = (x, h0, weight_ih, weight_hh, bias_ih, bias_hh.contiguous())  # the kernel reads b_hh by pointer
    _check_applies("gru", *tensors)
    if th.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return _GRUSequence.apply(*tensors)
    hs, _ = _gru_forward(*tensors, keep=False)
    return hs[1:], hs[-1].clone()  # two tensors, as nn.GRU returns: an edit of one leaves the other


def _check_shapes(caller: str, **expected: tuple[th.Tensor, tuple[int, ...]]) -> None:
    """The kernels read their arguments by pointer: a wrong shape would read past a buffer, so it
    is an error here, naming the shape wanted."""
    for name, (tensor, shape) in expected.items():
        if tuple(tensor.shape) != shape:
            raise ValueError(f"kernels.{caller}: {name} must have shape {shape}, got {tuple(tensor.shape)}")


def _check_applies(caller: str, *tensors: th.Tensor) -> None:
    if not applies(*tensors):
        raise ValueError(
            f"kernels.{caller} takes float32 CPU tensors, with the kernels built (kernels.applies); got "
            + ", ".join(f"{t.dtype} on {t.device}" for t in tensors)
        )


def _gru_forward(
    x: th.Tensor, h0: th.Tensor, w_ih: th.Tensor, w_hh: th.Tensor, b_ih: th.Tensor, b_hh: th.Tensor, keep: bool
) -> tuple[th.Tensor, th.Tensor]:
    """``hs`` ``(T + 1, B, H)`` from ``h0`` on and, with ``keep``, every step's r, z, n and
    ``W_hn h + b_hn`` ``(T, B, 4H)`` for the backward pass (else one step's scratch)."""
    lib = _library()
    steps, rows, _ = x.shape
    width = w_hh.shape[1]
    gx = th.addmm(b_ih, x.reshape(steps * rows, x.shape[2]), w_ih.t()).view(steps, rows, 3 * width)  # batched over time
    hs = x.new_empty(steps + 1, rows, width)
    hs[0] = h0
    gh, saved = x.new_empty(rows, 3 * width), x.new_empty(steps if keep else 1, rows, 4 * width)
    w_hh_t, threads = w_hh.t(), _threads()
    gx_stride, saved_stride, h_stride = (rows * c * width * _FLOAT for c in (3, 4, 1))
    gx_at, gh_at, b_hh_at, hs_at, saved_at = (_ptr(t) for t in (gx, gh, b_hh, hs, saved))  # step 0's rows
    for t in range(steps):
        th.mm(hs[t], w_hh_t, out=gh)  # b_hh is added in the kernel: no copy of it into gh first
        lib.gru_step_forward(
            gx_at + t * gx_stride,
            gh_at,
            b_hh_at,
            hs_at + t * h_stride,
            hs_at + (t + 1) * h_stride,
            saved_at + (t if keep else 0) * saved_stride,
            rows,
            width,
            threads,
        )
    return hs, saved


class _GRUSequence(th.autograd.Function):
    """The GRU's forward pass keeping what its backward needs, and the backward by hand: per step
    one kernel and one product with ``W_hh``; the weight gradients as one product each over all
    steps, the bias gradients summed in the kernel."""

    @staticmethod
    def forward(ctx: Any, x, h0, w_ih, w_hh, b_ih, b_hh) -> tuple[th.Tensor, th.Tensor]:
        x, h0 = x.contiguous(), h0.contiguous()
        hs, saved = _gru_forward(x, h0, w_ih, w_hh, b_ih, b_hh, keep=True)
        ctx.save_for_backward(x, w_ih, w_hh, hs, saved)
        ctx.set_materialize_grads(False)
        return hs[1:], hs[-1]

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad_out: th.Tensor | None, grad_last: th.Tensor | None) -> tuple[th.Tensor | None, ...]:
        x, w_ih, w_hh, hs, saved = ctx.saved_tensors
        lib, threads = _library(), _threads()
        steps, rows, width = hs.shape[0] - 1, hs.shape[1], hs.shape[2]
        dgx, dgh = x.new_empty(steps, rows, 3 * width), x.new_empty(steps, rows, 3 * width)
        db_ih, db_hh = x.new_zeros(3 * width), x.new_zeros(3 * width)
        carry = x.new_zeros(rows, width) if grad_last is None else grad_last.clone(memory_format=th.contiguous_format)
        direct, scratch = th.empty_like(carry), x.new_empty(BIAS_BLOCKS, 4 * width)
        grad_out = None if grad_out is None else grad_out.contiguous()
        gx_stride, saved_stride, h_stride = (rows * c * width * _FLOAT for c in (3, 4, 1))
        fixed = [_ptr(t) for t in (direct, db_ih, db_hh, scratch)]  # the same buffers at every step
        saved_at, hs_at, dgx_at, dgh_at = (_ptr(t) for t in (saved, hs, dgx, dgh))  # step 0's rows
        out_at = None if grad_out is None else _ptr(grad_out)
        for t in range(steps - 1, -1, -1):  # carry: dL/dh_{t+1} from later steps, then dL/dh_t
            lib.gru_step_backward(
                _ptr(carry),  # read every step: nothing relies on addmm(out=carry) keeping its storage
                None if out_at is None else out_at + t * h_stride,
                saved_at + t * saved_stride,
                hs_at + t * h_stride,
                dgx_at + t * gx_stride,
                dgh_at + t * gx_stride,
                *fixed,
                BIAS_BLOCKS,
                rows,
                width,
                threads,
            )
            th.addmm(direct, dgh[t], w_hh, out=carry)
        dgx, dgh = dgx.view(steps * rows, 3 * width), dgh.view(steps * rows, 3 * width)
        need = ctx.needs_input_grad
        return (
            (dgx @ w_ih).view_as(x) if need[0] else None,
            carry if need[1] else None,
            dgx.t() @ x.view(steps * rows, x.shape[2]) if need[2] else None,
            dgh.t() @ hs[:-1].view(steps * rows, width) if need[3] else None,
            db_ih if need[4] else None,
            db_hh if need[5] else None,
        )


# ---------------------------------------------------------------------------- sender attention


def attention_forward(q: th.Tensor, k: th.Tensor, v: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``u`` ``(B, N, D')`` and ``alpha`` ``(B, N, N, D')`` of ``_SenderAttention`` (aggregator.py)."""
    if q.dim() != 3:
        raise ValueError(f"kernels.attention_forward: q must be (B, N, D'), got {tuple(q.shape)}")
    b, n, d = q.shape
    _check_shapes("attention_forward", k=(k, (b, n, d)), v=(v, (b, n, d)))
    _check_applies("attention_forward", q, k, v)
    q, k, v = q.contiguous(), k.contiguous(), v.contiguous()
    if n < 2:
        raise ValueError(f"the attention needs at least 2 agents, so that every receiver has a sender; got {n}")
    u, alpha = q.new_empty(b, n, d), q.new_empty(b, n, n, d)
    _library().attention_forward(_ptr(q), _ptr(k), _ptr(v), _ptr(u), _ptr(alpha), b, n, d, _threads())
    return u, alpha


def attention_backward(q, k, v, u, alpha, grad_u) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Gradients with respect to ``q``, ``k`` and ``v`` given ``grad_u``."""
    if q.dim() != 3:
        raise ValueError(f"kernels.attention_backward: q must be (B, N, D'), got {tuple(q.shape)}")
    b, n, d = q.shape
    vectors = {name: (t, (b, n, d)) for name, t in (("k", k), ("v", v), ("u", u), ("grad_u", grad_u))}
    _check_shapes("attention_backward", **vectors, alpha=(alpha, (b, n, n, d)))
    _check_applies("attention_backward", q, k, v, u, alpha, grad_u)
    q, k, v, u, alpha, grad_u = (t.contiguous() for t in (q, k, v, u, alpha, grad_u))
    grad_q, grad_k, grad_v = th.empty_like(q), th.empty_like(k), th.empty_like(v)
    pointers = [_ptr(t) for t in (q, k, v, u, alpha, grad_u, grad_q, grad_k, grad_v)]
    _library().attention_backward(*pointers, b, n, d, _threads())
    return grad_q, grad_k, grad_v


def sender_entropy(alpha: th.Tensor) -> th.Tensor:
    """``-sum_j alpha_ij log alpha_ij`` over senders: ``alpha`` ``(..., N, N, D')`` -> ``(..., N, D')``."""
    if alpha.dim() < 3 or alpha.shape[-3] != alpha.shape[-2]:
        raise ValueError(f"kernels.sender_entropy: alpha must be (..., N, N, D'), got {tuple(alpha.shape)}")
    _check_applies("sender_entropy", alpha)
    alpha = alpha.contiguous()
    *lead, n, _, d = alpha.shape
    entropy = alpha.new_empty(*lead, n, d)
    if entropy.numel():
        _library().sender_entropy(_ptr(alpha), _ptr(entropy), entropy.numel() // (n * d), n, d, _threads())
    return entropy
