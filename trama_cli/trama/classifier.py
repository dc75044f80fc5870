"""Training the trajectory classifier f_psi after each clustering, and labelling unlabelled episodes.

The classifier and its Adam state persist across clusterings (released code); they are rebuilt only when
n_cl changes (adaptive n_cl), since the output layer no longer fits. The training loop itself is written out in
numpy (classifier_numpy.py): the same maths as autograd + torch.optim.Adam, without eager PyTorch's per-op
overhead on thousands of tiny steps. The module and the torch Adam optimiser keep the weights and state.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from threadpoolctl import threadpool_limits

from trama_cli.devices import HOST
from trama_cli.nets.optimisers import Adam
from trama_cli.nets.trajectory_class import TrajectoryClassifier
from trama_cli.trama.classifier_numpy import train_relu_mlp
from trama_cli.trama.config import TramaConfig
from trama_cli.trama.embedding import trajectory_embedding


@contextmanager
def _one_thread() -> Iterator[None]:
    # f_psi is a 4 -> 64 -> 32 -> K MLP: intra-op threads (torch's or BLAS's) only add synchronisation,
    # which on a busy machine costs far more than the arithmetic they share out.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(before)


class ClassifierTrainer:
    """Owns f_psi and its optimiser. `fit` after every accepted clustering; `predict` for new episodes."""

    def __init__(
        self,
        latent_dim: int,
        *,
        lr: float = 1e-3,
        epochs: int | None = None,
        batch_size: int | None = 32,
        standardise: bool = True,
        seed: int = 0,
    ) -> None:
        self.latent_dim, self.lr, self.epochs, self.batch_size = latent_dim, lr, epochs, batch_size
        self.standardise = standardise
        self.seed = seed
        self.model: TrajectoryClassifier | None = None  # None until the first clustering
        self.optimizer: Adam | None = None
        self.n_fits = 0

    @classmethod
    def from_config(cls, cfg: TramaConfig, *, seed: int) -> ClassifierTrainer:
        return cls(
            cfg.latent_dim,
            lr=cfg.classifier_lr,
            epochs=cfg.classifier_epochs,
            batch_size=cfg.classifier_batch_size,
            standardise=cfg.classifier_inputs == "standardised",
            seed=seed,
        )

    @property
    def trained(self) -> bool:
        return self.model is not None

    def _build(self, n_cl: int) -> None:
        # weights derive from (seed, n_cl) so a rebuild after an n_cl change is reproducible
        with torch.random.fork_rng(devices=[]), HOST:  # f_psi lives and trains on the host, whatever the run's device
            torch.manual_seed(self.seed * 1009 + n_cl)
            self.model = TrajectoryClassifier(self.latent_dim, n_cl)
        self.optimizer = Adam(self.model.parameters(), lr=self.lr)

    def fit(self, embeddings: torch.Tensor, labels: torch.Tensor, n_cl: int) -> float:
        """Cross-entropy training on (embedding [M, d], label [M] long in [0, n_cl)); returns the mean loss
        of the last epoch (logged as cluster/classifier_loss)."""
        if (
            embeddings.dim() != 2
            or embeddings.shape[1] != self.latent_dim
            or labels.shape != embeddings.shape[:1]
        ):
            raise ValueError(
                f"expected embeddings [M, {self.latent_dim}] and labels [M] "
                f"(got {tuple(embeddings.shape)} and {tuple(labels.shape)})"
            )
        if self.model is None or self.model.n_cl != n_cl:
            self._build(n_cl)
        assert self.model is not None
        x, y = embeddings.detach().float().cpu(), labels.long().cpu()  # f_psi is tiny: it lives on the CPU
        M = x.shape[0]
        batch = M if self.batch_size is None else min(self.batch_size, M)
        epochs = self.epochs if self.epochs is not None else max(1, M // batch)
        if self.standardise:
            self.model.set_input_stats(x)
        gen = torch.Generator().manual_seed(self.seed * 7919 + self.n_fits)
        self.n_fits += 1
        self.model.train()
        with _one_thread():
            return self._train(x, y, epochs, batch, gen)

    def _train(
        self, x: torch.Tensor, y: torch.Tensor, epochs: int, batch: int, gen: torch.Generator
    ) -> float:
        assert self.model is not None and self.optimizer is not None
        with torch.no_grad():
            standardised = (x - self.model.in_mean) / self.model.in_std  # as forward() sees them, [M, d]
        losses = train_relu_mlp(
            self.model.net, self.optimizer, standardised, y, epochs=epochs, batch=batch, generator=gen
        )
        return losses[-1]

    @torch.no_grad()
    def predict(self, embeddings: torch.Tensor) -> torch.Tensor:
        """Argmax class [M] long of embeddings [M, d]; all -1 before the first fit."""
        if self.model is None:
            return torch.full(embeddings.shape[:1], -1, dtype=torch.long, device=embeddings.device)
        self.model.eval()
        return self.model(embeddings.float().cpu()).argmax(-1).to(embeddings.device)

    def fill_missing(self, labels: torch.Tensor, embeddings: torch.Tensor) -> torch.Tensor:
        """Labels [B] with -1 entries replaced by the classifier's prediction from embeddings [B, d]
        (paper Algorithm 1: episodes without a label get one from f_psi when sampled)."""
        missing = labels < 0
        if not bool(missing.any()) or self.model is None:
            return labels
        return torch.where(missing, self.predict(embeddings).to(labels.device), labels)

    def label_batch(
        self, labels: torch.Tensor, codes: torch.Tensor, codebook: torch.Tensor, *, embedding: str = "sum"
    ) -> torch.Tensor:
        """Learner-side labelling of a sampled batch: labels [B] (-1 = none), code sequences [B, T]
        (PAD_CODE past the end), codebook [C, d] -> labels [B] with the unlabelled ones predicted."""
        if not bool((labels < 0).any()) or self.model is None:
            return labels
        return self.fill_missing(labels, trajectory_embedding(codes, codebook.detach(), embedding))

    def state_dict(self) -> dict[str, Any]:
        return {
            "n_cl": None if self.model is None else self.model.n_cl,
            "model": None if self.model is None else self.model.state_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "n_fits": self.n_fits,
            "seed": self.seed,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.seed, self.n_fits = int(state["seed"]), int(state["n_fits"])
        if state["n_cl"] is None:
            self.model, self.optimizer = None, None
            return
        self._build(int(state["n_cl"]))
        assert self.model is not None and self.optimizer is not None
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
