"""The experiment layer: a new run, a resumed run, evaluations and reference rollouts, as functions.

The CLI (trama_cli/cli/) parses options, calls these and prints; the sweep engine calls the same ones, so a
run made by `trama sweep` is the run `trama train` would make. Every check that can fail on user input
runs before anything is written (UserError: one line, exit 2). torch and the learn/ stack load inside the
functions, so importing this module stays light (`trama --help` loads no torch).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from trama_cli.config import Config, apply_overrides, resolve_method, validate
from trama_cli.errors import MissingCheckpoint, UserError, warn

if TYPE_CHECKING:
    import pandas as pd

    from trama_cli.analysis.runs_index import Run
    from trama_cli.learn.build import EnvFactory
    from trama_cli.runs import RunFolder


def resolve_new_config(
    task: str,
    method: str,
    seed: int,
    t_max: int | None,
    batch_envs: int | None,
    overrides: list[str],
    *,
    mixer: str | None = None,
    n_cl: str | None = None,
    ablation: str | None = None,
    backend: str | None = None,
    preset: str = "paper",
    device: str | None = None,
    sim_device: str | None = None,
) -> Config:
    """The full config of a new run: CLI options, the preset's values, then --set overrides, then
    the task's defaults (task_defaults.resolve).

    --backend, --device and --sim-device (when given) set env.backend, device and env.sim_device after the
    --set overrides; the devices are then resolved ("auto" -> cuda or cpu), so config.yaml records them. A
    preset other than "paper" that changes anything for the method adds "-<preset>" to the label after the
    method (and mixer).

    TRAMA's --mixer / --n-cl / --ablation set the trama section; the run's label (and so its default name)
    records the mixer and the ablations, e.g. "trama+no-init+jt"."""
    from trama_cli.config import apply_values
    from trama_cli.presets import check_preset, preset_values
    from trama_cli.task_defaults import resolve
    from trama_cli.tasks import get_task
    from trama_cli.trama.config import run_label, with_cli_options

    method = resolve_method(method)
    given = [flag for flag, v in (("--mixer", mixer), ("--n-cl", n_cl), ("--ablation", ablation)) if v is not None]
    if given and method != "trama":
        raise UserError(f"{', '.join(given)} only apply to TRAMA; add --method trama or drop them")
    resolved = get_task(task)
    preset = check_preset(preset)
    cfg = Config(task=resolved.name, method=method, seed=seed, preset=preset)
    if t_max is not None:
        cfg = replace(cfg, t_max=t_max)
    if batch_envs is not None:
        cfg = replace(cfg, batch_envs=batch_envs)
    values = preset_values(preset, method)
    cfg = apply_values(cfg, values)
    cfg = apply_overrides(cfg, overrides)
    if backend is not None:
        cfg = replace(cfg, env=replace(cfg.env, backend=backend))
    cfg = with_devices(cfg, device, sim_device)
    flags = {"task": "the TASK argument", "method": "the --method option", "preset": "the --preset option"}
    for key, flag in flags.items():
        if any(o.split("=", 1)[0].strip() == key for o in overrides):
            raise UserError(f"set {key} with {flag}, not --set")
    suffix = f"-{preset}" if values else ""
    labelled = any(o.split("=", 1)[0].strip() == "label" for o in overrides)
    if method == "trama":
        cfg = replace(cfg, trama=with_cli_options(cfg.trama, mixer=mixer, n_cl=n_cl, ablation=ablation))
        if not labelled:
            cfg = replace(cfg, label=run_label(cfg.trama, preset_suffix=suffix))
    elif suffix and not labelled:
        cfg = replace(cfg, label=method + suffix)
    cfg = resolve(cfg, task=resolved)  # the task's epsilon anneal and n_cl, before any write
    validate(cfg)
    from trama_cli.devices import resolve_devices  # torch: loaded once the input is known good

    return resolve_devices(cfg)

def with_devices(cfg: Config, device: str | None, sim_device: str | None) -> Config:
    """`cfg` with --device / --sim-device where given."""
    if device is not None:
        cfg = replace(cfg, device=device)
    if sim_device is not None:
        cfg = replace(cfg, env=replace(cfg.env, sim_device=sim_device))
    return cfg


def preflight(cfg: Config) -> None:
    """Build one env and the method's networks, so a bad backend or method x task fails before any write.

    On backend sc2 this checks that SMACv2 and StarCraft II are installed; the game itself does not start.
    """
    from trama_cli.envs import close_env
    from trama_cli.learn.build import build_agent_and_method, default_env_factory
    from trama_cli.learn.methods import EnvSpec
    from trama_cli.nets.gru_sequence import resolved_kernel_on

    resolved_kernel_on(cfg.learner.gru_kernel, cfg.device)  # learner.gru_kernel=cpp without a compiler (or on cuda): fails here
    env = default_env_factory(cfg.env.backend)(cfg.task, 1, 0)
    try:
        build_agent_and_method(cfg, EnvSpec.from_env_info(env.env_info))
    except ValueError as err:
        raise UserError(f"{cfg.method} cannot run on {cfg.task}: {err}") from None
    finally:
        close_env(env)  # sc2: end the worker processes


def config_from_file(path: Path, *, seed: int | None = None, t_max: int | None = None,
                     overrides: Sequence[str] = (), device: str | None = None, sim_device: str | None = None) -> Config:
    """`trama train --config FILE`: the config a config.yaml holds (a run folder's, or one `trama sweep` wrote),
    then --seed, --t-max and --set where given, resolved and validated as a new run's."""
    from trama_cli.config import load_config_yaml
    from trama_cli.devices import resolve_devices
    from trama_cli.task_defaults import resolve

    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise UserError(f"--config {path}: cannot read it ({err.strerror or err})") from None
    cfg = load_config_yaml(text)
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if t_max is not None:
        cfg = replace(cfg, t_max=t_max)
    cfg = with_devices(apply_overrides(cfg, list(overrides)), device, sim_device)
    cfg = resolve(cfg)
    validate(cfg)
    return resolve_devices(cfg)


def new_run(cfg: Config, runs_dir: Path, name: str | None = None, *, command: list[str] | None = None) -> RunFolder:
    """Create the run folder of a resolved config (resolve_new_config), after every check: the folder must
    not exist yet and the env and networks must build (preflight)."""
    from trama_cli.runs import RunFolder, run_dir_for

    path = run_dir_for(runs_dir, cfg, name)
    if path.exists():
        raise UserError(f"run folder {path} already exists; pass --resume {path} to continue it, or --name NEW")
    preflight(cfg)
    return RunFolder.create(path, cfg, command=sys.argv if command is None else command)


def resume_run(
    run_dir: Path, t_max: int | None, checkpoint: str = "latest", *, device: str | None = None,
    sim_device: str | None = None, command: list[str] | None = None,
) -> tuple[RunFolder, Config, str]:
    """Validate a resume before any write; the run, its config (with --t-max, --device and --sim-device) and the
    checkpoint step to load. A run moves to another device with --device; config.yaml then says so.

    Without any checkpoint (stopped before its first one) the run starts over: the step is "latest" then."""
    if checkpoint in ("best", "model"):
        raise UserError(f"--resume continues from latest or a t_env step ({checkpoint} keeps no replay buffer or "
                        "optimiser); pass one of those")
    from trama_cli.devices import resolve_devices
    from trama_cli.runs import RunFolder

    run = RunFolder.open(run_dir)
    saved = run.load_config()
    cfg = with_devices(saved, device, sim_device)
    start_from, done_t, wall_s = "latest", 0, 0.0
    if checkpoint != "latest" or run.checkpoint_steps():
        path, state = run.load_state(checkpoint)  # corrupt -> UserError (or the previous one, with a warning)
        start_from, done_t = path.name, int(path.name)
        wall_s = float(state.get("counters", {}).get("wall_s") or 0.0)
    if t_max is not None:
        if t_max < done_t:
            raise UserError(f"--t-max {t_max} is below the run's t_env {done_t}; pass --t-max {done_t} or more")
        cfg = replace(cfg, t_max=t_max)
    validate(cfg)
    cfg = resolve_devices(cfg)
    if cfg != saved:
        from trama_cli.config import config_to_yaml
        from trama_cli.runs import atomic_write_text

        atomic_write_text(run.config_path, config_to_yaml(cfg))
    run.write_run_json(command=sys.argv if command is None else command, t_env=done_t, wall_s=wall_s)
    return run, cfg, start_from


ROLLOUT_POLICIES = ("random", "scripted")


def rollout(task_name: str, policy: str, episodes: int, seed: int, batch: int, backend: str = "sim") -> dict[str, object]:
    """Roll out a reference policy for `episodes` episodes in rounds of `batch` lock-step envs, through the
    runner's episode loop; per-episode and summary stats.

    Every round resets all envs and runs until all have ended; the first `episodes` episodes in
    (round, env) order are kept, so the result does not depend on which episodes end first.
    The scripted policy reads the simulator's unit state, so it needs backend "sim".
    """
    from trama_cli.tasks import get_task

    task = get_task(task_name)
    if policy not in ROLLOUT_POLICIES:
        raise UserError(f"unknown policy {policy!r}; pass one of {', '.join(ROLLOUT_POLICIES)}")
    if episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
    if batch < 1:
        raise UserError(f"--batch must be at least 1, got {batch}")
    if policy == "scripted" and backend != "sim":
        raise UserError(f"the scripted policy reads the simulator's unit state; use --policy random with --backend {backend}")
    import torch

    from trama_cli.envs import close_env, make_env
    from trama_cli.envs.policies import random_actions, scripted_actions
    from trama_cli.learn.runner import play_episodes

    batch = min(batch, episodes)
    env = make_env(task, batch, seed=seed, backend=backend)
    gen = torch.Generator().manual_seed(seed + 1)

    def choose(t: int, obs: torch.Tensor, avail: torch.Tensor,
               running: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        return (random_actions(avail, gen) if policy == "random" else scripted_actions(env)), {}

    returns: list[float] = []
    wins: list[bool] = []
    lengths: list[int] = []
    ids: list[int] = []
    try:
        with torch.inference_mode():
            while len(returns) < episodes:
                _, stats = play_episodes(env, choose, reset=bool(returns))  # a new env is already reset
                returns += stats.returns.tolist()
                wins += stats.won.tolist()
                lengths += stats.lengths.tolist()
                ids += stats.task_ids.tolist()
    finally:
        close_env(env)  # the sc2 backend ends its games
    returns, wins, lengths, ids = returns[:episodes], wins[:episodes], lengths[:episodes], ids[:episodes]
    labels = env.task_labels

    def summary(sel: list[int]) -> dict[str, float]:
        r = torch.tensor([returns[i] for i in sel])
        return {"episodes": len(sel), "win_rate": sum(wins[i] for i in sel) / len(sel),
                "return_mean": float(r.mean()), "return_std": float(r.std(unbiased=False)),
                "length_mean": sum(lengths[i] for i in sel) / len(sel)}

    per_task = {labels[t]: summary([i for i, x in enumerate(ids) if x == t]) for t in sorted(set(ids))}
    return {"task": task.name, "policy": policy, "seed": seed, "backend": backend,
            "overall": summary(list(range(len(returns)))), "per_task": per_task}


def export_model(run_dir: Path, *, checkpoint: str = "latest", out: Path | None = None,
                 env_factory: EnvFactory | None = None) -> tuple[Path, int, int]:
    """`trama export-model`: the checkpoint's greedy policy as a model file (learn/checkpoint.py
    model_file_state), written atomically to `out` (default RUN_DIR/model.pt); (file, t_env, bytes)."""
    from trama_cli.learn.checkpoint import model_file_state
    from trama_cli.learn.evaluate import load_policy
    from trama_cli.runs import RunFolder, atomic_torch_save

    run = RunFolder.open(run_dir)
    if checkpoint == "model":
        raise UserError("--checkpoint model is the file export-model writes; export from latest, best or a t_env")
    target = Path(out) if out is not None else run.model_path
    if target.is_dir():
        raise UserError(f"--out {target} is a folder; pass a file, e.g. {target / 'model.pt'}")
    _, state = run.load_state(checkpoint)
    t_env = int(state["counters"]["t_env"])
    cfg = run.load_config()
    policy = load_policy(run.path, cfg.task, 1, 0, checkpoint, env_factory, device="cpu")
    try:
        from trama_cli.learn.methods import EnvSpec

        model = model_file_state(policy.agent, policy.method, cfg, EnvSpec.from_env_info(policy.env.env_info), t_env)
    finally:
        from trama_cli.envs import close_env

        close_env(policy.env)
    target.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(model, target)
    return target, t_env, target.stat().st_size


def evaluate(run_dir: Path, *, checkpoint: str = "latest", task: str | None = None, episodes: int = 32, seed: int = 0,
             backend: str | None = None, device: str = "auto", sim_device: str = "cpu",
             class_input: str = "predicted") -> tuple[pd.DataFrame, Path, dict[str, float]]:
    """Greedy episodes of a saved policy, written under RUN_DIR/eval/; (rows, file, mean and std summary)."""
    from trama_cli.learn.evaluate import evaluate_run, summary, write_eval

    frame = evaluate_run(run_dir, task=task, episodes=episodes, seed=seed, checkpoint=checkpoint, backend=backend,
                         device=device, sim_device=sim_device, class_input=class_input)
    out = write_eval(run_dir, frame, checkpoint, str(frame["task"].iloc[0]), seed, class_input)
    return frame, out, summary(frame)


@dataclass
class OodEvaluation:
    """What ood_eval measured: every model's per-episode rows and how the OOD report lays them out."""

    episodes: pd.DataFrame
    tasks: list[str]  # table rows, analysis/specs.py table_order
    labels: list[str]  # table columns: one per model group (analysis/runs_index.py model_groups)
    id_tasks: set[str]  # the runs' own (training) tasks


def check_ood_options(episodes: int, threshold: float, reps: int, checkpoint: str, out: Path) -> None:
    """ood-eval's numeric options and output folder, checked before any evaluation runs."""
    if episodes < 1:
        raise UserError(f"--episodes must be at least 1 (got {episodes})")
    if not 0.0 <= threshold <= 1.0:
        raise UserError(f"--threshold is a share of agent-steps in [0, 1] (got {threshold})")
    if reps < 100:
        raise UserError(f"--reps must be at least 100 for a usable bootstrap CI (got {reps})")
    if checkpoint not in ("latest", "best", "model") and not checkpoint.isdigit():
        raise UserError(f"--checkpoint {checkpoint!r} is not latest, best, model or a t_env step")
    check_out_dir(out)


def check_out_dir(out: Path) -> None:
    """An output folder may exist (files in it are replaced) but must not be a file."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; pass a folder")


def class_modes(class_inputs: Sequence[str], run: Run) -> list[str]:
    """The evaluations `--class-input` asks of one TRAMA run: `fixed` becomes fixed-0..fixed-(n_cl-1)."""
    from trama_cli.trama.config import class_input_modes

    return [m for mode in class_inputs for m in class_input_modes(mode, run.n_cl or 2)]


def ood_eval(runs: list[Run], task_list: list[str], *, episodes: int, seed: int, checkpoint: str,
             backend: str | None = None, device: str | None = None, sim_device: str | None = None,
             on_job: Callable[[int, int, str], None] | None = None,
             class_inputs: Sequence[str] = ("predicted",)) -> OodEvaluation:
    """Evaluate every run on each task of the parsed SPEC `task_list` (`id`: the run's own task).

    TRAMA runs are evaluated once per `class_inputs` mode (trama/config.py CLASS_INPUTS; `fixed` once per
    class), other methods once.
    Each run's rows go to RUN_DIR/eval/<runs_index.ood_eval_file>, written only once every evaluation
    succeeded; ablated rows are labelled `<group> (random class)`. A run without the checkpoint is left out
    with a warning (UserError when none has it). `on_job(done, total, what)` is told before each evaluation
    starts."""
    import pandas as pd

    from trama_cli import schema
    from trama_cli.analysis.outputs import write_csv_atomic
    from trama_cli.analysis.runs_index import ablated_label, model_groups, ood_eval_file, table_labels
    from trama_cli.analysis.specs import resolve_for_run, table_order
    from trama_cli.devices import resolve_device
    from trama_cli.learn.evaluate import evaluate_run

    given = {"device": device, "sim_device": sim_device}  # as backend: passed on only when given
    on_devices = {k: resolve_device(v, f"--{k.replace('_', '-')}") for k, v in given.items() if v is not None}
    group_of = model_groups(runs)  # models are pooled by config, not by label alone
    on_backend = {} if backend is None else {"backend": backend}  # default: each run's own backend
    jobs = [(run, task, mode) for run in runs for task in resolve_for_run(task_list, run.task)
            for mode in (class_modes(class_inputs, run) if run.method == "trama" else ("predicted",))]
    per_run: list[tuple[Path, str, pd.DataFrame]] = []
    skipped: dict[Path, str] = {}
    for done, (run, task, mode) in enumerate(jobs):
        if run.path in skipped:
            continue
        if on_job is not None:
            ablation = "" if mode == "predicted" else f", {mode} class"
            on_job(done, len(jobs), f"{run.label} {run.run_id} on {task} ({episodes} episodes{ablation})")
        by_mode = {} if mode == "predicted" else {"class_input": mode}  # rows as before unless ablated
        try:
            rows = evaluate_run(run.path, task=task, episodes=episodes, seed=seed, checkpoint=checkpoint,
                                **on_backend, **on_devices, **by_mode)
        except MissingCheckpoint as err:  # e.g. a run still before its first checkpoint: the others go on
            skipped[run.path] = str(err)
            continue
        missing = [c for c in schema.EVAL_COLUMNS if c not in rows.columns]
        if missing:
            raise UserError(f"evaluation of {run.path} on {task} returned no {', '.join(missing)}; update trama")
        identity = {"label": ablated_label(group_of[run.path], mode), "run_id": run.key, "method": run.method,
                    "model_seed": run.seed, "checkpoint": checkpoint}
        rows = pd.concat([pd.DataFrame(identity, index=rows.index),
                          rows.drop(columns=list(identity), errors="ignore").assign(task=task)], axis=1)
        per_run.append((run.path, ood_eval_file(task, mode), rows))
    if not per_run:
        raise UserError(f"none of the {len(runs)} runs has a {checkpoint} checkpoint; {next(iter(skipped.values()))}")
    for why in skipped.values():
        warn(f"not evaluated: {why}")
    for path, name, rows in per_run:
        write_csv_atomic(path / "eval" / name, rows)
    id_tasks = {r.task for r in runs if r.path not in skipped}
    episodes_frame = pd.concat([r for _, _, r in per_run], ignore_index=True)
    labels = table_labels(list(group_of.values()), set(episodes_frame["label"]))
    return OodEvaluation(episodes=episodes_frame, tasks=table_order(task_list, id_tasks), labels=labels,
                         id_tasks=id_tasks)
