"""Trajectory embedding from a stored code-index sequence (TRAMA §3.2, paper Eq. 6).

An episode's embedding is read from the *current* codebook at the time it is needed (clustering or
labelling), so stored index sequences stay small and the embedding follows the codebook as it trains.
"""

from __future__ import annotations

import torch

from trama_cli.nets.vqvae import PAD_CODE

EMBEDDINGS = ("sum", "mean")


def trajectory_embedding(codes: torch.Tensor, codebook: torch.Tensor, mode: str = "sum") -> torch.Tensor:
    """codes [M, T] long (PAD_CODE past the episode's end), codebook [C, d] -> embeddings [M, d].

    "sum" (paper Eq. 6): sum over valid t of e_{z_t}; longer episodes land further from the origin.
    "mean" (released code): the same divided by the number of valid steps (an empty row gives zeros).
    Differentiable w.r.t. the codebook; detach it for clustering.
    """
    if codes.dim() != 2 or codebook.dim() != 2:
        raise ValueError(
            f"expected codes [M, T] and codebook [C, d] (got {tuple(codes.shape)}, {tuple(codebook.shape)})"
        )
    if mode not in EMBEDDINGS:
        raise ValueError(f"mode must be one of {EMBEDDINGS} (got {mode!r})")
    valid = codes != PAD_CODE  # [M, T]
    if bool((codes[valid] < 0).any() | (codes[valid] >= codebook.shape[0]).any()):
        raise ValueError(f"code indices must be in [0, {codebook.shape[0]}) or PAD_CODE={PAD_CODE}")
    vectors = codebook[codes.clamp(min=0)] * valid[..., None].to(codebook.dtype)  # [M, T, d]
    total = vectors.sum(1)  # [M, d]
    if mode == "sum":
        return total
    return total / valid.sum(1, keepdim=True).clamp(min=1).to(codebook.dtype)
