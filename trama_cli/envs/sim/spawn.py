"""Batched team and start-position draws (spec §1.7, §1.8, §5; smac_v1_maps.md §3).

Everything random comes from the one `torch.Generator` of the batch. Shapes: N = envs being
reset, A agents, E enemies, U = A + E units (allies first).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

from trama_cli.envs.sim.units import MEDIVAC, MEDIVAC_START_ENERGY, TYPE_ID, UnitTable
from trama_cli.tasks import Combinations, FixedTeams, Task, WeightedTeams

MAP_SIZE = 32.0
CENTRE = 16.0
# Surround diagonals k = SW, NW, NE, SE: the unit sign vector toward each corner.
DIAGONALS = ((-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0))
SPREAD_SPACING = 1.0  # sunflower spacing for coincident spawn points (map units)
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass
class Spawn:
    """Initial units of N episodes, allies already in agent order."""

    types: torch.Tensor  # [N, U] long
    pos: torch.Tensor  # [N, U, 2]
    hp: torch.Tensor  # [N, U]
    shield: torch.Tensor  # [N, U]
    cooldown: torch.Tensor  # [N, U] game loops
    energy: torch.Tensor  # [N, U]
    task_id: torch.Tensor  # [N] long


def _rand(gen: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.rand(*shape, generator=gen, device=gen.device)


@functools.lru_cache(maxsize=256)
def _const(values: tuple, device: torch.device, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A small constant tensor, built once per device (spawning runs at every reset)."""
    return torch.tensor(values, dtype=dtype, device=device)


def _categorical(weights: tuple[float, ...], n: int, gen: torch.Generator) -> torch.Tensor:
    w = _const(weights, gen.device)
    return torch.multinomial(w, n, replacement=True, generator=gen) if n else torch.zeros(0, dtype=torch.long,
                                                                                          device=gen.device)


