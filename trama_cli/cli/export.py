"""`trama export`: run folders as one merged CSV, or as marl-eval's JSON (trama_cli/analysis/export.py)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from trama_cli.cli.common import App
from trama_cli.cli.ood import default_run_dirs
from trama_cli.errors import UserError


def export(
    run_dirs: list[Path] = typer.Argument(None, help="Run folders or folders above them (default: ./runs)."),
    out: Path = typer.Option(..., "--out", help="The file to write (replaced atomically); .json = marl-eval, .csv = csv unless --format says."),
    fmt: str | None = typer.Option(None, "--format", help="csv: every metrics.csv row, named by its run; marl-eval: instadeepai/marl-eval's JSON (training curves, and every evaluated task's episodes)."),
    pattern: str = typer.Option("ood_*.csv", "--eval-glob", help="marl-eval: which eval/ files give the per-episode absolute metrics (default: ood-eval's)."),
) -> None:
    """Write the runs' results as one file for other tools: a merged tidy CSV, or marl-eval / rliable JSON."""
    from trama_cli.analysis.export import check_format, marl_eval, merged_metrics
    from trama_cli.analysis.outputs import write_csv_atomic, write_text_atomic
    from trama_cli.analysis.runs_index import find_runs
    from trama_cli.analysis.usable import metrics_keys, usable_runs

    kind = check_format(fmt, out.suffix.lower())
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; pass a file, e.g. --out results.{'json' if kind == 'marl-eval' else 'csv'}")
    existing = next(p for p in (out.parent, *out.parent.parents) if p.exists())
    if not existing.is_dir():
        raise UserError(f"--out {out} cannot be written: {existing} is a file, not a folder")
    paths = default_run_dirs(run_dirs, "trama export runs/surcomb4 --out results.json")
    runs = find_runs(paths)
    if kind == "csv":
        runs = usable_runs(runs, metrics_keys())
        frame = merged_metrics(runs)
        write = lambda: write_csv_atomic(out, frame)  # noqa: E731
    else:
        from trama_cli import schema

        runs = usable_runs(runs, metrics_keys(schema.TEST_RETURN_MEAN, schema.TEST_WON_MEAN))
        text = json.dumps(marl_eval(runs, pattern), indent=1, allow_nan=False) + "\n"
        write = lambda: write_text_atomic(out, text)  # noqa: E731
    try:
        write()
    except OSError as err:
        raise UserError(f"cannot write --out {out}: {err.strerror or err}") from None
    typer.echo(f"wrote {out} ({kind}, {len(runs)} runs)")


def export_model(
    run_dir: Path = typer.Argument(..., help="A run folder (its checkpoints/)."),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="Checkpoint to export: latest, best or a t_env."),
    out: Path = typer.Option(None, "--out", help="The model file to write (default: RUN_DIR/model.pt, replaced atomically)."),
) -> None:
    """Write what greedy evaluation needs (agent; TRAMA's predictor, class representation, VQ-VAE and f_psi;
    the config) as one small file. `trama evaluate` and `trama ood-eval` read RUN_DIR/model.pt when the folder
    has no checkpoints (a run summary), or with --checkpoint model; it loads weights-only, like checkpoints."""
    from trama_cli.learn.experiment import export_model as write_model

    path, t_env, size = write_model(run_dir, checkpoint=checkpoint, out=out)
    typer.echo(f"wrote {path} (t_env {t_env}, {size / 1024:.0f} KiB)")


def register(app: App) -> None:
    """Add `export` and `export-model`."""
    app.command("export")(export)
    app.command("export-model")(export_model)
