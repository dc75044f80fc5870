"""Evaluation statistics: the paper's mean ± std, plus the rliable-style robust aggregates.

Scores for the robust aggregates are `[R, K]` matrices: R runs (seeds/models) by K tasks. What a bootstrap
draw resamples depends on where the independence lies (`unit`):
- "model": whole rows. An OOD table's K task scores of one row all come from the *same* trained model, so
  they are correlated; resampling rows keeps that correlation, and the CI reflects how few models there are.
  The default.
- "task": rows within each task independently (Agarwal et al. 2021's stratified bootstrap, rliable's
  default), right only when every task's runs are independent of the other tasks' (a separate training
  per task).
Below MIN_MODELS_FOR_CI runs a bootstrap CI says more than the runs can (two models give at most three
distinct resamples of a mean), so callers print none. `permutation_p_value` is the exact permutation test
of P(X > Y) over the model labels, which stays honest at any R. rliable itself is not usable with pandas 3
(spec/ecosystem.md §5), so this is numpy/scipy; every draw comes from one seeded `np.random.Generator`, so
CIs are reproducible.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

MIN_MODELS_FOR_CI = 3
"""Fewest runs per side for which a bootstrap CI is shown."""

UNITS = ("model", "task")
"""What a bootstrap draw resamples: whole model rows, or runs within each task (see the module docstring)."""

STD_DDOF = 0
"""Std across runs uses ddof=0 (numpy's default, as the pymarl-lineage plots and the paper's tables)."""


@dataclass(frozen=True)
class Interval:
    """A point estimate with a (lower, upper) confidence interval."""

    estimate: float
    lower: float
    upper: float


def mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and std (ddof=STD_DDOF) of a 1-D array, NaNs dropped; (nan, nan) if empty."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=STD_DDOF))


def sem(values: np.ndarray) -> float:
    """Standard error of the mean (sample std, ddof=1, over sqrt n); 0 for a single value."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size < 2:
        return 0.0
    return float(v.std(ddof=1) / np.sqrt(v.size))


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean over all entries: the mean of the middle 50% (scipy trim_mean, 25% each side)."""
    return float(sps.trim_mean(np.asarray(scores, dtype=float).ravel(), 0.25))


def optimality_gap(scores: np.ndarray, gamma: float = 1.0) -> float:
    """gamma - mean(min(score, gamma)): how far below the target gamma the runs fall (lower is better).

    Meaningful for normalised scores such as win rate (gamma = 1).
    """
    return float(gamma - np.minimum(np.asarray(scores, dtype=float), gamma).mean())


def _iqm_rows(draws: np.ndarray) -> np.ndarray:
    # draws [reps, R, K] -> [reps]
    return sps.trim_mean(draws.reshape(draws.shape[0], -1), 0.25, axis=1)


def _mean_rows(draws: np.ndarray) -> np.ndarray:
    return draws.reshape(draws.shape[0], -1).mean(axis=1)


def _gap_rows(draws: np.ndarray) -> np.ndarray:
    # gamma = 1: the aggregate is meant for win rates and other scores normalised to [0, 1]
    return 1.0 - np.minimum(draws.reshape(draws.shape[0], -1), 1.0).mean(axis=1)


AGGREGATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": _iqm_rows, "mean": _mean_rows, "optimality_gap": _gap_rows,
}
"""Name -> vectorised aggregate over bootstrap draws [reps, R, K] -> [reps]."""


def _as_matrix(scores: np.ndarray) -> np.ndarray:
    m = np.asarray(scores, dtype=float)
    if m.ndim == 1:
        m = m[:, None]  # one task
    if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
        raise ValueError(f"scores must be a non-empty [runs, tasks] matrix, got shape {m.shape}")
    return m


def stratified_draws(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap draws [reps, R, K]: for each task independently, R runs drawn with replacement."""
    m = _as_matrix(scores)
    r, k = m.shape
    idx = rng.integers(0, r, size=(reps, r, k))  # run index per (draw, slot, task)
    return m[idx, np.arange(k)[None, None, :]]


