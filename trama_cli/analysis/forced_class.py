"""The forced-class matrix: does a TRAMA policy act on its class input as the class of its trajectory?

`trama ood-eval --class-input fixed` plays every TRAMA model once per class k with every agent acting on k for
the whole episode (rows labelled `<group> (fixed-<k> class)`). Per model, task and unit combination this gives
the return for each forced class. The class the run's last clustering gives a combination is the majority of
f_psi's classes (`classifier_class`, f_psi being trained on that clustering's labels) over the combination's
episodes with the predicted class input. If the policy is class-conditioned as the paper says, the matching
class should give the best return on its combination far more often than 1 in n_cl.

Outputs in one folder:
    forced_class_matrix.csv        per (label, run_id, task, combination, forced class): episodes, mean
                                   return, the combination's mapped class and whether this is it
    forced_class_summary.{csv,md}  per model and pooled per label: combinations with a mapped class, the share
                                   on which the mapped class gives the best return (chance: 1 / n_cl), and
                                   the mean return with the mapped class minus the mean over the other classes
    forced_class.png               one heatmap per model: return per combination x forced class, the mapped
                                   class outlined
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from trama_cli.analysis.outputs import write_csv_atomic, write_text_atomic

FIXED_PREFIX = "fixed-"


def fixed_rows(episodes: pd.DataFrame) -> pd.DataFrame:
    """The rows played with a forced class, with `forced_class` (int) added."""
    if "class_input" not in episodes.columns:
        return episodes.iloc[0:0].assign(forced_class=pd.Series(dtype=int))
    modes = episodes["class_input"].astype("string")
    rows = episodes[modes.str.startswith(FIXED_PREFIX).fillna(False)]
    return rows.assign(forced_class=rows["class_input"].str[len(FIXED_PREFIX):].astype(int))


def mapped_classes(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per (run_id, task, task_label): the majority f_psi class of the predicted-class episodes (lowest on a
    tie; -1 where none has one), as `mapped_class`."""
    predicted = episodes
    if "class_input" in episodes.columns:
        predicted = episodes[episodes["class_input"].isna() | (episodes["class_input"] == "predicted")]
    keys = ["run_id", "task", "task_label"]
    if "classifier_class" not in predicted.columns:
        return pd.DataFrame(columns=[*keys, "mapped_class"])
    from trama_cli.learn.evaluate import majority_of

    known = predicted[predicted["classifier_class"] >= 0]
    return known.groupby(keys)["classifier_class"].apply(majority_of).rename("mapped_class").reset_index()


def forced_class_matrix(episodes: pd.DataFrame) -> pd.DataFrame:
    """The long matrix (see the module docstring); empty when no row was played with a forced class."""
    fixed = fixed_rows(episodes)
    keys = ["label_base", "run_id", "task", "task_label", "forced_class"]
    if fixed.empty:
        return pd.DataFrame(columns=[*keys, "episodes", "return_mean", "mapped_class", "is_mapped"])
    fixed = fixed.assign(label_base=fixed["label"].str.replace(r" \(fixed-\d+ class\)$", "", regex=True))
    matrix = fixed.groupby(keys, sort=True).agg(episodes=("return", "size"), return_mean=("return", "mean")).reset_index()
    matrix = matrix.merge(mapped_classes(episodes), on=["run_id", "task", "task_label"], how="left")
    matrix["mapped_class"] = matrix["mapped_class"].fillna(-1).astype(int)
    matrix["is_mapped"] = matrix["forced_class"] == matrix["mapped_class"]
    return matrix.rename(columns={"label_base": "label"})


