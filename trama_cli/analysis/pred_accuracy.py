"""TRAMA predictor accuracy at chosen t_env x t_episode (the paper's three "accuracy of trajectory class
prediction" tables, at 1M/3M/5M x t_episode 0/10/20/30), from `test/pred_acc_t{t}` in metrics.csv.

Each run contributes its value at the logged t_env nearest to the target; a cell is mean ± std
(ddof=stats.STD_DDOF) across runs. A table is named by the t_env its values come from (e.g. "15k" when
the runs stopped there), the requested target is said in its statistic line.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from trama_cli import schema
from trama_cli.analysis import figures, stats
from trama_cli.analysis.curves import nearest_logged
from trama_cli.analysis.outputs import write_csv_atomic
from trama_cli.analysis.runs_index import (
    Run,
    config_groups,
    length_warning,
    metric_series,
    read_metrics,
    trama_runs,
)
from trama_cli.analysis.step_labels import format_span, format_steps
from trama_cli.analysis.tables import Cell, Table, write_table

DEFAULT_T_ENV = (1_000_000, 3_000_000, 5_000_000)


def accuracy_frame(runs: Sequence[Run], t_targets: Sequence[int] = DEFAULT_T_ENV,
                   t_episodes: Sequence[int] = schema.PRED_ACC_TIMESTEPS) -> pd.DataFrame:
    """Long frame: task, label, t_env_target, t_env_used (per run, ';'-joined), t_episode, mean, std, n_runs.

    Targets that resolve to the same logged t_env in every run (a short run) are kept once.
    """
    runs = trama_runs(runs, "prediction accuracy")
    groups: dict[tuple[str, str], list[dict[int, pd.Series]]] = {}
    for (task, name), members in config_groups(runs).items():
        metrics = {r.path: read_metrics(r) for r in members}
        groups[(task, name)] = [{t: metric_series(r, schema.pred_acc_key(t), metrics[r.path]) for t in t_episodes}
                                for r in members]
        length_warning(task, name, {r.run_id: int(metrics[r.path]["t_env"].max()) for r in members})
    records = []
    seen: dict[tuple[str, str], set[tuple[int, ...]]] = {}
    for (task, label), members in groups.items():
        for target in t_targets:
            used = tuple(nearest_logged(s[t_episodes[0]], target) for s in members)
            if used in seen.setdefault((task, label), set()):
                continue
            seen[(task, label)].add(used)
            for t_ep in t_episodes:
                vals = [float(s[t_ep].loc[nearest_logged(s[t_ep], target)]) for s in members]
                m, sd = stats.mean_std(vals)
                records.append({
                    "task": task, "label": label, "t_env_target": int(target),
                    "t_env_used": ";".join(str(u) for u in used), "t_episode": int(t_ep),
                    "mean": m, "std": sd, "n_runs": len(vals),
                })
    return pd.DataFrame.from_records(records)


def used_steps(t_env_used: pd.Series) -> str:
    """The logged t_env behind some rows (each a ';'-joined run list), e.g. "15k" or "15k-20k"."""
    used = sorted({int(u) for us in t_env_used for u in str(us).split(";")})
    return format_span(used[0], used[-1])


def _row(rec: pd.Series, multi_label: bool) -> str:
    return f"{rec['task']} ({rec['label']})" if multi_label else str(rec["task"])


def accuracy_tables(df: pd.DataFrame) -> dict[str, Table]:
    """One table per t_env target: rows = tasks (label added if several), columns = t_episode. Title, row
    header and file stem name the t_env the values were logged at, which a short run makes differ from the
    target (the stem adds the target only when two targets resolve to the same logged t_env)."""
    multi_label = df["label"].nunique() > 1
    tables: dict[str, Table] = {}
    for target, sub in df.groupby("t_env_target", sort=True):
        n = sorted(set(sub["n_runs"]))
        used_txt = used_steps(sub["t_env_used"])
        asked = format_steps(int(target))
        rows = list(dict.fromkeys(_row(r, multi_label) for _, r in sub.iterrows()))
        cols = [f"t_episode={t}" for t in sorted(set(sub["t_episode"]))]
        table = Table(
            title=f"Accuracy of trajectory class prediction (t_env={used_txt})",
            statistic=f"predictor accuracy: mean ± std across {'/'.join(map(str, n))} runs at the logged t_env "
                      f"nearest to {asked} (used: {used_txt})",
            rows=rows, columns=cols, best=None, row_header=f"t_env={used_txt}",
        )
        for _, r in sub.iterrows():
            table.cells[(_row(r, multi_label), f"t_episode={r['t_episode']}")] = Cell(r["mean"], r["std"], r["n_runs"])
        stem = f"prediction_accuracy_{used_txt}"
        tables[stem if stem not in tables else f"{stem}_for_{asked}"] = table
    return tables


def write_accuracy(runs: Sequence[Run], out_dir: Path, *, t_targets: Sequence[int] = DEFAULT_T_ENV,
                   pdf: bool = False, heatmap: bool = True) -> list[Path]:
    """The tables (CSV/MD/TeX each), the long CSV, and (heatmap=True) one heatmap of every cell."""
    df = accuracy_frame(runs, t_targets)
    paths = []
    for stem, table in accuracy_tables(df).items():
        paths += write_table(table, out_dir, stem)
    path = out_dir / "prediction_accuracy.csv"
    write_csv_atomic(path, df)
    paths.append(path)
    if heatmap:
        multi_label = df["label"].nunique() > 1
        df = df.assign(row=[f"{_row(r, multi_label)} @ {used_steps(pd.Series([r['t_env_used']]))}"
                            for _, r in df.iterrows()])
        matrix = df.pivot_table(index="row", columns="t_episode", values="mean", sort=False)
        fig = figures.heatmap_figure(matrix, title="Predictor accuracy (mean across runs)", xlabel="t_episode",
                                     ylabel="task @ t_env")
        paths.append(figures.save(fig, out_dir, "prediction_accuracy", pdf=pdf))
    return paths
