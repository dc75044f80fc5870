"""Greedy evaluation of a saved run: per-episode rows with schema.EVAL_COLUMNS (+ method columns).

`evaluate_run` also works on another task with the same shapes (the OOD tasks are all protoss 5v5, like
surcomb4); a task whose obs/state/action sizes differ is a UserError naming the mismatch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from trama_cli import schema
from trama_cli.config import Config
from trama_cli.devices import resolve_device
from trama_cli.envs import close_env
from trama_cli.envs.api import BatchedEnv
from trama_cli.learn.build import EnvFactory, build_agent_and_method, default_env_factory, derive_seed
from trama_cli.learn.checkpoint import check_compatible, load_model_state
from trama_cli.learn.methods import EnvSpec, Method
from trama_cli.learn.runner import run_episodes
from trama_cli.nets.agent import RNNAgent
from trama_cli.runs import RunFolder, atomic_write_text
from trama_cli.trama.config import parse_class_input

MAX_ENVS_PER_ROUND = 64
MAX_SC2_ENVS_PER_ROUND = 8
"""Games at once on the real StarCraft II: each env is a game process of several hundred MiB."""


def envs_per_round(episodes: int, backend: str) -> int:
    """How many envs evaluate `episodes` episodes in rounds on `backend`."""
    return min(episodes, MAX_ENVS_PER_ROUND if backend == "sim" else MAX_SC2_ENVS_PER_ROUND)


@dataclass
class LoadedPolicy:
    """A run's saved policy, rebuilt and ready for greedy episodes on `env`."""

    cfg: Config
    checkpoint_dir: Path
    env: BatchedEnv
    agent: RNNAgent
    method: Method


def load_policy(
    run_dir: Path, task: str, n_envs: int, seed: int, checkpoint: str = "latest", env_factory: EnvFactory | None = None,
    *, backend: str | None = None, device: str = "auto", sim_device: str = "cpu",
) -> LoadedPolicy:
    """Open a run folder, build an env of `task` on `backend` (None: the run's) with the simulator on
    `sim_device`, and load the checkpoint's networks onto `device` (whichever device the run trained on).

    A corrupt latest falls back to the previous checkpoint (warned); a corrupt chosen one, shape mismatches
    between the run and `task` and devices this machine lacks are UserErrors.
    """
    run = RunFolder.open(Path(run_dir))
    cfg = replace(run.load_config(), device=resolve_device(device, "--device"))
    resolve_device(sim_device, "--sim-device")  # before anything is built
    path, state = run.load_state(checkpoint)  # a corrupt latest falls back to the previous one, with a warning
    make = env_factory or default_env_factory(backend or cfg.env.backend, sim_device)
    env = make(task, n_envs, derive_seed(seed, "eval"))
    try:
        spec = EnvSpec.from_env_info(env.env_info)
        check_compatible(state, cfg.method, spec, str(path))
        agent, method, learner = build_agent_and_method(cfg, spec)
        load_model_state(learner, method, state, str(path))
    except BaseException:
        close_env(env)  # an sc2 env's games end with the error
        raise
    agent.eval()
    return LoadedPolicy(cfg, path, env, agent, method)


def evaluate_run(
    run_dir: Path,
    task: str | None = None,
    episodes: int = 32,
    seed: int = 0,
    checkpoint: str = "latest",
    env_factory: EnvFactory | None = None,
    backend: str | None = None,
    device: str = "auto",
    sim_device: str = "cpu",
    class_input: str = "predicted",
) -> pd.DataFrame:
    """`episodes` greedy episodes of the run's policy on `task` (None = the run's own task), on `backend`
    (None = the run's configured backend; the sc2 games are ended before returning), the networks on
    `device` and the simulator on `sim_device`.

    Returns one row per episode: schema.EVAL_COLUMNS, then schema.TRAMA_EVAL_COLUMNS (NaN unless the
    method fills them) and any other method columns. Same arguments, same machine: same rows.
    `class_input` (TRAMA only, trama/config.py CLASS_INPUTS, `fixed-<k>` for one class): any mode but
    "predicted" ablates or forces the agents' class input; those rows add a `class_input` column (and
    `oracle_class` under "oracle", whose map comes from a predicted-class pass over the same draws), the
    default ones are as without it.
    """
    from trama_cli.errors import UserError

    if episodes < 1:
        raise UserError(f"--episodes must be >= 1 (got {episodes})")
    run_cfg = RunFolder.open(Path(run_dir)).load_config()
    task_name = task or run_cfg.task
    n_envs = envs_per_round(episodes, backend or run_cfg.env.backend)

    def play(mode: str, oracle: torch.Tensor | None = None) -> pd.DataFrame:
        # a fresh env from the eval seed each time: every mode meets the same episode draws
        policy = load_policy(run_dir, task_name, n_envs, seed, checkpoint, env_factory, backend=backend,
                             device=device, sim_device=sim_device)
        try:
            if mode != "predicted":
                set_class_input(policy, mode, seed, oracle)
            return _episode_rows(policy, task_name, episodes, n_envs, seed)
        finally:
            close_env(policy.env)  # the sc2 backend ends its games

    if class_input == "predicted":
        return play("predicted")
    if parse_class_input(class_input)[0] == "oracle":
        classes = oracle_classes(play("predicted"))
        rows = play("oracle", classes)
        return rows.assign(class_input=class_input, oracle_class=classes.numpy()[rows["task_id"].to_numpy()])
    return play(class_input).assign(class_input=class_input)


