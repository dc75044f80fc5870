"""`trama ood-eval`: evaluate trained models on in- and out-of-distribution tasks, the paper's OOD tables."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from trama_cli.analysis.choices import DEFAULT_OOD_THRESHOLD
from trama_cli.analysis.specs import parse_task_spec
from trama_cli.cli.common import DEVICE_HELP, SIM_DEVICE_HELP, App
from trama_cli.cli.envs import BACKEND_HELP, Backend
from trama_cli.errors import UserError
from trama_cli.trama.config import CLASS_INPUTS

DEFAULT_RUNS = Path("runs")
DEFAULT_OUT = Path("ood_eval")


def default_run_dirs(run_dirs: list[Path] | None, example: str) -> list[Path]:
    """The given run folders, else ./runs (`trama train`'s default --runs-dir) when it exists."""
    if run_dirs:
        return list(run_dirs)
    if not DEFAULT_RUNS.is_dir():
        raise UserError(f"no run folders given and ./{DEFAULT_RUNS} does not exist; pass run folders, e.g. {example}")
    return [DEFAULT_RUNS]


def register(app: App) -> None:
    """Add this group's commands to the app."""
    app.command("ood-eval")(ood_eval)


def ood_eval(
    run_dirs: list[Path] = typer.Argument(None, help="Run folders, or folders above them (e.g. runs/surcomb4); default: ./runs."),
    tasks: str | None = typer.Option(None, "--tasks", metavar="<spec>", show_default=False, help="Required. Task SPEC: ranges and lists, e.g. 'id,ood1..ood5' (id = each run's own task)."),
    episodes: int = typer.Option(50, "--episodes", help="Greedy episodes per model and task (paper: 50; 4 models x 50 = 200 per method)."),
    seed: int = typer.Option(0, "--seed", help="Evaluation seed (the same for every model and task)."),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="Checkpoint of each run: latest, best, a t_env, or model (RUN_DIR/model.pt, what latest reads in a folder without checkpoints)."),
    threshold: float = typer.Option(DEFAULT_OOD_THRESHOLD, "--threshold", help="TRAMA: flag an episode OOD when its predictor confidence is below this."),
    out: Path = typer.Option(DEFAULT_OUT, "--out", help="Folder for the combined rows, tables (CSV, Markdown, LaTeX) and figures."),
    pdf: bool = typer.Option(False, "--pdf", help="Write figures as PDF instead of PNG."),
    reps: int = typer.Option(50_000, "--reps", help="Bootstrap resamples for the IQM and probability-of-improvement CIs."),
    backend: Backend = typer.Option(None, "--backend", help=f"{BACKEND_HELP} Default: each run's backend."),
    device: str = typer.Option(None, "--device", help=f"{DEVICE_HELP} Default: auto."),
    sim_device: str = typer.Option(None, "--sim-device", help=f"{SIM_DEVICE_HELP} Default: cpu."),
    class_input: str = typer.Option("predicted", "--class-input", metavar="<modes>", help="TRAMA: what the agents get as class input, comma-separated: predicted (the method); random (a uniform class per agent and episode, held); matched-random (pi_zeta's class with probability 1/n_cl per agent and episode, else random); oracle (the class f_psi gives the episode's unit combination); fixed (once per class k, every agent on k: the forced-class matrix, forced_class_* files). Each mode but fixed is its own table column; other methods are evaluated once."),
) -> None:
    """Evaluate every model on each task of SPEC; write per-episode rows and the OOD tables.

    Each run's rows also go to RUN_DIR/eval/ood_<task>.csv. Tables show mean ± std across models
    (each model the mean of its episodes), the best per row marked *; TRAMA runs add the predictor
    confidence and the share of episodes flagged OOD at --threshold, with a box plot.
    """
    from trama_cli.analysis.runs_index import find_runs
    from trama_cli.learn.experiment import check_ood_options

    if tasks is None:
        raise UserError("say which tasks to evaluate on, e.g. --tasks id,ood1..ood5")
    task_list = parse_task_spec(tasks)
    class_inputs = parse_class_inputs(class_input)
    runs = find_runs(default_run_dirs(run_dirs, "trama ood-eval runs/surcomb4 --tasks id,ood1..ood5"))
    check_ood_options(episodes, threshold, reps, checkpoint, out)
    # pandas, scipy, matplotlib and torch load only now, once the input is known good.
    from rich.progress import Progress

    from trama_cli.analysis.ood_report import write_ood_report
    from trama_cli.learn.experiment import ood_eval as evaluate_all

    on_terminal = sys.stderr.isatty()
    with Progress(disable=not on_terminal, transient=True) as progress:
        bar = progress.add_task("ood-eval", total=None)

        def on_job(done: int, total: int, what: str) -> None:
            progress.update(bar, total=total, completed=done, description=what)
            if not on_terminal:
                typer.echo(f"evaluating {what}")

        result = evaluate_all(runs, task_list, episodes=episodes, seed=seed, checkpoint=checkpoint,
                              backend=None if backend is None else backend.value, device=device,
                              sim_device=sim_device, on_job=on_job, class_inputs=class_inputs)
    paths = write_ood_report(result.episodes, out, tasks=result.tasks, labels=result.labels, id_tasks=result.id_tasks,
                             threshold=threshold, pdf=pdf, reps=reps, seed=seed)
    for p in paths:
        typer.echo(f"wrote {p}")


def parse_class_inputs(text: str) -> list[str]:
    """`--class-input predicted,random` -> ["predicted", "random"]; unknown or repeated modes fail."""
    modes = [m.strip() for m in text.split(",")]
    bad = [m for m in modes if m not in CLASS_INPUTS]
    if bad:
        raise UserError(f"--class-input: unknown mode {bad[0]!r}; valid (comma-separated): {', '.join(CLASS_INPUTS)}")
    if len(set(modes)) < len(modes):
        raise UserError(f"--class-input names a mode twice: {text!r}")
    return modes
