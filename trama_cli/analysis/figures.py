"""Matplotlib figures for `trama plot` and `trama ood-eval`.

Figures are built as bare `matplotlib.figure.Figure` objects (no pyplot), so they render with the Agg
canvas, need no display and leave no global state behind between commands or tests.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from trama_cli.analysis.curves import BANDS, Curve
from trama_cli.analysis.outputs import save_figure_atomic


def save(fig: Figure, out_dir: Path, stem: str, *, pdf: bool = False) -> Path:
    """Write <stem>.png (or .pdf) into out_dir atomically; return its path."""
    path = out_dir / f"{stem}.{'pdf' if pdf else 'png'}"
    save_figure_atomic(fig, path)
    return path


def curves_figure(
    panels: Sequence[tuple[str, str, Mapping[str, Curve]]], *, xlabel: str = "t_env", title: str = ""
) -> Figure:
    """One panel per (panel title, y label, {legend label: curve}); shaded band, legend naming the band."""
    fig = Figure(figsize=(5.0 * len(panels), 3.8))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (panel_title, ylabel, curves) in zip(axes, panels, strict=True):
        band_names = set()
        for name, c in curves.items():
            (line,) = ax.plot(c.t_env, c.mean, label=f"{name} (n={c.n_runs})")
            ax.fill_between(c.t_env, c.lower, c.upper, color=line.get_color(), alpha=0.2, linewidth=0)
            band_names.add(BANDS[c.band])
        ax.set_title(panel_title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(title="; ".join(sorted(band_names)), fontsize=8, title_fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def cumulative_return_figure(df: pd.DataFrame) -> Figure:
    """Panel (d) of the parametric study: normalised cumulative return per group, one series per task.

    df columns: task, group, cumulative_return_norm (groups are "label" or "label n_cl=K").
    """
    fig = Figure(figsize=(max(4.5, 1.0 + 0.9 * df["group"].nunique()), 3.8))
    ax = fig.subplots()
    groups = list(dict.fromkeys(df["group"]))
    tasks = list(dict.fromkeys(df["task"]))
    width = 0.8 / len(tasks)
    x = np.arange(len(groups))
    for i, task in enumerate(tasks):
        sub = df[df["task"] == task].set_index("group")
        heights = [float(sub.loc[g, "cumulative_return_norm"]) if g in sub.index else np.nan for g in groups]
        ax.bar(x + (i - (len(tasks) - 1) / 2) * width, heights, width=width, label=task)
    ax.set_xticks(x, groups, rotation=30, ha="right")
    ax.set_ylabel("normalised cumulative return")
    ax.set_ylim(bottom=min(0.0, float(np.nanmin(df["cumulative_return_norm"]))))
    ax.set_title("Cumulative return / (max return x t_env span)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def heatmap_figure(matrix: pd.DataFrame, *, title: str, xlabel: str, ylabel: str, vmin: float = 0.0,
                   vmax: float = 1.0) -> Figure:
    """Annotated heatmap of a (rows x columns) numeric frame."""
    fig = Figure(figsize=(1.6 + 1.2 * matrix.shape[1], 1.2 + 0.5 * matrix.shape[0]))
    ax = fig.subplots()
    values = matrix.to_numpy(dtype=float)
    im = ax.imshow(values, vmin=vmin, vmax=vmax, cmap="viridis", aspect="auto")
    ax.set_xticks(range(matrix.shape[1]), [str(c) for c in matrix.columns])
    ax.set_yticks(range(matrix.shape[0]), [str(r) for r in matrix.index])
    for (i, j), v in np.ndenumerate(values):
        if not np.isnan(v):
            ax.text(j, i, f"{v:.3f}", ha="center", va="center", color="white" if v < (vmin + vmax) / 2 else "black",
                    fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    return fig


def boxplot_figure(groups: Mapping[str, np.ndarray], *, title: str, ylabel: str,
                   threshold: float | None = None) -> Figure:
    """Box plots (Q1..Q3 box, median line) of per-episode values, one box per group; optional threshold line."""
    fig = Figure(figsize=(max(4.5, 1.0 + 0.9 * len(groups)), 3.8))
    ax = fig.subplots()
    names = list(groups)
    ax.boxplot([np.asarray(groups[n], dtype=float) for n in names], medianprops={"color": "gold"})
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
    if threshold is not None:
        ax.axhline(threshold, color="red", linestyle="--", linewidth=1, label=f"OOD threshold {threshold:g}")
        ax.legend(fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0.0, 1.05)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def embedding_figure(xy: np.ndarray, labels: np.ndarray, *, codebook_xy: np.ndarray | None = None,
                     title: str = "") -> Figure:
    """2-D embedding points [N, 2] coloured by class label; codebook vectors [C, 2] in grey behind them."""
    fig = Figure(figsize=(5.0, 4.5))
    ax = fig.subplots()
    if codebook_xy is not None and len(codebook_xy):
        ax.scatter(codebook_xy[:, 0], codebook_xy[:, 1], s=6, color="lightgrey", label="codebook")
    for lab in np.unique(labels):
        pts = xy[labels == lab]
        ax.scatter(pts[:, 0], pts[:, 1], s=10, label=f"class {lab}")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, markerscale=1.5)
    fig.tight_layout()
    return fig