@functools.lru_cache(maxsize=64)
def _composition_table(task: Task, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(type ids [K], count weights [K], table): table[sum_k count_k * weight_k] = composition index."""
    comps = task.compositions()
    names = sorted({u for c in comps for u in c})
    base = task.n_agents + 1
    table = torch.full((base ** len(names),), -1, dtype=torch.long, device=device)
    for i, comp in enumerate(comps):
        table[sum(comp.count(u) * base**j for j, u in enumerate(names))] = i
    ids = torch.tensor([TYPE_ID[u] for u in names], device=device)
    return ids, base ** torch.arange(len(names), device=device), table


def composition_ids(task: Task, ally_types: torch.Tensor,
                    tables: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """[N, A] type ids -> [N] index into task.compositions() (by unit counts, order-free). `tables`: the
    task's `_composition_table`, where the caller holds it already (the compiled reset)."""
    ids, weights, table = _composition_table(task, ally_types.device) if tables is None else tables
    counts = (ally_types[:, :, None] == ids).sum(1)  # [N, n_names]
    return table[(counts * weights).sum(1)]


def unit_pool(task: Task) -> frozenset[str]:
    """Every unit type `draw_teams` can place in an episode of `task` (either team)."""
    teams = task.teams
    if isinstance(teams, Combinations):
        return frozenset(u for combo in teams.combos for u in combo)
    if isinstance(teams, FixedTeams):
        return frozenset(u for u, _, _ in (*teams.allies, *teams.enemies))
    return frozenset(teams.unit_types)


@dataclass
class SpawnDraws:
    """Every random number N fresh episodes take from the generator, in the generator's order (`spawn_draws`).
    The rest of a spawn is arithmetic on them (`spawn_from_draws`), which the compiled reset runs as one graph
    over all B envs (`padded`)."""

    team: torch.Tensor  # [N, A] long: the ally type ids as drawn
    enemies: torch.Tensor | None  # [N, E] long where the enemies are not a copy of the (shuffled) allies
    shuffle: torch.Tensor | None  # [N, A]: the keys whose sort shuffles the team (combination teams)
    starts: torch.Tensor | None  # [N, S]: the start-position numbers (`start_draws`); None: fixed starts

    def padded(self, rows: torch.Tensor, n_envs: int) -> SpawnDraws:
        """These N draws at rows [N] of n_envs rows, zeros elsewhere (rows whose spawn is then discarded)."""
        def pad(x: torch.Tensor | None) -> torch.Tensor | None:
            if x is None:
                return None
            full = x.new_zeros(n_envs, *x.shape[1:])
            full[rows] = x
            return full
        return SpawnDraws(pad(self.team), pad(self.enemies), pad(self.shuffle), pad(self.starts))


def team_draws(task: Task, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """The draws of `draw_teams`: (team [N, A], enemies [N, E] or None, shuffle keys [N, A] or None)."""
    dev = gen.device
    a, e = task.n_agents, task.n_enemies
    teams = task.teams
    if isinstance(teams, Combinations):
        table = _const(tuple(tuple(TYPE_ID[u] for u in c) for c in teams.combos), dev, torch.long)  # [C, A]
        return table[_categorical(teams.weights, n, gen)], None, _rand(gen, n, a)
    if isinstance(teams, FixedTeams):
        allies = torch.tensor([TYPE_ID[u] for u, _, _ in teams.allies], device=dev).expand(n, a)
        enemies = torch.tensor([TYPE_ID[u] for u, _, _ in teams.enemies], device=dev).expand(n, e)
        return allies.clone(), enemies.clone(), None
    team = _weighted(teams, n, a, gen)
    return team, (None if e <= a else torch.cat([team, _weighted(teams, n, e - a, gen)], 1)), None


def teams_from_draws(task: Task, team: torch.Tensor, enemies: torch.Tensor | None,
                     shuffle: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Ally [N, A] and enemy [N, E] type ids, enemies in SC2 creation (team list) order."""
    if shuffle is not None:
        team = team.gather(1, shuffle.argsort(1))  # TRAMA shuffles the list; enemies copy it
    return team, (team[:, :task.n_enemies].clone() if enemies is None else enemies)


def draw_teams(task: Task, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Ally [N, A] and enemy [N, E] type ids, enemies in SC2 creation (team list) order."""
    return teams_from_draws(task, *team_draws(task, n, gen))


def _weighted(teams: WeightedTeams, n: int, size: int, gen: torch.Generator) -> torch.Tensor:
    ids = torch.tensor([TYPE_ID[u] for u in teams.unit_types], device=gen.device)
    exc = torch.tensor([u in teams.exceptions for u in teams.unit_types], device=gen.device)
    draw = _categorical(teams.weights, n * size, gen).view(n, size)
    redo = exc[draw].all(1) if teams.exceptions else torch.zeros(n, dtype=torch.bool, device=gen.device)
    while bool(redo.any()):  # SMACv2 resamples a team made only of exception units (rounds, not envs)
        fresh = _categorical(teams.weights, int(redo.sum()) * size, gen).view(-1, size)
        draw[redo] = fresh
        redo = exc[draw].all(1)
    return ids[draw]


def start_draws(task: Task, n: int, gen: torch.Generator) -> torch.Tensor | None:
    """The uniforms of `draw_starts` side by side [N, S], in draw order: reflect 1, ally x A, ally y A, (extra
    enemy x, y: E - A each), group count 1, enemy groups E, diagonal keys 4, group offsets 4. None: fixed starts."""
    if task.starts is None:
        return None
    return torch.cat([_rand(gen, n, w) for w in _start_widths(task)], 1)


def _start_widths(task: Task) -> list[int]:
    """The column widths of `start_draws`, in draw order."""
    a, e = task.n_agents, task.n_enemies
    return [1, a, a, *([e - a, e - a] if e > a else []), 1, e, 4, 4]


def starts_from_draws(task: Task, u: torch.Tensor | None, n: int, device: torch.device,
                      diagonals: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Anchor points before spreading from `start_draws`' u: allies [N, A, 2], enemies [N, E, 2], reflect [N]
    bool. `diagonals`: DIAGONALS as a tensor on `device`, where the caller holds it already."""
    dev = device
    a, e = task.n_agents, task.n_enemies
    if task.starts is None or u is None:
        teams = task.teams
        assert isinstance(teams, FixedTeams)
        allies = torch.tensor([[x, y] for _, x, y in teams.allies], device=dev).expand(n, a, 2).clone()
        enemies = torch.tensor([[x, y] for _, x, y in teams.enemies], device=dev).expand(n, e, 2).clone()
        return allies, enemies, torch.zeros(n, dtype=torch.bool, device=dev)
    extra = e > a
    cols = list(u.split(_start_widths(task), 1))
    u_reflect, u_ax, u_ay = cols[0].squeeze(1), cols[1], cols[2]
    u_groups, u_group, u_diag, u_t = cols[-4].squeeze(1), cols[-3], cols[-2], cols[-1]
    ratio = task.starts.dist_ratio
    reflect = u_reflect < task.starts.p_reflect  # SMACv2: u > p -> surrounded, so p is P(reflect)

    # Reflect: allies uniform in [16 - 16r, 15) x [16 - 16r, 16 + 16r); enemy i mirrors ally i in x.
    lo = CENTRE - CENTRE * ratio
    ax = lo + u_ax * (CENTRE - 1.0 - lo)
    ay = lo + u_ay * (2 * CENTRE * ratio)
    r_allies = torch.stack([ax, ay], -1)
    r_enemies = torch.stack([MAP_SIZE - ax, ay], -1)[:, :e]
    if extra:  # extra enemies uniform on the enemy half
        ex = CENTRE + cols[3] * (CENTRE * ratio)
        ey = lo + cols[4] * (2 * CENTRE * ratio)
        r_enemies = torch.cat([r_enemies, torch.stack([ex, ey], -1)], 1)

    # Surrounded: allies at the centre; 1-4 enemy groups on distinct diagonals, each at
    # t * (centre +- 2) + (1 - t) * corner, corners at centre +- 16r (r = 0.5: TRAMA's compression).
    s_allies = torch.full((n, a, 2), CENTRE, device=dev)
    n_groups = 1 + (u_groups * 4).long().clamp(max=3)  # [N] uniform on {1..4}
    group = (u_group * n_groups[:, None]).long().clamp(max=3)  # multinomial(E, uniform) per enemy
    diag_of_group = u_diag.argsort(1)  # distinct diagonals, drawn without replacement
    diag = diag_of_group.gather(1, group)  # [N, E]
    sign = (_const(DIAGONALS, dev) if diagonals is None else diagonals)[diag]  # [N, E, 2]
    tg = u_t.gather(1, group)[..., None]
    s_enemies = tg * (CENTRE + 2.0 * sign) + (1.0 - tg) * (CENTRE + CENTRE * ratio * sign)

    pick = reflect[:, None, None]
    return torch.where(pick, r_allies, s_allies), torch.where(pick, r_enemies, s_enemies), reflect


def draw_starts(task: Task, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Anchor points before spreading: allies [N, A, 2], enemies [N, E, 2], reflect flag [N] bool."""
    return starts_from_draws(task, start_draws(task, n, gen), n, gen.device)


def spread(points: torch.Tensor, sunflower: torch.Tensor | None = None) -> torch.Tensor:
    """[N, K, 2] -> [N, K, 2]: units sharing an exact point are laid on a sunflower around it.

    SC2 spreads coincident spawns; this is a deterministic stand-in (the k-th unit on a point goes
    to radius SPREAD_SPACING * sqrt(k), angle k * golden angle), so the first unit keeps the point.
    sunflower [>= K, 2]: `sunflower_offsets(K)`, where the caller holds it already.
    """
    k = points.shape[1]
    same = (points[:, :, None, :] == points[:, None, :, :]).all(-1)  # [N, K, K]
    earlier = torch.ones(k, k, dtype=torch.bool, device=points.device).tril(-1)
    rank = (same & earlier).sum(-1)  # [N, K] how many earlier units share my point
    if sunflower is None:
        sunflower = sunflower_offsets(k, points.device)
    return (points + sunflower[rank]).clamp(0.5, MAP_SIZE - 0.5)


def sunflower_offsets(k: int, device: torch.device) -> torch.Tensor:
    """[K, 2]: the offset of the r-th unit on a shared point (`spread`)."""
    return _const(tuple((SPREAD_SPACING * math.sqrt(r) * math.cos(r * GOLDEN_ANGLE),
                         SPREAD_SPACING * math.sqrt(r) * math.sin(r * GOLDEN_ANGLE)) for r in range(k)), device)


def agent_order(types: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """[N, A] permutation sorting allies by (type id, x, y) ascending, as SMACv2 assigns agent ids."""
    order = pos[..., 1].sort(dim=1, stable=True).indices
    for key in (pos[..., 0], types.float()):
        order = order.gather(1, key.gather(1, order).sort(dim=1, stable=True).indices)
    return order


@dataclass(frozen=True)
class SpawnConstants:
    """The small tensors `spawn_from_draws` reads, built once per task and device (`spawn_constants`)."""

    compositions: tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # _composition_table
    diagonals: torch.Tensor  # DIAGONALS [4, 2]
    sunflower: torch.Tensor  # [max(A, E), 2]


def spawn_constants(task: Task, device: torch.device) -> SpawnConstants:
    return SpawnConstants(_composition_table(task, device), _const(DIAGONALS, device),
                          sunflower_offsets(max(task.n_agents, task.n_enemies), device))


def spawn_draws(task: Task, n: int, gen: torch.Generator) -> SpawnDraws:
    """Every random number of `draw_spawn`, teams first, then start positions (the generator's order)."""
    return SpawnDraws(*team_draws(task, n, gen), start_draws(task, n, gen))


def spawn_from_draws(task: Task, draws: SpawnDraws, table: UnitTable, consts: SpawnConstants) -> Spawn:
    """N fresh episodes from their draws: teams, start positions, agent order, full health."""
    n = draws.team.shape[0]
    allies, enemies = teams_from_draws(task, draws.team, draws.enemies, draws.shuffle)
    a_pos, e_pos, reflect = starts_from_draws(task, draws.starts, n, draws.team.device, consts.diagonals)
    comp = composition_ids(task, allies, consts.compositions)
    if task.starts is not None:
        a_pos = spread(a_pos, consts.sunflower[:task.n_agents])
        e_pos = spread(e_pos, consts.sunflower[:task.n_enemies])
        order = agent_order(allies, a_pos)
        allies, a_pos = allies.gather(1, order), a_pos.gather(1, order[..., None].expand(-1, -1, 2))
    n_kinds = len(task.start_kinds)
    task_id = comp * n_kinds + (reflect.long() if n_kinds == 2 else 0)
    types = torch.cat([allies, enemies], 1)
    return full_health(types, torch.cat([a_pos, e_pos], 1), task_id, table)


def draw_spawn(task: Task, n: int, gen: torch.Generator, table: UnitTable) -> Spawn:
    """N fresh episodes of `task`: teams, start positions, agent order, full health."""
    return spawn_from_draws(task, spawn_draws(task, n, gen), table, spawn_constants(task, gen.device))


def full_health(types: torch.Tensor, pos: torch.Tensor, task_id: torch.Tensor, table: UnitTable) -> Spawn:
    """A Spawn with every unit at full HP and shields, weapons ready, medivacs at start energy."""
    energy = torch.where(types == MEDIVAC, MEDIVAC_START_ENERGY, 0.0)
    return Spawn(types=types, pos=pos, hp=table.hp[types], shield=table.shield[types],
                 cooldown=torch.zeros_like(pos[..., 0]), energy=energy, task_id=task_id)
