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
    others_of_u: torch.Tensor  # [A * (A-1)] the same pairs as flat indices into [A, U] (agent, unit)
    others_j: torch.Tensor  # [A * (A-1)] the other agent of each pair
    action_ids: torch.Tensor  # [n_actions] long 0..n-1 (one-hot of last actions)


@dataclass(frozen=True)
class UnitFacts:
    """What the features need that depends only on the unit types (rebuilt at every reset)."""

    bits: torch.Tensor  # [B, U, T] type bits
    shielded: torch.Tensor  # [B, U] bool: the type has shields
    shield_den: torch.Tensor  # [B, U] max shield, floored at 1e-6
    ally_healers: bool  # some agent is a medivac (target slots may be heal slots)
    zero: torch.Tensor  # 0-dim 0.0 (cheaper than a Python float in per-step ops)


def make_layout(task: Task, gate: str, device: torch.device) -> Layout:
    t = task.unit_type_bits
    bits = torch.zeros(len(UNIT_NAMES), t, device=device)
    for i, name in enumerate(task.type_bit_order):
        bits[TYPE_ID[name], i] = 1.0
    a, u = task.n_agents, task.n_agents + task.n_enemies
    pairs = [(i, j) for i in range(a) for j in range(a) if j != i]

    def longs(values: list[int]) -> torch.Tensor:
        return torch.tensor(values, dtype=torch.long, device=device)

    return Layout(a, task.n_enemies, task.n_actions, task.ally_shield_bits == 1, task.enemy_shield_bits == 1,
                  bits, longs([i * a + j for i, j in pairs]), torch.tensor(MOVE_DIRS, device=device), gate,
                  task.obs_own_pos, longs([i * u + j for i, j in pairs]), longs([j for _, j in pairs]),
                  torch.arange(task.n_actions, device=device))


def unit_facts(lay: Layout, st: UnitTable, types: torch.Tensor, ally_healers: bool | None = None) -> UnitFacts:
    """ally_healers: whether allies may heal (the heal-target actions' path), if the caller fixes it (the
    compiled step takes it from the task's unit pool); None: whether some ally is a healer now."""
    if ally_healers is None:
        ally_healers = bool(st.healer[:, :lay.n_agents].any())
    return UnitFacts(bits=lay.type_bits[types], shielded=st.shield > 0, shield_den=st.shield.clamp(min=1e-6),
                     ally_healers=ally_healers,
                     zero=torch.zeros((), device=types.device))


def ranges(task: Task, st: UnitTable) -> tuple[torch.Tensor, torch.Tensor]:
    """(sight, shoot) [B, U]: per type with use_unit_ranges, else 9 and 6 for every unit."""
    if task.use_unit_ranges:
        return st.sight, st.shoot_range
    return torch.full_like(st.sight, V1_SIGHT), torch.full_like(st.sight, V1_SHOOT)


def mul_into(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor) -> None:
    """out[...] = a * b. Eagerly one op writing into the slice; while the compiled step is traced (torch.export),
    which refuses `out=` into a non-contiguous slice, a product then a copy: the same floats."""
    if torch.compiler.is_compiling():
        out.copy_(a * b)
    else:
        torch.mul(a, b, out=out)


def avail_actions(s: SimState, st: UnitTable, lay: Layout, facts: UnitFacts, shoot: torch.Tensor,
                  dist: torch.Tensor, grid: torch.Tensor | None) -> torch.Tensor:
    """[B, A, n] bool: dead -> no-op only; stop; moves onto pathable cells; targets within shoot range.

    dist [B, A, U]: agent-to-unit distances."""
    a, e = lay.n_agents, lay.n_enemies
    alive = s.alive[:, :a].unsqueeze(-1)  # [B, A, 1]
    moves = pathable(grid, s.pos[:, :a, None, :] + lay.move_dirs) & alive  # [B, A, 4]
    reach = (dist <= shoot[:, :a, None]) & s.alive.unsqueeze(1)  # [B, A, U] unit alive, within range
    n_slots = lay.n_actions - 6
    targets = reach[:, :, a:]  # [B, A, E] attack slots
    if n_slots > e:
        targets = torch.nn.functional.pad(targets, (0, n_slots - e))
    if facts.ally_healers:  # a medivac's slots address allies that are alive and not medivacs (never itself)
        heal = torch.nn.functional.pad(reach[:, :, :a] & ~st.healer[:, None, :a], (0, n_slots - a))
        targets = torch.where(st.healer[:, :a, None], heal, targets)
    return torch.cat([~alive, alive, moves, targets & alive], -1)


