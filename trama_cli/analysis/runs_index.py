"""Find run folders, read what they hold (config.yaml, run.json, metrics.csv, eval/*.csv), group by label.

A run folder is any directory holding a `config.yaml` (layout: runs/<task>/<method>/<run_id>/). A path
given on the command line may be a run folder or any folder above run folders (e.g. `runs/surcomb4`).
Runs are grouped "by method" with config.yaml's `label` (method plus ablations, e.g. "trama+no-init"),
split further by any other config field in which runs of one task and label differ (e.g. "trama n_cl=6"),
so that different experiments are never pooled as if they were seeds of one. What pooling cannot fix is
said in one warning line each on stderr: runs of one group sharing a seed, a label split by its config,
runs of very different length.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from trama_cli import schema
from trama_cli.analysis.task_facts import default_n_cl
from trama_cli.errors import UserError

if TYPE_CHECKING:  # pandas loads where a table is read: finding runs (and refusing bad paths) stays quick
    import pandas as pd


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
        """TRAMA's number of trajectory classes from config.yaml (None for other methods). Folders written
        before config.yaml recorded the resolved value hold `n_cl: null`: those trained with the task's."""
        if self.method != "trama":
            return None
        trama = self.config.get("trama")
        value = trama.get("n_cl") if isinstance(trama, dict) else None
        return int(value) if value is not None else default_n_cl(self.task)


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
            found_here = sorted(c.parent for c in p.rglob("config.yaml") if not c.parent.name.startswith(schema.STAGING_PREFIX))
            # Inside a run folder nothing is a run (W&B writes RUN_DIR/wandb/offline-run-*/files/config.yaml).
            candidates = [c for c in found_here if not set(c.parents) & set(found_here)]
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


GROUPING_IGNORES = (
    "task", "method", "label", "seed", "t_max", "learner.gru_kernel", "learner.cpu_matmul", "log.", "checkpoint.",
)
"""Config fields (or section prefixes) that do not make runs different experiments: identity, length, the
GRU and matmul implementations (the same maths) and the logging / checkpoint cadence."""

LENGTH_RATIO_WARNING = 2.0
"""Warn when the longest run of a group logged beyond this multiple of the shortest run's last t_env."""


def warn(message: str) -> None:
    """One warning line on stderr (the outputs are still written)."""
    print(f"warning: {message}", file=sys.stderr)


