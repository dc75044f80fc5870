"""OOD evaluation tables from per-episode rows (the paper's Tables "Return/Win-rate of OOD tests").

Input: eval rows (schema.EVAL_COLUMNS, TRAMA adds pred_confidence) with the identity columns `label`
and `run_id` added. Each model (run) is first averaged over its episodes; a cell is then the mean ± std
(ddof=stats.STD_DDOF) across models, as the paper (4 models x 50 episodes per method).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from trama_cli.analysis import stats
from trama_cli.analysis.choices import DEFAULT_OOD_THRESHOLD
from trama_cli.analysis.tables import Cell, Table, counted
from trama_cli.errors import UserError

IDENTITY_COLUMNS = ["label", "run_id"]


def per_model(episodes: pd.DataFrame, threshold: float = DEFAULT_OOD_THRESHOLD) -> pd.DataFrame:
    """One row per (label, run_id, task): episodes, mean return, win rate, the mean return divided by the
    task's largest possible return (`return_normalised`: tasks of different scale pool fairly), and for TRAMA
    rows the mean predictor confidence and the share of episodes with confidence < threshold (flagged OOD)."""
    missing = [c for c in IDENTITY_COLUMNS + ["task", "return", "won"] if c not in episodes.columns]
    if missing:
        raise UserError(f"eval rows lack {', '.join(missing)}; rerun `trama ood-eval`")
    df = episodes.copy()
    if "pred_confidence" not in df.columns:
        df["pred_confidence"] = np.nan
    df["pred_confidence"] = df["pred_confidence"].astype(float)
    df["flagged_ood"] = np.where(df["pred_confidence"].isna(), np.nan, (df["pred_confidence"] < threshold).astype(float))
    grouped = df.groupby(IDENTITY_COLUMNS + ["task"], sort=False)
    out = grouped.agg(
        episodes=("return", "size"),
        return_mean=("return", "mean"),
        win_rate=("won", "mean"),
        pred_confidence=("pred_confidence", "mean"),
        flagged_ood_share=("flagged_ood", "mean"),
    ).reset_index()
    best = {t: _max_return_or_nan(str(t)) for t in out["task"].unique()}
    out["return_normalised"] = out["return_mean"] / out["task"].map(best).astype(float)
    return out


def _max_return_or_nan(task: str) -> float:
    """The task's largest possible return (analysis/max_return.py), NaN for a task it cannot compute."""
    from trama_cli.analysis.max_return import task_max_return

    try:
        return task_max_return(task)
    except (UserError, KeyError):
        return math.nan


def row_name(task: str, id_tasks: set[str]) -> str:
    return f"ID ({task})" if task in id_tasks else task


def _table(models: pd.DataFrame, value: str, title: str, statistic: str, tasks: Sequence[str],
           labels: Sequence[str], id_tasks: set[str]) -> Table:
    rows = [row_name(t, id_tasks) for t in tasks]
    table = Table(title=title, statistic=statistic, rows=rows, columns=list(labels), row_header="task")
    for task, row in zip(tasks, rows, strict=True):
        for label in labels:
            vals = models.loc[(models["task"] == task) & (models["label"] == label), value].to_numpy(dtype=float)
            vals = vals[~np.isnan(vals)]
            if vals.size:
                m, s = stats.mean_std(vals)
                table.cells[(row, label)] = Cell(m, s, int(vals.size))
    return table


def _statistic(models: pd.DataFrame, what: str) -> str:
    n_models = models.groupby("label")["run_id"].nunique()
    n_eps = models["episodes"]
    models_txt = counted(int(n_models.min()), int(n_models.max()), "model")
    eps_txt = counted(int(n_eps.min()), int(n_eps.max()), "episode")
    return f"{what}: mean ± std across {models_txt} per method, each the mean of {eps_txt}"


def ood_tables(models: pd.DataFrame, tasks: Sequence[str], labels: Sequence[str],
               id_tasks: set[str]) -> dict[str, Table]:
    """{"ood_return": ..., "ood_win_rate": ...}: rows = tasks, columns = method labels, best mean per row *."""
    return {
        "ood_return": _table(models, "return_mean", "Return of OOD tests", _statistic(models, "return"),
                             tasks, labels, id_tasks),
        "ood_win_rate": _table(models, "win_rate", "Win rate of OOD tests", _statistic(models, "win rate"),
                               tasks, labels, id_tasks),
    }


