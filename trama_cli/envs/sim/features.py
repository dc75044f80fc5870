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
    others_flat: torch.Tensor  # [A * (A-1)] flat (agent, other) pair indices, self skipped, row-major
    move_dirs: torch.Tensor  # [4, 2]
    gate: str  # "smacv2_bug", "per_row" or "none"
    own_pos: bool


def make_layout(task: Task, gate: str, device: torch.device) -> Layout:
    t = task.unit_type_bits
    bits = torch.zeros(len(UNIT_NAMES), t, device=device)
    for i, name in enumerate(task.type_bit_order):
        bits[TYPE_ID[name], i] = 1.0
    a = task.n_agents
    others = torch.tensor([i * a + j for i in range(a) for j in range(a) if j != i], dtype=torch.long, device=device)
    return Layout(a, task.n_enemies, task.n_actions, task.ally_shield_bits == 1, task.enemy_shield_bits == 1,
                  bits, others, torch.tensor(MOVE_DIRS, device=device), gate, task.obs_own_pos)


def ranges(task: Task, st: UnitTable) -> tuple[torch.Tensor, torch.Tensor]:
    """(sight, shoot) [B, U]: per type with use_unit_ranges, else 9 and 6 for every unit."""
    if task.use_unit_ranges:
        return st.sight, st.shoot_range
    return torch.full_like(st.sight, V1_SIGHT), torch.full_like(st.sight, V1_SHOOT)


def avail_actions(s: SimState, st: UnitTable, lay: Layout, shoot: torch.Tensor, dist: torch.Tensor,
                  grid: torch.Tensor | None) -> torch.Tensor:
    """[B, A, n] bool: dead -> no-op only; stop; moves onto pathable cells; targets within shoot range.

    dist [B, A, U]: agent-to-unit distances."""
    a, e = lay.n_agents, lay.n_enemies
    alive = s.alive[:, :a]
    moves = pathable(grid, s.pos[:, :a, None, :] + lay.move_dirs) & alive[..., None]  # [B, A, 4]
    reach = dist <= shoot[:, :a, None]  # [B, A, U]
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
    in_sight = (s.alive[:, :a, None] & (d_ae < sight_a[..., None])).float()  # [B, A, E]
    order = torch.rand(b, a, generator=gen, device=gen.device).argsort(1)  # order[k] = agent visited k-th
    rank = order.argsort(1)  # visit position of each agent
    no_later = (rank[:, None, :] <= rank[:, :, None]).float()  # [B, a, a'] a' is visited no later than a
    seen = torch.bmm(no_later, in_sight) > 0
    tagged = s.tagger >= 0
    gate = tagged[:, None, :] | seen
    # First visitor with e in sight: the smallest visit position among spotters (float min: argmin
    # over a middle dim is very slow on CPU).
    first_pos = (rank.float()[:, :, None] + a * (1.0 - in_sight)).amin(1)  # [B, E]; a = nobody
    spotted = first_pos < a
    first = order.gather(1, first_pos.long().clamp(max=a - 1))
    s.tagger = torch.where(~tagged & spotted, first, s.tagger)
    if lay.gate == "smacv2_bug":
        closed_after = (~gate).flip(-1).cumsum(-1).flip(-1) - (~gate).long()  # closed rows e' > e
        return gate & (closed_after == 0)
    return gate