def model_draws(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap draws [reps, R, K]: R whole rows (models, each with all its task scores) with replacement."""
    m = _as_matrix(scores)
    idx = rng.integers(0, m.shape[0], size=(reps, m.shape[0]))
    return m[idx]


def draws_by_unit(scores: np.ndarray, reps: int, rng: np.random.Generator, unit: str) -> np.ndarray:
    if unit not in UNITS:
        raise ValueError(f"unit must be one of {UNITS}, got {unit!r}")
    return model_draws(scores, reps, rng) if unit == "model" else stratified_draws(scores, reps, rng)


def bootstrap_ci(
    scores: np.ndarray,
    aggregate: str = "iqm",
    *,
    unit: str = "model",
    reps: int = 50_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """Point estimate of `aggregate` over a [R, K] score matrix and its percentile-bootstrap CI, resampling
    `unit` (UNITS). reps=50_000 and the percentile method are rliable's `get_interval_estimates` defaults."""
    m = _as_matrix(scores)
    agg = AGGREGATES[aggregate]
    point = float(agg(m[None])[0])
    draws = draws_by_unit(m, reps, np.random.default_rng(seed), unit)
    values = agg(draws)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return Interval(point, float(lo), float(hi))


def stratified_bootstrap_ci(scores: np.ndarray, aggregate: str = "iqm", **kw: float) -> Interval:
    """`bootstrap_ci` with runs resampled within each task (rliable's stratified bootstrap)."""
    return bootstrap_ci(scores, aggregate, unit="task", **kw)


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # x [..., N, K], y [..., M, K] -> [...]: mean over tasks of P(X > Y) + 0.5 P(X = Y) within each task
    gt = (x[..., :, None, :] > y[..., None, :, :]).astype(float)
    eq = (x[..., :, None, :] == y[..., None, :, :]).astype(float)
    per_task = (gt + 0.5 * eq).mean(axis=(-3, -2))  # [..., K]
    return per_task.mean(axis=-1)


def probability_of_improvement(
    x: np.ndarray,
    y: np.ndarray,
    *,
    unit: str = "model",
    reps: int = 2_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """P(X > Y): per task the Mann-Whitney U of x's runs over y's runs divided by N*M, averaged over tasks.

    x [N, K] and y [M, K] share the K tasks (columns). The CI resamples x and y independently, each by
    `unit`: whole models (default), or within each task as rliable's `probability_of_improvement` interval.
    """
    xm, ym = _as_matrix(x), _as_matrix(y)
    if xm.shape[1] != ym.shape[1]:
        raise ValueError(f"x and y must have the same tasks (columns): {xm.shape[1]} vs {ym.shape[1]}")
    point = float(_poi(xm, ym))
    rng = np.random.default_rng(seed)
    xd = draws_by_unit(xm, reps, rng, unit)
    yd = draws_by_unit(ym, reps, rng, unit)
    # In chunks: the pairwise comparison of one chunk is [chunk, N, M, K], which at 50k reps and tens of
    # runs per method would otherwise take gigabytes.
    chunk = max(1, 2_000_000 // (xm.shape[0] * ym.shape[0] * xm.shape[1]))
    values = np.concatenate([_poi(xd[i:i + chunk], yd[i:i + chunk]) for i in range(0, reps, chunk)])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return Interval(point, float(lo), float(hi))


def permutation_p_value(x: np.ndarray, y: np.ndarray, *, max_exact: int = 20_000, seed: int = 0) -> float:
    """One-sided exact permutation p-value of P(X > Y) over model labels, in the direction "X better":
    every way of splitting the N + M model rows into groups of N and M (rows stay whole) gives a P(X > Y);
    p is the share of splits whose value is at least the observed one. The smallest p possible is
    1 / C(N+M, N) (0.014 at 4 vs 4, 0.067 at 2 vs 4). Beyond `max_exact` splits, the observed split plus
    that many random ones estimate it."""
    xm, ym = _as_matrix(x), _as_matrix(y)
    if xm.shape[1] != ym.shape[1]:
        raise ValueError(f"x and y must have the same tasks (columns): {xm.shape[1]} vs {ym.shape[1]}")
    pooled = np.concatenate([xm, ym])
    n, total = xm.shape[0], pooled.shape[0]
    observed = float(_poi(xm, ym))
    if math.comb(total, n) <= max_exact:
        splits = [list(c) for c in itertools.combinations(range(total), n)]
    else:
        rng = np.random.default_rng(seed)
        splits = [list(range(n))] + [list(rng.permutation(total)[:n]) for _ in range(max_exact)]
    hits = 0
    for chosen in splits:
        rest = np.setdiff1d(np.arange(total), chosen)
        # a small tolerance: splits that tie the observed value must count, whatever the float rounding
        hits += float(_poi(pooled[chosen], pooled[rest])) >= observed - 1e-12
    return hits / len(splits)


def bootstrap_mean_ci(
    values: np.ndarray, *, reps: int = 2_000, confidence: float = 0.95, seed: int = 0
) -> np.ndarray:
    """Percentile bootstrap CI of the mean over runs, per column: values [R, P] -> [2, P] (lower, upper).

    Used for learning-curve bands (P = evaluation points); one run gives a zero-width band.
    """
    v = _as_matrix(values)
    draws = stratified_draws(v, reps, np.random.default_rng(seed)).mean(axis=1)  # [reps, P]
    alpha = (1.0 - confidence) / 2.0
    return np.quantile(draws, [alpha, 1.0 - alpha], axis=0)
