"""What the enemy does (spec §6.3; smac_v1_maps.md §4.1), run once per agent step after the agents' orders.

SMACv2 (`smacv2_trigger`): the map trigger (every 0.5 game s = one agent step) orders every idle
enemy to attack the closest living ally, and it focuses that ally until the ally dies.
SMAC v1 (`attack_move`): enemies attack-move to the ally spawn point; an idle enemy engages the
nearest attackable ally within its sight, otherwise walks on to the point.
Ground units never target air: they pick the nearest ally they can hit (if there is none, they
follow the nearest ally). Enemy medivacs heal the most damaged bio friend within 6, otherwise
follow the nearest living friend.
"""

from __future__ import annotations

import torch

from trama_cli.envs.sim.state import MOVE, NO_ORDER, TARGET, SimState
from trama_cli.envs.sim.units import UnitTable

ENEMY_HEAL_SCAN = 6.0
ARRIVED = 0.5  # an attack-move ends this close to its point


def enemy_orders(s: SimState, st: UnitTable, d_ae: torch.Tensor, n_agents: int, mode: str,
                 attack_point: torch.Tensor, has_healers: bool) -> None:
    """Update the enemies' orders in place. d_ae [B, A, E] agent-enemy distances; attack_point [2]."""
    a = n_agents
    ally_alive = s.alive[:, :a]  # [B, A]
    e_alive, e_order, e_tgt = s.alive[:, a:], s.order[:, a:], s.order_target[:, a:]
    d_ea = d_ae.transpose(1, 2).contiguous()  # [B, E, A]
    busy = (e_order == TARGET) & s.alive.gather(1, e_tgt)
    idle = e_alive & ~busy & ~st.healer[:, a:]
    hittable = torch.where(st.air[:, None, :a], st.hits_air[:, a:, None], st.hits_ground[:, a:, None])
    cand = ally_alive[:, None, :] & hittable
    cand = torch.where(cand.any(-1, keepdim=True), cand, ally_alive[:, None, :])
    if mode == "attack_move":
        cand = cand & (d_ea <= st.sight[:, a:, None])
    nearest = torch.where(cand, d_ea, torch.inf).argmin(-1)  # [B, E]
    engage = idle & cand.any(-1)
    new_order = torch.where(engage, TARGET, e_order)
    new_tgt = torch.where(engage, nearest, e_tgt)
    new_point = s.order_point[:, a:]
    if mode == "attack_move":
        walk = idle & ~engage
        far = torch.linalg.vector_norm(s.pos[:, a:] - attack_point, dim=-1) > ARRIVED
        new_order = torch.where(walk, torch.where(far, MOVE, NO_ORDER), new_order)
        new_point = torch.where(walk[..., None], attack_point.expand_as(new_point), new_point)
    if has_healers:
        new_order, new_tgt, new_point = _medivacs(s, st, a, new_order, new_tgt, new_point)
    s.order = torch.cat([s.order[:, :a], new_order], 1)
    s.order_target = torch.cat([s.order_target[:, :a], new_tgt], 1)
    s.order_point = torch.cat([s.order_point[:, :a], new_point], 1)


def _medivacs(s: SimState, st: UnitTable, a: int, order: torch.Tensor, tgt: torch.Tensor,
              point: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    healer = st.healer[:, a:] & s.alive[:, a:]  # [B, E]
    d_ee = torch.cdist(s.pos[:, a:], s.pos[:, a:])  # [B, E, E] enemy -> friend
    frac = s.hp[:, a:] / st.hp[:, a:]
    damaged = s.alive[:, a:] & st.bio[:, a:] & (frac < 1.0)
    cand = damaged[:, None, :] & (d_ee <= ENEMY_HEAL_SCAN)
    best = torch.where(cand, frac[:, None, :], 2.0).argmin(-1) + a  # global unit index
    heal = healer & cand.any(-1)
    friends = s.alive[:, a:] & ~st.healer[:, a:]
    follow = torch.where(friends[:, None, :], d_ee, torch.inf).argmin(-1) + a
    go = healer & ~heal & friends.any(-1, keepdim=True)
    order = torch.where(heal, TARGET, torch.where(go, MOVE, torch.where(healer, NO_ORDER, order)))
    tgt = torch.where(heal, best, tgt)
    point = torch.where(go[..., None], s.pos.gather(1, follow[..., None].expand(-1, -1, 2)), point)
    return order, tgt, point
