"""`trama plot KIND RUN_DIR...` (figure + the CSV behind it) and `trama table KIND PATH...` (CSV, Markdown, LaTeX)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from trama_cli import schema
from trama_cli.analysis.choices import BANDS, DEFAULT_OOD_THRESHOLD
from trama_cli.analysis.specs import parse_steps, parse_task_spec, table_order
from trama_cli.cli.ood import default_run_dirs
from trama_cli.errors import UserError
from trama_cli.learn.experiment import check_out_dir

if TYPE_CHECKING:
    from trama_cli.analysis.runs_index import Run

# The analysis modules (pandas, scipy, matplotlib) load inside the commands, after the input is checked.

PLOT_KINDS = {
    "learning-curves": "test return and win rate vs t_env per method, mean over seeds with a --band",
    "cumulative-return": "area under the mean test-return curve / (max return x t_env span), per method and n_cl",
    "prediction-accuracy": "TRAMA predictor accuracy at --t-env x t_episode 0/10/20/30, tables + heatmap",
    "clustering": "preserved-label ratio, classifier loss and cluster ARI vs the unit combinations over training, per label",
    "embedding": "trajectory embeddings of a `trama cluster` output, PCA to 2-D, coloured by class",
    "ablation": "mean test-return curves of ablation variants (labels) on one task",
    "task-returns": "test return per unit combination of the training task vs t_env, per method",
}
TABLE_KINDS = {
    "ood": "OOD return / win-rate tables from the runs' eval/ood_*.csv rows",
    "prediction-accuracy": "predictor accuracy tables from metrics.csv",
    "computational-costs": "module costs from benchmark CSVs (PATHs are CSV files or folders of them)",
    "training-time": "training wall time per run from run.json",
}
SINGLE_RUN_KINDS = {"embedding"}
TRAMA_KINDS = {"prediction-accuracy", "clustering"}
"""Kinds that read TRAMA's own metrics: other methods' runs are left out without a warning."""
CURVE_KINDS = ("learning-curves", "task-returns", "clustering", "ablation")  # the kinds --smooth applies to
NEEDED_KEYS = {
    "learning-curves": (schema.TEST_RETURN_MEAN, schema.TEST_WON_MEAN),
    "cumulative-return": (schema.TEST_RETURN_MEAN,),
    "ablation": (schema.TEST_RETURN_MEAN,),
    "task-returns": (schema.TEST_RETURN_MEAN,),  # the per-combination keys are logged beside it
    "clustering": (schema.CLUSTER_CLASSIFIER_LOSS,),  # logged at each clustering; the preserved ratio from the second
    "prediction-accuracy": tuple(schema.pred_acc_key(t) for t in schema.PRED_ACC_TIMESTEPS),
}
"""metrics.csv keys each kind reads; a run without them is skipped with a warning."""
DEFAULT_MULTI_OUT = Path("figures")
DEFAULT_TABLE_OUT = Path("tables")


def runs_with_metrics(kind: str, paths: list[Path]) -> list[Run]:
    """The runs under `paths` that have what `kind` reads from metrics.csv (others skipped, warned)."""
    from trama_cli.analysis.runs_index import find_runs, trama_runs
    from trama_cli.analysis.usable import metrics_keys, usable_runs

    runs = find_runs(paths)
    if kind in TRAMA_KINDS:
        runs = trama_runs(runs, kind)
    lacks = metrics_keys(*NEEDED_KEYS[kind])
    if kind == "clustering" and all(lacks(r) for r in runs):
        return runs  # none clustered: plots.clustering's error says how to make clustering start earlier
    return usable_runs(runs, lacks)


def register(app: typer.Typer) -> None:
    """Add this group's commands to the app."""
    app.command("plot")(plot)
    app.command("table")(table)


def _kind(kind: str | None, kinds: dict[str, str], command: str) -> str:
    if kind is None:
        raise UserError(f"say what to {command}: trama {command} KIND ..., KIND one of {', '.join(kinds)}")
    if kind not in kinds:
        raise UserError(f"unknown {command} kind {kind!r}; choose one of {', '.join(kinds)}")
    return kind