def _health(s: SimState, st: UnitTable, facts: UnitFacts) -> tuple[torch.Tensor, torch.Tensor]:
    hp = s.hp / st.hp
    sh = torch.where(facts.shielded, s.shield / facts.shield_den, facts.zero)
    return hp, sh


def _unit_rows(hp: torch.Tensor, sh: torch.Tensor, bits: torch.Tensor, shield: bool) -> torch.Tensor:
    """[B, n] health, [B, n] shield, [B, n, T] bits -> [B, n, 1 + shield + T]."""
    return torch.cat([hp.unsqueeze(-1), sh.unsqueeze(-1), bits] if shield else [hp.unsqueeze(-1), bits], -1)


def enemy_gate(s: SimState, lay: Layout, sight_a: torch.Tensor, d_ae: torch.Tensor,
               gen: torch.Generator | torch.Tensor, near: torch.Tensor | None = None) -> torch.Tensor:
    """[B, A, E] bool: rows SMACv2's obs_enemies/enemy_tags mechanism lets through (spec §1.4.3).

    Closed form of get_obs() with prob_obs_enemy = 1: agents are visited in a random order; the
    first alive visitor with enemy e in sight (a dead enemy from its last observed position) tags
    it and opens it for everyone. For agent a, e is open iff it was tagged earlier or some agent visited
    no later than a has it in sight. "smacv2_bug" reproduces the wipe: a closed e zeroes rows < e,
    so row e survives only if every e' > e is open too. Updates s.tagger (the side effect).
    near [B, A, E]: alive agent a has e within sight, if the caller has it already.
    """
    b, a = s.tagger.shape[0], lay.n_agents
    if near is None:
        near = s.alive[:, :a, None] & (d_ae < sight_a[..., None])
    in_sight = near.float()  # [B, A, E]
    # `gen` may be the visit-order noise itself, drawn beforehand from the generator (the compiled step)
    noise = gen if isinstance(gen, torch.Tensor) else torch.rand(b, a, generator=gen, device=gen.device)
    order = noise.argsort(1)  # order[k] = agent visited k-th
    rank = order.argsort(1)  # visit position of each agent
    no_later = (rank.unsqueeze(1) <= rank.unsqueeze(2)).float()  # [B, a, a'] a' is visited no later than a
    seen = torch.bmm(no_later, in_sight) > 0
    tagged = s.tagger >= 0
    gate = tagged.unsqueeze(1) | seen
    # First visitor with e in sight: the smallest visit position among spotters, a = nobody (float
    # min: argmin over a middle dim is very slow on CPU).
    first_pos = torch.where(near, rank.float().unsqueeze(-1), float(a)).amin(1)  # [B, E]
    spotted = first_pos < a
    first = order.gather(1, first_pos.long().clamp(max=a - 1))
    s.tagger = torch.where(~tagged & spotted, first, s.tagger)
    if lay.gate == "smacv2_bug":  # row e survives iff rows e..E-1 are all open
        return gate.flip(-1).cummin(-1).values.flip(-1)
    return gate


