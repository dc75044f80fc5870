"""The `trama plot` kinds over training runs: each writes one figure plus the CSV behind it.

Every function takes already-found runs, reads what it needs, raises UserError before writing if a run
lacks the needed metric, and returns the paths it wrote.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from trama_cli import schema
from trama_cli.analysis import curves, figures
from trama_cli.analysis.outputs import write_csv_atomic
from trama_cli.analysis.runs_index import (
    Run,
    config_groups,
    length_warning,
    metric_series,
    read_metrics,
    trama_runs,
    warn,
)
from trama_cli.errors import UserError


def _series_by_group(groups: dict[tuple[str, str], list[Run]], keys: Sequence[str], optional: Sequence[str] = ()
                     ) -> dict[str, dict[tuple[str, str], list[pd.Series]]]:
    """key -> (task, group name) -> one series per run that logged it. A run lacking a key fails with
    UserError (checked for all before any output), unless the key is in `optional`: then the run is left
    out of that key's groups. Warns when a group pools runs of very different length."""
    out: dict[str, dict[tuple[str, str], list[pd.Series]]] = {key: {} for key in keys}
    for (task, name), members in groups.items():
        metrics = {r.path: read_metrics(r) for r in members}
        for key in keys:
            having = [r for r in members if key not in optional or (metrics[r.path]["key"] == key).any()]
            if having:
                out[key][(task, name)] = [metric_series(r, key, metrics[r.path]) for r in having]
        length_warning(task, name, {r.run_id: int(metrics[r.path]["t_env"].max()) for r in members
                                    if not metrics[r.path].empty})
    return out


Panel = tuple[str, str, dict[str, curves.Curve]]


def _curves_grid(runs: Sequence[Run], keys: Sequence[tuple[str, str, str]], band: str, seed: int,
                 optional: Sequence[str] = (), smooth: int = 1) -> tuple[list[list[Panel]], pd.DataFrame]:
    """A grid of aggregate-curve panels, a row per task and a column per (metric key, title, y label),
    and the CSV rows behind it (columns: task, label, key, t_env, mean, lower, upper, n_runs, band).
    A key in `optional` that no run of a task logged gets no panel in that task's row."""
    tasks = list(dict.fromkeys(r.task for r in runs))
    by_key = _series_by_group(config_groups(runs), [key for key, _, _ in keys], optional)  # reads all first
    keys = [k for k in keys if by_key[k[0]]]
    grid, frames = [], []
    for task in tasks:
        row = []
        for key, title, ylabel in keys:
            group_curves: dict[str, curves.Curve] = {}
            for (t, name), series in by_key[key].items():
                if t == task:
                    c = curves.aggregate(series, band, seed=seed, smooth=smooth)
                    group_curves[name] = c
                    frames.append(curves.curve_frame(c, task=task, label=name, key=key))
            if group_curves or key not in optional:
                row.append((f"{title} ({task})" if len(tasks) > 1 else title, ylabel, group_curves))
        grid.append(row)
    return grid, pd.concat(frames, ignore_index=True)


def learning_curves(runs: Sequence[Run], out_dir: Path, *, band: str = "std", pdf: bool = False, smooth: int = 1,
                    seed: int = 0) -> list[Path]:
    """Test return and win rate vs t_env per label, mean over seeds with the chosen band."""
    keys = [(schema.TEST_RETURN_MEAN, "Test return", "return"), (schema.TEST_WON_MEAN, "Test win rate", "win rate")]
    grid, frame = _curves_grid(runs, keys, band, seed, smooth=smooth)
    fig = figures.curves_figure(grid)
    return [figures.save(fig, out_dir, "learning_curves", pdf=pdf), _csv(out_dir, "learning_curves", frame)]


def ablation(runs: Sequence[Run], out_dir: Path, *, band: str = "std", pdf: bool = False, smooth: int = 1,
             seed: int = 0) -> list[Path]:
    """Mean test-return curves of ablation variants (labels) on one task."""
    tasks = sorted({r.task for r in runs})
    if len(tasks) != 1:
        raise UserError(f"an ablation plot compares variants on one task, got runs of {', '.join(tasks)}; pass runs of one task")
    grid, frame = _curves_grid(runs, [(schema.TEST_RETURN_MEAN, f"Ablation on {tasks[0]}", "mean test return")],
                                   band, seed, smooth=smooth)
    fig = figures.curves_figure(grid)
    return [figures.save(fig, out_dir, "ablation", pdf=pdf), _csv(out_dir, "ablation", frame)]


