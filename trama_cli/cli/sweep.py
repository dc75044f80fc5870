"""`trama sweep` (run a grid of trainings on an engine) and `trama sweep status`: parse, validate every run
before starting any, hand over to trama_cli/sweep/."""

from __future__ import annotations

import json
import math
from enum import StrEnum
from pathlib import Path

import typer
from rich import box
from rich.console import Console
from rich.table import Table
from typer.core import TyperGroup

from trama_cli.cli.common import App
from trama_cli.errors import UserError


class Engine(StrEnum):
    """Where a sweep's runs execute."""

    local = "local"
    ray = "ray"


class RunByDefault(TyperGroup):
    """`trama sweep ARGS` means `trama sweep run ARGS` unless ARGS start with a subcommand (status).

    TyperGroup is typer's documented hook for a custom group; the context is typer's own (typer carries its
    click, and click itself is no dependency of ours)."""

    def parse_args(self, ctx: typer.Context, args: list[str]) -> list[str]:
        if not args or (args[0] not in self.commands and args[0] not in ("--help", "-h")):
            args = ["run", *args]
        return super().parse_args(ctx, args)


sweep_app = App(cls=RunByDefault, help="Run a grid of trainings (tasks x methods x seeds x variants); see `trama sweep run --help`.",
                no_args_is_help=False)