def combination_table(episodes: pd.DataFrame, tasks: Sequence[str], labels: Sequence[str],
                      id_tasks: set[str]) -> Table | None:
    """Return per unit combination within each task (rows "task: combination", columns = method labels):
    which of a task's combinations a method wins or loses, the breakdown behind one row of the OOD table.
    A cell is the mean ± std across models of each model's mean over its episodes of that combination.
    None when the rows carry no combination (`task_label`)."""
    if "task_label" not in episodes.columns or episodes["task_label"].isna().all():
        return None
    per = (episodes.dropna(subset=["task_label"])
           .groupby(IDENTITY_COLUMNS + ["task", "task_label"], sort=False)
           .agg(episodes=("return", "size"), return_mean=("return", "mean")).reset_index())
    keys = [(t, c) for t in tasks for c in sorted(per.loc[per["task"] == t, "task_label"].astype(str).unique())]
    rows = [f"{row_name(t, id_tasks)}: {c}" for t, c in keys]
    table = Table(
        title="Return per unit combination",
        statistic=_statistic(per, "return") + " of that combination (combinations are drawn per episode, so "
                  "the episodes per cell vary)",
        rows=rows, columns=list(labels), row_header="task: units",
    )
    for (task, combo), row in zip(keys, rows, strict=True):
        for label in labels:
            vals = per.loc[(per["task"] == task) & (per["task_label"].astype(str) == combo)
                           & (per["label"] == label), "return_mean"].to_numpy(dtype=float)
            if vals.size:
                m, sd = stats.mean_std(vals)
                table.cells[(row, label)] = Cell(m, sd, int(vals.size))
    return table


def confidence_table(models: pd.DataFrame, tasks: Sequence[str], id_tasks: set[str],
                     threshold: float) -> Table | None:
    """TRAMA only: mean predictor confidence and flagged-OOD share per task (columns "<label> conf",
    "<label> flagged"); None if no row carries a predictor confidence."""
    trama = models[models["pred_confidence"].notna()]
    if trama.empty:
        return None
    labels = list(dict.fromkeys(trama["label"]))
    rows = [row_name(t, id_tasks) for t in tasks]
    columns = [f"{lab} {kind}" for lab in labels for kind in ("confidence", f"share < {threshold:g}")]
    table = Table(
        title="Predictor confidence and share of episodes flagged OOD",
        statistic=_statistic(trama, "confidence and flagged share")
        + f"; confidence = share of agent-steps on the episode's majority predicted class; flagged = confidence < {threshold:g}",
        rows=rows, columns=columns, best=None, row_header="task",
    )
    for task, row in zip(tasks, rows, strict=True):
        for lab in labels:
            sub = trama[(trama["task"] == task) & (trama["label"] == lab)]
            for col, value in ((f"{lab} confidence", "pred_confidence"), (f"{lab} share < {threshold:g}", "flagged_ood_share")):
                vals = sub[value].to_numpy(dtype=float)
                if vals.size:
                    m, s = stats.mean_std(vals)
                    table.cells[(row, col)] = Cell(m, s, int(vals.size))
    return table


def score_matrix(models: pd.DataFrame, label: str, tasks: Sequence[str], value: str) -> np.ndarray:
    """[R, K] per-model scores of one label over tasks (runs = rows); tasks with fewer models are
    padded by dropping models so every column has the same R (the common models)."""
    sub = models[models["label"] == label].pivot_table(index="run_id", columns="task", values=value)
    sub = sub.reindex(columns=list(tasks)).dropna(axis=0, how="any")
    return sub.to_numpy(dtype=float)


VALUE_NAMES = {"return_mean": "return", "win_rate": "win rate", "return_normalised": "normalised return"}


