"""The simulator's state: one record of [B, U, ...] tensors (U = A + E units, allies first)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from trama_cli.envs.sim.units import UnitTable

NO_ORDER, MOVE, TARGET = 0, 1, 2  # order kinds; TARGET = attack (or, for a medivac, heal) one unit


@dataclass
class SimState:
    types: torch.Tensor  # [B, U] long
    pos: torch.Tensor  # [B, U, 2]; a dead unit keeps the position from the start of the step it died in
    hp: torch.Tensor  # [B, U]
    shield: torch.Tensor  # [B, U]
    energy: torch.Tensor  # [B, U] (medivacs)
    cooldown: torch.Tensor  # [B, U] game loops until the weapon is ready
    since_damage: torch.Tensor  # [B, U] game loops since last damaged (shield regeneration)
    order: torch.Tensor  # [B, U] long: NO_ORDER, MOVE or TARGET
    order_point: torch.Tensor  # [B, U, 2] destination of a MOVE order
    order_target: torch.Tensor  # [B, U] long unit index of a TARGET order
    alive: torch.Tensor  # [B, U] bool
    dead_counted: torch.Tensor  # [B, U] bool: death already rewarded (SMACv2's death tracker)
    steps: torch.Tensor  # [B] long episode steps taken
    terminated: torch.Tensor  # [B] bool
    battle_won: torch.Tensor  # [B] bool
    timed_out: torch.Tensor  # [B] bool
    max_reward: torch.Tensor  # [B] SMACv2 scale denominator, fixed at each env's first reset
    episodes: torch.Tensor  # [B] long episodes started in this env
    task_id: torch.Tensor  # [B] long
    last_action: torch.Tensor  # [B, A] long; -1 right after reset (no one-hot)
    tagger: torch.Tensor  # [B, E] long: first agent that spotted each enemy, -1 none (SMACv2 enemy_tags)

    def assign(self, idx: torch.Tensor, other: SimState) -> None:
        """Overwrite rows idx [N] with `other`'s N rows (a masked reset)."""
        for f in fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)

    def keep_where(self, keep: torch.Tensor, other: SimState) -> None:
        """Rows where keep [B] is True stay, the others become `other`'s rows (same B); new tensors, no write in
        place, so it also runs inside the compiled step and reset."""
        for f in fields(self):
            mine = getattr(self, f.name)
            setattr(self, f.name, torch.where(keep.view(-1, *([1] * (mine.dim() - 1))), mine, getattr(other, f.name)))


def unit_stats(table: UnitTable, types: torch.Tensor) -> UnitTable:
    """The table gathered per unit: every field becomes [B, U]."""
    return UnitTable(**{f.name: getattr(table, f.name)[types] for f in fields(table)})
