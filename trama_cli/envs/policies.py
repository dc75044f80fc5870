"""Reference policies: uniform random over available actions, and a scripted one (backend "sim")."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from trama_cli.envs.sim.dynamics import pairwise

if TYPE_CHECKING:
    from trama_cli.envs.sim.env import SimEnv

STOP, NORTH, SOUTH, EAST, WEST, FIRST_TARGET = 1, 2, 3, 4, 5, 6


def random_actions(avail: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """avail [B, A, n] bool -> [B, A] long, uniform over each agent's available actions."""
    scores = torch.rand(avail.shape, generator=generator, device=avail.device)
    return torch.where(avail, scores, -1.0).argmax(-1)


def _toward(delta: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """delta [B, A, 2] -> [B, A] the available move along the dominant axis of delta (else the other; else stop)."""
    horiz = torch.where(delta[..., 0] > 0, EAST, WEST)
    vert = torch.where(delta[..., 1] > 0, NORTH, SOUTH)
    x_first = delta[..., 0].abs() >= delta[..., 1].abs()
    first = torch.where(x_first, horiz, vert)
    second = torch.where(x_first, vert, horiz)
    ok1 = avail.gather(2, first[..., None]).squeeze(-1)
    ok2 = avail.gather(2, second[..., None]).squeeze(-1)
    return torch.where(ok1, first, torch.where(ok2, second, STOP))


def scripted_actions(env: SimEnv) -> torch.Tensor:
    """[B, A]: attack the nearest enemy in range, else move toward the nearest living enemy.

    Medivacs heal the most damaged ally they can reach, else move toward the most damaged living
    non-medivac ally (any living one when nobody is hurt). Dead agents take no-op.
    """
    s, st, a = env.s, env.st, env.task.n_agents
    avail = env.avail_actions()
    slots = avail[..., FIRST_TARGET:]  # [B, A, n - 6]
    n_slots = slots.shape[-1]
    diff, dist = pairwise(s.pos)
    pad = torch.nn.functional.pad
    d_enemy = pad(dist[:, :a, a:], (0, n_slots - (dist.shape[-1] - a)), value=torch.inf)
    frac = s.hp[:, :a] / st.hp[:, :a]
    heal_key = pad(frac, (0, n_slots - a), value=2.0)[:, None, :].expand(-1, a, -1)
    healer = st.healer[:, :a]
    key = torch.where(healer[..., None], torch.where(heal_key < 1.0, heal_key, torch.inf), d_enemy)
    key = torch.where(slots, key, torch.inf)
    best = key.argmin(-1)
    can_act = torch.isfinite(key.gather(2, best[..., None]).squeeze(-1))

    # Move goals: the nearest living enemy; for a medivac, the neediest living non-medivac ally.
    d_live = torch.where(s.alive[:, None, a:], dist[:, :a, a:], torch.inf)
    nearest = d_live.argmin(-1) + a
    friend = s.alive[:, :a] & ~healer
    need = torch.where(friend, frac, torch.inf)[:, None, :].expand(-1, a, -1)
    neediest = need.argmin(-1)
    goal = torch.where(healer, neediest, nearest)
    delta = diff[:, :a].gather(2, goal[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
    close = healer & (torch.hypot(delta[..., 0], delta[..., 1]) < 1.0)
    move = torch.where(close, STOP, _toward(delta, avail))
    act = torch.where(can_act, best + FIRST_TARGET, move)
    return torch.where(s.alive[:, :a], act, 0)
