"""Environment backends behind one protocol (api.py): `make_env` is the only constructor callers need.

Importing this package is cheap (torch and the backends load on first use), so a game worker
process of the sc2 backend starts without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from trama_cli.errors import UserError

if TYPE_CHECKING:
    import torch

    from trama_cli.envs.api import BatchedEnv

BACKENDS = ("sim", "sc2")
SIM_OPTIONS = ("validate_actions", "enemy_obs_gate", "ticks_per_step", "compiled")


def make_env(task: Any, n_envs: int, seed: int, device: str | torch.device = "cpu", backend: str = "sim",
             **options: Any) -> BatchedEnv:
    """B = n_envs batched episodes of `task` (a name or a Task) on `device`, seeded by `seed`.

    Options (backend "sim"): validate_actions (bool, default False), enemy_obs_gate ("smacv2_bug",
    "per_row" or "none"; default: the task's), ticks_per_step (int, default 8), compiled ("off", "step" or "auto"; default: TRAMA_SIM_COMPILE, auto when unset, which an env on its own runs eager and the training loop compiles where it pays; envs/sim/compiled_ticks.py).
    Options (backend "sc2", real StarCraft II): wrapper_factory, timeout_s, reset_attempts (envs/sc2/__init__.py).
    """
    import torch

    from trama_cli.tasks import Task, get_task

    resolved: Task = get_task(task) if isinstance(task, str) else task
    if n_envs < 1:
        raise UserError(f"the number of envs must be at least 1, got {n_envs}")
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"device {str(dev)!r} was requested but CUDA is not available here; use device 'cpu'")
    if backend == "sc2":
        from trama_cli.envs.sc2 import make_sc2_env

        return make_sc2_env(resolved, n_envs, seed, dev, **options)
    unknown = sorted(set(options) - set(SIM_OPTIONS))
    if unknown:
        raise UserError(f"unknown env option(s) {', '.join(unknown)}; valid: {', '.join(SIM_OPTIONS)}")
    from trama_cli.envs.sim.env import GATES, SimEnv

    gate = options.get("enemy_obs_gate")
    if gate is not None and gate not in GATES:
        raise UserError(f"enemy_obs_gate must be one of {', '.join(GATES)}, got {gate!r}")
    ticks = options.get("ticks_per_step", 8)
    if not isinstance(ticks, int) or not 1 <= ticks <= 64:
        raise UserError(f"ticks_per_step must be an integer in 1..64, got {ticks!r}")
    return SimEnv(resolved, n_envs, seed, dev, **options)


def close_env(env: Any) -> None:
    """End what an env holds outside this process (the sc2 backend's games); a no-op for the simulator."""
    close = getattr(env, "close", None)
    if close is not None:
        close()


def __getattr__(name: str) -> Any:
    if name == "BatchedEnv":  # re-exported lazily: api.py imports torch
        from trama_cli.envs.api import BatchedEnv

        return BatchedEnv
    raise AttributeError(name)


__all__ = ["make_env", "close_env", "BatchedEnv", "BACKENDS"]
