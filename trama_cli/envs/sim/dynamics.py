"""One game tick for B envs at once: fire, heal, move, separate, regenerate (spec §2, §6.2).

All tensors are [B, U] (or [B, U, U] for pairs); no Python loop over envs or units. Damage is
resolved simultaneously: every hit of a tick is summed per victim before it is applied.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from trama_cli.envs.sim import units as U
from trama_cli.envs.sim.state import MOVE, NO_ORDER, TARGET, SimState
from trama_cli.envs.sim.units import UnitTable

REACH_TOLERANCE = 1e-3


def pairwise(pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """pos [B, U, 2] -> (diff [B, U, U, 2] = pos_j - pos_i, dist [B, U, U])."""
    diff = pos[:, None, :, :] - pos[:, :, None, :]
    return diff, torch.linalg.vector_norm(diff, dim=-1)


def terrain_grid(terrain: str, device: torch.device) -> torch.Tensor | None:
    """[32, 32] pathable cells indexed [x, y], or None for the fully open 32x32_flat map."""
    if terrain == "open":
        return None
    g = torch.zeros(32, 32, dtype=torch.bool, device=device)
    if terrain == "corridor":  # smac_v1_maps.md §3.1: x in [0,32), y in [8,24)
        g[:, 8:24] = True
    elif terrain == "octagon":  # 6h_vs_8z's plateau interior
        g[8:22, 10:18] = True
        g[10:20, 8:10] = True
        g[10:20, 18:20] = True
    else:
        raise ValueError(f"unknown terrain {terrain!r}")
    return g


def pathable(grid: torch.Tensor | None, pos: torch.Tensor) -> torch.Tensor:
    """[..., 2] -> [...] bool: the cell (int(x), int(y)) is on the map and pathable (SMACv2's check)."""
    cell = pos.trunc().long()  # Python int() truncates toward zero, as SMACv2 does
    inside = ((cell >= 0) & (cell < 32)).all(-1)
    if grid is None:
        return inside
    c = cell.clamp(0, 31)
    return inside & grid[c[..., 0], c[..., 1]]


def _damage(s: SimState, st: UnitTable, fire: torch.Tensor, dist: torch.Tensor, diff: torch.Tensor,
            enemy_of: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of raw damage [B, U] and number of hits [B, U] each unit takes this tick."""
    tgt = s.order_target
    per_hit = st.damage + st.bonus_light * st.light.gather(1, tgt) + st.bonus_armored * st.armored.gather(1, tgt)
    direct = fire & (st.splash == 0)
    raw = torch.zeros_like(s.hp).scatter_add_(1, tgt, torch.where(direct, per_hit * st.hits, 0.0))
    hits = torch.zeros_like(s.hp).scatter_add_(1, tgt, torch.where(direct, st.hits, 0.0))
    splash = fire & (st.splash > 0)
    if bool(splash.any()):  # few units splash; handle them sparsely, [K, U]
        b, a = splash.nonzero(as_tuple=True)
        victims = enemy_of[b, a] & s.alive[b] & ~st.air[b]  # splash hits enemy ground units only
        t = tgt[b, a]
        line = st.splash[b, a] == 1
        # Colossus: a 2.8 x 0.3 segment through the target, perpendicular to the shot.
        shot = diff[b, a, t]  # [K, 2] attacker -> target
        perp = torch.stack([-shot[:, 1], shot[:, 0]], -1) / dist[b, a, t].clamp(min=1e-6)[:, None]
        rel = s.pos[b] - s.pos[b, t][:, None, :]  # [K, U, 2] target -> victim
        along = (rel * perp[:, None, :]).sum(-1).clamp(-U.COLOSSUS_LINE_HALF_LENGTH, U.COLOSSUS_LINE_HALF_LENGTH)
        off = torch.linalg.vector_norm(rel - along[..., None] * perp[:, None, :], dim=-1)
        on_line = off <= st.radius[b] + U.COLOSSUS_LINE_HALF_WIDTH
        in_burst = dist[b, a] <= U.BANELING_BURST_RADIUS + st.radius[b]
        hit = victims & torch.where(line[:, None], on_line, in_burst)
        hit[torch.arange(len(b), device=b.device), t] = True  # the target itself is always hit
        dmg = st.damage[b, a][:, None] + st.bonus_light[b, a][:, None] * st.light[b] \
            + st.bonus_armored[b, a][:, None] * st.armored[b]
        n = st.hits[b, a][:, None] * hit
        raw.index_put_((b,), dmg * n, accumulate=True)
        hits.index_put_((b,), n.float(), accumulate=True)
    return raw, hits


def _apply_damage(s: SimState, st: UnitTable, raw: torch.Tensor, hits: torch.Tensor) -> None:
    """Shields absorb first; what spills to HP loses armor once per spilling hit (minimum 0.5 per hit)."""
    absorbed = torch.minimum(s.shield, raw)
    spill = raw - absorbed
    mean_hit = raw / hits.clamp(min=1.0)
    # With equal hits this is exactly the number of hits not fully absorbed by the shield.
    n_spill = torch.minimum((spill / mean_hit.clamp(min=1e-6) - 1e-4).ceil().clamp(min=0.0), hits)
    hp_loss = torch.where(spill > 0, torch.maximum(spill - st.armor * n_spill, U.MIN_DAMAGE_PER_HIT * n_spill), 0.0)
    s.shield = s.shield - absorbed
    s.hp = (s.hp - hp_loss).clamp(min=0.0)
    s.since_damage = torch.where(raw > 0, 0.0, s.since_damage)


def tick(s: SimState, st: UnitTable, enemy_of: torch.Tensor, collide: torch.Tensor, grid: torch.Tensor | None,
         dt: float, orders: Callable[[torch.Tensor], None] | None = None) -> None:
    """Advance every env by dt game loops (in place). enemy_of/collide: [B, U, U] bool pair tables.

    `orders(dist)` (the enemy AI) may change orders after this tick's distances are known.
    """
    diff, dist = pairwise(s.pos)
    if orders is not None:
        orders(dist)
    tgt = s.order_target
    tgt_alive = s.alive.gather(1, tgt)
    has_target = (s.order == TARGET) & tgt_alive & s.alive
    d_tgt = dist.gather(2, tgt[..., None]).squeeze(-1)
    reach = st.weapon_range + st.radius + st.radius.gather(1, tgt)
    in_reach = d_tgt <= reach + REACH_TOLERANCE
    can_hit = torch.where(st.air.gather(1, tgt), st.hits_air, st.hits_ground)
    fire = has_target & in_reach & can_hit & (s.cooldown <= 0)

    # Heal (medivac): a channel, not a weapon; 9 HP per second at 1 energy per 3 HP, bio targets only.
    heal_on = has_target & st.healer & in_reach & st.bio.gather(1, tgt)
    missing = (st.hp - s.hp).gather(1, tgt)
    heal = torch.where(heal_on, torch.minimum(torch.minimum(missing, s.energy * U.HP_PER_ENERGY),
                                              torch.full_like(missing, U.HEAL_PER_LOOP * dt)), 0.0)

    raw, hits = _damage(s, st, fire, dist, diff, enemy_of)
    _apply_damage(s, st, raw, hits)
    s.hp = torch.minimum(s.hp.scatter_add(1, tgt, heal), st.hp) * (s.hp > 0)
    s.energy = s.energy - heal / U.HP_PER_ENERGY
    s.cooldown = torch.where(fire, st.cooldown, s.cooldown)
    s.hp = torch.where(fire & (st.splash == 2), 0.0, s.hp)  # a baneling dies in its own burst

    # Movement: toward a MOVE point, or toward a target until it is within weapon (heal) reach.
    point = torch.where((s.order == MOVE)[..., None], s.order_point, s.pos.gather(1, tgt[..., None].expand(-1, -1, 2)))
    to_goal = point - s.pos
    d_goal = torch.where(s.order == MOVE, torch.linalg.vector_norm(to_goal, dim=-1), d_tgt)
    stop_at = torch.where(s.order == MOVE, 0.0, reach)
    moving = s.alive & ((s.order == MOVE) | has_target)
    step = torch.minimum((d_goal - stop_at).clamp(min=0.0), st.speed_per_loop * dt) * moving
    new_pos = s.pos + to_goal / d_goal.clamp(min=1e-6)[..., None] * step[..., None]
    arrived = (s.order == MOVE) & (d_goal <= st.speed_per_loop * dt)
    s.order = torch.where(arrived | ((s.order == TARGET) & ~tgt_alive), NO_ORDER, s.order)

    # Soft separation of overlapping units of one collision class (ground, colossus, air), from
    # this tick's distances: each unit of an overlapping pair steps back by half the overlap.
    both = collide & s.alive[:, :, None] & s.alive[:, None, :]
    overlap = ((st.radius[:, :, None] + st.radius[:, None, :] - dist).clamp(min=0.0) * both)
    push = (diff / dist.clamp(min=1e-6)[..., None] * (0.5 * overlap)[..., None]).sum(2)
    new_pos = (new_pos - push).clamp(0.0, 32.0 - 1e-3)
    if grid is not None:  # slide along walls: keep the axis that stays pathable
        slide_x = torch.stack([new_pos[..., 0], s.pos[..., 1]], -1)
        slide_y = torch.stack([s.pos[..., 0], new_pos[..., 1]], -1)
        new_pos = torch.where(pathable(grid, new_pos)[..., None], new_pos,
                              torch.where(pathable(grid, slide_x)[..., None], slide_x,
                                          torch.where(pathable(grid, slide_y)[..., None], slide_y, s.pos)))
    s.pos = torch.where(s.alive[..., None], new_pos, s.pos)

    # Regeneration and timers (spec §2 regeneration table).
    s.cooldown = (s.cooldown - dt).clamp(min=0.0)
    s.since_damage = s.since_damage + dt
    regen = (s.since_damage >= U.SHIELD_REGEN_DELAY_LOOPS) & s.alive
    s.shield = torch.where(regen, torch.minimum(s.shield + U.SHIELD_REGEN_PER_LOOP * dt, st.shield), s.shield)
    s.hp = torch.where(st.zerg & (s.hp > 0), torch.minimum(s.hp + U.ZERG_REGEN_PER_LOOP * dt, st.hp), s.hp)
    s.energy = torch.where(st.healer, (s.energy + U.ENERGY_REGEN_PER_LOOP * dt).clamp(max=U.MEDIVAC_MAX_ENERGY),
                           s.energy)
    s.alive = s.hp > 0