def paired_gaps(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per episode played under every forced class (the same task, eval seed and episode index, so the same unit
    combination and start): the return with its combination's mapped class minus the mean over the other
    classes. Columns run_id, task, seed, episode, gap; episodes of a combination without a mapped class drop."""
    fixed = fixed_rows(episodes)
    keys = ["run_id", "task", "seed", "episode"]
    if fixed.empty or not set(keys) <= set(fixed.columns):
        return pd.DataFrame(columns=[*keys, "gap"])
    fixed = fixed.merge(mapped_classes(episodes), on=["run_id", "task", "task_label"], how="inner")
    wide = fixed.pivot_table(index=[*keys, "mapped_class"], columns="forced_class", values="return").dropna()
    classes = wide.columns.to_numpy()
    values = wide.to_numpy(float)
    mapped = wide.index.get_level_values("mapped_class").to_numpy()
    is_mapped = classes[None, :] == mapped[:, None]
    keep = is_mapped.any(axis=1)
    gap = (values * is_mapped).sum(1) - (values * ~is_mapped).sum(1) / np.maximum((~is_mapped).sum(1), 1)
    out = wide.index.to_frame(index=False)[keys].assign(gap=gap)
    return out[keep].reset_index(drop=True)


def paired_gap_ci(gaps: pd.DataFrame, reps: int = 20_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean over tasks of each task's mean paired gap, and its 95% bootstrap CI over episodes within each task."""
    from trama_cli.analysis.class_input import paired_ci

    return paired_ci(gaps.rename(columns={"gap": "diff"}), reps=reps, seed=seed)


def model_summary(matrix: pd.DataFrame, episodes: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per (label, run_id), then pooled per label (run_id "all"): combinations with a mapped class, how many
    of them the mapped class wins (best mean return among the forced classes; a tie counts as a win shared
    among the tied), the chance rate 1 / n_cl, and the mean gap mapped minus others; with `episodes`, per model
    also that gap on paired episodes (`paired_gaps`) with its 95% CI over episodes."""
    records = []
    for (label, run_id), model in matrix.groupby(["label", "run_id"], sort=False):
        n_cl = int(model["forced_class"].nunique())
        wins, gaps, combos = 0.0, [], 0
        for _, combo in model.groupby(["task", "task_label"], sort=False):
            mapped = combo[combo["is_mapped"]]
            if mapped.empty:
                continue
            combos += 1
            best = combo["return_mean"].max()
            tied = combo[np.isclose(combo["return_mean"], best)]
            wins += float(bool(tied["is_mapped"].any())) / len(tied)
            gaps.append(float(mapped["return_mean"].iloc[0] - combo.loc[~combo["is_mapped"], "return_mean"].mean()))
        records.append((label, run_id, n_cl, combos, wins, wins / combos if combos else np.nan, 1.0 / n_cl,
                        float(np.mean(gaps)) if gaps else np.nan))
    cols = ["label", "run_id", "n_cl", "combinations", "mapped_wins", "mapped_win_share", "chance", "gap_mapped_minus_others"]
    per_model = pd.DataFrame.from_records(records, columns=cols)
    paired = ["gap_paired", "gap_paired_lower", "gap_paired_upper", "paired_episodes"]
    gaps = paired_gaps(episodes) if episodes is not None else pd.DataFrame(columns=["run_id", "gap"])
    for col in paired:
        per_model[col] = np.nan
    for i, run_id in per_model["run_id"].items():
        mine = gaps[gaps["run_id"] == run_id]
        if len(mine):
            per_model.loc[i, paired] = [*paired_gap_ci(mine), len(mine)]
    pooled = []
    for label, models in per_model.groupby("label", sort=False):
        combos = int(models["combinations"].sum())
        wins = float(models["mapped_wins"].sum())
        pooled.append((label, "all", int(models["n_cl"].max()), combos, wins, wins / combos if combos else np.nan,
                       float((1.0 / models["n_cl"]).mean()), float(models["gap_mapped_minus_others"].mean()),
                       float(models["gap_paired"].mean()), np.nan, np.nan, float(models["paired_episodes"].sum())))
    return pd.concat([per_model, pd.DataFrame.from_records(pooled, columns=cols + paired)], ignore_index=True)


def _summary_markdown(summary: pd.DataFrame) -> str:
    lines = [
        "**Forced-class matrix** — every agent acts on class k for the whole episode, once per k; a combination's "
        "mapped class is the majority of f_psi's classes over its episodes with the predicted class. "
        "'mapped wins' = combinations on which the mapped class gives the best mean return (chance: 1/n_cl); "
        "gap = return with the mapped class minus the mean over the other classes, per combination; paired gap = "
        "the same on each episode played under every class (same start), mean over tasks, with its 95% bootstrap "
        "CI over episodes within each task (per model; none pooled). Model 'all' pools a label's models.",
        "",
        "| label | model | n_cl | combinations | mapped wins | share | chance | gap | paired gap [95% CI] |",
        "|---|---|--:|--:|--:|--:|--:|--:|:-:|",
    ]
    for r in summary.itertuples(index=False):
        paired = "-" if np.isnan(r.gap_paired) else f"{r.gap_paired:+.3f}"
        if not np.isnan(r.gap_paired_lower):
            paired += f" [{r.gap_paired_lower:+.3f}, {r.gap_paired_upper:+.3f}]"
        lines.append(f"| {r.label} | {r.run_id} | {r.n_cl} | {r.combinations} | {r.mapped_wins:g} | "
                     f"{r.mapped_win_share:.2f} | {r.chance:.2f} | {r.gap_mapped_minus_others:+.3f} | {paired} |")
    return "\n".join(lines) + "\n"


def _heatmaps(matrix: pd.DataFrame, out_dir: Path, pdf: bool) -> Path:
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from trama_cli.analysis import figures

    models = list(dict.fromkeys(zip(matrix["label"], matrix["run_id"], strict=True)))
    n_rows = matrix.groupby(["task", "task_label"]).ngroups
    fig = Figure(figsize=(3.4 * len(models) + 2.5, 0.3 * n_rows + 1.8))
    axes = fig.subplots(1, len(models), squeeze=False)
    for ax, (label, run_id) in zip(axes[0], models, strict=True):
        model = matrix[(matrix["label"] == label) & (matrix["run_id"] == run_id)]
        rows = list(dict.fromkeys(f"{t}: {c}" for t, c in zip(model["task"], model["task_label"], strict=True)))
        classes = sorted(model["forced_class"].unique())
        grid = np.full((len(rows), len(classes)), np.nan)
        for r in model.itertuples(index=False):
            i, j = rows.index(f"{r.task}: {r.task_label}"), classes.index(r.forced_class)
            grid[i, j] = r.return_mean
            if r.is_mapped:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="black", linewidth=2))
        image = ax.imshow(grid, aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(classes)), [str(k) for k in classes])
        ax.set_yticks(range(len(rows)), rows, fontsize=7)
        ax.set_xlabel("forced class k")
        ax.set_title(f"{label}\n{run_id}", fontsize=8)
        fig.colorbar(image, ax=ax, fraction=0.05, label="mean return")
    fig.suptitle("Return per unit combination with every agent forced to class k (outlined: the mapped class)")
    fig.tight_layout()
    return figures.save(fig, out_dir, "forced_class", pdf=pdf)


def write_forced_class_report(episodes: pd.DataFrame, out_dir: Path, *, pdf: bool = False) -> list[Path]:
    """The files of the module docstring, or none when no row was played with a forced class."""
    matrix = forced_class_matrix(episodes)
    if matrix.empty:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = model_summary(matrix, episodes)
    write_csv_atomic(out_dir / "forced_class_matrix.csv", matrix)
    write_csv_atomic(out_dir / "forced_class_summary.csv", summary)
    write_text_atomic(out_dir / "forced_class_summary.md", _summary_markdown(summary))
    figure = _heatmaps(matrix, out_dir, pdf)
    return [out_dir / "forced_class_matrix.csv", out_dir / "forced_class_summary.csv",
            out_dir / "forced_class_summary.md", figure]
