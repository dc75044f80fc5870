"""Find run folders, read what they hold (config.yaml, run.json, metrics.csv, eval/*.csv), group by label.

A run folder is any directory holding a `config.yaml` (layout: runs/<task>/<method>/<run_id>/). A path
given on the command line may be a run folder or any folder above run folders (e.g. `runs/surcomb4`).
Runs are grouped "by method" with config.yaml's `label` (method plus ablations, e.g. "trama+no-init").
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from trama_cli import schema
from trama_cli.errors import UserError


@dataclass(frozen=True)
class Run:
    """One run folder and the identity fields of its config.yaml."""

    path: Path
    task: str
    method: str
    label: str
    seed: int
    config: dict[str, Any] = field(repr=False, compare=False)

    @property
    def run_id(self) -> str:
        return self.path.name

    @property
    def key(self) -> str:
        """Unique name of the model across tasks and methods: <task>/<method>/<run_id>."""
        return f"{self.task}/{self.method}/{self.run_id}"

    @property
    def n_cl(self) -> int | None:
        """TRAMA's number of trajectory classes from config.yaml (None for other methods or if unset)."""
        trama = self.config.get("trama")
        value = trama.get("n_cl") if isinstance(trama, dict) else None
        return int(value) if value is not None else None


def load_run(path: Path) -> Run:
    """Read a run folder's config.yaml; UserError if it is missing, unreadable or lacks the identity keys."""
    cfg_path = path / "config.yaml"
    if not cfg_path.is_file():
        raise UserError(f"{path} is not a run folder (no config.yaml); pass runs/<task>/<method>/<run_id>")
    try:
        cfg = yaml.safe_load(cfg_path.read_text())
    except yaml.YAMLError as err:
        raise UserError(f"{cfg_path} is not valid YAML ({err.__class__.__name__}); rerun or remove that run") from None
    if not isinstance(cfg, dict):
        raise UserError(f"{cfg_path} does not hold a mapping; rerun or remove that run")
    missing = [k for k in ("task", "method", "seed") if k not in cfg]
    if missing:
        raise UserError(f"{cfg_path} lacks {', '.join(missing)}; it was not written by `trama train`")
    return Run(
        path=path,
        task=str(cfg["task"]),
        method=str(cfg["method"]),
        label=str(cfg.get("label") or cfg["method"]),
        seed=int(cfg["seed"]),
        config=cfg,
    )


def find_runs(paths: Sequence[Path]) -> list[Run]:
    """All run folders at or below `paths`, in a stable order (given order, then sorted below each path).

    UserError if a path does not exist or no run folder is found at all.
    """
    if not paths:
        raise UserError("no run folders given; pass one or more RUN_DIRs (e.g. runs/surcomb4)")
    found: list[Path] = []
    for p in paths:
        if not p.exists():
            raise UserError(f"{p} does not exist; pass a run folder such as runs/<task>/<method>/<run_id>")
        if (p / "config.yaml").is_file():
            candidates: Iterable[Path] = [p]
        else:
            candidates = sorted(c.parent for c in p.rglob("config.yaml"))
        for c in candidates:
            if c.resolve() not in {f.resolve() for f in found}:
                found.append(c)
    if not found:
        raise UserError(f"no run folders (with config.yaml) under {', '.join(map(str, paths))}; train with `trama train`")
    return [load_run(p) for p in found]


def group_by_label(runs: Iterable[Run]) -> dict[str, list[Run]]:
    """label -> runs, labels in order of first appearance."""
    groups: dict[str, list[Run]] = {}
    for run in runs:
        groups.setdefault(run.label, []).append(run)
    return groups


def trama_runs(runs: Sequence[Run], what: str) -> list[Run]:
    """The TRAMA runs among `runs` (other methods log no cluster/predictor metrics); UserError if none."""
    out = [r for r in runs if r.method == "trama"]
    if not out:
        raise UserError(f"no TRAMA runs among the {len(runs)} given; {what} reads TRAMA's own metrics")
    return out


def group_name(run: Run, runs: Iterable[Run]) -> str:
    """The run's label, plus " n_cl=K" when runs of that label differ in n_cl (a parametric study)."""
    n_cls = {r.n_cl for r in runs if r.label == run.label}
    return run.label if len(n_cls) < 2 else f"{run.label} n_cl={run.n_cl}"


def read_metrics(run: Run) -> pd.DataFrame:
    """metrics.csv (schema.METRICS_COLUMNS); UserError if missing or not in the schema."""
    path = run.path / "metrics.csv"
    if not path.is_file():
        raise UserError(f"{run.path} has no metrics.csv; the run has not logged anything yet")
    df = pd.read_csv(path)
    missing = [c for c in schema.METRICS_COLUMNS if c not in df.columns]
    if missing:
        raise UserError(f"{path} lacks columns {', '.join(missing)}; it is not a trama metrics file")
    return df


def metric_series(run: Run, key: str, metrics: pd.DataFrame | None = None) -> pd.Series:
    """One metric over training: values indexed by t_env (sorted; a repeated t_env keeps the last row).

    UserError naming the key if the run never logged it.
    """
    df = read_metrics(run) if metrics is None else metrics
    rows = df[df["key"] == key]
    if rows.empty:
        raise UserError(f"run {run.path} has no '{key}' in metrics.csv; pick runs that log it (e.g. TRAMA runs)")
    s = rows.groupby("t_env", sort=True)["value"].last().astype(float)
    s.index = s.index.astype(int)
    return s


def read_run_json(run: Run) -> dict[str, Any]:
    """run.json (schema.RUN_JSON_KEYS); UserError if missing or corrupt."""
    path = run.path / "run.json"
    if not path.is_file():
        raise UserError(f"{run.path} has no run.json; it was not written by `trama train`")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise UserError(f"{path} is not valid JSON; rerun or remove that run") from None
    return data


def read_eval(run: Run, pattern: str = "*.csv") -> pd.DataFrame:
    """Concatenated eval/<pattern> rows of a run (schema.EVAL_COLUMNS + extras); empty frame if none."""
    files = sorted((run.path / "eval").glob(pattern))
    frames = [pd.read_csv(f) for f in files]
    frames = [f for f in frames if not f.empty]
    if not frames:
        return pd.DataFrame(columns=schema.EVAL_COLUMNS)
    df = pd.concat(frames, ignore_index=True)
    missing = [c for c in ("task", "return", "won") if c not in df.columns]
    if missing:
        raise UserError(f"eval files of {run.path} lack {', '.join(missing)}; rerun `trama ood-eval`")
    return df
