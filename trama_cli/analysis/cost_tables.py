"""The paper's cost tables: "Computational costs of TRAMA modules" (from benchmark CSVs) and
"Training time for each model" (wall time per run from run.json)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from trama_cli.analysis import stats
from trama_cli.analysis.runs_index import Run, config_groups, recorded_time, warn
from trama_cli.analysis.step_labels import format_span
from trama_cli.analysis.tables import Cell, Table
from trama_cli.errors import UserError

BENCHMARK_COLUMNS = ["benchmark", "case", "metric", "value", "unit"]


def read_benchmarks(paths: Sequence[Path]) -> pd.DataFrame:
    """Rows of benchmark CSVs (header benchmark,case,metric,value,unit); a folder means its *.csv files."""
    if not paths:
        raise UserError("no benchmark CSVs given; pass files printed by benchmarks/*.py (e.g. bench.csv)")
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files += sorted(p.glob("*.csv"))
        elif p.is_file():
            files.append(p)
        else:
            raise UserError(f"{p} does not exist; pass a benchmark CSV or a folder of them")
    frames = []
    for f in files:
        df = pd.read_csv(f)
        missing = [c for c in BENCHMARK_COLUMNS if c not in df.columns]
        if missing:
            raise UserError(f"{f} lacks columns {', '.join(missing)}; a benchmark CSV has header {','.join(BENCHMARK_COLUMNS)}")
        frames.append(df[BENCHMARK_COLUMNS])
    if not frames or all(f.empty for f in frames):
        raise UserError(f"no benchmark rows in {', '.join(map(str, paths))}; run the benchmarks first")
    return pd.concat(frames, ignore_index=True)


def computational_costs_table(rows: pd.DataFrame) -> Table:
    """rows = benchmark/case, columns = metric [unit]; repeated measurements give mean ± std across repeats."""
    rows = rows.assign(row=rows["benchmark"].astype(str) + " / " + rows["case"].astype(str),
                       column=rows["metric"].astype(str) + " [" + rows["unit"].astype(str) + "]")
    table = Table(
        title="Computational costs",
        statistic="as measured by the benchmarks; a cell measured several times shows mean ± std across repeats",
        rows=list(dict.fromkeys(rows["row"])), columns=list(dict.fromkeys(rows["column"])),
        best=None, row_header="benchmark / case", digits=4,
    )
    for (r, c), sub in rows.groupby(["row", "column"], sort=False):
        vals = pd.to_numeric(sub["value"], errors="coerce").to_numpy(float)
        m, s = stats.mean_std(vals)
        table.cells[(r, c)] = Cell(m, s if len(vals) > 1 else float("nan"), len(vals))
    return table


def training_times(runs: Sequence[Run]) -> pd.DataFrame:
    """One row per run that recorded a training time: task, label (config group), run, seed, t_env, hours,
    env-steps/s over the whole run. A run that recorded no time at all is left out with a warning."""
    records = []
    for (task, name), members in config_groups(runs).items():
        for run in members:
            wall, t_env = recorded_time(run)
            if wall <= 0:
                warn(f"{run.path} recorded no training time (no checkpoint, no metrics row); left out of the table")
                continue
            records.append({"task": task, "label": name, "run": run.key, "seed": run.seed, "t_env": t_env,
                            "hours": wall / 3600.0, "env_steps_per_s": t_env / wall})
    if not records:
        raise UserError("none of the runs recorded any training time; train them first (trama train)")
    return pd.DataFrame.from_records(records)


def training_time_table(df: pd.DataFrame) -> Table:
    """rows = task (with its t_env), columns = config groups; hours from `training_times` rows, mean ± std
    across runs."""
    row_of = {}
    for task, sub in df.groupby("task", sort=False):
        lo, hi = int(sub["t_env"].min()), int(sub["t_env"].max())
        row_of[task] = f"{task} ({format_span(lo, hi)})"
    n = df.groupby(["task", "label"]).size()
    table = Table(
        title="Training time per model (hours)",
        statistic=f"wall time each run recorded (run.json, or its last metrics row where later), mean ± std across {n.min()}"
                  f"{'' if n.min() == n.max() else f'-{n.max()}'} runs",
        rows=list(row_of.values()), columns=list(dict.fromkeys(df["label"])), best="min", row_header="task (t_env)",
        digits=3,
    )
    for (task, label), sub in df.groupby(["task", "label"], sort=False):
        m, s = stats.mean_std(sub["hours"].to_numpy(float))
        table.cells[(row_of[task], label)] = Cell(m, s if len(sub) > 1 else np.nan, len(sub))
    return table
