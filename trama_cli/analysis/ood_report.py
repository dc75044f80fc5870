"""Everything `trama ood-eval` and `trama table ood` write from per-episode eval rows (and, for `table ood`,
the rows runs saved earlier: `saved_eval_rows`).

Outputs in one folder:
    ood_episodes.csv                      the per-episode rows of every model (identity columns added)
    ood_models.csv                        one row per (label, run_id, task): the per-model means
    ood_return.{csv,md,tex}               the paper's return table (mean ± std across models, * = best)
    ood_win_rate.{csv,md,tex}             the paper's win-rate table
    ood_iqm_return.{csv,md,tex}           IQM over models x tasks with a 95% CI resampling whole models
    ood_normalised_return.{csv,md,tex}    IQM and mean of the return normalised per task by its largest
                                          possible return, with their CIs
    ood_poi_return.{csv,md,tex}           probability of improvement between methods
    ood_poi_p_return.{csv,md,tex}         its exact permutation p-values over model labels
    ood_intervals.csv                     every IQM / mean / P(X>Y) interval and p-value: return, normalised
                                          return and win rate
    ood_combinations.{csv,md,tex}         return per unit combination within each task (rows carry task_label)
    class_input_paired.{csv,md,tex}       TRAMA's class-input controls minus pi_zeta's class, per model, on the
                                          same episodes (analysis/class_input.py), and its _intervals.csv
    ood_confidence.{csv,md,tex} + .png    TRAMA only: predictor confidence and flagged-OOD share, box plot
    ood_confidence_episodes.csv           the per-episode values behind the box plot
    forced_class_*                        with `--class-input fixed` rows: the forced-class matrix
                                          (analysis/forced_class.py); those rows are no column of the tables
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from trama_cli.analysis import class_input, figures, ood
from trama_cli.analysis.outputs import write_csv_atomic
from trama_cli.analysis.specs import table_order
from trama_cli.analysis.tables import write_table

if TYPE_CHECKING:
    from trama_cli.analysis.runs_index import Run


def saved_eval_rows(runs: Sequence[Run], pattern: str) -> tuple[pd.DataFrame, list[str]]:
    """The per-episode rows the runs saved under eval/<pattern> (`trama table ood`), each labelled by
    today's config grouping whatever ood-eval wrote then, and the group names in order."""
    from trama_cli.analysis.runs_index import eval_labels, model_groups, read_eval, table_labels

    group_of = model_groups(runs)
    frames = []
    for run in runs:
        rows = read_eval(run, pattern)
        rows = rows.assign(label=eval_labels(rows, group_of[run.path]))
        if "run_id" not in rows.columns:
            rows = rows.assign(run_id=run.key)
        frames.append(rows)
    episodes = pd.concat(frames, ignore_index=True)
    # ablated-class-input labels appear when --eval-glob reads their rows
    return episodes, table_labels(list(group_of.values()), set(episodes["label"]))


def task_order(episodes: pd.DataFrame, id_tasks: set[str], wanted: Sequence[str] | None = None) -> list[str]:
    """Rows of the tables: the task SPEC `wanted` in specs.table_order's order (those present), else own
    tasks first then the rest sorted."""
    present = list(dict.fromkeys(episodes["task"].astype(str)))
    if wanted:
        return [t for t in table_order(list(wanted), id_tasks) if t in present]
    return sorted(t for t in present if t in id_tasks) + sorted(t for t in present if t not in id_tasks)


def write_ood_report(episodes: pd.DataFrame, out_dir: Path, *, tasks: Sequence[str], labels: Sequence[str],
                     id_tasks: set[str], threshold: float = ood.DEFAULT_OOD_THRESHOLD, pdf: bool = False,
                     reps: int = 50_000, seed: int = 0) -> list[Path]:
    """Write the files listed in the module docstring; returns their paths."""
    from trama_cli.analysis.forced_class import write_forced_class_report

    forced = write_forced_class_report(episodes, out_dir, pdf=pdf)
    episodes = episodes[episodes["label"].isin(labels)]  # forced-class rows have their own report
    models = ood.per_model(episodes, threshold)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for name, df in (("ood_episodes", episodes), ("ood_models", models)):
        write_csv_atomic(out_dir / f"{name}.csv", df)
        paths.append(out_dir / f"{name}.csv")
    for stem, table in ood.ood_tables(models, tasks, labels, id_tasks).items():
        paths += write_table(table, out_dir, stem)
    intervals = []
    for value, aggregates in (("return_mean", ("iqm",)), ("return_normalised", ("iqm", "mean")),
                              ("win_rate", ("iqm",))):
        agg_t, poi_t, p_t, frame = ood.robust_summary(models, tasks, labels, value=value, aggregates=aggregates,
                                                      reps=reps, seed=seed)
        intervals.append(frame)
        if value == "return_mean":  # the paper's point: compare on return (win rate hides near-wins)
            paths += write_table(agg_t, out_dir, "ood_iqm_return")
            paths += write_table(poi_t, out_dir, "ood_poi_return")  # P(X>Y) is the same on normalised returns
            paths += write_table(p_t, out_dir, "ood_poi_p_return")
        elif value == "return_normalised":
            paths += write_table(agg_t, out_dir, "ood_normalised_return")
    write_csv_atomic(out_dir / "ood_intervals.csv", pd.concat(intervals, ignore_index=True))
    paths.append(out_dir / "ood_intervals.csv")
    paired = class_input.paired_class_input(episodes, reps=min(reps, 20_000), seed=seed)
    if paired is not None:
        paths += write_table(paired[0], out_dir, "class_input_paired")
        write_csv_atomic(out_dir / "class_input_paired_intervals.csv", paired[1])
        paths.append(out_dir / "class_input_paired_intervals.csv")
    combos = ood.combination_table(episodes, tasks, labels, id_tasks)
    if combos is not None:
        paths += write_table(combos, out_dir, "ood_combinations")
    conf = ood.confidence_table(models, tasks, id_tasks, threshold)
    if conf is not None:
        paths += write_table(conf, out_dir, "ood_confidence")
        paths += _confidence_boxplot(episodes, out_dir, tasks, id_tasks, threshold, pdf)
    return paths + forced


def _confidence_boxplot(episodes: pd.DataFrame, out_dir: Path, tasks: Sequence[str], id_tasks: set[str],
                        threshold: float, pdf: bool) -> list[Path]:
    """Box plot of per-episode predictor confidence per task (per TRAMA label if several)."""
    rows = episodes[episodes["pred_confidence"].notna()] if "pred_confidence" in episodes else episodes.iloc[0:0]
    labels = list(dict.fromkeys(rows["label"]))
    groups: dict[str, np.ndarray] = {}
    for task in tasks:
        for lab in labels:
            vals = rows.loc[(rows["task"] == task) & (rows["label"] == lab), "pred_confidence"].to_numpy(float)
            if vals.size:
                name = ood.row_name(task, id_tasks)
                groups[name if len(labels) == 1 else f"{name}\n{lab}"] = vals
    keep = ["label", "run_id", "task", "episode", "pred_confidence"]
    csv = rows[[c for c in keep if c in rows.columns]].assign(flagged_ood=rows["pred_confidence"] < threshold)
    fig = figures.boxplot_figure(
        groups, title="Predictor confidence per episode (share of agent-steps on the majority class)",
        ylabel="confidence", threshold=threshold,
    )
    write_csv_atomic(out_dir / "ood_confidence_episodes.csv", csv)
    return [figures.save(fig, out_dir, "ood_confidence", pdf=pdf), out_dir / "ood_confidence_episodes.csv"]
