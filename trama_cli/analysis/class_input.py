"""Class-input controls against pi_zeta's class on the same model and the same episodes (issue 25's question
"does a trained model act on its class input?", asked of each model on its own).

`trama ood-eval --class-input predicted,random,...` plays each mode from the same eval seed, so episode i of a
task starts from the same unit combination and positions in every mode; only the class the agents act on
differs. Pairing those episodes takes the start's luck out of the difference, and the unit of resampling is
then the episode pair (within each task), which is what a per-model statement needs. Statements across models
stay with ood.py's whole-model statistics.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from trama_cli.analysis.tables import Cell, Table

CONTROLS = ("random", "matched-random", "oracle")
PAIR_KEYS = ["run_id", "task", "seed", "episode"]


def paired_differences(episodes: pd.DataFrame, control: str) -> pd.DataFrame:
    """One row per episode played both with pi_zeta's class and with `control`: run_id, task, seed, episode,
    return_predicted, return_control, diff (control - predicted). Episodes without a partner are dropped."""
    if "class_input" not in episodes.columns:
        return pd.DataFrame(columns=[*PAIR_KEYS, "return_predicted", "return_control", "diff"])
    mode = episodes["class_input"].fillna("predicted").astype(str)
    base = episodes.loc[mode == "predicted", [*PAIR_KEYS, "return"]]
    other = episodes.loc[mode == control, [*PAIR_KEYS, "return"]]
    pairs = base.merge(other, on=PAIR_KEYS, suffixes=("_predicted", "_control"), validate="one_to_one")
    return pairs.assign(diff=pairs["return_control"] - pairs["return_predicted"])


def paired_ci(pairs: pd.DataFrame, *, reps: int = 20_000, seed: int = 0) -> tuple[float, float, float]:
    """(mean over tasks of each task's mean difference, and its 95% percentile bootstrap CI), resampling episode
    pairs within each task: every task weighs the same, as in the OOD tables' per-model means."""
    rng = np.random.default_rng(seed)
    per_task = [g["diff"].to_numpy(float) for _, g in pairs.groupby("task", sort=True)]
    estimate = float(np.mean([d.mean() for d in per_task]))
    draws = np.mean([d[rng.integers(len(d), size=(reps, len(d)))].mean(axis=1) for d in per_task], axis=0)
    lower, upper = np.quantile(draws, [0.025, 0.975])
    return estimate, float(lower), float(upper)


def paired_class_input(episodes: pd.DataFrame, *, reps: int = 20_000, seed: int = 0
                       ) -> tuple[Table, pd.DataFrame] | None:
    """Per model (rows) and control (columns): the control's return minus pi_zeta's class's on the same
    episodes, averaged over tasks, with its 95% CI over episode pairs in the cell; None without controls."""
    by_control = {c: paired_differences(episodes, c) for c in CONTROLS}
    found = [c for c, pairs in by_control.items() if not pairs.empty]
    if not found:
        return None
    records = []
    for control in found:
        for run_id, group in by_control[control].groupby("run_id", sort=True):
            est, lo, hi = paired_ci(group, reps=reps, seed=seed)
            records.append({"run_id": run_id, "control": control, "diff": est, "lower": lo, "upper": hi,
                            "pairs": len(group), "tasks": group["task"].nunique(),
                            "share_identical": float((group["diff"] == 0).mean())})
    frame = pd.DataFrame.from_records(records)
    runs: Sequence[str] = list(dict.fromkeys(frame["run_id"]))
    table = Table(
        title="Class-input controls against pi_zeta's class, per model",
        statistic="return with the control's class minus return with pi_zeta's class on the same episodes (same "
                  "task, eval seed and episode index, so the same start), mean over tasks; CI: its 95% "
                  f"bootstrap CI resampling episode pairs within each task, {reps} reps; > 0: the control "
                  "returns more",
        rows=list(runs), columns=[f"{c} class" for c in found], best=None, row_header="model",
    )
    for rec in records:
        table.cells[(rec["run_id"], f"{rec['control']} class")] = Cell(
            rec["diff"], n=rec["pairs"], note=f"CI {rec['lower']:+.3f}, {rec['upper']:+.3f}")
    return table, frame
