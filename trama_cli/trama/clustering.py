"""K-means on trajectory embeddings with centroid carry-over and adaptive n_cl (TRAMA §3.2, appendix).

The first clustering runs k-means++ with n_init restarts (paper: 10). Later ones start from the previous
centroids and run once, so class k keeps meaning the same kind of trajectory: the predictor's targets
stay consistent (paper "centroid initialization"). sklearn keeps the order of an explicit `init`, so the
label of a point is the index of the carried-over centroid it converged to.

Adaptive n_cl (paper appendix, not in the released code): each clustering also scores n_cl-1 and n_cl+1,
starting from the carried centroids with one dropped or one added, and moves to the best silhouette.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits  # a scikit-learn dependency

from trama_cli.trama.config import TramaConfig

# scikit-learn is imported where a clustering runs, not with this module: its import (scipy.stats, pandas)
# takes ~1.5 s, which every TRAMA process paid, also those that never cluster (evaluation, export, short runs).
if TYPE_CHECKING:
    from sklearn.cluster import KMeans


@dataclass(frozen=True)
class ClusterResult:
    labels: torch.Tensor  # [M] long, class of each embedding
    centroids: torch.Tensor  # [n_cl, d] float32
    silhouette: float  # NaN when it is undefined (one distinct label)
    preserved_ratio: float | None  # share of labels kept from the previous clustering; None the first time
    ari: float | None  # agreement with true task ids (analysis only); None without task_ids
    nmi: float | None
    n_cl: int
    accepted: bool  # False: too few distinct labels; the clusterer's state is unchanged
    candidate_silhouettes: dict[int, float] = field(default_factory=dict)  # n_cl -> score (adaptive)


def _silhouette(x: np.ndarray, labels: np.ndarray, sample_size: int | None, seed: int) -> float:
    if len(np.unique(labels)) < 2 or len(np.unique(labels)) >= len(x):
        return float("nan")
    from sklearn.metrics import silhouette_score

    size = None if sample_size is None or sample_size >= len(x) else sample_size
    return float(silhouette_score(x, labels, sample_size=size, random_state=seed))


def _grow(centroids: np.ndarray, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One more centroid by the k-means++ rule: a point drawn with probability ~ squared distance."""
    d2 = ((x[:, None, :] - centroids[None]) ** 2).sum(-1).min(1)  # [M]
    p = d2 / d2.sum() if d2.sum() > 0 else np.full(len(x), 1 / len(x))
    return np.vstack([centroids, x[rng.choice(len(x), p=p)]])


