"""Matplotlib figures for `trama plot` and `trama ood-eval`.

Figures are built as bare `matplotlib.figure.Figure` objects (no pyplot), so they render with the Agg
canvas, need no display and leave no global state behind between commands or tests.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from trama_cli.analysis.curves import BANDS, Curve
from trama_cli.analysis.outputs import save_figure_atomic
from trama_cli.analysis.step_labels import step_tick


def save(fig: Figure, out_dir: Path, stem: str, *, pdf: bool = False) -> Path:
    """Write <stem>.png (or .pdf) into out_dir atomically; return its path."""
    path = out_dir / f"{stem}.{'pdf' if pdf else 'png'}"
    save_figure_atomic(fig, path)
    return path


# The methods and the released preset keep one colour in every figure, whichever of them a figure shows, so
# figures of one results folder read together; other groups (ablations, config splits) take the colours left.
def fixed_colours() -> dict[str, str]:
    """Each registered method's colour (trama_cli/methods/), and the two `released` labels the results show."""
    from trama_cli.methods import entries

    colours = {name: e.colour for name, e in entries().items() if e.colour is not None}
    return {**colours, "trama-released": "C2", "qplex-released": "C7"}


def label_colours(names: Sequence[str]) -> dict[str, str]:
    """Matplotlib colour per group name: the fixed one of a plain method label, else the next unused."""
    fixed = fixed_colours()
    colour = {n: fixed[n] for n in names if n in fixed}
    free = [f"C{i}" for i in range(10) if f"C{i}" not in colour.values()] or [f"C{i}" for i in range(10)]
    for i, n in enumerate(n for n in names if n not in colour):
        colour[n] = free[i % len(free)]
    return colour


def curves_figure(
    grid: Sequence[Sequence[tuple[str, str, Mapping[str, Curve]]]], *, xlabel: str = "t_env", title: str = ""
) -> Figure:
    """A grid of panels (rows of (panel title, y label, {legend label: curve})), shaded bands, and one
    legend under the panels naming the band: group names are long (config differences), and one colour
    per name across panels lets a single legend serve them all."""
    n_rows, n_cols = len(grid), max(len(r) for r in grid)
    names = list(dict.fromkeys(name for panels in grid for _, _, curves in panels for name in curves))
    colour = label_colours(names)
    n_runs: dict[str, set[int]] = {name: set() for name in names}
    band_names: set[str] = set()
    ncol = min(len(names), 2 if n_cols == 1 else 3) or 1
    legend_in = 0.25 + 0.22 * -(-len(names) // ncol)
    height = 3.8 * n_rows + legend_in
    fig = Figure(figsize=(max(5.0 * n_cols, 7.0), height))
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for row, panels in enumerate(grid):
        for ax, (panel_title, ylabel, curves) in zip(axes[row], panels, strict=False):
            for name, c in curves.items():
                ax.plot(c.t_env, c.mean, color=colour[name])
                ax.fill_between(c.t_env, c.lower, c.upper, color=colour[name], alpha=0.2, linewidth=0)
                n_runs[name].add(c.n_runs)
                band_names.add(BANDS[c.band] + (f", each run's moving average over {c.smooth} points" if c.smooth > 1 else ""))
            ax.set_title(panel_title)
            ax.set_xlabel(xlabel)
            if xlabel == "t_env":
                ax.xaxis.set_major_formatter(FuncFormatter(step_tick))
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        for ax in axes[row][len(panels):]:  # rows of different widths (e.g. tasks with fewer unit combinations)
            ax.set_visible(False)
    if names:
        handles = [Line2D([], [], color=colour[n]) for n in names]
        labels = [f"{n} (n={min(n_runs[n])}{'' if len(n_runs[n]) == 1 else f'-{max(n_runs[n])}'})" for n in names]
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, title_fontsize=8,
                   title="; ".join(sorted(band_names)), frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0.0, legend_in / height, 1.0, 1.0))
    return fig


def cumulative_return_figure(df: pd.DataFrame) -> Figure:
    """Normalised cumulative return. When a label was trained at several n_cl, the paper's panel (d):
    lines over n_cl per (task, label), methods without n_cl as dashed horizontal references; otherwise
    bars per group, one colour per task.

    df columns: task, label, n_cl, group, cumulative_return_norm (group = "label" or "label n_cl=K").
    """
    fig = Figure(figsize=(max(4.5, 1.0 + 0.9 * df["group"].nunique()), 3.8))
    ax = fig.subplots()
    tasks = list(dict.fromkeys(df["task"]))
    with_ncl = df[df["n_cl"].notna()]
    sweep = bool(len(with_ncl)) and int(with_ncl.groupby(["task", "label"])["n_cl"].nunique().max()) > 1
    if sweep:
        for (task, label), sub in with_ncl.groupby(["task", "label"], sort=False):
            sub = sub.sort_values("n_cl")
            ax.plot(sub["n_cl"], sub["cumulative_return_norm"], marker="o", label=f"{label} ({task})")
        for _, row in df[df["n_cl"].isna()].iterrows():
            ax.axhline(row["cumulative_return_norm"], linestyle="--", linewidth=1, color="grey")
            ax.annotate(f"{row['group']} ({row['task']})", (0.01, row["cumulative_return_norm"]),
                        xycoords=("axes fraction", "data"), fontsize=7, va="bottom")
        ticks = sorted({int(n) for n in with_ncl["n_cl"]})
        ax.set_xscale("log", base=2)
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.set_xlabel("n_cl")
    else:
        groups = list(dict.fromkeys(df["group"]))
        width = 0.8 / len(tasks)
        x = np.arange(len(groups))
        for i, task in enumerate(tasks):
            sub = df[df["task"] == task].set_index("group")
            heights = [float(sub.loc[g, "cumulative_return_norm"]) if g in sub.index else np.nan for g in groups]
            ax.bar(x + (i - (len(tasks) - 1) / 2) * width, heights, width=width, label=task)
        ax.set_xticks(x, groups, rotation=30, ha="right")
    ax.set_ylabel("normalised cumulative return")
    ax.set_ylim(bottom=min(0.0, float(np.nanmin(df["cumulative_return_norm"]))))
    ax.set_title("Cumulative return / (max return x t_env span)", fontsize=10)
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


def embedding_figure(xy: np.ndarray, t: np.ndarray, labels: np.ndarray, codebook_xy: np.ndarray, *,
                     title: str = "") -> Figure:
    """The paper's Figure-4 view: 2-D points of states [N, 2] coloured by timestep t [N] (left) and by class
    label [N] (right), the codebook vectors [C, 2] in grey behind them in both panels."""
    fig = Figure(figsize=(11.0, 4.8))
    by_time, by_class = fig.subplots(1, 2)
    for ax in (by_time, by_class):
        ax.scatter(codebook_xy[:, 0], codebook_xy[:, 1], s=14, color="0.6", alpha=0.6, label="codebook vectors")
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
    points = by_time.scatter(xy[:, 0], xy[:, 1], s=4, c=t, cmap="rainbow")
    fig.colorbar(points, ax=by_time, label="timestep")
    by_time.set_title("latent x of each state, by timestep", fontsize=10)
    palette = matplotlib.colormaps["tab10"]
    for lab in np.unique(labels):
        sel = labels == lab
        by_class.scatter(xy[sel, 0], xy[sel, 1], s=4, color=palette(int(lab) % 10), label=f"class {lab}")
    by_class.set_title("by the episode's trajectory class", fontsize=10)
    by_class.legend(markerscale=3, fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
