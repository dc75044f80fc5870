"""The core API: what `trama train`, `evaluate`, `ood-eval` and `cluster` do, as Python functions.

    import trama_cli
    from trama_cli.config import Config
    run = trama_cli.train(Config(task="surcomb4", method="qmix", t_max=20_000), runs_dir="runs")
    rows = trama_cli.evaluate(run.path, task="ood1", episodes=32)

`train` resolves a config exactly as the CLI does (the task's defaults, validation, devices), creates the run
folder and trains on `threads` torch threads, so the same config and seed give the same metrics.csv from Python
and from `trama train`. The thread count is put back afterwards. Ctrl-C raises KeyboardInterrupt at once and
keeps the latest checkpoint (`resume` continues from it); the CLI's round-boundary stop is the command's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from trama_cli.config import Config
    from trama_cli.learn.build import EnvFactory
    from trama_cli.learn.experiment import OodEvaluation
    from trama_cli.runs import RunFolder


def _with_threads(threads: int | None, work: Any) -> Any:
    import torch

    from trama_cli.threads import train_threads

    before = torch.get_num_threads()
    torch.set_num_threads(train_threads(threads))
    try:
        return work()
    finally:
        torch.set_num_threads(before)


def train(cfg: Config, runs_dir: str | Path = "runs", *, name: str | None = None, threads: int | None = 1,
          env_factory: EnvFactory | None = None) -> RunFolder:
    """Create the run folder of `cfg` under `runs_dir` (<task>/<method>/<name or label_seed>) and train it."""
    from trama_cli.config import validate
    from trama_cli.devices import resolve_devices
    from trama_cli.learn.build import default_env_factory
    from trama_cli.learn.experiment import new_run
    from trama_cli.learn.loop import train as train_loop
    from trama_cli.task_defaults import resolve

    cfg = resolve(cfg)
    validate(cfg)
    cfg = resolve_devices(cfg)
    run = new_run(cfg, Path(runs_dir), name, command=["trama_cli.train", repr(cfg)])
    factory = env_factory or default_env_factory(cfg.env.backend, cfg.env.sim_device)
    _with_threads(threads, lambda: train_loop(cfg, run, factory))
    return run


def resume(run_dir: str | Path, *, t_max: int | None = None, checkpoint: str = "latest", threads: int | None = 1,
           env_factory: EnvFactory | None = None) -> RunFolder:
    """Continue a run exactly from `checkpoint` (to `t_max`, default the run's), as `trama train --resume`."""
    from trama_cli.learn.build import default_env_factory
    from trama_cli.learn.experiment import resume_run
    from trama_cli.learn.loop import train as train_loop

    run, cfg, step = resume_run(Path(run_dir), t_max, checkpoint, command=["trama_cli.resume", str(run_dir)])
    factory = env_factory or default_env_factory(cfg.env.backend, cfg.env.sim_device)
    _with_threads(threads, lambda: train_loop(cfg, run, factory, resume=True, checkpoint=step))
    return run


def evaluate(run_dir: str | Path, *, task: str | None = None, episodes: int = 32, seed: int = 0,
             checkpoint: str = "latest", class_input: str = "predicted", env_factory: EnvFactory | None = None,
             device: str = "auto") -> pd.DataFrame:
    """Greedy episodes of a saved policy, one row per episode (schema.EVAL_COLUMNS ...); writes nothing."""
    from trama_cli.learn.evaluate import evaluate_run

    return evaluate_run(Path(run_dir), task=task, episodes=episodes, seed=seed, checkpoint=checkpoint,
                        env_factory=env_factory, device=device, class_input=class_input)


def ood_eval(run_dirs: Sequence[str | Path], tasks: str = "id,ood1..ood5", *, episodes: int = 50, seed: int = 0,
             checkpoint: str = "latest", class_inputs: Sequence[str] = ("predicted",)) -> OodEvaluation:
    """`trama ood-eval` without its report: every run found under `run_dirs` on each task of the SPEC; each
    run's rows also go to RUN_DIR/eval/ as the command writes them."""
    from trama_cli.analysis.runs_index import find_runs
    from trama_cli.analysis.specs import parse_task_spec
    from trama_cli.learn.experiment import ood_eval as evaluate_all

    runs = find_runs([Path(p) for p in run_dirs])
    return evaluate_all(runs, parse_task_spec(tasks), episodes=episodes, seed=seed, checkpoint=checkpoint,
                        class_inputs=class_inputs)


def cluster(run_dir: str | Path, *, checkpoint: str = "latest", episodes: int = 64, n_cl: int | None = None,
            seed: int = 0, write: bool = True) -> Any:
    """`trama cluster`: greedy episodes embedded and clustered; the report (and RUN_DIR/clusters/<name>/ when
    `write`)."""
    from trama_cli.analysis.cluster_report import cluster_run, write_report

    report, name = cluster_run(Path(run_dir), checkpoint=checkpoint, episodes=episodes, n_cl=n_cl, seed=seed)
    if write:
        write_report(Path(run_dir), report, name)
    return report
