"""TRAMA's class networks: predictor pi_zeta, class representation f_g, trajectory classifier f_psi.

Shapes: B episodes (or envs), T timesteps, A agents, F per-agent input width
([obs, last action one-hot, agent id one-hot]), H predictor GRU width, K = n_cl, d = latent_dim.
No module keeps hidden state: recurrent calls take h and return the next h.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli.nets.agent import gru_step
from trama_cli.nets.gru_sequence import SlotPacking, gru_unroll, gru_unroll_packed
from trama_cli.nets.linear import Linear


class ClassPredictor(nn.Module):
    """pi_zeta: per-agent Linear(F -> H) -> ReLU -> GRU(H) -> Linear(H -> K) logits, shared by agents."""

    def __init__(self, input_dim: int, n_cl: int, *, hidden_dim: int = 64) -> None:
        super().__init__()
        self.input_dim, self.n_cl, self.hidden_dim = input_dim, n_cl, hidden_dim
        self.fc_in = Linear(input_dim, hidden_dim)
        self.gru = nn.GRU(hidden_dim, hidden_dim, batch_first=True)
        self.fc_out = Linear(hidden_dim, n_cl)

    def initial_hidden(self, batch: int, n_agents: int, device: torch.device | None = None) -> torch.Tensor:
        """Zeros [B, A, H]: the hidden state at an episode's start."""
        return torch.zeros(batch, n_agents, self.hidden_dim, device=device)

    def _check(self, x: torch.Tensor, h: torch.Tensor | None, dims: int) -> None:
        if x.dim() != dims or x.shape[-1] != self.input_dim:
            want = "[B, T, A, F]" if dims == 4 else "[B, A, F]"
            raise ValueError(f"input must be {want} with F={self.input_dim} (got shape {tuple(x.shape)})")
        B, A = x.shape[0], x.shape[-2]
        if h is not None and h.shape != (B, A, self.hidden_dim):
            raise ValueError(f"hidden state must be [{B}, {A}, {self.hidden_dim}] (got {tuple(h.shape)})")

    def forward(
        self,
        x: torch.Tensor,
        h0: torch.Tensor | None = None,
        kernel: str = "auto",
        steps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unroll over a whole batch in one GRU call: x [B, T, A, F], h0 [B, A, H] (None = zeros)
        -> logits [B, T, A, K], h_T [B, A, H]. `kernel`: see nets/gru_sequence.py; `steps` [B]: how many
        leading steps of each episode are needed (logits past them are then zero, h_T each episode's state after its steps)."""
        self._check(x, h0, 4)
        B, T, A, _ = x.shape
        h = x.new_zeros(B * A, self.hidden_dim) if h0 is None else h0.reshape(B * A, self.hidden_dim)
        if steps is not None and x.device.type == "cpu":  # only the episodes' own slots (nets/gru_sequence.py)
            packing = SlotPacking.episodes(steps, T, A)
            out = gru_unroll_packed(self.gru, F.relu(self.fc_in(packing.take(x))), h, packing, kernel)
            return packing.put(self.fc_out(out)), packing.final_state(out, h).view(B, A, self.hidden_dim)
        seq = F.relu(self.fc_in(x)).transpose(0, 1).reshape(T, B * A, self.hidden_dim)  # [T, B*A, H]
        row_steps = None if steps is None else steps.repeat_interleave(A)
        out, h_T = gru_unroll(self.gru, seq, h, kernel, row_steps)  # [T, B*A, H], [B*A, H]
        logits = self.fc_out(out).view(T, B, A, self.n_cl).transpose(0, 1)  # [B, T, A, K]
        return logits, h_T.reshape(B, A, self.hidden_dim)

    def step(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One rollout step: x [B, A, F], h [B, A, H] -> logits [B, A, K], next h [B, A, H]."""
        self._check(x, h, 3)
        B, A, _ = x.shape
        h_next = gru_step(self.gru, F.relu(self.fc_in(x)).reshape(B * A, self.hidden_dim), h.reshape(B * A, self.hidden_dim))
        return self.fc_out(h_next).view(B, A, self.n_cl), h_next.view(B, A, self.hidden_dim)


def mask_inactive_classes(logits: torch.Tensor, n_active: int) -> torch.Tensor:
    """Under adaptive n_cl the predictor is built with n_cl_max outputs; classes >= n_active (the current
    n_cl) get the lowest logit, so sampling, argmax and the cross-entropy ignore them. [..., K] -> [..., K]."""
    if n_active >= logits.shape[-1]:
        return logits
    inactive = torch.arange(logits.shape[-1], device=logits.device) >= n_active
    return logits.masked_fill(inactive, torch.finfo(logits.dtype).min)


def select_class(
    logits: torch.Tensor, *, greedy: bool, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Class per agent from logits [..., K] -> [...] long: a sample from the softmax during training
    rollouts, the argmax at test (the released code's; the paper writes only k^ ~ pi_zeta)."""
    if greedy:
        return logits.argmax(-1)
    return sample_class(class_probabilities(logits), generator)


def class_probabilities(logits: torch.Tensor) -> torch.Tensor:
    """pi_zeta's softmax [..., K] (float32, no gradient): what training rollouts sample from."""
    return torch.softmax(logits.detach().float(), -1)


def sample_class(probs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One class per row of probs [..., K] -> [...] long, drawn on the host's stream (as select_class)."""
    flat = probs.reshape(-1, probs.shape[-1])
    return torch.multinomial(flat.cpu(), 1, generator=generator).reshape(probs.shape[:-1]).to(probs.device)


def predictor_loss(
    logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor, *, reduction: str = "episode_sum"
) -> torch.Tensor:
    """Cross-entropy of pi_zeta against each episode's label over valid (t, agent).

    logits [B, T, A, K]; labels [B] long (-1 = no label: the episode is left out); mask [B, T] or [B, T, A].
    "episode_sum": sum over valid (t, agent), divided by B (paper Eq. 9, B = all episodes in the batch);
    "mean": mean over valid (episode, t, agent) entries (released code). Zero when nothing is labelled.
    """
    B, T, A, K = logits.shape
    if labels.shape != (B,):
        raise ValueError(f"labels must be [{B}] (got {tuple(labels.shape)})")
    if mask.shape == (B, T):
        mask = mask[..., None].expand(B, T, A)
    if mask.shape != (B, T, A):
        raise ValueError(f"mask must be [{B}, {T}] or [{B}, {T}, {A}] (got {tuple(mask.shape)})")
    target = labels[:, None, None].expand(B, T, A)
    valid = mask & (target >= 0)  # [B, T, A]
    ce = F.cross_entropy(logits.reshape(-1, K), target.clamp(min=0).reshape(-1), reduction="none").reshape(
        B, T, A
    )
    ce = ce * valid.to(ce.dtype)
    if reduction == "episode_sum":
        return ce.sum() / B
    if reduction == "mean":
        return ce.sum() / valid.sum().clamp(min=1)
    raise ValueError(f"reduction must be 'episode_sum' or 'mean' (got {reduction!r})")


def predictor_accuracy(logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Share of valid agents whose argmax class equals the episode label, per timestep:
    logits [B, T, A, K], labels [B], mask [B, T] -> [T] (NaN where no valid agent). For test/pred_acc_t*."""
    B, T, A, _ = logits.shape
    hit = (logits.argmax(-1) == labels[:, None, None]).float()  # [B, T, A]
    valid = (mask[..., None].expand(B, T, A) & (labels[:, None, None] >= 0)).float()
    n = valid.sum((0, 2))
    return torch.where(n > 0, (hit * valid).sum((0, 2)) / n.clamp(min=1), torch.full_like(n, float("nan")))


class ClassRepresentation(nn.Module):
    """g = f_g(one_hot(k)): one-hot -> 32 -> ReLU -> 32 ("mlp"), or the one-hot itself ("one_hot" ablation).

    frozen=True keeps f_g at its random initialisation (released code): no parameter takes a gradient.
    """

    def __init__(self, n_cl: int, *, dim: int = 32, mode: str = "mlp", frozen: bool = False) -> None:
        super().__init__()
        if mode not in ("mlp", "one_hot"):
            raise ValueError(f"mode must be 'mlp' or 'one_hot' (got {mode!r})")
        self.n_cl, self.mode, self.frozen = n_cl, mode, frozen
        self.net = (
            nn.Sequential(Linear(n_cl, dim), nn.ReLU(), Linear(dim, dim)) if mode == "mlp" else None
        )
        self.out_dim = dim if mode == "mlp" else n_cl
        if frozen and self.net is not None:
            self.net.requires_grad_(False)

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        """k [...] long in [0, K) -> g [..., out_dim]."""
        return self._represent(F.one_hot(k, self.n_cl).float())

    def table(self, device: torch.device | None = None) -> torch.Tensor:
        """g of every class [K, out_dim] on `device` (None: the network's; the one-hot mode has no
        parameters to say): row k = forward(k). The learner feeds a batch's g as this table plus the class
        indices (nets/agent.py IndexedExtra), so f_g runs on K rows, not on every slot."""
        if device is None:
            device = next(self.parameters()).device if self.net is not None else torch.device("cpu")
        return self._represent(torch.eye(self.n_cl, device=device))

    def _represent(self, one_hot: torch.Tensor) -> torch.Tensor:
        if self.net is None:
            return one_hot
        g = self.net(one_hot)
        return g.detach() if self.frozen else g


class TrajectoryClassifier(nn.Module):
    """f_psi: trajectory embedding [.., d] -> 64 -> ReLU -> 32 -> ReLU -> K logits.

    Inputs are standardised by a fixed (mean, std) set by the trainer from its training embeddings,
    because sum embeddings (paper Eq. 6) grow with episode length and would otherwise saturate the MLP.
    """

    def __init__(self, latent_dim: int, n_cl: int) -> None:
        super().__init__()
        self.latent_dim, self.n_cl = latent_dim, n_cl
        # nn.Linear, not nets/linear.py's: f_psi trains in numpy (trama/classifier_numpy.py) and predicts few rows
        self.net = nn.Sequential(
            nn.Linear(latent_dim, 64), nn.ReLU(), nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, n_cl)
        )
        self.register_buffer("in_mean", torch.zeros(latent_dim))
        self.register_buffer("in_std", torch.ones(latent_dim))

    def set_input_stats(self, embeddings: torch.Tensor) -> None:
        self.in_mean.copy_(embeddings.mean(0))
        self.in_std.copy_(embeddings.std(0, unbiased=False).clamp(min=1e-6))

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        if e.shape[-1] != self.latent_dim:
            raise ValueError(
                f"embedding must end in latent_dim={self.latent_dim} (got shape {tuple(e.shape)})"
            )
        return self.net((e - self.in_mean) / self.in_std)
