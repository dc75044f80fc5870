"""VQ-VAE on the global state (TRAMA §3.1, after LAGMA): state -> d-dim latent -> nearest codebook vector.

Shapes: B episodes, T timesteps, S = state_dim, d = latent_dim, C = n_codes. Inputs may carry any
leading dims [..., S]; the loss takes [B, T, S] with a validity mask [B, T].

Gradients (what each loss term moves):
- reconstruction -> decoder, and the encoder through the straight-through estimator;
- vq = ||sg[x] - x_q||^2 -> codebook only (with codebook_grad "code", each code's gradient is divided by the
  number of the batch's states at that timestep that chose it, as the released code's custom backward);
- commitment = ||x - sg[x_q]||^2 -> encoder only;
- coverage = sum_j w_j ||sg[x] - e_j||^2 (w from trama.coverage) -> codebook only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from trama_cli.nets.linear import Linear

PAD_CODE = -1  # code index stored for timesteps past an episode's end


@dataclass(frozen=True)
class VQOutput:
    latent: torch.Tensor  # x = f_e(s)              [..., d]
    codes: torch.Tensor  # z = argmin_j ||x - e_j|| [...] long
    quantized: torch.Tensor  # e_z, no gradient path to the encoder [..., d]
    recon: torch.Tensor  # f_d(x + sg[e_z - x])    [..., S]


@dataclass(frozen=True)
class VQLoss:
    total: torch.Tensor  # scalar, what the VQ-VAE optimiser minimises
    recon: torch.Tensor  # scalar terms, unweighted
    vq: torch.Tensor
    commit: torch.Tensor
    coverage: torch.Tensor


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(
        Linear(n_in, hidden), nn.ReLU(), Linear(hidden, hidden), nn.ReLU(), Linear(hidden, n_out)
    )


class StateVQVAE(nn.Module):
    """Encoder S -> 64 -> 64 -> d, codebook [C, d], decoder d -> 64 -> 64 -> S (linear output)."""

    def __init__(
        self, state_dim: int, *, latent_dim: int = 4, n_codes: int = 256, hidden_dim: int = 64
    ) -> None:
        super().__init__()
        self.state_dim, self.latent_dim, self.n_codes = state_dim, latent_dim, n_codes
        self.encoder = _mlp(state_dim, hidden_dim, latent_dim)
        self.decoder = _mlp(latent_dim, hidden_dim, state_dim)
        # U[0, 1) as the released code (the paper does not say); states are normalised to about [-1, 1].
        self.codebook = nn.Parameter(torch.rand(n_codes, latent_dim))

    def _check(self, s: torch.Tensor) -> None:
        if s.shape[-1] != self.state_dim:
            raise ValueError(f"state must end in state_dim={self.state_dim} (got shape {tuple(s.shape)})")

    def sq_dists(self, x: torch.Tensor) -> torch.Tensor:
        """||x - e_j||^2 for every code: [..., d] -> [..., C]; gradients flow to whichever inputs allow it."""
        flat = x.reshape(-1, self.latent_dim)
        d2 = (
            flat.pow(2).sum(-1, keepdim=True)
            - 2 * flat @ self.codebook.T
            + self.codebook.pow(2).sum(-1)[None]
        )
        return d2.clamp(min=0).reshape(*x.shape[:-1], self.n_codes)

    @torch.no_grad()
    def nearest(self, x: torch.Tensor) -> torch.Tensor:
        """Index of the nearest codebook vector: [..., d] -> [...] long."""
        return self.sq_dists(x).argmin(-1)

    def forward(self, s: torch.Tensor) -> VQOutput:
        """[..., S] -> VQOutput; recon uses the straight-through estimator."""
        self._check(s)
        x = self.encoder(s)
        z = self.nearest(x)
        e_z = self.codebook[z]  # gradient reaches the codebook only (vq term)
        # straight-through: forward value e_z, backward identity into x (Bengio et al. 2013)
        x_st = x + (e_z - x).detach()
        return VQOutput(latent=x, codes=z, quantized=e_z, recon=self.decoder(x_st))

    @torch.no_grad()
    def encode_codes(self, states: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Code-index sequence of episodes: states [B, T, S], mask [B, T] bool -> [B, T] long, PAD_CODE
        where mask is False. This is what the buffer stores per episode (tau_Z)."""
        self._check(states)
        # only the valid states: a sampled batch is padded to its longest episode, often a third padding
        codes = torch.full(mask.shape, PAD_CODE, dtype=torch.long, device=states.device)
        codes[mask] = self.nearest(self.encoder(states[mask]))
        return codes

    def loss(
        self,
        states: torch.Tensor,
        mask: torch.Tensor,
        coverage_weights: torch.Tensor,
        *,
        vq_coef: float = 0.25,
        commit_coef: float = 0.125,
        coverage_coef: float = 0.125,
        reduction: str = "paper",
        codebook_grad: str = "paper",
    ) -> tuple[VQLoss, VQOutput]:
        """VQ-VAE loss of a batch: states [B, T, S], mask [B, T] bool (valid timesteps), coverage_weights
        [B, T, C] (rows sum to 1; from trama.coverage.batch_coverage_weights).

        reduction "paper": squared L2 norms per state, summed over valid t, averaged over B (Eq. 15).
        reduction "code": recon is the per-element MSE; every term is averaged over B and over all T,
        padded timesteps included (released code).
        codebook_grad "paper": the vq term's gradient as written; "code": per code and timestep, averaged
        over the states (of those the reduction counts) that chose the code.
        """
        self._check(states)
        B, T, _ = states.shape
        if mask.shape != (B, T) or coverage_weights.shape != (B, T, self.n_codes):
            raise ValueError(
                f"expected mask [{B}, {T}] and coverage_weights [{B}, {T}, {self.n_codes}] "
                f"(got {tuple(mask.shape)} and {tuple(coverage_weights.shape)})"
            )
        out = self(states)
        x, e_z = out.latent, out.quantized
        recon_sq = (out.recon - states).pow(2)  # [B, T, S]
        if codebook_grad == "code":
            counted = mask if reduction == "paper" else torch.ones_like(mask)
            e_z = _scale_grad(e_z, 1.0 / _same_code_counts(out.codes, counted, self.n_codes)[..., None])
        elif codebook_grad != "paper":
            raise ValueError(f"codebook_grad must be 'paper' or 'code' (got {codebook_grad!r})")
        vq = (x.detach() - e_z).pow(2).sum(-1)  # [B, T]
        commit = (x - e_z.detach()).pow(2).sum(-1)  # [B, T]
        # coverage: the encoder output is detached, so only codebook vectors in J move
        coverage = (coverage_weights * self.sq_dists(x.detach())).sum(-1)  # [B, T]
        if reduction == "paper":
            m = mask.to(states.dtype)
            terms = [(recon_sq.sum(-1) * m).sum() / B] + [(v * m).sum() / B for v in (vq, commit, coverage)]
        elif reduction == "code":
            terms = [recon_sq.mean()] + [v.mean() for v in (vq, commit, coverage)]
        else:
            raise ValueError(f"reduction must be 'paper' or 'code' (got {reduction!r})")
        recon_l, vq_l, commit_l, cov_l = terms
        total = recon_l + vq_coef * vq_l + commit_coef * commit_l + coverage_coef * cov_l
        return VQLoss(total=total, recon=recon_l, vq=vq_l, commit=commit_l, coverage=cov_l), out


def _same_code_counts(codes: torch.Tensor, counted: torch.Tensor, n_codes: int) -> torch.Tensor:
    """codes [B, T] long, counted [B, T] bool -> [B, T]: how many counted states at the same timestep share
    each state's code (at least 1)."""
    per_t = torch.zeros(codes.shape[1], n_codes, dtype=torch.float32, device=codes.device)
    per_t.scatter_add_(1, codes.T, counted.T.float())  # [T, C]
    return per_t.gather(1, codes.T).T.clamp(min=1.0)


def _scale_grad(x: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """x in the forward pass; its gradient multiplied by scale in the backward pass."""
    return x.detach() + (x - x.detach()) * scale


def codes_in_use(codes: torch.Tensor) -> int:
    """Number of distinct codebook vectors in a code tensor (PAD_CODE ignored); logged as vqvae/codes_in_use."""
    valid = codes[codes != PAD_CODE]
    return int(torch.unique(valid).numel())
