"""Reward and game end, in SMACv2's order (spec §1.6; TRAMA's kills-only reward §5; SMAC v1 abs §2.7)."""

from __future__ import annotations

import torch

from trama_cli.envs.sim.state import SimState
from trama_cli.envs.sim.units import UnitTable
from trama_cli.tasks import Task

DEATH_VALUE = 10.0
WIN_VALUE = 200.0
DEFEAT_VALUE = 0.0
NEGATIVE_SCALE = 0.5
SCALE_RATE = 20.0


def max_reward(table: UnitTable, types: torch.Tensor, n_agents: int) -> torch.Tensor:
    """[B] SMACv2's scale denominator: E * 10 + 200 + sum of the enemies' max HP + shields."""
    enemies = types[:, n_agents:]
    return enemies.shape[1] * DEATH_VALUE + WIN_VALUE + (table.hp[enemies] + table.shield[enemies]).sum(1)


def game_end(task: Task, s: SimState, st: UnitTable) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(lost, won, draw) [B] bool, checked in that order; terran maps add the medivac-only rule."""
    a = task.n_agents
    n_ally = s.alive[:, :a].sum(1)
    n_enemy = s.alive[:, a:].sum(1)
    lost = (n_ally == 0) & (n_enemy > 0)
    won = (n_ally > 0) & (n_enemy == 0)
    if task.terran_rules:  # every alive ally (enemy) is a medivac; true when none is alive
        lost = lost | ~(s.alive[:, :a] & ~st.healer[:, :a]).any(1)
        won = won | ~(s.alive[:, a:] & ~st.healer[:, a:]).any(1)
    won = won & ~lost
    draw = ~lost & ~won & (n_ally == 0) & (n_enemy == 0)
    return lost, won, draw


def step_reward(task: Task, s: SimState, prev_total: torch.Tensor, lost: torch.Tensor,
                won: torch.Tensor) -> torch.Tensor:
    """[B] scaled reward of the step just taken; marks new deaths as counted.

    prev_total [B, U]: health + shield before the step.
    """
    a = task.n_agents
    now = s.hp + s.shield
    died = ~s.alive & ~s.dead_counted
    lost_hp = torch.where(died, prev_total, torch.where(s.dead_counted, 0.0, prev_total - now))
    enemy_deaths = died[:, a:].sum(1).float()
    ally_deaths = died[:, :a].sum(1).float()
    s.dead_counted = s.dead_counted | died
    if task.reward_mode == "dense":
        delta_enemy = lost_hp[:, a:].sum(1)
        delta_ally = NEGATIVE_SCALE * lost_hp[:, :a].sum(1)
        deaths = DEATH_VALUE * enemy_deaths
        if task.reward_only_positive:
            total = delta_enemy + deaths
            reward = total.abs() if task.only_positive_rule == "abs" else total.clamp(min=0.0)
        else:
            reward = delta_enemy + deaths - DEATH_VALUE * NEGATIVE_SCALE * ally_deaths - delta_ally
        reward = reward + won * WIN_VALUE + lost * DEFEAT_VALUE
    elif task.reward_mode == "kills_only":  # TRAMA: +10 per enemy death, -5 per ally death, +200 win
        reward = DEATH_VALUE * enemy_deaths - DEATH_VALUE * NEGATIVE_SCALE * ally_deaths
        reward = reward + won * WIN_VALUE + lost * DEFEAT_VALUE
    elif task.reward_mode == "sparse":
        reward = won.float() - lost.float()
    else:
        raise ValueError(f"unknown reward mode {task.reward_mode!r}")
    return reward / (s.max_reward / SCALE_RATE)
