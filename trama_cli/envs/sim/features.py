"""SMACv2's observation, state and available-action layouts, batched (spec §1.3-1.5).

Shapes: B envs, A agents, E enemies, U = A + E, n = n_actions, T type bits.
obs  [B, A, obs_shape] = move (4) | enemy rows (E x (5 + s_e + T)) | ally rows ((A-1) x (5 + s_a + T)) | own
state [B, state_shape] = ally rows (A x unit_dim) | enemy rows (E x (3 + s_e + T)) | last actions (A x n)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trama_cli.envs.sim.dynamics import pathable
from trama_cli.envs.sim.state import SimState
from trama_cli.envs.sim.units import TYPE_ID, UNIT_NAMES, UnitTable
from trama_cli.tasks import Task

MOVE_DIRS = ((0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0))  # N, S, E, W; |d| = move_amount / 2
MAP_CENTRE, MAX_DISTANCE = 16.0, 32.0
V1_SIGHT, V1_SHOOT = 9.0, 6.0  # SMAC v1 (and SMACv2 with use_unit_ranges False)


@dataclass(frozen=True)
class Layout:
    """Per-task constants of the feature layout."""

    n_agents: int
    n_enemies: int
    n_actions: int
    shield_ally: bool
    shield_enemy: bool
    type_bits: torch.Tensor  # [n_types, T] one-hot row per type id (zero row if the type has no bit)
    others: torch.Tensor  # [A, A-1] ally indices in increasing order, self skipped
    gate: str  # "smacv2_bug", "per_row" or "none"
    own_pos: bool


def make_layout(task: Task, gate: str, device: torch.device) -> Layout:
    t = task.unit_type_bits
    bits = torch.zeros(len(UNIT_NAMES), t, device=device)
    for i, name in enumerate(task.type_bit_order):
        bits[TYPE_ID[name], i] = 1.0
    a = task.n_agents
    others = torch.tensor([[j for j in range(a) if j != i] for i in range(a)], dtype=torch.long, device=device)
    return Layout(a, task.n_enemies, task.n_actions, task.ally_shield_bits == 1, task.enemy_shield_bits == 1,
                  bits, others.view(a, max(a - 1, 0)), gate, task.obs_own_pos)


def ranges(task: Task, st: UnitTable) -> tuple[torch.Tensor, torch.Tensor]:
    """(sight, shoot) [B, U]: per type with use_unit_ranges, else 9 and 6 for every unit."""
    if task.use_unit_ranges:
        return st.sight, st.shoot_range
    return torch.full_like(st.sight, V1_SIGHT), torch.full_like(st.sight, V1_SHOOT)


def avail_actions(s: SimState, st: UnitTable, lay: Layout, shoot: torch.Tensor, dist: torch.Tensor,
                  grid: torch.Tensor | None) -> torch.Tensor:
    """[B, A, n] bool: dead -> no-op only; stop; moves onto pathable cells; targets within shoot range."""
    a, e = lay.n_agents, lay.n_enemies
    alive = s.alive[:, :a]
    dirs = torch.tensor(MOVE_DIRS, device=s.pos.device)
    moves = pathable(grid, s.pos[:, :a, None, :] + dirs) & alive[..., None]  # [B, A, 4]
    reach = dist[:, :a] <= shoot[:, :a, None]  # [B, A, U]
    attack = reach[:, :, a:] & s.alive[:, None, a:]  # [B, A, E] enemy j alive, within range
    # A medivac's slots address allies that are alive and not medivacs (never itself).
    heal = reach[:, :, :a] & (s.alive[:, :a] & ~st.healer[:, :a])[:, None, :]  # [B, A, A]
    n_slots = lay.n_actions - 6
    attack = torch.nn.functional.pad(attack, (0, n_slots - e))
    heal = torch.nn.functional.pad(heal, (0, n_slots - a))
    targets = torch.where(st.healer[:, :a, None], heal, attack) & alive[..., None]
    return torch.cat([~alive[..., None], alive[..., None], moves, targets], -1)


def _health(s: SimState, st: UnitTable) -> tuple[torch.Tensor, torch.Tensor]:
    hp = s.hp / st.hp
    sh = torch.where(st.shield > 0, s.shield / st.shield.clamp(min=1e-6), 0.0)
    return hp, sh


def enemy_gate(s: SimState, lay: Layout, sight_a: torch.Tensor, d_ae: torch.Tensor,
               gen: torch.Generator) -> torch.Tensor:
    """[B, A, E] bool: rows SMACv2's obs_enemies/enemy_tags mechanism lets through (spec §1.4.3).

    Closed form of get_obs() with prob_obs_enemy = 1: agents are visited in a random order; the
    first alive visitor with enemy e in sight (dead enemies from their last position) tags it and
    opens it for everyone. For agent a, e is open iff it was tagged earlier or some agent visited
    no later than a has it in sight. "smacv2_bug" reproduces the wipe: a closed e zeroes rows < e,
    so row e survives only if every e' > e is open too. Updates s.tagger (the side effect).
    """
    b, a = s.tagger.shape[0], lay.n_agents
    in_sight = s.alive[:, :a, None] & (d_ae < sight_a[..., None])  # [B, A, E]
    rank = torch.rand(b, a, generator=gen, device=gen.device).argsort(1).argsort(1)  # visit position of agent
    no_later = (rank[:, None, :] <= rank[:, :, None]).float()  # [B, a, a'] a' is visited no later than a
    seen = torch.bmm(no_later, in_sight.float()) > 0
    tagged = s.tagger >= 0
    gate = tagged[:, None, :] | seen
    first = torch.where(in_sight, rank[..., None], a).argmin(1)  # [B, E] first visitor with e in sight
    s.tagger = torch.where(~tagged & in_sight.any(1), first, s.tagger)
    if lay.gate == "smacv2_bug":
        closed_after = (~gate).flip(-1).cumsum(-1).flip(-1) - (~gate).long()  # closed rows e' > e
        return gate & (closed_after == 0)
    return gate


def observe(s: SimState, st: UnitTable, lay: Layout, sight: torch.Tensor, shoot: torch.Tensor,
            grid: torch.Tensor | None, gen: torch.Generator, diff: torch.Tensor, dist: torch.Tensor,
            tag_twice: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(obs [B, A, obs], state [B, state], avail [B, A, n]) of the current state.

    diff [B, U, U, 2], dist [B, U, U]: pairwise(s.pos). tag_twice: after reset SMACv2 calls
    get_obs() twice (reset's own call, then the runner's); the first call's tags reach the second.
    """
    a, e = lay.n_agents, lay.n_enemies
    avail = avail_actions(s, st, lay, shoot, dist, grid)
    hp, sh = _health(s, st)
    bits = lay.type_bits[s.types]  # [B, U, T]
    sr = sight[:, :a]  # [B, A]
    alive_a = s.alive[:, :a]

    # Enemy rows [B, A, E, 5 + s_e + T].
    d_ae = dist[:, :a, a:]
    rel_e = diff[:, :a, a:] / sr[..., None, None]
    visible = s.alive[:, None, a:] & (d_ae < sr[..., None])
    if lay.gate != "none":
        if tag_twice:
            enemy_gate(s, lay, sr, d_ae, gen)
        visible = visible & enemy_gate(s, lay, sr, d_ae, gen)
    n_slots = lay.n_actions - 6
    shootable = avail[..., 6:6 + min(e, n_slots)].float()  # a medivac's slot e is the heal bit of ally e
    shootable = torch.nn.functional.pad(shootable, (0, e - shootable.shape[-1]))
    cols = [shootable, d_ae / sr[..., None], rel_e[..., 0], rel_e[..., 1], hp[:, None, a:].expand(-1, a, -1)]
    if lay.shield_enemy:
        cols.append(sh[:, None, a:].expand(-1, a, -1))
    enemy = torch.cat([torch.stack(cols, -1), bits[:, None, a:].expand(-1, a, -1, -1)], -1) * visible[..., None]

    # Ally rows [B, A, A-1, 5 + s_a + T], other agents in increasing index.
    idx = lay.others  # [A, A-1]
    d_aa = dist[:, :a, :a][:, torch.arange(a, device=idx.device)[:, None], idx]  # [B, A, A-1]
    rel_a = diff[:, :a, :a][:, torch.arange(a, device=idx.device)[:, None], idx] / sr[..., None, None]
    seen_a = s.alive[:, :a][:, idx] & (d_aa < sr[..., None])
    cols = [torch.ones_like(d_aa), d_aa / sr[..., None], rel_a[..., 0], rel_a[..., 1], hp[:, :a][:, idx]]
    if lay.shield_ally:
        cols.append(sh[:, :a][:, idx])
    ally = torch.cat([torch.stack(cols, -1), bits[:, :a][:, idx]], -1) * seen_a[..., None]

    # Own features [B, A, 1 + s_a + 2 + T].
    own = [hp[:, :a, None]] + ([sh[:, :a, None]] if lay.shield_ally else [])
    if lay.own_pos:
        own.append(s.pos[:, :a] / MAX_DISTANCE)
    own.append(bits[:, :a])
    obs = torch.cat([avail[..., 2:6].float(), enemy.flatten(2), ally.flatten(2), torch.cat(own, -1)], -1)
    obs = obs * alive_a[..., None]
    return obs, state_vector(s, st, lay, hp, sh, bits), avail