def _shrink(centroids: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Drop the centroid with the fewest nearest points; the last centroid takes its slot so only that
    one class changes its label."""
    nearest = ((x[:, None, :] - centroids[None]) ** 2).sum(-1).argmin(1)
    drop = int(np.bincount(nearest, minlength=len(centroids)).argmin())
    kept = centroids.copy()
    kept[drop] = centroids[-1]
    return kept[:-1]


class TrajectoryClusterer:
    """Stateful K-means over trajectory embeddings; `fit` once per clustering round."""

    def __init__(
        self,
        n_cl: int,
        *,
        seed: int = 0,
        carry_over: bool = True,
        n_init_first: int = 10,
        adaptive: bool = False,
        n_cl_min: int = 2,
        n_cl_max: int = 16,
        min_distinct: int | None = None,
        silhouette_sample_size: int | None = 2000,
    ) -> None:
        if n_cl < 2:
            raise ValueError(f"n_cl must be >= 2 (got {n_cl})")
        self.n_cl, self.seed, self.carry_over, self.n_init_first = n_cl, seed, carry_over, n_init_first
        self.adaptive, self.n_cl_min, self.n_cl_max = adaptive, n_cl_min, n_cl_max
        self.min_distinct, self.silhouette_sample_size = min_distinct, silhouette_sample_size
        self.centroids: np.ndarray | None = None  # [n_cl, d] float64 of the last accepted clustering
        self.n_fits = 0  # rounds attempted; with seed it fixes each round's random stream

    @classmethod
    def from_config(cls, cfg: TramaConfig, *, seed: int) -> TrajectoryClusterer:
        """The clusterer a run uses, from the resolved config (task_defaults.resolve): it starts at cfg.n_cl
        and, under adaptive n_cl, owns the current value from then on."""
        if cfg.n_cl is None:
            raise ValueError("trama.n_cl is unresolved; pass the config through trama_cli.task_defaults.resolve")
        return cls(
            cfg.n_cl,
            seed=seed,
            carry_over=cfg.centroid_carry_over,
            n_init_first=cfg.kmeans_n_init_first,
            adaptive=cfg.adaptive_n_cl,
            n_cl_min=cfg.n_cl_min,
            n_cl_max=cfg.n_cl_max,
            min_distinct=cfg.cluster_min_distinct,
            silhouette_sample_size=cfg.silhouette_sample_size,
        )

    def _candidates(self) -> list[int]:
        if not self.adaptive:
            return [self.n_cl]
        # the current n_cl always competes, even if a checkpoint put it outside [n_cl_min, n_cl_max]
        near = [k for k in (self.n_cl - 1, self.n_cl + 1) if self.n_cl_min <= k <= self.n_cl_max and k >= 2]
        return sorted({self.n_cl, *near})

    def _kmeans(self, x: np.ndarray, k: int, rng: np.random.Generator, seed: int) -> KMeans:
        from sklearn.cluster import KMeans
        from sklearn.exceptions import ConvergenceWarning

        if self.centroids is None or not self.carry_over:
            km = KMeans(k, init="k-means++", n_init=self.n_init_first, random_state=seed)
        else:
            init = self.centroids
            while len(init) < k:
                init = _grow(init, x, rng)
            while len(init) > k:
                init = _shrink(init, x)
            # one run from the carried centroids: labels keep their meaning across rounds
            km = KMeans(k, init=init, n_init=1, random_state=seed)
        with warnings.catch_warnings():
            if self.min_distinct is not None:
                # Fewer distinct embeddings than k (an early codebook): the round is then rejected by the
                # min_distinct rule and logged as cluster/accepted 0, so sklearn's warning says nothing new.
                warnings.simplefilter("ignore", ConvergenceWarning)
            return km.fit(x)

    def fit(
        self,
        embeddings: torch.Tensor,
        task_ids: torch.Tensor | None = None,
        previous_labels: torch.Tensor | None = None,
    ) -> ClusterResult:
        """Cluster embeddings [M, d]. task_ids [M] (ground truth, analysis only) give ARI/NMI.
        previous_labels [M] long (-1 = none), when given, define the preserved ratio over labelled rows;
        otherwise it compares with the labels the previous centroids assign to these embeddings."""
        if embeddings.dim() != 2:
            raise ValueError(f"embeddings must be [M, d] (got shape {tuple(embeddings.shape)})")
        x = embeddings.detach().cpu().double().numpy()
        if self.centroids is not None and x.shape[1] != self.centroids.shape[1]:
            raise ValueError(f"embeddings must have d={self.centroids.shape[1]} (got {x.shape[1]})")
        for name, v in (("task_ids", task_ids), ("previous_labels", previous_labels)):
            if v is not None and v.shape != (len(x),):
                raise ValueError(f"{name} must be [{len(x)}] like the embeddings (got {tuple(v.shape)})")
        candidates = [k for k in self._candidates() if k < len(x)]
        if not candidates:
            raise ValueError(f"need more embeddings than classes (M={len(x)}, n_cl={self.n_cl})")
        seq = np.random.SeedSequence([self.seed, self.n_fits])
        self.n_fits += 1
        seed = int(seq.generate_state(1)[0] % (2**31 - 1))
        rng = np.random.default_rng(seq)

        # Single-threaded on purpose: sklearn's OpenMP runtime fights torch's (whose idle threads spin
        # after every torch op), which made a 600-point K-means 100x slower on 2 cores.
        with threadpool_limits(limits=1):
            fits = {k: self._kmeans(x, k, rng, seed) for k in candidates}
            scores = {
                k: _silhouette(x, km.labels_, self.silhouette_sample_size, seed) for k, km in fits.items()
            }
        best = self.n_cl if self.n_cl in fits else candidates[0]
        for k in candidates:  # move only on a strictly better score (NaN never wins)
            if scores[k] > scores[best] or (np.isnan(scores[best]) and not np.isnan(scores[k])):
                best = k
        km = fits[best]
        labels = km.labels_.astype(np.int64)
        # min with n_cl: the released rule (3) alone would reject every clustering at n_cl = 2
        accepted = self.min_distinct is None or len(np.unique(labels)) >= min(self.min_distinct, best)

        preserved = None
        if previous_labels is not None:
            prev = previous_labels.detach().cpu().numpy()
            known = prev >= 0
            preserved = float((prev[known] == labels[known]).mean()) if known.any() else None
        elif self.centroids is not None:
            old = ((x[:, None, :] - self.centroids[None]) ** 2).sum(-1).argmin(1)
            preserved = float((old == labels).mean())

        ari = nmi = None
        if task_ids is not None:
            from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

            truth = task_ids.detach().cpu().numpy()
            ari = float(adjusted_rand_score(truth, labels))
            nmi = float(normalized_mutual_info_score(truth, labels))

        if accepted:
            self.centroids, self.n_cl = km.cluster_centers_.copy(), best
        return ClusterResult(
            labels=torch.from_numpy(labels),
            centroids=torch.from_numpy(km.cluster_centers_).float(),
            silhouette=scores[best],
            preserved_ratio=preserved,
            ari=ari,
            nmi=nmi,
            n_cl=best,
            accepted=accepted,
            candidate_silhouettes=scores,
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "n_cl": self.n_cl,
            "seed": self.seed,
            "n_fits": self.n_fits,
            "centroids": None if self.centroids is None else torch.from_numpy(self.centroids.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        centroids = state["centroids"]
        if centroids is not None and centroids.shape[0] != int(state["n_cl"]):
            raise ValueError(f"centroids [{centroids.shape[0]}, d] do not match n_cl={state['n_cl']}")
        self.n_cl, self.seed, self.n_fits = int(state["n_cl"]), int(state["seed"]), int(state["n_fits"])
        self.centroids = None if centroids is None else centroids.double().numpy().copy()