def observe(s: SimState, st: UnitTable, lay: Layout, facts: UnitFacts, sight: torch.Tensor, shoot: torch.Tensor,
            grid: torch.Tensor | None, gen: torch.Generator | torch.Tensor | tuple[torch.Tensor, torch.Tensor],
            off: torch.Tensor, tag_twice: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(obs [B, A, obs], state [B, state], avail [B, A, n]) of the current state.

    off [B, A, U, 3]: agent_offsets(s.pos) (dist, dx, dy). tag_twice: after reset SMACv2 calls
    get_obs() twice (reset's own call, then the runner's); the first call's tags reach the second. `gen`: the
    generator, or the visit-order noise drawn from it beforehand, two of them (a tuple) with tag_twice.
    """
    a, e = lay.n_agents, lay.n_enemies
    dist = off[..., 0]  # [B, A, U]
    avail = avail_actions(s, st, lay, facts, shoot, dist, grid)
    hp, sh = _health(s, st, facts)
    bits = facts.bits  # [B, U, T]
    sr = sight[:, :a].unsqueeze(-1)  # [B, A, 1]
    alive_a = s.alive[:, :a]
    near = (dist < sr) & alive_a.unsqueeze(-1)  # [B, A, U] alive agent, unit within its sight
    in_sight = near & s.alive.unsqueeze(1)  # ... and the unit alive
    if lay.shield_ally == lay.shield_enemy:
        feat = _unit_rows(hp, sh, bits, lay.shield_ally)  # [B, U, 1 + shield + T]
        feat_a, feat_e = feat[:, :a], feat[:, a:]
    else:
        feat_a = _unit_rows(hp[:, :a], sh[:, :a], bits[:, :a], lay.shield_ally)
        feat_e = _unit_rows(hp[:, a:], sh[:, a:], bits[:, a:], lay.shield_enemy)

    b = s.hp.shape[0]
    visible = in_sight[:, :, a:]
    if lay.gate != "none":
        near_e = near[:, :, a:]
        first, second = gen if isinstance(gen, tuple) else (gen, gen)
        if tag_twice:
            enemy_gate(s, lay, sr, dist[:, :, a:], first, near_e)
        visible = visible & enemy_gate(s, lay, sr, dist[:, :, a:], second, near_e)
    vis = visible.float()
    k = min(e, lay.n_actions - 6)  # a medivac's slot e is the heal bit of ally e; slots past the end read 0
    # Ally rows for the other agents in increasing index: `others_of_u` picks the off-diagonal (agent, other) pairs.
    seen_f = in_sight.flatten(1, 2).index_select(1, lay.others_of_u).view(b, a, a - 1).float()
    off_aa = off.flatten(1, 2).index_select(1, lay.others_of_u).view(b, a, a - 1, 3)
    others_feat = feat_a.index_select(1, lay.others_j).view(b, a, a - 1, feat_a.shape[-1])
    live = alive_a.float().unsqueeze(-1)
    if torch.compiler.is_compiling():
        obs = _obs_by_cat(lay, avail, vis, k, off[:, :, a:], sr, feat_e, seen_f, off_aa, others_feat, feat_a, live,
                          s.pos[:, :a])
    else:
        obs = _obs_in_place(lay, avail, vis, k, off[:, :, a:], sr, feat_e, seen_f, off_aa, others_feat, feat_a,
                            live, s.pos[:, :a])
    return obs, state_vector(s, st, lay, feat_a, feat_e), avail


def _obs_in_place(lay: Layout, avail: torch.Tensor, vis: torch.Tensor, k: int, off_ae: torch.Tensor,
                  sr: torch.Tensor, feat_e: torch.Tensor, seen_f: torch.Tensor, off_aa: torch.Tensor,
                  others_feat: torch.Tensor, feat_a: torch.Tensor, live: torch.Tensor, pos_a: torch.Tensor
                  ) -> torch.Tensor:
    """The observation [B, A, obs], every block written straight into one preallocated tensor (eagerly, no
    stack or cat copies): move bits; enemy rows [B, A, E, fe] (shootable, dist, dx, dy / sight, health,
    [shield], type bits); ally rows [B, A, A-1, fa] (visible, dist, dx, dy / sight, health, [shield], type bits);
    own features (health, [shield], [x / 32, y / 32], type bits; zeros for a dead agent)."""
    b, a, e = vis.shape
    t = lay.type_bits.shape[1]
    fe, fa = 5 + lay.shield_enemy + t, 5 + lay.shield_ally + t
    start_a = 4 + e * fe
    obs = torch.empty(b, a, start_a + (a - 1) * fa + 1 + lay.shield_ally + 2 * lay.own_pos + t, device=vis.device)
    obs[..., :4] = avail[..., 2:6]  # move bits (all False for a dead agent)
    rows = obs[..., 4:start_a].unflatten(-1, (e, fe))
    mul_into(avail[..., 6:6 + k], vis[..., :k], rows[..., :k, 0])
    if k < e:
        rows[..., k:, 0] = 0.0
    mul_into(off_ae, (vis / sr).unsqueeze(-1), rows[..., 1:4])
    mul_into(feat_e.unsqueeze(1), vis.unsqueeze(-1), rows[..., 4:])
    rows = obs[..., start_a:start_a + (a - 1) * fa].unflatten(-1, (a - 1, fa))
    rows[..., 0] = seen_f
    mul_into(off_aa, (seen_f / sr).unsqueeze(-1), rows[..., 1:4])
    mul_into(others_feat, seen_f.unsqueeze(-1), rows[..., 4:])
    col = start_a + (a - 1) * fa
    if lay.own_pos:
        n = 1 + lay.shield_ally
        mul_into(feat_a[..., :n], live, obs[..., col:col + n])
        mul_into(pos_a, live / MAX_DISTANCE, obs[..., col + n:col + n + 2])
        mul_into(feat_a[..., n:], live, obs[..., col + n + 2:])
    else:
        mul_into(feat_a, live, obs[..., col:])
    return obs


def _obs_by_cat(lay: Layout, avail: torch.Tensor, vis: torch.Tensor, k: int, off_ae: torch.Tensor,
                sr: torch.Tensor, feat_e: torch.Tensor, seen_f: torch.Tensor, off_aa: torch.Tensor,
                others_feat: torch.Tensor, feat_a: torch.Tensor, live: torch.Tensor, pos_a: torch.Tensor
                ) -> torch.Tensor:
    """`_obs_in_place`'s observation as concatenated blocks, for the compiled step: inductor turns a chain of
    slice writes into one kernel that tests every slice for every element (most of a compiled step at B = 64),
    and a concatenation into one per block. The same products, so the same floats."""
    b, a, e = vis.shape
    shootable = avail[..., 6:6 + k] * vis[..., :k]
    if k < e:
        shootable = torch.cat([shootable, vis.new_zeros(b, a, e - k)], -1)
    enemy = torch.cat([shootable.unsqueeze(-1), off_ae * (vis / sr).unsqueeze(-1),
                       feat_e.unsqueeze(1) * vis.unsqueeze(-1)], -1)
    ally = torch.cat([seen_f.unsqueeze(-1), off_aa * (seen_f / sr).unsqueeze(-1),
                      others_feat * seen_f.unsqueeze(-1)], -1)
    if lay.own_pos:
        n = 1 + lay.shield_ally
        own = [feat_a[..., :n] * live, pos_a * (live / MAX_DISTANCE), feat_a[..., n:] * live]
    else:
        own = [feat_a * live]
    return torch.cat([avail[..., 2:6].float(), enemy.flatten(2), ally.flatten(2), *own], -1)


def state_vector(s: SimState, st: UnitTable, lay: Layout, feat_a: torch.Tensor, feat_e: torch.Tensor) -> torch.Tensor:
    """feat_a [B, A, .], feat_e [B, E, .]: health, [shield], type bits of each unit (`_unit_rows`)."""
    a = lay.n_agents
    centred = (s.pos - MAP_CENTRE) / MAX_DISTANCE  # [B, U, 2]
    # Ally cooldown feature: loops of weapon cooldown / SMACv2's per-type normaliser; medivac energy / 200.
    cd = torch.where(st.healer, s.energy, s.cooldown) / st.cooldown_normaliser
    alive = s.alive.unsqueeze(-1)
    ally = torch.cat([feat_a[..., :1], cd[:, :a].unsqueeze(-1), centred[:, :a], feat_a[..., 1:]], -1) * alive[:, :a]
    enemy = torch.cat([feat_e[..., :1], centred[:, a:], feat_e[..., 1:]], -1) * alive[:, a:]
    last = (s.last_action.unsqueeze(-1) == lay.action_ids).float()  # one-hot; all zero for -1
    return torch.cat([ally.flatten(1), enemy.flatten(1), last.flatten(1)], 1)
