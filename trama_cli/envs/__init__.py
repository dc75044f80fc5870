"""Environment backends behind one protocol (api.py): `make_env` is the only constructor callers need."""

from __future__ import annotations

from typing import Any

import torch

from trama_cli.envs.api import BatchedEnv
from trama_cli.errors import UserError

BACKENDS = ("sim", "sc2")
SIM_OPTIONS = ("validate_actions", "enemy_obs_gate", "ticks_per_step")


def make_env(task: Any, n_envs: int, seed: int, device: str | torch.device = "cpu", backend: str = "sim",
             **options: Any) -> BatchedEnv:
    """B = n_envs batched episodes of `task` (a name or a Task) on `device`, seeded by `seed`.

    Options (backend "sim"): validate_actions (bool, default False), enemy_obs_gate ("smacv2_bug",
    "per_row" or "none"; default: the task's), ticks_per_step (int, default 8).
    """
    from trama_cli.tasks import Task, get_task

    resolved: Task = get_task(task) if isinstance(task, str) else task
    if n_envs < 1:
        raise UserError(f"the number of envs must be at least 1, got {n_envs}")
    if backend == "sc2":
        raise UserError("backend 'sc2' (real StarCraft II via SMACv2) is not available yet; use --backend sim")
    if backend != "sim":
        raise UserError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
    unknown = sorted(set(options) - set(SIM_OPTIONS))
    if unknown:
        raise UserError(f"unknown env option(s) {', '.join(unknown)}; valid: {', '.join(SIM_OPTIONS)}")
    from trama_cli.envs.sim.env import GATES, SimEnv

    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"device {str(dev)!r} was requested but CUDA is not available here; use --device cpu")

    gate = options.get("enemy_obs_gate")
    if gate is not None and gate not in GATES:
        raise UserError(f"enemy_obs_gate must be one of {', '.join(GATES)}, got {gate!r}")
    ticks = options.get("ticks_per_step", 8)
    if not isinstance(ticks, int) or not 1 <= ticks <= 64:
        raise UserError(f"ticks_per_step must be an integer in 1..64, got {ticks!r}")
    return SimEnv(resolved, n_envs, seed, dev, **options)


__all__ = ["make_env", "BatchedEnv"]