def _default_out(kind: str, paths: list[Path]) -> Path:
    """Single-run kinds: the figures/ folder of the run at or above the first path; others ./figures."""
    if kind not in SINGLE_RUN_KINDS:
        return DEFAULT_MULTI_OUT
    first = paths[0].resolve()
    run = next((p for p in (first, *first.parents) if (p / "config.yaml").is_file()), first)
    return run / "figures"


def plot(
    kind: str | None = typer.Argument(None, help="One of: " + "; ".join(f"{k} ({v})" for k, v in PLOT_KINDS.items())),
    run_dirs: list[Path] = typer.Argument(None, help="Run folders or folders above them (default: ./runs); embedding: one run folder or cluster output."),
    out: Path | None = typer.Option(None, "--out", help="Output folder. Default: RUN_DIR/figures for embedding, ./figures for the multi-run kinds."),
    pdf: bool = typer.Option(False, "--pdf", help="Write the figure as PDF instead of PNG."),
    band: str = typer.Option("std", "--band", help="Curve band: " + "; ".join(f"{k} = {v}" for k, v in BANDS.items())),
    max_return: float | None = typer.Option(None, "--max-return", help="cumulative-return normaliser. Default: the task's maximum test return, derived from its reward mode and enemy teams (dense: 20; kills_only: (10E+200)*20/(10E+200+least enemy HP+shield), e.g. ~4.85 for surcomb4). Written into the CSV."),
    t_env: str = typer.Option("1M,3M,5M", "--t-env", help="prediction-accuracy: training steps to report (the nearest logged is used)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap for --band ci."),
    smooth: int = typer.Option(1, "--smooth", help="Curves: each run's centred moving average over this odd number of consecutive logged points (tests; clustering rounds) before the mean over runs (1 = raw). The CSV has the smoothed values and the window."),
) -> None:
    """Make one figure (PNG, or PDF with --pdf) plus the CSV behind it, e.g. `trama plot learning-curves runs/surcomb4`."""
    kind = _kind(kind, PLOT_KINDS, "plot")
    paths = default_run_dirs(run_dirs, f"trama plot {kind} runs/surcomb4")
    if band not in BANDS:
        raise UserError(f"unknown --band {band!r}; choose one of {', '.join(BANDS)}")
    if max_return is not None and not max_return > 0:
        raise UserError(f"--max-return must be positive (got {max_return})")
    if smooth < 1 or smooth % 2 == 0:
        raise UserError(f"--smooth must be an odd number of tests, so the average is centred (got {smooth}); 1 plots "
                        "the raw curves")
    if smooth != 1 and kind not in CURVE_KINDS:
        raise UserError(f"--smooth applies to the curve kinds ({', '.join(CURVE_KINDS)}), not to {kind}")
    targets = parse_steps(t_env)
    out_dir = out if out is not None else _default_out(kind, paths)
    check_out_dir(out_dir)
    if kind == "embedding":
        if len(paths) != 1:
            raise UserError("embedding plots one `trama cluster` output; pass a single RUN_DIR")
        from trama_cli.analysis.embedding import plot_embedding

        written = plot_embedding(paths[0], out_dir, pdf=pdf)
    else:
        runs = runs_with_metrics(kind, paths)
        from trama_cli.analysis import plots
        from trama_cli.analysis.pred_accuracy import write_accuracy

        makers: dict[str, Callable[[list[Run]], list[Path]]] = {
            "learning-curves": lambda r: plots.learning_curves(r, out_dir, band=band, pdf=pdf, seed=seed, smooth=smooth),
            "cumulative-return": lambda r: plots.cumulative_return(r, out_dir, max_return=max_return, pdf=pdf),
            "prediction-accuracy": lambda r: write_accuracy(r, out_dir, t_targets=targets, pdf=pdf),
            "clustering": lambda r: plots.clustering(r, out_dir, band=band, pdf=pdf, seed=seed, smooth=smooth),
            "ablation": lambda r: plots.ablation(r, out_dir, band=band, pdf=pdf, seed=seed, smooth=smooth),
            "task-returns": lambda r: plots.task_returns(r, out_dir, band=band, pdf=pdf, seed=seed, smooth=smooth),
        }
        written = makers[kind](runs)
    for p in written:
        typer.echo(f"wrote {p}")


