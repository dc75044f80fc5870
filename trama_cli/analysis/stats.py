"""Evaluation statistics: the paper's mean ± std, plus the rliable-style robust aggregates.

Scores for the robust aggregates are `[R, K]` matrices: R independent runs (seeds/models) by K tasks.
Following Agarwal et al. (2021), tasks are strata: a bootstrap draw resamples runs with replacement
*within each task*, and the aggregate is computed over the pooled `[R, K]` draw. rliable itself is not
usable with pandas 3 (spec/ecosystem.md §5), so this is numpy/scipy; every draw comes from one seeded
`np.random.Generator`, so CIs are reproducible.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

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


def stratified_bootstrap_ci(
    scores: np.ndarray,
    aggregate: str = "iqm",
    *,
    reps: int = 50_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """Point estimate of `aggregate` over a [R, K] score matrix and its percentile stratified-bootstrap CI.

    reps=50_000 and the percentile method are rliable's `get_interval_estimates` defaults.
    """
    m = _as_matrix(scores)
    agg = AGGREGATES[aggregate]
    point = float(agg(m[None])[0])
    draws = stratified_draws(m, reps, np.random.default_rng(seed))
    values = agg(draws)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return Interval(point, float(lo), float(hi))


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
    reps: int = 2_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """P(X > Y): per task the Mann-Whitney U of x's runs over y's runs divided by N*M, averaged over tasks.

    x [N, K] and y [M, K] share the K tasks (columns). The CI resamples x and y independently, each
    stratified by task, as rliable's `probability_of_improvement` interval.
    """
    xm, ym = _as_matrix(x), _as_matrix(y)
    if xm.shape[1] != ym.shape[1]:
        raise ValueError(f"x and y must have the same tasks (columns): {xm.shape[1]} vs {ym.shape[1]}")
    point = float(_poi(xm, ym))
    rng = np.random.default_rng(seed)
    xd = stratified_draws(xm, reps, rng)
    yd = stratified_draws(ym, reps, rng)
    # In chunks: the pairwise comparison of one chunk is [chunk, N, M, K], which at 50k reps and tens of
    # runs per method would otherwise take gigabytes.
    chunk = max(1, 2_000_000 // (xm.shape[0] * ym.shape[0] * xm.shape[1]))
    values = np.concatenate([_poi(xd[i:i + chunk], yd[i:i + chunk]) for i in range(0, reps, chunk)])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return Interval(point, float(lo), float(hi))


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