def oracle_classes(rows: pd.DataFrame) -> torch.Tensor:
    """[n_task_ids] long: per task id (unit combination) the majority of f_psi's classes (`classifier_class`) of
    its episodes in `rows`, the lowest class on a tie; -1 where no episode of it has one."""
    known = rows[rows["classifier_class"] >= 0] if "classifier_class" in rows else rows.iloc[0:0]
    n_ids = int(rows["task_id"].max()) + 1 if len(rows) else 0
    out = torch.full((max(n_ids, 1),), -1, dtype=torch.long)
    for task_id, classes in known.groupby("task_id")["classifier_class"]:
        out[int(task_id)] = majority_of(classes)
    return out


def majority_of(classes: pd.Series) -> int:
    """The most frequent class of a non-empty series, the lowest on a tie."""
    counts = classes.astype(int).value_counts()
    return int(counts[counts == counts.max()].index.min())


def set_class_input(policy: LoadedPolicy, class_input: str, seed: int, oracle: torch.Tensor | None = None) -> None:
    """Switch a TRAMA policy's class input; the draws have their own stream of the eval seed, so the
    environment's and the predicted runs' randomness are those of the default evaluation."""
    from trama_cli.errors import UserError
    from trama_cli.methods.trama import TramaMethod

    if not isinstance(policy.method, TramaMethod):
        raise UserError(f"--class-input {class_input} applies to TRAMA runs only; this run is {policy.cfg.method}")
    policy.method.set_class_input(class_input, torch.Generator().manual_seed(derive_seed(seed, "class-input")),
                                  oracle_classes=oracle)


def _episode_rows(policy: LoadedPolicy, task_name: str, episodes: int, n_envs: int, seed: int) -> pd.DataFrame:
    cfg, env, agent, method = policy.cfg, policy.env, policy.agent, policy.method
    generator = torch.Generator().manual_seed(derive_seed(seed, "explore"))
    columns: dict[str, list] = {c: [] for c in schema.EVAL_COLUMNS}
    extra: dict[str, list] = {c: [] for c in schema.TRAMA_EVAL_COLUMNS}
    labels = list(env.task_labels)
    done = 0
    for _ in range(math.ceil(episodes / n_envs)):
        batch, stats = run_episodes(
            env, agent, method, epsilon=0.0, test=True, generator=generator,
            timeout_is_terminal=cfg.learner.timeout_is_terminal,
        )
        take = min(n_envs, episodes - done)
        ids = stats.task_ids[:take].tolist()
        columns["task"] += [task_name] * take
        columns["task_id"] += ids
        columns["task_label"] += [labels[i] if 0 <= i < len(labels) else str(i) for i in ids]
        columns["seed"] += [seed] * take
        columns["episode"] += list(range(done, done + take))
        columns["return"] += stats.returns[:take].double().tolist()
        columns["won"] += stats.won[:take].long().tolist()
        columns["length"] += stats.lengths[:take].tolist()
        columns["dead_allies"] += stats.dead_allies[:take].tolist()
        columns["dead_enemies"] += stats.dead_enemies[:take].tolist()
        method_cols = method.eval_columns(batch)
        for name in set(extra) | set(method_cols):
            values = method_cols.get(name)
            extra.setdefault(name, [math.nan] * done)
            extra[name] += values[:take].tolist() if values is not None else [math.nan] * take
        done += take
    return pd.DataFrame({**columns, **extra})


def eval_file_name(checkpoint: str, task: str, seed: int, class_input: str = "predicted") -> str:
    prefix = "" if class_input == "predicted" else f"class-{class_input}_"
    return f"{prefix}{checkpoint}_{task}_seed{seed}.csv"


def write_eval(run_dir: Path, frame: pd.DataFrame, checkpoint: str, task: str, seed: int,
               class_input: str = "predicted") -> Path:
    """Write the rows under RUN_DIR/eval/ atomically; returns the file."""
    run = RunFolder.open(Path(run_dir))
    run.eval_dir.mkdir(exist_ok=True)
    out = run.eval_dir / eval_file_name(checkpoint, task, seed, class_input)
    atomic_write_text(out, frame.to_csv(index=False))
    return out


def summary(frame: pd.DataFrame) -> dict[str, float]:
    """Mean and (population) std of return and win rate over the episodes."""
    returns = frame["return"].to_numpy(dtype=float)
    won = frame["won"].to_numpy(dtype=float)
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "won_mean": float(np.mean(won)),
        "won_std": float(np.std(won)),
    }
