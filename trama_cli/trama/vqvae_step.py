"""One optimiser step of the state VQ-VAE under its coverage-weighted loss (TRAMA's J(t,k), LAGMA's J(t))."""

from __future__ import annotations

import torch

from trama_cli import schema
from trama_cli.nets.optimisers import Adam
from trama_cli.nets.vqvae import StateVQVAE


def vqvae_step(
    vqvae: StateVQVAE,
    optimiser: Adam,
    state: torch.Tensor,
    mask: torch.Tensor,
    weights: torch.Tensor,
    *,
    vq_coef: float,
    commit_coef: float,
    coverage_coef: float,
    reduction: str,
    codebook_grad: str = "paper",
) -> dict[str, float]:
    """Minimise the VQ-VAE loss once on states [B, T+1, S]; its unweighted terms as vqvae/... rows."""
    loss, _ = vqvae.loss(
        state, mask, weights, vq_coef=vq_coef, commit_coef=commit_coef, coverage_coef=coverage_coef,
        reduction=reduction, codebook_grad=codebook_grad,
    )
    optimiser.zero_grad(set_to_none=True)
    loss.total.backward()
    optimiser.step()
    return {
        schema.VQ_RECON: float(loss.recon.detach()),
        schema.VQ_VQ: float(loss.vq.detach()),
        schema.VQ_COMMIT: float(loss.commit.detach()),
        schema.VQ_COVERAGE: float(loss.coverage.detach()),
    }
