"""The batched environment protocol every backend implements (embedded simulator, real SMACv2).

Shapes: B = number of environments in the batch, A = agents, E = enemies.
Layouts, normalisations, action semantics and rewards follow SMACv2 exactly
(../shared/spec/smacv2_and_simulator.md), so a model trained on one backend has the
shapes of the other.

Lock-step contract (what the runners rely on):
- `reset(mask)` starts new episodes in the envs where `mask` is True (all when None).
- `step(actions)` advances every env that is still running. An env whose episode has
  terminated is frozen: it returns reward 0 and terminated True until it is reset, and the
  actions given for it are ignored (they are not validated either).
- `obs()`, `state()` and `avail_actions()` are pure reads of what the last reset/step
  produced; calling them twice gives the same tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch


@dataclass(frozen=True)
class StepResult:
    """What `step` returns, batched over B environments."""

    reward: torch.Tensor  # [B] float32, SMACv2-scaled
    terminated: torch.Tensor  # [B] bool, True once the episode has ended (stays True while frozen)
    info: dict[str, torch.Tensor]  # battle_won [B] bool, dead_allies [B] long, dead_enemies [B] long,
    # episode_limit [B] bool (True where the episode ended by the time limit)


@runtime_checkable
class BatchedEnv(Protocol):
    """B SMACv2-style episodes stepped in one call."""

    n_envs: int
    device: torch.device
    env_info: dict[str, Any]  # SMACv2's get_env_info() keys: obs_shape, state_shape, n_actions, n_agents,
    # episode_limit, agent_features, enemy_features, cap_shape
    task_labels: list[str]  # human-readable name of each value task_ids() can return

    def reset(self, mask: torch.Tensor | None = None) -> None: ...

    def step(self, actions: torch.Tensor) -> StepResult: ...  # actions [B, A] long

    def obs(self) -> torch.Tensor: ...  # [B, A, obs_shape] float32; dead agents' rows are zero

    def state(self) -> torch.Tensor: ...  # [B, state_shape] float32

    def avail_actions(self) -> torch.Tensor: ...  # [B, A, n_actions] bool

    def task_ids(self) -> torch.Tensor: ...  # [B] long: ground-truth task of each episode, analysis only