def robust_summary(models: pd.DataFrame, tasks: Sequence[str], labels: Sequence[str], *, value: str = "return_mean",
                   aggregates: Sequence[str] = ("iqm",), reps: int = 50_000, seed: int = 0,
                   unit: str = "model") -> tuple[Table, Table, Table, pd.DataFrame]:
    """Aggregates (IQM, mean) over models x tasks with a bootstrap 95% CI per label, P(row > column) and its
    exact permutation p-value.

    Returns (aggregate table, probability-of-improvement table, p-value table, long frame of every interval:
    statistic, value, a, b, estimate, lower, upper, p_value, n_runs_a, n_runs_b, reps, unit). A draw
    resamples whole models (`unit`, stats.UNITS): a model's task scores all come from one trained network.
    A CI needs stats.MIN_MODELS_FOR_CI models on each side it resamples; with fewer, its cells stay "-" and
    its bounds are NaN.
    """
    matrices = {lab: score_matrix(models, lab, tasks, value) for lab in labels}
    matrices = {lab: m for lab, m in matrices.items() if m.size}
    what = VALUE_NAMES[value]
    resampled = "whole models" if unit == "model" else "models within each task"
    boot = f"95% bootstrap CI resampling {resampled}, {reps} reps"
    few = [lab for lab, m in matrices.items() if m.shape[0] < stats.MIN_MODELS_FOR_CI]
    note = (f"; - = fewer than {stats.MIN_MODELS_FOR_CI} models, no CI ({', '.join(few)})") if few else ""
    names = {"iqm": "IQM", "mean": "mean"}
    rows = [f"{names[a]}{suffix}" for a in aggregates for suffix in ("", " 95% CI low", " 95% CI high")]
    agg_t = Table(
        title=f"{' and '.join(names[a] for a in aggregates)} of per-model {what} over tasks",
        statistic=f"{' and '.join(names[a] for a in aggregates)} over models x {len(tasks)} tasks, each with its "
                  f"{boot}{note}",
        rows=rows, columns=list(matrices), best=None,
    )
    records = []
    for lab, m in matrices.items():
        for agg in aggregates:
            ci = stats.bootstrap_ci(m, agg, reps=reps, seed=seed, unit=unit)
            agg_t.cells[(names[agg], lab)] = Cell(ci.estimate, n=m.shape[0])
            shown = lab not in few
            why = "" if shown else f"no CI: {counted(m.shape[0], m.shape[0], 'model')}"
            agg_t.cells[(f"{names[agg]} 95% CI low", lab)] = Cell(ci.lower if shown else math.nan, n=m.shape[0], note=why)
            agg_t.cells[(f"{names[agg]} 95% CI high", lab)] = Cell(ci.upper if shown else math.nan, n=m.shape[0], note=why)
            lower, upper = (ci.lower, ci.upper) if shown else (math.nan, math.nan)
            records.append((agg, lab, "", ci.estimate, lower, upper, math.nan, m.shape[0], 0))
    square = {"rows": list(matrices), "columns": list(matrices), "row_header": "P(row > col)", "best": None}
    poi_t = Table(
        title=f"Probability of improvement ({what})",
        statistic="P(row method > column method) between models, averaged over tasks, with its one-sided exact "
                  "permutation p-value over model labels (the p table beside it says how); the intervals CSV holds "
                  f"the {boot}, each method resampled on its own (none below {stats.MIN_MODELS_FOR_CI} models)",
        **square,
    )
    p_t = Table(
        title=f"Permutation p-value of P(row > col) ({what})",
        statistic="one-sided exact permutation test over model labels: the share of all splits of the two "
                  "methods' models (rows kept whole) whose P(row > col) is at least the observed one; the "
                  "smallest p possible is 1 / C(N+M, N), e.g. 0.014 with 4 vs 4 models and 0.067 with 2 vs 4",
        **square,
    )
    for a, ma in matrices.items():
        for b, mb in matrices.items():
            if a == b:
                continue
            ci = stats.probability_of_improvement(ma, mb, reps=reps, seed=seed, unit=unit)
            p_value = stats.permutation_p_value(ma, mb, seed=seed)
            poi_t.cells[(a, b)] = Cell(ci.estimate, n=ma.shape[0], note=f"p = {p_value:.3f}")
            p_t.cells[(a, b)] = Cell(p_value, n=ma.shape[0] + mb.shape[0])
            lower, upper = (math.nan, math.nan) if {a, b} & set(few) else (ci.lower, ci.upper)
            records.append(("probability_of_improvement", a, b, ci.estimate, lower, upper, p_value,
                            ma.shape[0], mb.shape[0]))
    frame = pd.DataFrame.from_records(
        records, columns=["statistic", "a", "b", "estimate", "lower", "upper", "p_value", "n_runs_a", "n_runs_b"])
    frame.insert(1, "value", what)
    frame["reps"] = reps
    frame["unit"] = unit
    return agg_t, poi_t, p_t, frame