@sweep_app.command("run")
def sweep_run(
    grid_file: Path = typer.Argument(None, help="Grid YAML (keys: tasks, methods, seeds, t_max, batch_envs, preset, set, variants); flags override it."),
    tasks: str = typer.Option(None, "--tasks", help="Task SPEC, e.g. surcomb4,resurcomb4 or ood1..ood5."),
    methods: str = typer.Option(None, "--methods", help="Comma-separated methods, e.g. trama,qplex,qmix."),
    seeds: str = typer.Option(None, "--seeds", help="Seeds: a range 0..3, a list 0,2,5, or both."),
    overrides: list[str] = typer.Option([], "--set", help="Config override for every run, section.key=value (repeatable)."),
    variants: list[str] = typer.Option(
        [], "--variant", help="One override set of the grid's variant axis, space-separated --set items, e.g. "
        "'learner.lr=1e-4 label=qmix-lr1e-4' (repeatable)."),
    t_max: int = typer.Option(None, "--t-max", help="Env steps per run; raising it later extends finished runs."),
    batch_envs: int = typer.Option(None, "--batch-envs", help="Environments stepped in lock-step (B) in every run."),
    preset: str = typer.Option(None, "--preset", help="As `trama train --preset` (paper or released); default paper."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Root folder of run folders (the sweep folder goes to RUNS_DIR/sweeps/)."),
    name: str = typer.Option(None, "--name", help="Sweep folder name (default: from the grid, the same for the same grid)."),
    engine: Engine = typer.Option(Engine.local, "--engine", help="local: child processes here; ray: Ray tasks (extra trama-cli[ray])."),
    threads: int = typer.Option(1, "--threads-per-run", help="Torch/OMP/MKL threads of each run."),
    parallel: int = typer.Option(None, "--parallel", help="Local engine: runs at a time (default: cores // threads-per-run)."),
    address: str = typer.Option(None, "--address", help="Ray engine: cluster address (auto, ray://host:10001); default: a local Ray."),
    logger: list[str] = typer.Option([], "--logger", help="Mirror each run's metrics to tensorboard or wandb (repeatable)."),
) -> None:
    """Train every run of a grid; the same command again skips finished runs and resumes the others.

    Each run is the run folder `trama train` makes for the same options (runs/<task>/<method>/<run_id>/).
    Every run's config is checked before any starts. A crashed run is retried once from its checkpoint,
    then marked failed while the others go on; Ctrl-C stops every run with a checkpoint. Exit code: 0 all
    done, 1 some failed, 130 stopped."""
    from trama_cli.loggers import check_loggers
    from trama_cli.sweep.engines import LocalEngine, local_parallel, run_sweep
    from trama_cli.sweep.folder import SweepFolder, default_sweep_dir
    from trama_cli.sweep.grid import check_existing, expand, load_grid_file, make_grid, preflight_all

    loggers = check_loggers(logger)
    spec = make_grid(load_grid_file(grid_file) if grid_file else {}, tasks=tasks, methods=methods, seeds=seeds,
                     t_max=t_max, batch_envs=batch_envs, preset=preset, common=overrides, variants=variants)
    runs_dir = runs_dir.resolve()  # children and Ray workers may start elsewhere
    runs = expand(spec, runs_dir)
    for run in runs:
        check_existing(run)
    preflight_all(runs)
    if threads < 1:
        raise UserError(f"--threads-per-run must be at least 1 (got {threads})")
    if engine is Engine.local:
        n_parallel = local_parallel(threads, parallel)
    else:
        from trama_cli.sweep.ray_engine import import_ray

        import_ray()
        if parallel is not None:
            raise UserError("--parallel is for the local engine; Ray runs as many as the cluster's CPUs allow")
    sweep_name = name or (f"{grid_file.stem}-{spec.digest()}" if grid_file else f"sweep-{spec.digest()}")
    folder = SweepFolder(default_sweep_dir(runs_dir, sweep_name))
    folder.runs = folder.read_status()
    console = Console()

    def waiting() -> None:
        console.print(f"waiting for the runs of an earlier sweep process to stop ({folder.path})")

    with folder.locked(wait_s=300.0, on_wait=waiting) as lock_fd:
        folder.write_grid(runs_dir, runs, engine.value)
        console.print(f"sweep {folder.path}: {len(runs)} runs", soft_wrap=True)
        if engine is Engine.local:
            code = run_sweep(runs, folder, LocalEngine(n_parallel, threads, lock_fd), runs_dir, threads=threads,
                             loggers=loggers, say=console.print)
        else:
            from trama_cli.sweep.ray_engine import RayEngine

            ray_engine = RayEngine(threads, folder.path / "stop", address)
            try:
                code = run_sweep(runs, folder, ray_engine, runs_dir, threads=threads, loggers=loggers,
                                 say=console.print)
            finally:
                ray_engine.close()
    ending = {0: "every run is done", 1: "some runs failed (see `trama sweep status`); rerun to retry them",
              130: "stopped; every run is resumable: rerun the same command"}[code]
    console.print(f"{ending}; status: trama sweep status {folder.path}", soft_wrap=True)
    raise typer.Exit(code=code)


@sweep_app.command("status")
def sweep_status(
    sweep: str = typer.Argument(None, help="Sweep folder or name (default: the latest under RUNS_DIR/sweeps)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where to look for sweep names."),
    as_json: bool = typer.Option(False, "--json", help="One JSON object {sweep, runs: [...]} for scripts, instead of the table."),
) -> None:
    """Per run: state, t_env of t_max, last test return and win rate, env-steps/s, ETA; failed runs' last log line."""
    from trama_cli.sweep.folder import SweepFolder, find_sweep_dir
    from trama_cli.sweep.status import status_rows, sweep_left

    folder = SweepFolder.open(find_sweep_dir(sweep, runs_dir))
    rows = status_rows(folder)
    left = sweep_left(rows)
    if as_json:
        typer.echo(json.dumps({"sweep": str(folder.path), "runs": [r.as_dict() for r in rows],
                               "left": {"runs": left.runs, "run_s": left.run_s, "estimated": left.estimated}}))
        return
    console = Console()
    console.print(status_table(str(folder.path), rows))
    console.print(left_line(len(rows), left))


def left_line(n_runs: int, left) -> str:
    """One line under the table: what is left, in run time (divide by --parallel for wall time)."""
    if left.runs == 0:
        return f"every run is done ({n_runs})"
    head = f"{n_runs - left.runs} of {n_runs} runs done; {left.runs} left"
    if left.run_s is None:
        return head + " (no rate measured yet)"
    guess = f", {left.estimated} of them at the sweep's median rate" if left.estimated else ""
    return f"{head}: {_duration(left.run_s) or '0 min'} of run time{guess} (wall time: divide by --parallel)"


def status_table(title: str, rows: list) -> Table:
    """The sweep's runs, one line each on an 80-column terminal for the usual task/method/run names."""
    # Numbers never wrap (a number split over lines misreads); the run name folds only when it must; the
    # log-line column appears only when a run failed.
    table = Table(title=title, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    table.add_column("run", overflow="fold")
    for column in ("state", "t_env", "return", "win", "steps/s", "ETA"):
        table.add_column(column, no_wrap=True, justify="left" if column == "state" else "right")
    errors = any(r.error for r in rows)
    if errors:
        table.add_column("last log line", overflow="fold", min_width=20)
    for r in rows:
        cells = [r.run, r.state, f"{_steps(r.t_env)}/{_steps(r.t_max)}", _num(r.test_return, ".3f"), _num(r.test_won, ".2f"),
                 _num(r.env_steps_per_s, ",.0f"), _duration(r.eta_s)]
        table.add_row(*cells, *([r.error or ""] if errors else []))
    return table


def _num(value: float | None, fmt: str) -> str:
    return "" if value is None or math.isnan(value) else format(value, fmt)


def _steps(n: int) -> str:
    """495k, 1M, 1.25M; exact below 10,000 (tiny runs)."""
    if n < 10_000:
        return f"{n:,}"
    if n < 1_000_000:
        return f"{n / 1e3:.0f}k"
    return f"{n / 1e6:.2f}".rstrip("0").rstrip(".") + "M"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return ""
    minutes = seconds / 60
    return f"{minutes:.0f} min" if minutes < 120 else f"{minutes / 60:.1f} h"


def register(app: App) -> None:
    """Add `sweep` (and `sweep status`)."""
    app.add_typer(sweep_app, name="sweep")
