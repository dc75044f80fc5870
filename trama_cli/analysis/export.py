"""`trama export`: run folders as one file other tools read.

csv        every run's metrics.csv rows in one tidy table, each row named by its run (task, group, run, seed)
marl-eval  the JSON of instadeepai/marl-eval (and, through it, rliable): environment -> task -> algorithm ->
           run -> step_i {step_count, episode_return, win_rate} ... then absolute_metrics, per-episode lists.

The marl-eval file has two environments. `<env>` holds the training curves: one step per greedy test of
metrics.csv (its lists hold that test's mean; metrics.csv keeps no per-episode test rows), then the run's
absolute_metrics, its evaluation episodes on its own task (eval rows). `<env>-eval` holds every evaluated
task (the runs' own and ood1..ood5 after `trama ood-eval`), each run with one step at its final t_env and
absolute_metrics, both that task's evaluation episodes (marl-eval's pipeline needs a step in every
environment), so marl-eval's aggregate scores and performance profiles read the paper's OOD comparison. <env> is `trama-sim` for
the simulator and `smacv2` for the StarCraft II backend, so the two are never pooled.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pandas as pd

from trama_cli import schema
from trama_cli.analysis.runs_index import (
    Run,
    metric_series,
    model_groups,
    read_eval,
    read_metrics,
    recorded_time,
)
from trama_cli.errors import UserError, warn

FORMATS = ("csv", "marl-eval")
ENV_NAMES = {"sim": "trama-sim", "sc2": "smacv2"}
RETURN, WIN = "episode_return", "win_rate"  # marl-eval's metric names in its examples


def merged_metrics(runs: Sequence[Run]) -> pd.DataFrame:
    """Every run's metrics.csv, each row prefixed by task, group, run (task/method/run_id) and seed."""
    group_of = model_groups(runs)
    frames = [read_metrics(r).assign(task=r.task, group=group_of[r.path], run=r.key, seed=r.seed) for r in runs]
    df = pd.concat(frames, ignore_index=True)
    return df[["task", "group", "run", "seed", *schema.METRICS_COLUMNS]]


def _backend(run: Run) -> str:
    env = run.config.get("env")
    return ENV_NAMES.get(env.get("backend", "sim") if isinstance(env, dict) else "sim", "trama-sim")


def _episodes(rows: pd.DataFrame) -> dict[str, list[float]]:
    return {RETURN: [float(v) for v in rows["return"]], WIN: [float(v) for v in rows["won"]]}


def _algorithm(group: str) -> str:
    # marl-eval rejects algorithm names with commas (a --label may have one)
    return group.replace(",", ";")


def _add_run(tree: dict[str, Any], env: str, task: str, algorithm: str, run: dict[str, Any]) -> None:
    runs = tree.setdefault(env, {}).setdefault(task, {}).setdefault(algorithm, {})
    runs[f"run_{len(runs)}"] = run


def _shape_warnings(data: dict[str, Any]) -> None:
    """marl-eval takes the algorithms of an environment's first task and the runs of its first algorithm
    for every task: one warning per environment where the tasks' algorithms or run counts differ."""
    for env, tasks in data.items():
        algorithms = {task: tuple(groups) for task, groups in tasks.items()}
        counts = {(task, alg): len(runs) for task, groups in tasks.items() for alg, runs in groups.items()}
        if len(set(algorithms.values())) > 1:
            first = next(iter(algorithms))
            odd = next(t for t, algs in algorithms.items() if set(algs) != set(algorithms[first]))
            warn(f"marl-eval needs every algorithm on every task of {env}: {first} has "
                 f"{', '.join(algorithms[first])}, {odd} has {', '.join(algorithms[odd])}")
        elif len(set(counts.values())) > 1:
            per_algorithm: dict[str, set[int]] = {}
            for (_, alg), n in counts.items():
                per_algorithm.setdefault(alg, set()).add(n)
            runs_of = {alg: "-".join(str(n) for n in sorted({min(ns), max(ns)})) for alg, ns in per_algorithm.items()}
            warn(f"marl-eval needs the same number of runs per algorithm and task in {env}; runs per task: "
                 + ", ".join(f"{alg} {n}" for alg, n in runs_of.items()))


def marl_eval(runs: Sequence[Run], eval_glob: str = "ood_*.csv") -> dict[str, Any]:
    """The marl-eval JSON of the runs (module docstring); warns, one line each, where marl-eval will not read
    it whole: runs cut to a common number of tests, tasks without every algorithm or with unequal numbers of
    runs, runs without eval rows of their own task, algorithm names changed."""
    group_of = model_groups(runs)
    renamed = sorted({g for g in group_of.values() if _algorithm(g) != g})
    if renamed:
        warn(f"marl-eval rejects algorithm names with commas: {', '.join(renamed)} exported with ';' instead")
    runs = sorted(runs, key=lambda r: (r.task, group_of[r.path], r.seed))
    curves = {}
    for r in runs:
        ret, won = metric_series(r, schema.TEST_RETURN_MEAN), metric_series(r, schema.TEST_WON_MEAN)
        shared = ret.index.intersection(won.index)  # both are logged by every test; never a NaN in the JSON
        curves[r.path] = (ret.loc[shared], won.loc[shared])
    evals = {r.path: read_eval(r, eval_glob) for r in runs}
    data: dict[str, Any] = {}
    # marl-eval indexes every run by the first run's step names, so all runs of an environment share them.
    for env in dict.fromkeys(_backend(r) for r in runs):
        members = [r for r in runs if _backend(r) == env]
        n_steps = min(len(curves[r.path][0]) for r in members)
        longest = max(len(curves[r.path][0]) for r in members)
        if n_steps < longest:
            warn(f"marl-eval needs one step count for every run of {env}: the curves are cut to their first "
                 f"{n_steps} tests (the longest run has {longest})")
        for run in members:
            algorithm = _algorithm(group_of[run.path])
            ret, won = curves[run.path]
            steps: dict[str, Any] = {
                f"step_{i}": {"step_count": int(t), RETURN: [float(ret.loc[t])], WIN: [float(won.loc[t])]}
                for i, t in enumerate(ret.index[:n_steps])
            }
            rows = evals[run.path]
            own = rows[rows["task"] == run.task] if not rows.empty else rows
            if own.empty:
                warn(f"{run.path} has no eval rows of its own task {run.task} in eval/{eval_glob} (`trama ood-eval "
                     "--tasks id,...` writes them): its marl-eval entry has no absolute_metrics")
            else:
                steps["absolute_metrics"] = _episodes(own)
            _add_run(data, env, run.task, algorithm, steps)
            final = {"step_count": recorded_time(run)[1]}
            for task, task_rows in (rows.groupby("task", sort=True) if not rows.empty else []):
                episodes = _episodes(task_rows)
                _add_run(data, f"{env}-eval", str(task), algorithm, {"step_0": {**final, **episodes},
                                                                      "absolute_metrics": episodes})
    if not data:
        raise UserError("no runs to export")
    _shape_warnings(data)
    return data


def check_format(fmt: str | None, suffix: str) -> str:
    """The export format: given, or from the output's suffix (.json = marl-eval, .csv = csv)."""
    if fmt is None:
        by_suffix = {".json": "marl-eval", ".csv": "csv"}
        if suffix not in by_suffix:
            raise UserError(f"cannot tell the format from --out's suffix {suffix!r}; pass --format csv or "
                            "--format marl-eval, or end --out in .csv or .json")
        return by_suffix[suffix]
    if fmt not in FORMATS:
        raise UserError(f"unknown --format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return fmt
