"""Training curves across seeds: align runs on t_env, aggregate with a stated band, cumulative return.

Runs of one group rarely log at identical t_env (batched envs finish episodes at different steps), so
each run is linearly interpolated onto the union of logged t_env inside the range all runs cover; where
they do log at the same t_env this is exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from trama_cli.analysis import stats
from trama_cli.analysis.choices import BANDS
from trama_cli.errors import UserError


@dataclass(frozen=True)
class Curve:
    """A group's aggregate curve: t_env [P], mean/lower/upper [P], from n_runs runs."""

    t_env: np.ndarray
    mean: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n_runs: int
    band: str
    smooth: int = 1  # centred moving average over this many logged points of each run, before the mean


def align(series: Sequence[pd.Series]) -> tuple[np.ndarray, np.ndarray]:
    """Runs' (t_env -> value) series -> t [P] and values [R, P] on the shared t_env range."""
    if not series:
        raise ValueError("align needs at least one series")
    start = max(int(s.index.min()) for s in series)
    end = min(int(s.index.max()) for s in series)
    if start > end:
        raise UserError("the runs' logged t_env ranges do not overlap; compare runs trained over the same steps")
    grid = np.unique(np.concatenate([s.index.to_numpy() for s in series]))
    grid = grid[(grid >= start) & (grid <= end)]
    values = np.stack([np.interp(grid, s.index.to_numpy(dtype=float), s.to_numpy(dtype=float)) for s in series])
    return grid.astype(np.int64), values


def smoothed(series: pd.Series, window: int) -> pd.Series:
    """A run's (t_env -> value) series as the centred moving average over `window` consecutive logged points
    (fewer at the ends); window 1 returns it unchanged. Centred, so a curve is not shifted to later t_env."""
    if window < 1 or window % 2 == 0:
        raise UserError(f"the smoothing window must be an odd number of tests, so that it is centred (got {window})")
    return series if window == 1 else series.rolling(window, center=True, min_periods=1).mean()


def aggregate(series: Sequence[pd.Series], band: str = "std", *, seed: int = 0, smooth: int = 1) -> Curve:
    """Mean over runs with a band: std (ddof=stats.STD_DDOF), sem, or 95% percentile bootstrap CI (none, NaN
    bounds, below stats.MIN_MODELS_FOR_CI runs); each run first smoothed over `smooth` logged points (1 = not at
    all)."""
    if band not in BANDS:
        raise UserError(f"unknown band {band!r}; choose one of {', '.join(BANDS)}")
    t, v = align([smoothed(s, smooth) for s in series])  # v [R, P]
    mean = v.mean(axis=0)
    if band == "std":
        spread = v.std(axis=0, ddof=stats.STD_DDOF)
        lower, upper = mean - spread, mean + spread
    elif band == "sem":
        spread = v.std(axis=0, ddof=1) / np.sqrt(v.shape[0]) if v.shape[0] > 1 else np.zeros_like(mean)
        lower, upper = mean - spread, mean + spread
    elif v.shape[0] >= stats.MIN_MODELS_FOR_CI:
        lower, upper = stats.bootstrap_mean_ci(v, seed=seed)
    else:  # too few runs for a CI (analysis/stats.py): the mean alone, no band
        lower, upper = np.full_like(mean, np.nan), np.full_like(mean, np.nan)
    return Curve(t, mean, lower, upper, v.shape[0], band, smooth)


def curve_frame(curve: Curve, **labels: object) -> pd.DataFrame:
    """The CSV rows behind a plotted curve: label columns, then t_env, mean, lower, upper, n_runs, band, and
    smooth (the moving-average window, 1 = raw)."""
    df = pd.DataFrame(
        {"t_env": curve.t_env, "mean": curve.mean, "lower": curve.lower, "upper": curve.upper}
    )
    df["n_runs"] = curve.n_runs
    df["band"] = BANDS[curve.band]
    df["smooth"] = curve.smooth
    for i, (k, v) in enumerate(labels.items()):
        df.insert(i, k, v)
    return df


def cumulative_return(t_env: np.ndarray, mean_return: np.ndarray, max_return: float) -> float:
    """The paper's normalised cumulative return: area under the mean test-return curve over t_env,
    divided by its possible maximum (max_return x the t_env span). 1.0 = a perfect win from the start.
    """
    t = np.asarray(t_env, dtype=float)
    if t.size < 2 or t[-1] <= t[0]:
        raise UserError("the cumulative return needs at least two logged test points; train longer or log tests more often")
    if not max_return > 0:
        raise UserError(f"the maximum return must be positive (got {max_return}); pass --max-return")
    area = float(np.trapezoid(np.asarray(mean_return, dtype=float), t))
    return area / (max_return * (t[-1] - t[0]))


def nearest_logged(series: pd.Series, t_target: int) -> int:
    """The logged t_env closest to t_target (ties: the earlier one)."""
    idx = series.index.to_numpy()
    return int(idx[np.argmin(np.abs(idx - t_target))])