def observe(s: SimState, st: UnitTable, lay: Layout, sight: torch.Tensor, shoot: torch.Tensor,
            grid: torch.Tensor | None, gen: torch.Generator, dx: torch.Tensor, dy: torch.Tensor, dist: torch.Tensor,
            tag_twice: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(obs [B, A, obs], state [B, state], avail [B, A, n]) of the current state.

    dx, dy, dist [B, A, U]: agent_offsets(s.pos). tag_twice: after reset SMACv2 calls get_obs()
    twice (reset's own call, then the runner's); the first call's tags reach the second.
    """
    a, e = lay.n_agents, lay.n_enemies
    avail = avail_actions(s, st, lay, shoot, dist, grid)
    hp, sh = _health(s, st)
    bits = lay.type_bits[s.types]  # [B, U, T]
    sr = sight[:, :a]  # [B, A]
    alive_a = s.alive[:, :a]

    # Every block is written straight into one preallocated obs tensor (no stack/cat copies).
    b = s.hp.shape[0]
    t = lay.type_bits.shape[1]
    fe, fa = 5 + lay.shield_enemy + t, 5 + lay.shield_ally + t
    start_a = 4 + e * fe
    obs = torch.empty(b, a, start_a + (a - 1) * fa + 1 + lay.shield_ally + 2 * lay.own_pos + t, device=s.hp.device)
    obs[..., :4] = avail[..., 2:6]  # move bits (all False for a dead agent)

    # Enemy rows [B, A, E, fe]: shootable, dist, dx, dy (/ sight), health, [shield], type bits.
    d_ae = dist[:, :, a:]
    visible = s.alive[:, None, a:] & (d_ae < sr[..., None]) & alive_a[..., None]
    if lay.gate != "none":
        if tag_twice:
            enemy_gate(s, lay, sr, d_ae, gen)
        visible = visible & enemy_gate(s, lay, sr, d_ae, gen)
    vis = visible.float()
    scaled = vis / sr[..., None]
    rows = obs[..., 4:start_a].unflatten(-1, (e, fe))
    n_slots = lay.n_actions - 6
    k = min(e, n_slots)  # a medivac's slot e is the heal bit of ally e; slots past the end read 0
    torch.mul(avail[..., 6:6 + k], vis[..., :k], out=rows[..., :k, 0])
    rows[..., k:, 0] = 0.0
    torch.mul(d_ae, scaled, out=rows[..., 1])
    torch.mul(dx[:, :, a:], scaled, out=rows[..., 2])
    torch.mul(dy[:, :, a:], scaled, out=rows[..., 3])
    torch.mul(hp[:, None, a:], vis, out=rows[..., 4])
    if lay.shield_enemy:
        torch.mul(sh[:, None, a:], vis, out=rows[..., 5])
    torch.mul(bits[:, None, a:], vis[..., None], out=rows[..., fe - t:])

    # Ally rows [B, A, A-1, fa] for the other agents in increasing index: visible, dist, dx, dy,
    # health, [shield], type bits. `others_flat` picks the off-diagonal (agent, other) pairs.
    def others(x: torch.Tensor) -> torch.Tensor:  # [B, A, A, ...] -> [B, A, A-1, ...]
        return x.flatten(1, 2).index_select(1, lay.others_flat).view(b, a, a - 1, *x.shape[3:])

    d_aa, dx_aa, dy_aa = others(dist[:, :, :a]), others(dx[:, :, :a]), others(dy[:, :, :a])
    seen = others((s.alive[:, None, :a] & alive_a[..., None]).expand(-1, -1, a)) & (d_aa < sr[..., None])
    seen_f = seen.float()
    scaled = seen_f / sr[..., None]
    rows = obs[..., start_a:start_a + (a - 1) * fa].unflatten(-1, (a - 1, fa))
    rows[..., 0] = seen_f
    torch.mul(d_aa, scaled, out=rows[..., 1])
    torch.mul(dx_aa, scaled, out=rows[..., 2])
    torch.mul(dy_aa, scaled, out=rows[..., 3])
    torch.mul(others(hp[:, None, :a].expand(-1, a, -1)), seen_f, out=rows[..., 4])
    if lay.shield_ally:
        torch.mul(others(sh[:, None, :a].expand(-1, a, -1)), seen_f, out=rows[..., 5])
    torch.mul(others(bits[:, None, :a].expand(-1, a, -1, -1)), seen_f[..., None], out=rows[..., fa - t:])

    # Own features: health, [shield], [x / 32, y / 32], type bits; zeros for a dead agent.
    live = alive_a.float()[..., None]
    col = start_a + (a - 1) * fa
    torch.mul(hp[:, :a, None], live, out=obs[..., col:col + 1])
    col += 1
    if lay.shield_ally:
        torch.mul(sh[:, :a, None], live, out=obs[..., col:col + 1])
        col += 1
    if lay.own_pos:
        torch.mul(s.pos[:, :a], live / MAX_DISTANCE, out=obs[..., col:col + 2])
        col += 2
    torch.mul(bits[:, :a], live, out=obs[..., col:])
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
