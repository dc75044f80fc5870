"""TrajectoryClusterer: centroid carry-over keeps labels, adaptive n_cl, agreement scores, checkpoints."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.metrics import adjusted_rand_score

from trama_cli.trama.clustering import TrajectoryClusterer


def blobs(
    n_blobs: int, per_blob: int = 150, *, spread: float = 0.3, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    centers = torch.randn(n_blobs, 4, generator=g) * 4
    ids = torch.arange(n_blobs).repeat_interleave(per_blob)
    return centers[ids] + spread * torch.randn(len(ids), 4, generator=g), ids


def test_carry_over_keeps_labels_where_fresh_kmeanspp_permutes_them() -> None:
    x, ids = blobs(4)
    clusterer = TrajectoryClusterer(4, seed=0)
    first = clusterer.fit(x, ids)
    assert first.preserved_ratio is None and first.ari == pytest.approx(1.0)

    same = clusterer.fit(x)
    assert same.preserved_ratio == 1.0 and torch.equal(same.labels, first.labels)

    g = torch.Generator().manual_seed(1)
    perturbed = clusterer.fit(x + 0.05 * torch.randn(x.shape, generator=g))
    assert perturbed.preserved_ratio >= 0.99
    assert (perturbed.labels == first.labels).float().mean() >= 0.99

    # fresh k-means++ finds the same partition, but under other seeds with other label numbers
    fresh = [TrajectoryClusterer(4, seed=s).fit(x).labels for s in range(1, 9)]
    assert all(adjusted_rand_score(first.labels, f) == pytest.approx(1.0) for f in fresh)
    assert any(not torch.equal(f, first.labels) for f in fresh)


def test_no_init_ablation_reclusters_from_scratch_and_can_permute() -> None:
    x, _ = blobs(4)
    clusterer = TrajectoryClusterer(4, seed=0, carry_over=False)
    first = clusterer.fit(x)
    ratios = [clusterer.fit(x).preserved_ratio for _ in range(6)]
    assert min(ratios) < 0.9  # some round renumbers the classes
    assert all(
        adjusted_rand_score(first.labels, clusterer.fit(x).labels) == pytest.approx(1.0) for _ in range(2)
    )


def test_preserved_ratio_from_stored_previous_labels() -> None:
    x, _ = blobs(3)
    clusterer = TrajectoryClusterer(3, seed=0)
    first = clusterer.fit(x)
    stored = first.labels.clone()
    stored[:150] = -1  # never labelled
    stored[150:160] = (stored[150:160] + 1) % 3  # ten labels that will not survive
    res = clusterer.fit(x, previous_labels=stored)
    assert res.preserved_ratio == pytest.approx(1 - 10 / 300)


@pytest.mark.parametrize("start", [2, 8])
def test_adaptive_n_cl_moves_to_the_true_number_of_blobs(start: int) -> None:
    x, ids = blobs(5)
    clusterer = TrajectoryClusterer(start, seed=0, adaptive=True, n_cl_min=2, n_cl_max=10)
    path = [clusterer.fit(x, ids).n_cl for _ in range(6)]
    assert path[-1] == 5 and path[-2] == 5, path
    assert all(abs(b - a) <= 1 for a, b in zip([start, *path], path, strict=False))  # one step per round
    final = clusterer.fit(x, ids)
    assert final.ari == pytest.approx(1.0) and set(final.candidate_silhouettes) == {4, 5, 6}


def test_fixed_n_cl_never_moves() -> None:
    x, _ = blobs(5)
    clusterer = TrajectoryClusterer(3, seed=0)
    assert [clusterer.fit(x).n_cl for _ in range(3)] == [3, 3, 3]


def test_agreement_with_true_task_ids() -> None:
    x, ids = blobs(3, spread=0.2)
    good = TrajectoryClusterer(3, seed=0).fit(x, ids)
    assert good.ari == pytest.approx(1.0) and good.nmi == pytest.approx(1.0)
    shuffled = ids[torch.randperm(len(ids), generator=torch.Generator().manual_seed(0))]
    bad = TrajectoryClusterer(3, seed=0).fit(x, shuffled)
    assert abs(bad.ari) < 0.05 and bad.nmi < 0.05
    assert good.silhouette > 0.8


def test_same_seed_same_numbers() -> None:
    x, _ = blobs(4, spread=1.5)  # overlapping: results depend on the random stream
    runs = []
    for _ in range(2):
        c = TrajectoryClusterer(4, seed=7)
        runs.append([c.fit(x), c.fit(x * 1.01)])
    for a, b in zip(*runs, strict=True):
        assert torch.equal(a.labels, b.labels) and torch.equal(a.centroids, b.centroids)
        assert a.silhouette == b.silhouette


def test_state_dict_round_trips_and_continues_identically() -> None:
    x, _ = blobs(4, spread=1.0)
    original = TrajectoryClusterer(3, seed=5, adaptive=True)
    original.fit(x)
    original.fit(x)
    buf = io.BytesIO()
    torch.save(original.state_dict(), buf)
    buf.seek(0)
    restored = TrajectoryClusterer(2, seed=0, adaptive=True)
    restored.load_state_dict(torch.load(buf))
    assert restored.n_cl == original.n_cl and np.array_equal(restored.centroids, original.centroids)
    a, b = original.fit(x * 0.98), restored.fit(x * 0.98)
    assert torch.equal(a.labels, b.labels) and torch.equal(a.centroids, b.centroids) and a.n_cl == b.n_cl


def test_too_few_distinct_labels_is_rejected_and_state_kept() -> None:
    x = torch.zeros(50, 4)  # one point repeated: K-means cannot find 3 distinct clusters
    x[:25] = 1.0
    clusterer = TrajectoryClusterer(3, seed=0, min_distinct=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rule's rejection says it all: no sklearn warning on the terminal
        res = clusterer.fit(x)
    assert not res.accepted and clusterer.centroids is None
    with pytest.warns(ConvergenceWarning):  # without the rule, a degenerate clustering is accepted: say so
        assert TrajectoryClusterer(3, seed=0, min_distinct=None).fit(x).accepted
    assert TrajectoryClusterer(3, seed=0).fit(torch.randn(50, 4)).accepted


def test_min_distinct_is_capped_at_n_cl() -> None:
    # Two far-apart blobs, n_cl = 2: both labels appear, which is all n_cl = 2 allows. The released rule
    # (3 distinct labels) alone would reject it, as it rejects every clustering at n_cl = 2.
    gen = torch.Generator().manual_seed(0)
    x = torch.cat([torch.randn(30, 4, generator=gen) * 0.1, torch.randn(30, 4, generator=gen) * 0.1 + 5.0])
    res = TrajectoryClusterer(2, seed=0, min_distinct=3).fit(x)
    assert res.accepted and sorted(res.labels.unique().tolist()) == [0, 1]


def test_bad_inputs_raise_with_shapes() -> None:
    with pytest.raises(ValueError, match=r"\[M, d\]"):
        TrajectoryClusterer(3).fit(torch.zeros(10))
    with pytest.raises(ValueError, match=r"task_ids must be \[10\]"):
        TrajectoryClusterer(3).fit(torch.zeros(10, 4), task_ids=torch.zeros(9))
    with pytest.raises(ValueError, match="more embeddings than classes"):
        TrajectoryClusterer(3).fit(torch.zeros(3, 4))


def test_from_config_follows_the_ablation_and_adaptive_switches() -> None:
    from trama_cli.trama.config import TramaConfig

    cfg = TramaConfig(n_cl=6, adaptive_n_cl=True, cluster_min_distinct=3).with_ablations(["no-init"])
    c = TrajectoryClusterer.from_config(cfg, seed=2)
    assert (c.n_cl, c.seed, c.carry_over, c.adaptive, c.min_distinct, c.n_init_first) == (
        6,
        2,
        False,
        True,
        3,
        10,
    )


def test_scikit_learn_is_imported_only_when_a_clustering_runs():
    """Its import takes ~1.5 s; evaluation, export and runs that never cluster should not pay it."""
    import subprocess
    import sys

    code = ("import sys, torch; from trama_cli.methods.trama import TramaMethod; "
            "from trama_cli.trama.clustering import TrajectoryClusterer; "
            "assert not any(m.split('.')[0] == 'sklearn' for m in sys.modules), 'imported'; "
            "c = TrajectoryClusterer(n_cl=2, seed=0); c.fit(torch.randn(40, 3)); "
            "assert 'sklearn.cluster' in sys.modules")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
