"""Several independent GRUs over the same rows, unrolled as one wider GRU with per-gate block-diagonal weights.

Why: a learner update unrolls the agent's GRU and, for TRAMA, the class predictor's GRU over the same
[B*A, T] rows. At H = 64 each step's matmuls are too small for PyTorch's second CPU thread, so two unrolls
cost twice one. As one GRU of width H1 + H2 the per-step ops are shared and the matmuls are wide enough to
use both cores (measured: fwd+bwd of two 64-wide GRUs 126 ms, one 128-wide 101 ms, at [160, 101], 2 threads;
with one thread the fused form is slower, so callers fuse only with two or more threads).

The maths is unchanged: off-diagonal blocks are exact zeros, so each output equals its own GRU's, and the
block matrices are built from the GRUs' parameters every call, so gradients reach each GRU's own weights.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import torch
from torch import nn
from torch.func import functional_call


@lru_cache(maxsize=8)
def _template(input_size: int, hidden_size: int) -> nn.GRU:
    # On the meta device: no memory, and no draw from the global RNG for an initialisation never used.
    return nn.GRU(input_size, hidden_size, batch_first=True, device="meta")


def _per_gate(tensors: Sequence[torch.Tensor], combine) -> torch.Tensor:  # noqa: ANN001
    """Rows of each GRU's weight (bias) split into its r, z, n gates, combined gate by gate."""
    gates = [t.chunk(3, 0) for t in tensors]
    return torch.cat([combine([g[k] for g in gates]) for k in range(3)], 0)


def fused_unroll(
    grus: Sequence[nn.GRU], xs: Sequence[torch.Tensor], h0s: Sequence[torch.Tensor]
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Unroll one-layer batch-first GRUs i on x_i [N, T, I_i] from h0_i [N, H_i] -> [(out_i [N, T, H_i],
    h_T,i [N, H_i])], as one GRU call."""
    for g in grus:
        if g.num_layers != 1 or g.bidirectional or not g.bias or not g.batch_first:
            raise ValueError("fused_unroll supports one-layer, unidirectional, batch-first GRUs with biases")
    hidden = [g.hidden_size for g in grus]
    params = {
        "weight_ih_l0": _per_gate([g.weight_ih_l0 for g in grus], lambda blocks: torch.block_diag(*blocks)),
        "weight_hh_l0": _per_gate([g.weight_hh_l0 for g in grus], lambda blocks: torch.block_diag(*blocks)),
        "bias_ih_l0": _per_gate([g.bias_ih_l0 for g in grus], torch.cat),
        "bias_hh_l0": _per_gate([g.bias_hh_l0 for g in grus], torch.cat),
    }
    x = torch.cat(list(xs), dim=-1)
    h0 = torch.cat(list(h0s), dim=-1)[None]
    out, h_t = functional_call(_template(x.shape[-1], sum(hidden)), params, (x, h0))
    outs, finals = out.split(hidden, dim=-1), h_t[0].split(hidden, dim=-1)
    return list(zip(outs, finals, strict=True))