def flat_config(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """config.yaml as dotted keys, e.g. {"trama.n_cl": 4, "learner.lr": 0.0005}."""
    out: dict[str, Any] = {}
    for key, value in cfg.items():
        if isinstance(value, Mapping):
            out.update(flat_config(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


# Config sections of one method (or two: LAGMA builds on TRAMA's VQ-VAE settings); no other method reads them,
# so they cannot set two runs of another method apart (a trama run's lagma.* fields changed schema in 0281ae7 ->
# 552ec3d, say, and mean nothing for it).
SECTION_READERS = {"trama": {"trama", "lagma"}, "lagma": {"lagma"}, "emc": {"emc"}, "maser": {"maser"},
                   "rode": {"rode"}, "ldsa": {"ldsa"}, "updet": {"updet"}, "riskq": {"riskq"}}


def _read_by(field_name: str, method: str) -> bool:
    section = field_name.split(".", 1)[0]
    return section not in SECTION_READERS or method in SECTION_READERS[section] or "." not in field_name


def _ignored(field_name: str) -> bool:
    return any(field_name == i or (i.endswith(".") and field_name.startswith(i)) for i in GROUPING_IGNORES)


@functools.cache
def _defaults() -> dict[str, Any]:
    from trama_cli.config import Config, config_to_dict

    return flat_config(config_to_dict(Config()))


def _settings(run: Run) -> dict[str, Any]:
    """The run's config as dotted keys; a field its config.yaml lacks (written before the field existed)
    takes today's default, so a new field splits no old group, and TRAMA's n_cl is Run.n_cl (old nulls: the task's)."""
    settings = {**_defaults(), **flat_config(run.config)}
    settings = {k: v for k, v in settings.items() if _read_by(k, run.method)}
    if run.method == "trama":
        settings["trama.n_cl"] = run.n_cl
    return settings


def differing_fields(runs: Sequence[Run]) -> list[str]:
    """Config fields (dotted, in config order) whose values differ among `runs`."""
    settings = [_settings(r) for r in runs]
    names = list(dict.fromkeys(k for s in settings for k in s))
    return [k for k in names if not _ignored(k) and len({repr(s.get(k)) for s in settings}) > 1]


def group_name(run: Run, runs: Iterable[Run]) -> str:
    """The run's label, plus the config fields in which runs of the same task and label differ, e.g.
    "trama n_cl=6" in a parametric study (a field is named by its last part unless two would clash)."""
    peers = [r for r in runs if r.label == run.label and r.task == run.task]
    fields = differing_fields(peers)
    if not fields:
        return run.label
    leaves = [f.rsplit(".", 1)[-1] for f in fields]
    mine = _settings(run)
    parts = [f"{leaf if leaves.count(leaf) == 1 else f}={mine.get(f)}" for f, leaf in zip(fields, leaves, strict=True)]
    return f"{run.label} {' '.join(parts)}"


def config_groups(runs: Sequence[Run]) -> dict[tuple[str, str], list[Run]]:
    """(task, group name) -> runs, in order of first appearance; warns about what pooling them hides:
    a label whose runs differ in config (shown as separate groups) and runs of one group sharing a seed."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.task, group_name(run, runs)), []).append(run)
    by_label: dict[tuple[str, str], list[str]] = {}
    for task, name in groups:
        label = groups[(task, name)][0].label
        by_label.setdefault((task, label), []).append(name)
    for (task, label), names in by_label.items():
        if len(names) > 1:
            peers = [r for r in runs if r.task == task and r.label == label]
            warn(f"runs labelled {label!r} on {task} differ in {', '.join(differing_fields(peers))}: shown as "
                 f"{len(names)} groups ({'; '.join(names)}), not pooled")
    for (task, name), members in groups.items():
        seeds = [r.seed for r in members]
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        for seed in repeated:
            same = [r.run_id for r in members if r.seed == seed]
            warn(f"{name} on {task}: {len(same)} runs share seed {seed} ({', '.join(same)}); the spread across "
                 "them is not a spread across seeds (train other --seed values, or pass one of them)")
    return groups


def length_warning(task: str, name: str, last_t_env: Mapping[str, int]) -> None:
    """Warn when the runs pooled as one group reached very different t_env (run id -> last logged t_env)."""
    if len(last_t_env) < 2:
        return
    lo, hi = min(last_t_env.values()), max(last_t_env.values())
    if hi > LENGTH_RATIO_WARNING * max(lo, 1):
        shortest = min(last_t_env, key=last_t_env.__getitem__)
        warn(f"{name} on {task} pools runs of very different length (last t_env {lo:,} to {hi:,}; shortest "
             f"{shortest}): pooled values cover only what every run reached")


def read_metrics(run: Run) -> pd.DataFrame:
    """metrics.csv (schema.METRICS_COLUMNS); UserError if missing or not in the schema."""
    path = run.path / "metrics.csv"
    if not path.is_file():
        raise UserError(f"{run.path} has no metrics.csv; the run has not logged anything yet")
    import pandas as pd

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


def recorded_time(run: Run) -> tuple[float, int]:
    """(wall seconds, t_env) a run has recorded: the later of run.json (written at each checkpoint) and the
    last metrics.csv row, since a run stopped before its first checkpoint has logged rows but a run.json of 0 s."""
    info = read_run_json(run) if (run.path / "run.json").is_file() else {}
    wall, t_env = float(info.get("wall_s") or 0.0), int(info.get("t_env") or 0)
    path = run.path / "metrics.csv"
    if path.is_file():
        import pandas as pd

        metrics = pd.read_csv(path, usecols=["t_env", "wall_s"])
        if not metrics.empty:
            wall, t_env = max(wall, float(metrics["wall_s"].max())), max(t_env, int(metrics["t_env"].max()))
    return wall, t_env


def model_groups(runs: Sequence[Run]) -> dict[Path, str]:
    """run folder -> its config group's name, for commands that pool trained models (ood-eval, table ood);
    warns as config_groups does, and when a group's models were trained for very different t_env."""
    groups = config_groups(runs)
    for (task, name), members in groups.items():
        length_warning(task, name, {r.run_id: recorded_time(r)[1] for r in members})
    return {r.path: name for (_, name), members in groups.items() for r in members}


def ablated_label(group: str, class_input: str) -> str:
    """The table label of a group's rows evaluated with `class_input` (`trama ood-eval --class-input`)."""
    return group if class_input == "predicted" else f"{group} ({class_input} class)"


def table_labels(groups: Sequence[str], present: set[str]) -> list[str]:
    """Table columns: each config group, then its ablated-class-input labels found among `present`."""
    from trama_cli.trama.config import CLASS_INPUTS

    # forced-class rows (`fixed-<k>`) make no column: the forced-class report reads them
    ablated = [m for m in CLASS_INPUTS if m not in ("predicted", "fixed")]
    return [name for group in dict.fromkeys(groups)
            for name in [group] + [ablated_label(group, m) for m in ablated] if name == group or name in present]


def ood_eval_file(task: str, class_input: str = "predicted") -> str:
    """eval/ file of a run's ood-eval rows on `task`: ood_<task>.csv, or class-<mode>_ood_<task>.csv for
    ablated class inputs, which the default `ood_*.csv` globs of `trama table ood` / `trama export` skip."""
    return f"ood_{task}.csv" if class_input == "predicted" else f"class-{class_input}_ood_{task}.csv"


def eval_labels(rows: pd.DataFrame, group: str) -> pd.Series:
    """Per-row table labels of one run's eval rows: the group's, `ablated_label` where a `class_input`
    column says so (rows without one are the predicted class's)."""
    import pandas as pd

    if "class_input" not in rows.columns:
        return pd.Series(group, index=rows.index)
    modes = rows["class_input"].fillna("predicted").astype(str)
    return modes.map(lambda m: ablated_label(group, m))


def read_eval(run: Run, pattern: str = "*.csv") -> pd.DataFrame:
    """Concatenated eval/<pattern> rows of a run (schema.EVAL_COLUMNS + extras); empty frame if none."""
    import pandas as pd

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
