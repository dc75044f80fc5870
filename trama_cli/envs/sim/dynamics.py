"""Game ticks for B envs at once: fire, heal, move, separate, regenerate (spec §2, §6.2).

Orders change only between agent steps (agents act, then the enemy trigger runs), so what
depends on a unit's order target alone is computed once per step (`plan`); `tick` then does only
what changes every game loop. Tensors are [B, U] (U = A + E, allies first) or [B, P] over the
P = U(U-1)/2 unit pairs; no Python loop over envs or units. Hits of one tick are summed per
victim and applied at once (simultaneous resolution, so mutual kills are possible).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from trama_cli.envs.sim import units as U
from trama_cli.envs.sim.state import MOVE, TARGET, SimState
from trama_cli.envs.sim.units import UnitTable

REACH_TOLERANCE = 1e-3
# Note: sqrt, trunc, exp, cos... are avoided in per-step code. PyTorch parallelises those even on
# tiny tensors, and on busy shared cores each such call can stall waiting for a second thread;
# hypot, floor and float->long casts stay on the calling thread at these sizes.
MAP_MAX = 32.0 - 1e-3


@dataclass(frozen=True)
class Consts:
    """0-dim float32 constants of the per-tick arithmetic.

    An op given a Python float wraps it into a fresh tensor on every call (~1 us each at small B,
    where per-op overhead dominates); a prebuilt 0-dim tensor holds the same float32 value, so the
    results are bit-identical.
    """

    zero: torch.Tensor
    eps: torch.Tensor  # 1e-6: floor of divisors
    spill_eps: torch.Tensor  # 1e-4: see apply_damage
    two: torch.Tensor
    min_damage: torch.Tensor
    map_max: torch.Tensor
    dt: torch.Tensor


def consts(device: torch.device, dt: float) -> Consts:
    # Cached for the eager step; a compiled step bakes them into its graph, and dynamo warns on an lru_cache.
    return _make_consts(device, dt) if torch.compiler.is_compiling() else _cached_consts(device, dt)


def _make_consts(device: torch.device, dt: float) -> Consts:
    def c(v: float) -> torch.Tensor:
        return torch.tensor(v, dtype=torch.float32, device=device)

    return Consts(c(0.0), c(1e-6), c(1e-4), c(2.0), c(U.MIN_DAMAGE_PER_HIT), c(MAP_MAX), c(dt))


_cached_consts = functools.lru_cache(maxsize=16)(_make_consts)


def pairwise(pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """pos [B, U, 2] -> (diff [B, U, U, 2] = pos_j - pos_i, dist [B, U, U])."""
    diff = pos[:, None, :, :] - pos[:, :, None, :]
    return diff, torch.hypot(diff[..., 0], diff[..., 1])


def agent_offsets(pos: torch.Tensor, n_agents: int) -> torch.Tensor:
    """From each agent to every unit: [B, A, U, 3] = (dist, dx, dy), one buffer so that features
    can scale all three with one op."""
    b, u = pos.shape[:2]
    off = torch.empty(b, n_agents, u, 3, device=pos.device)
    if torch.compiler.is_compiling():  # the compiled step: no `out=` into slices (the same floats)
        off[..., 1:] = pos.unsqueeze(1) - pos[:, :n_agents].unsqueeze(2)
        off[..., 0] = torch.hypot(off[..., 1], off[..., 2])
    else:
        torch.sub(pos.unsqueeze(1), pos[:, :n_agents].unsqueeze(2), out=off[..., 1:])
        torch.hypot(off[..., 1], off[..., 2], out=off[..., 0])
    return off


def terrain_grid(terrain: str, device: torch.device) -> torch.Tensor | None:
    """[32, 32] pathable cells indexed [x, y], or None for the fully open 32x32_flat map."""
    if terrain == "open":
        return None
    g = torch.zeros(32, 32, dtype=torch.bool, device=device)
    if terrain == "corridor":  # smac_v1_maps.md §3.1: x in [0,32), y in [8,24)
        g[:, 8:24] = True
    elif terrain == "octagon":  # 6h_vs_8z's reachable plateau interior
        g[8:22, 10:18] = True
        g[10:20, 8:10] = True
        g[10:20, 18:20] = True
    else:
        raise ValueError(f"unknown terrain {terrain!r}")
    return g


def pathable(grid: torch.Tensor | None, pos: torch.Tensor) -> torch.Tensor:
    """[..., 2] -> [...] bool: cell (int(x), int(y)) is on the map and pathable (SMACv2's check)."""
    cell = pos.long()  # float -> long truncates toward zero, like Python's int() in SMACv2
    inside = ((cell >= 0) & (cell < 32)).all(-1)
    if grid is None:
        return inside
    c = cell.clamp(0, 31)
    return inside & grid[c[..., 0], c[..., 1]]


@dataclass
class Pairs:
    """The P = U(U-1)/2 unit pairs i < j of a batch, pair-major ([P, ...]) so every op is contiguous."""

    i: torch.Tensor  # [P] long
    j: torch.Tensor  # [P] long
    incidence: torch.Tensor  # [P, U]: +1 at j, -1 at i, so incidence @ x gives x_j - x_i
    incidence_t: torch.Tensor  # [U, P]
    nudge: torch.Tensor  # [P, 2, 1] a 1e-5 offset per pair, so exactly coincident units still push apart
    collide: torch.Tensor  # [P, B] 1.0 where the pair shares a collision class (ground, colossus, air)
    rsum: torch.Tensor  # [P, B] r_i + r_j

    @staticmethod
    def build(n: int, device: torch.device) -> Pairs:
        i, j = torch.triu_indices(n, n, 1, device=device)
        rows = torch.arange(len(i), device=device)
        inc = torch.zeros(len(i), n, device=device)
        inc[rows, j] = 1.0
        inc[rows, i] = -1.0
        angle = rows * 2.399963  # golden angle: distinct directions
        nudge = 1e-5 * torch.stack([angle.cos(), angle.sin()], -1)[..., None]
        empty = torch.zeros(len(i), 0, device=device)
        return Pairs(i, j, inc, inc.t().contiguous(), nudge, empty, empty)

    def set_units(self, st: UnitTable) -> None:
        """Refresh the type-dependent part (after a reset changed unit types)."""
        cls, rad = st.collision_class.t(), st.radius.t()  # [U, B]
        self.collide = (cls[self.i] == cls[self.j]).float()
        self.rsum = rad[self.i] + rad[self.j]


@dataclass
class Plan:
    """What one agent step's orders imply for every tick of that step. All [B, U] unless noted."""

    targeting: torch.Tensor  # 1.0 where the order is TARGET (float masks: bool ops are slow on CPU)
    is_move: torch.Tensor  # [B, U, 1] bool
    is_move_f: torch.Tensor  # 1.0 where the order is MOVE
    tgt: torch.Tensor  # long
    tgt2: torch.Tensor  # [B, U, 2] long, tgt expanded for gathers of positions
    reach: torch.Tensor  # centre distance at which the weapon (heal) reaches the target
    stop_at: torch.Tensor  # distance to the goal at which the unit stops walking
    can_fire: torch.Tensor  # 1.0 for a TARGET order with a weapon that can hit the target's plane
    speed: torch.Tensor  # distance covered per tick
    damage: torch.Tensor  # raw damage of one attack on the target (per hit x hits), 0 for splash units
    hits: torch.Tensor  # hits of one attack, 0 for splash units
    heal_ok: torch.Tensor  # bool: a medivac ordered onto a bio unit
    splash: torch.Tensor  # bool
    any_splash: bool
    any_burst: bool  # a baneling is among the splash units
    any_heal: bool
    k: Consts


@dataclass
class Live:
    """What depends only on which units are alive (given one step's orders): built at the first tick
    of a step and rebuilt only after a tick in which some unit died (exactly the same values as
    recomputing it every tick). All [B, U] unless noted."""

    alive: torch.Tensor  # bool: s.alive this was built from
    alive_f: torch.Tensor
    active: torch.Tensor  # 1.0: a live unit ordered onto a live target
    armed: torch.Tensor  # bool: active and able to fire on its target
    moving: torch.Tensor  # 1.0: a live unit that walks this step (MOVE order, or active)
    both: torch.Tensor  # [P, B] 1.0 where the pair shares a collision class and both are alive

    @staticmethod
    def build(s: SimState, p: Plan, pairs: Pairs) -> Live:
        alive_f = s.alive.float()
        active = p.targeting * alive_f.gather(1, p.tgt) * alive_f
        alive_t = alive_f.t()  # [U, B]
        both = pairs.collide * alive_t.index_select(0, pairs.i) * alive_t.index_select(0, pairs.j)
        return Live(alive=s.alive, alive_f=alive_f, active=active, armed=(active * p.can_fire) > 0,
                    moving=torch.maximum(p.is_move_f * alive_f, active), both=both)


def plan(s: SimState, st: UnitTable, dt: float, flags: bool = True) -> Plan:
    """flags=False leaves any_splash / any_burst / any_heal True without reading them off the tensors (no
    host sync; for the branch-free step, which does not branch on them)."""
    tgt = s.order_target
    targeting = s.order == TARGET
    reach = st.weapon_range + st.radius + st.radius.gather(1, tgt)
    is_move = s.order == MOVE
    can_fire = targeting & ~st.healer & torch.where(st.air.gather(1, tgt), st.hits_air, st.hits_ground)
    direct = (st.splash == 0).float()
    per_hit = st.damage + st.bonus_light * st.light.gather(1, tgt) + st.bonus_armored * st.armored.gather(1, tgt)
    heal_ok = targeting & st.healer & st.bio.gather(1, tgt)
    splash = can_fire & (st.splash > 0)
    return Plan(targeting=targeting.float(), is_move=is_move[..., None], is_move_f=is_move.float(), tgt=tgt,
                tgt2=tgt[..., None].expand(-1, -1, 2), reach=reach + REACH_TOLERANCE,
                stop_at=torch.where(is_move, 0.0, reach), can_fire=can_fire.float(), speed=st.speed_per_loop * dt,
                damage=per_hit * st.hits * direct, hits=st.hits * direct, heal_ok=heal_ok, splash=splash,
                any_splash=bool(splash.any()) if flags else True,
                any_burst=bool((splash & (st.splash == 2)).any()) if flags else True,
                any_heal=bool(heal_ok.any()) if flags else True, k=consts(s.hp.device, dt))


def _splash(s: SimState, st: UnitTable, fire: torch.Tensor, n_agents: int, raw: torch.Tensor,
            hits: torch.Tensor, bursts: bool) -> None:
    """Add colossus-line and baneling-burst hits of the firing splash units to raw/hits (sparse, [K, U]).

    Both splash weapons deal base + bonus-vs-light (neither has an armored bonus) to enemy ground units.
    """
    b, a = fire.nonzero(as_tuple=True)  # the K firing splash units
    k = torch.arange(len(b), device=b.device)
    t = s.order_target[b, a]
    n_units = s.pos.shape[1]
    is_enemy = torch.arange(n_units, device=b.device) >= n_agents
    victims = (is_enemy != (a >= n_agents)[:, None]) & (s.alive & ~st.air)[b]  # [K, U] enemy ground units
    x, y = s.pos[b, :, 0], s.pos[b, :, 1]  # [K, U]
    cx, cy = x[k, t], y[k, t]  # the target
    ox, oy = x[k, a], y[k, a]  # the attacker
    sx, sy = cx - ox, cy - oy
    length = torch.hypot(sx, sy).clamp(min=1e-6)
    px, py = (-sy / length)[:, None], (sx / length)[:, None]  # unit vector across the shot
    rx, ry = x - cx[:, None], y - cy[:, None]
    along = (rx * px + ry * py).clamp(-U.COLOSSUS_LINE_HALF_LENGTH, U.COLOSSUS_LINE_HALF_LENGTH)
    radius = st.radius[b]
    hit = torch.hypot(rx - along * px, ry - along * py) <= radius + U.COLOSSUS_LINE_HALF_WIDTH
    if bursts:
        in_burst = torch.hypot(x - ox[:, None], y - oy[:, None]) <= radius + U.BANELING_BURST_RADIUS
        hit = torch.where((st.splash[b, a] == 2)[:, None], in_burst, hit)
    hit = hit & victims
    hit[k, t] = True  # the target itself is always hit
    n = st.hits[b, a][:, None] * hit
    per_hit = st.damage[b, a][:, None] + st.bonus_light[b, a][:, None] * st.light[b]
    raw.index_put_((b,), per_hit * n, accumulate=True)
    hits.index_put_((b,), n, accumulate=True)


def apply_damage(s: SimState, st: UnitTable, raw: torch.Tensor, hits: torch.Tensor, k: Consts) -> None:
    """Shields absorb first; what spills to HP loses armor once per spilling hit (at least 0.5 per hit).

    raw [B, U]: summed damage of the tick's hits on each unit; hits [B, U]: their number. With
    equal hits, n_spill is exactly the number of hits not fully absorbed by the shield.
    """
    absorbed = torch.minimum(s.shield, raw)
    spill = raw - absorbed
    # spill / mean hit, rounded up; 0 when nothing spills (then hp_loss is 0 too).
    n_spill = (spill * hits / raw.clamp(min=k.eps) - k.spill_eps).ceil().clamp(min=k.zero)
    hp_loss = torch.maximum(spill - st.armor * n_spill, k.min_damage * n_spill)
    s.shield = s.shield - absorbed
    s.hp = (s.hp - hp_loss).clamp(min=k.zero)
    s.since_damage = torch.where(raw > k.zero, k.zero, s.since_damage)  # since_damage >= 0: = * (raw <= 0)


def walk(s: SimState, p: Plan, live: Live, pairs: Pairs, grid: torch.Tensor | None, to_goal: torch.Tensor,
         d_goal: torch.Tensor) -> torch.Tensor:
    """The units' positions after one tick's walking, separation and wall sliding ([B, U, 2], a new tensor)."""
    k = p.k
    # Walk toward a MOVE point, or toward the target until it is within reach.
    # Dead units never move: their step is 0 and every pair with a dead unit has no push.
    step = torch.minimum((d_goal - p.stop_at).clamp(min=k.zero), p.speed) * live.moving
    new_pos = s.pos + to_goal * (step / d_goal.clamp(min=k.eps)).unsqueeze(-1)

    # Soft separation: each unit of an overlapping pair (same collision class, both alive) steps
    # back by half the overlap. Pair-major: [U, 2B] positions, one matmul to pair differences and
    # one to scatter the pushes back onto units.
    b, u = s.hp.shape
    n_pairs = pairs.i.shape[0]
    flat = new_pos.permute(1, 2, 0).reshape(u, 2 * b)
    diff = (pairs.incidence @ flat).view(n_pairs, 2, b) + pairs.nudge  # [P, 2, B] pos_j - pos_i
    dist = torch.hypot(*diff.unbind(1))  # [P, B]
    coef = (pairs.rsum - dist).clamp(min=k.zero) * live.both / (k.two * dist.clamp(min=k.eps))
    push = pairs.incidence_t @ (diff * coef.unsqueeze(1)).view(n_pairs, 2 * b)  # [U, 2B]
    new_pos = new_pos + push.view(u, 2, b).permute(2, 0, 1)
    new_pos = new_pos.clamp(k.zero, k.map_max)
    if grid is not None:  # slide along walls: keep whichever axis stays pathable
        slide_x = torch.stack([new_pos[..., 0], s.pos[..., 1]], -1)
        slide_y = torch.stack([s.pos[..., 0], new_pos[..., 1]], -1)
        new_pos = torch.where(pathable(grid, new_pos)[..., None], new_pos,
                              torch.where(pathable(grid, slide_x)[..., None], slide_x,
                                          torch.where(pathable(grid, slide_y)[..., None], slide_y, s.pos)))
    return new_pos


def tick(s: SimState, st: UnitTable, p: Plan, pairs: Pairs, grid: torch.Tensor | None, dt: float,
         n_agents: int, live: Live | None = None) -> Live | None:
    """Advance every env by dt game loops, in place.

    `live`: the previous tick's return value within the same step (None at the first tick); the
    caller passes it back so that alive-only quantities are rebuilt only after deaths.
    """
    k = p.k
    first = live is None
    if live is None:
        live = Live.build(s, p, pairs)
    goal = torch.where(p.is_move, s.order_point, s.pos.gather(1, p.tgt2))
    to_goal = goal - s.pos
    d_goal = torch.hypot(*to_goal.unbind(-1))  # for a TARGET order: the distance to the target
    in_reach = d_goal <= p.reach
    fire = live.armed & in_reach & (s.cooldown <= k.zero)
    hp_changed = False
    if fire.any().item():
        hp_changed = True
        fire_f = fire.float()
        raw = torch.zeros_like(s.hp).scatter_add_(1, p.tgt, p.damage * fire_f)
        hits = torch.zeros_like(s.hp).scatter_add_(1, p.tgt, p.hits * fire_f)
        splashing = fire & p.splash if p.any_splash else None
        if splashing is not None and bool(splashing.any()):
            _splash(s, st, splashing, n_agents, raw, hits, p.any_burst)
            if p.any_burst:
                s.hp = s.hp * ~(splashing & (st.splash == 2))  # a baneling dies in its own burst
        apply_damage(s, st, raw, hits, k)
        s.cooldown = s.cooldown + fire_f * st.cooldown  # a unit fires only with its cooldown at 0
    if p.any_heal:  # medivac: 9 HP per second at 1 energy per 3 HP while in reach of a hurt bio unit
        hp_changed = True
        healing = (live.active > 0) & p.heal_ok & in_reach
        missing = (st.hp - s.hp).gather(1, p.tgt)
        amount = torch.minimum(torch.minimum(missing, s.energy * U.HP_PER_ENERGY),
                               torch.full_like(missing, U.HEAL_PER_LOOP * dt)) * healing
        s.hp = torch.minimum(s.hp.scatter_add(1, p.tgt, amount), st.hp) * (s.hp > 0)
        s.energy = s.energy - amount / U.HP_PER_ENERGY

    s.pos = walk(s, p, live, pairs, grid, to_goal, d_goal)

    s.cooldown = (s.cooldown - k.dt).clamp(min=k.zero)
    s.since_damage = s.since_damage + k.dt
    if hp_changed or first:  # hp changes only by damage and healing; alive is hp > 0
        s.alive = s.hp > k.zero
        if not torch.equal(s.alive, live.alive):
            return None
    return live


def regenerate_shields(s: SimState, st: UnitTable, loops: float) -> None:
    """Protoss shields: 2 per second once 10 s have passed without damage (applied once per step)."""
    regen = (s.since_damage >= U.SHIELD_REGEN_DELAY_LOOPS) & s.alive
    s.shield = torch.minimum(s.shield + (U.SHIELD_REGEN_PER_LOOP * loops) * regen, st.shield)


def regenerate_slow(s: SimState, st: UnitTable, loops: float) -> None:
    """Zerg HP and medivac energy regeneration over `loops` (applied once per step: both are tiny)."""
    s.hp = torch.where(st.zerg & s.alive, torch.minimum(s.hp + U.ZERG_REGEN_PER_LOOP * loops, st.hp), s.hp)
    s.energy = torch.where(st.healer, (s.energy + U.ENERGY_REGEN_PER_LOOP * loops).clamp(max=U.MEDIVAC_MAX_ENERGY),
                           s.energy)
