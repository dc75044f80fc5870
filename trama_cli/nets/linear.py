"""Linear layers whose CPU matrix products run on oneDNN (torch's bundled copy) instead of MKL.

Why: on AMD CPUs the MKL in torch's wheels takes its AVX2 code path, while oneDNN's kernels use AVX-512
where the core has it. On this project's Zen 5 machine oneDNN's fp32 product is 2-2.5x faster for the learner's
shapes (forward and input gradient; 1.2-1.8x for the weight gradient), so most of a learner update's time,
its matmuls, shrinks. The maths is the same; only float rounding differs (README, "Measured").

`linear(x, weight, bias)` is F.linear's contract; `Linear` is nn.Linear with it (the same parameters and
state_dict). Which backend runs is one process-wide switch, `use(name)` ("onednn" or "aten"), which
learn/build.py's `build_agent_and_method` sets from `learner.cpu_matmul` (config.py) for training and
evaluation alike (nets/gru_sequence.py reads it too, for the GRU kernel's steps): a setting of the process like its thread count,
since every net the run builds must round the same way. Products that stay on ATen whatever the switch:
anything off the CPU or not float32, and small ones (below `MIN_MACS`, where oneDNN's ~12 us per call
costs more than its faster kernel saves: the rollouts' per-step layers).

oneDNN builds (JIT-compiles) a kernel per distinct shape and keeps it in a cache of 1024; the learner's
row counts change with every batch, so rows are padded with zeros up to one of 8 sizes per octave
(`padded_rows`): a handful of shapes per layer, at most 12.5% extra rows. Zero rows add exact zeros to the
weight gradient, and their outputs are dropped.
"""

from __future__ import annotations

import platform

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli.errors import UserError
from trama_cli.nets.kernel_names import CPU_MATMULS

MIN_MACS = 1 << 19
"""Multiply-adds (rows x in x out) from which a product goes to oneDNN."""
_EXACT_ROWS = 256
"""Up to this many rows a product keeps its row count (few distinct shapes; padding would cost more)."""

_backend = {"name": "aten"}


def resolved(name: str) -> str:
    """"auto" -> "onednn" on x86-64 where torch has oneDNN (the machines it was measured on), else "aten";
    "onednn" where torch has no oneDNN -> UserError."""
    if name not in CPU_MATMULS:
        raise UserError(f"learner.cpu_matmul must be one of {', '.join(CPU_MATMULS)} (got {name!r})")
    available = torch.backends.mkldnn.is_available()
    if name == "auto":
        return "onednn" if available and platform.machine().lower() in ("x86_64", "amd64") else "aten"
    if name == "onednn" and not available:
        raise UserError("learner.cpu_matmul=onednn: this torch build has no oneDNN; use learner.cpu_matmul=auto or aten")
    return name


def use(name: str) -> str:
    """Set the process's backend for `linear` ("auto" resolved here); returns the one now in use."""
    _backend["name"] = resolved(name)
    return _backend["name"]


def current() -> str:
    return _backend["name"]


def padded_rows(m: int) -> int:
    """The row count a product of m rows runs with: m up to 256, else m rounded up to a multiple of
    2^(bit_length(m) - 4), i.e. 8 sizes per octave (257 -> 288, 1000 -> 1024, 7000 -> 7168)."""
    if m <= _EXACT_ROWS:
        return m
    step = 1 << (m.bit_length() - 4)
    return -(-m // step) * step


def _dense(t: torch.Tensor) -> torch.Tensor:
    """t itself if it is row- or column-major (2-D), else a row-major copy: oneDNN takes a slower path on
    other strides (a column slice of a weight: 1,000x slower)."""
    return t if t.is_contiguous() or t.t().is_contiguous() else t.contiguous()


def _onednn(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """x [M, K] @ weight[N, K]^T (+ bias) by oneDNN."""
    return torch.ops.mkldnn._linear_pointwise(_dense(x), _dense(weight), bias, "none", [], "")


def _pad_rows(x: torch.Tensor, rows: int) -> torch.Tensor:
    """x with zero rows appended up to `rows` (only the new rows are zeroed: F.pad fills the whole tensor first)."""
    if x.shape[0] == rows:
        return x
    out = x.new_empty(rows, x.shape[1])
    out[: x.shape[0]].copy_(x)
    out[x.shape[0]:].zero_()
    return out


def _weight_grad(dy: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """dy [M, N]^T @ x [M, K] -> [N, K]. oneDNN copies its first operand to row-major (a transposed one here,
    either way), so the narrower of the two goes first: dW = (x^T dy)^T when K < N."""
    if x.shape[1] < dy.shape[1]:
        return _onednn(x.t(), dy.t(), None).t().contiguous()
    return _onednn(dy.t(), x.t(), None)


class _OneDNNLinear(torch.autograd.Function):
    """y = x W^T + b on 2-D x, both products of the backward on oneDNN too, at the padded row count."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        m = x.shape[0]
        xp = _pad_rows(x, padded_rows(m))
        ctx.save_for_backward(xp, weight)
        ctx.rows = m
        ctx.has_bias = bias is not None
        return _onednn(xp, weight, bias)[:m]

    @staticmethod
    def backward(ctx, dy: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
        xp, weight = ctx.saved_tensors
        dyp = _pad_rows(dy, xp.shape[0])
        need_x, need_w, need_b = ctx.needs_input_grad
        dx = _onednn(dyp, weight.t(), None)[: ctx.rows] if need_x else None
        dw = _weight_grad(dyp, xp) if need_w else None  # dy^T x: the padded rows add zeros
        db = dy.sum(0) if ctx.has_bias and need_b else None
        return dx, dw, db


def _on_onednn(x: torch.Tensor, weight: torch.Tensor) -> bool:
    if _backend["name"] != "onednn" or x.device.type != "cpu" or x.dtype != torch.float32:
        return False
    if weight.dtype != torch.float32 or weight.dim() != 2 or x.dim() == 0:
        return False
    rows = x.numel() // max(x.shape[-1], 1)
    return rows * weight.shape[0] * weight.shape[1] >= MIN_MACS


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """F.linear(x, weight, bias), on oneDNN where `use("onednn")` is in force and the product is large."""
    if not _on_onednn(x, weight):
        return F.linear(x, weight, bias)
    if x.dim() == 2:
        return _OneDNNLinear.apply(x, weight, bias)
    y = _OneDNNLinear.apply(x.reshape(-1, x.shape[-1]), weight, bias)
    return y.view(*x.shape[:-1], weight.shape[0])


class Linear(nn.Linear):
    """nn.Linear through `linear` (same parameters, initialisation and state_dict keys)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


def add_linear(addend: torch.Tensor, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """addend + x @ weight^T for 2-D x: torch.addmm on ATen (its numbers exactly), `linear` + add on oneDNN."""
    if not _on_onednn(x, weight):
        return torch.addmm(addend, x, weight.t())
    return linear(x, weight) + addend