def state_vector(s: SimState, st: UnitTable, lay: Layout, hp: torch.Tensor, sh: torch.Tensor,
                 bits: torch.Tensor) -> torch.Tensor:
    a = lay.n_agents
    centred = (s.pos - MAP_CENTRE) / MAX_DISTANCE  # [B, U, 2]
    # Ally cooldown feature: loops of weapon cooldown / SMACv2's per-type normaliser; medivac energy / 200.
    cd = torch.where(st.healer, s.energy, s.cooldown) / st.cooldown_normaliser
    ally = [hp[:, :a, None], cd[:, :a, None], centred[:, :a]] + ([sh[:, :a, None]] if lay.shield_ally else [])
    ally = torch.cat(ally + [bits[:, :a]], -1) * s.alive[:, :a, None]
    enemy = [hp[:, a:, None], centred[:, a:]] + ([sh[:, a:, None]] if lay.shield_enemy else [])
    enemy = torch.cat(enemy + [bits[:, a:]], -1) * s.alive[:, a:, None]
    last = torch.nn.functional.one_hot(s.last_action.clamp(min=0), lay.n_actions).float()
    last = last * (s.last_action >= 0)[..., None]
    return torch.cat([ally.flatten(1), enemy.flatten(1), last.flatten(1)], 1)