def table(
    kind: str | None = typer.Argument(None, help="One of: " + "; ".join(f"{k} ({v})" for k, v in TABLE_KINDS.items())),
    paths: list[Path] = typer.Argument(None, help="Run folders (or folders above them); benchmark CSVs for computational-costs."),
    out: Path = typer.Option(DEFAULT_TABLE_OUT, "--out", help="Output folder for <table>.csv, .md and .tex."),
    tasks: str | None = typer.Option(None, "--tasks", help="ood: rows to show, as a SPEC (e.g. 'id,ood1..ood5'); default every task found."),
    pattern: str = typer.Option("ood_*.csv", "--eval-glob", help="ood: which eval/ files of each run to read."),
    threshold: float = typer.Option(DEFAULT_OOD_THRESHOLD, "--threshold", help="ood: TRAMA confidence below which an episode is flagged OOD."),
    t_env: str = typer.Option("1M,3M,5M", "--t-env", help="prediction-accuracy: training steps to report (the nearest logged is used)."),
    reps: int = typer.Option(50_000, "--reps", help="ood: bootstrap resamples for the IQM / probability-of-improvement CIs."),
    pdf: bool = typer.Option(False, "--pdf", help="ood: write the confidence box plot as PDF."),
) -> None:
    """Write one of the paper's tables as CSV, Markdown and LaTeX; each states the statistic it shows."""
    kind = _kind(kind, TABLE_KINDS, "table")
    if kind == "computational-costs" and not paths:
        raise UserError("pass benchmark CSVs, e.g. python benchmarks/train_throughput.py > costs.csv; trama table computational-costs costs.csv")
    items = default_run_dirs(paths, f"trama table {kind} runs/surcomb4")
    check_out_dir(out)
    from trama_cli.analysis.runs_index import find_runs

    runs = find_runs(items) if kind != "computational-costs" else []
    from trama_cli.analysis.cost_tables import (
        computational_costs_table,
        read_benchmarks,
        training_time_table,
        training_times,
    )
    from trama_cli.analysis.pred_accuracy import write_accuracy
    from trama_cli.analysis.tables import write_table
    from trama_cli.analysis.usable import usable_runs, wall_time

    if kind == "computational-costs":
        written = write_table(computational_costs_table(read_benchmarks(items)), out, "computational_costs")
    elif kind == "training-time":
        from trama_cli.analysis.outputs import write_csv_atomic

        per_run = training_times(usable_runs(runs, wall_time))
        written = write_table(training_time_table(per_run), out, "training_time")
        write_csv_atomic(out / "training_time_runs.csv", per_run)  # the runs behind each cell
        written.append(out / "training_time_runs.csv")
    elif kind == "prediction-accuracy":
        written = write_accuracy(runs_with_metrics(kind, items), out, t_targets=parse_steps(t_env), heatmap=False)
    else:
        written = _ood_table(runs, out, tasks, pattern, threshold, reps, pdf)
    for p in written:
        typer.echo(f"wrote {p}")


def _ood_table(runs: list[Run], out: Path, tasks: str | None, pattern: str, threshold: float, reps: int,
               pdf: bool) -> list[Path]:
    from trama_cli.analysis.ood_report import saved_eval_rows, task_order, write_ood_report
    from trama_cli.analysis.usable import eval_rows, usable_runs

    wanted = parse_task_spec(tasks) if tasks else None
    runs = usable_runs(runs, eval_rows(pattern))
    episodes, labels = saved_eval_rows(runs, pattern)
    id_tasks = {r.task for r in runs}
    rows_order = task_order(episodes, id_tasks, wanted)
    if not rows_order:
        raise UserError(f"none of the tasks {', '.join(table_order(wanted or [], id_tasks))} appear in the eval "
                        "rows; check --tasks")
    return write_ood_report(episodes, out, tasks=rows_order, labels=labels, id_tasks=id_tasks, threshold=threshold,
                            pdf=pdf, reps=reps)
