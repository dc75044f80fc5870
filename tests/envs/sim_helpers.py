"""Helpers for the simulator tests: hand-built unit lists on a chosen task's layout."""

from __future__ import annotations

import torch

from trama_cli.envs.sim.env import SimEnv, Unit
from trama_cli.tasks import get_task


def build(task: str, units: list[Unit] | list[list[Unit]], **options) -> SimEnv:
    options.setdefault("validate_actions", True)
    return SimEnv.from_units(get_task(task), units, **options)


def ally(kind: str, x: float, y: float, **kw) -> Unit:
    return Unit(kind, 0, x, y, **kw)


def enemy(kind: str, x: float, y: float, **kw) -> Unit:
    return Unit(kind, 1, x, y, **kw)


def act(env: SimEnv, *actions: int) -> torch.Tensor:
    return torch.tensor([list(actions)] * env.n_envs)