def clustering(runs: Sequence[Run], out_dir: Path, *, band: str = "std", pdf: bool = False, smooth: int = 1,
               seed: int = 0) -> list[Path]:
    """Preserved-label ratio, classifier loss and cluster ARI against the true unit combinations over training,
    labels side by side (e.g. trama vs trama+no-init).

    Every run must have clustered (a classifier loss is logged at each accepted clustering). The preserved
    ratio compares a clustering with the one before, so a run that clustered once has none: it is left out
    of that panel (one warning), and the panel is left out when no run has clustered twice. The ARI panel
    needs tasks whose episodes carry a unit combination (every multi-task problem); a run without it is
    left out of that panel.
    """
    runs = trama_runs(runs, "the clustering plot")
    logged = {r.path: set(read_metrics(r)["key"]) for r in runs}
    for run in runs:
        if schema.CLUSTER_CLASSIFIER_LOSS not in logged[run.path]:
            raise UserError(
                f"run {run.path} never clustered (no '{schema.CLUSTER_CLASSIFIER_LOSS}' in metrics.csv): clustering "
                "starts at trama.cluster_start_t_env; train longer or lower it, e.g. --set trama.cluster_start_t_env=0 "
                "--set trama.cluster_min_samples=64")
    once = [r.run_id for r in runs if schema.CLUSTER_PRESERVED not in logged[r.path]]
    if once:
        what = "left out of the panel" if len(once) < len(runs) else "no preserved-label panel"
        warn(f"{len(once)} of {len(runs)} runs clustered only once, so they have no preserved-label ratio (it "
             f"compares two clusterings): {what} ({', '.join(once)})")
    keys = [(schema.CLUSTER_PRESERVED, "Preserved label ratio", "ratio"),
            (schema.CLUSTER_CLASSIFIER_LOSS, "Classifier loss", "cross-entropy"),
            (schema.CLUSTER_ARI, "Cluster ARI vs unit combination", "ARI")]
    grid, frame = _curves_grid(runs, keys, band, seed, optional=[schema.CLUSTER_PRESERVED, schema.CLUSTER_ARI],
                               smooth=smooth)
    fig = figures.curves_figure(grid)
    return [figures.save(fig, out_dir, "clustering", pdf=pdf), _csv(out_dir, "clustering", frame)]


def task_returns(runs: Sequence[Run], out_dir: Path, *, band: str = "std", pdf: bool = False, smooth: int = 1,
                 seed: int = 0) -> list[Path]:
    """Test return per unit combination of each training task vs t_env, per label: which of a multi-task
    problem's tasks a method has learned and which it has not (a row of panels per training task)."""
    prefix = schema.TEST_RETURN_MEAN + "/"
    combos = list(dict.fromkeys(
        k for r in runs for k in read_metrics(r)["key"].drop_duplicates() if str(k).startswith(prefix)))
    if not combos:
        raise UserError(f"no run logged a per-task test return ('{prefix}<units>' in metrics.csv); the task-returns "
                        "plot needs runs of multi-task problems")
    keys = [(k, f"Test return: {k[len(prefix):]}", "return") for k in combos]
    grid, frame = _curves_grid(runs, keys, band, seed, optional=combos, smooth=smooth)
    fig = figures.curves_figure(grid)
    return [figures.save(fig, out_dir, "task_returns", pdf=pdf), _csv(out_dir, "task_returns", frame)]


def cumulative_return_frame(runs: Sequence[Run], *, max_return: float | None = None) -> pd.DataFrame:
    """Normalised cumulative return per (task, config group): area under the mean test-return curve over
    t_env / (max return x t_env span). max_return None = derived per task (analysis.max_return).
    TRAMA groups always name their n_cl (the paper's panel compares n_cl values)."""
    from trama_cli.analysis.max_return import task_max_return

    groups = config_groups(runs)
    series_of = _series_by_group(groups, [schema.TEST_RETURN_MEAN])[schema.TEST_RETURN_MEAN]
    records = []
    for (task, name), series in series_of.items():
        first = groups[(task, name)][0]
        n_cl = first.n_cl
        norm = float(max_return) if max_return is not None else task_max_return(task)
        source = "--max-return" if max_return is not None else "derived from the task's reward mode and enemy teams"
        t, v = curves.align(series)
        mean = v.mean(axis=0)
        records.append({
            "task": task, "label": first.label, "n_cl": n_cl,
            "group": name if n_cl is None or f"n_cl={n_cl}" in name.split() else f"{name} n_cl={n_cl}",
            "n_runs": len(series), "t_start": int(t[0]), "t_end": int(t[-1]),
            "cumulative_return": float(np.trapezoid(mean, t)),
            "cumulative_return_norm": curves.cumulative_return(t, mean, norm),
            "max_return": norm, "max_return_source": source,
        })
    return pd.DataFrame.from_records(records)


def cumulative_return(runs: Sequence[Run], out_dir: Path, *, max_return: float | None = None,
                      pdf: bool = False) -> list[Path]:
    df = cumulative_return_frame(runs, max_return=max_return)
    fig = figures.cumulative_return_figure(df)
    return [figures.save(fig, out_dir, "cumulative_return", pdf=pdf), _csv(out_dir, "cumulative_return", df)]


def _csv(out_dir: Path, stem: str, df: pd.DataFrame) -> Path:
    path = out_dir / f"{stem}.csv"
    write_csv_atomic(path, df)
    return path
