"""Start positions and teams over many draws (spec §1.7, §1.8, §5)."""

from __future__ import annotations

import pytest
import torch

from trama_cli.envs.sim.spawn import agent_order, draw_spawn, draw_starts, draw_teams
from trama_cli.envs.sim.units import TYPE_ID, unit_table
from trama_cli.tasks import get_task

N = 4000


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize(("task", "lo_x", "lo_y", "hi_y"), [("resurcomb4", 8.0, 8.0, 24.0), ("p5_vs_5", 0.0, 0.0, 32.0)])
def test_reflect_mirrors_allies_in_x_inside_the_start_box(task, lo_x, lo_y, hi_y):
    allies, enemies, reflect = draw_starts(get_task(task), N, _gen())
    assert abs(reflect.float().mean().item() - 0.5) < 0.03
    a, e = allies[reflect], enemies[reflect]
    assert torch.allclose(e[..., 0], 32.0 - a[..., 0]) and torch.equal(e[..., 1], a[..., 1])
    assert a[..., 0].min() >= lo_x and a[..., 0].max() < 15.0
    assert a[..., 1].min() >= lo_y and a[..., 1].max() < hi_y
    assert a[..., 0].min() < lo_x + 0.5 and a[..., 1].max() > hi_y - 0.5  # the whole box is used


@pytest.mark.parametrize(("task", "corner"), [("surcomb4", 8.0), ("p5_vs_5", 16.0)])
def test_surrounded_allies_at_centre_and_enemy_groups_on_diagonals(task, corner):
    allies, enemies, reflect = draw_starts(get_task(task), N, _gen(1))
    s = ~reflect
    assert torch.all(allies[s] == 16.0)
    off = enemies[s] - 16.0
    assert torch.allclose(off[..., 0].abs(), off[..., 1].abs(), atol=1e-4)  # on a diagonal
    assert off.abs().min() >= 2.0 - 1e-4 and off.abs().max() <= corner + 1e-4
    # 1-4 groups, each a distinct diagonal with one shared point.
    pts = enemies[s]
    distinct = torch.tensor([len({tuple(p) for p in env.tolist()}) for env in pts[:500]])
    assert distinct.min() == 1 and distinct.max() == 4
    quadrant = (off[..., 0] > 0).long() * 2 + (off[..., 1] > 0).long()
    n_quadrants = torch.tensor([len(set(q.tolist())) for q in quadrant[:500]])
    assert torch.equal(n_quadrants, distinct)
    if task == "surcomb4":
        assert reflect.sum() == 0  # SurComb: always surrounded


def test_multitask_combination_frequencies_and_mirrored_enemy_team():
    task = get_task("surcomb4")
    allies, enemies = draw_teams(task, N, _gen(2))
    assert torch.equal(allies, enemies)  # TRAMA: the enemy copies the shuffled ally list
    counts = torch.stack([(allies == TYPE_ID[u]).sum(1) for u in ("colossus", "stalker", "zealot")], 1)
    combos = {(1, 2, 2): 0, (0, 3, 2): 0, (2, 0, 3): 0, (2, 3, 0): 0}
    for row in counts.tolist():
        combos[tuple(row)] += 1
    assert sum(combos.values()) == N
    assert all(abs(c / N - 0.25) < 0.03 for c in combos.values())


def test_smacv2_weighted_teams_frequencies_and_exception_rule():
    allies, _ = draw_teams(get_task("p5_vs_5"), N, _gen(3))
    freq = [(allies == TYPE_ID[u]).float().mean().item() for u in ("stalker", "zealot", "colossus")]
    assert freq == pytest.approx([0.45, 0.45, 0.1], abs=0.02)
    t_allies, _ = draw_teams(get_task("t5_vs_5"), N, _gen(4))
    assert not (t_allies == TYPE_ID["medivac"]).all(1).any()
    z_allies, z_enemies = draw_teams(get_task("z5_vs_5"), N, _gen(5))
    assert not (z_allies == TYPE_ID["baneling"]).all(1).any()
    assert torch.equal(z_allies, z_enemies)


def test_spawn_spreads_coincident_points_and_sorts_agents_by_type_then_x():
    table = unit_table()
    sp = draw_spawn(get_task("surcomb4"), 500, _gen(6), table)
    pos = sp.pos
    d = (pos[:, :, None] - pos[:, None]).norm(dim=-1) + torch.eye(10) * 99
    assert d.min() > 0.5  # no two units share a point after the spread
    a_types, a_pos = sp.types[:, :5], pos[:, :5]
    assert torch.equal(agent_order(a_types, a_pos), torch.arange(5).expand(500, 5))
    assert (a_types[:, 1:] >= a_types[:, :-1]).all()
    labels = get_task("surcomb4").task_labels
    assert labels == ["1c2s2z|surrounded", "3s2z|surrounded", "2c3z|surrounded", "2c3s|surrounded"]
    n_colossi = (a_types == TYPE_ID["colossus"]).sum(1)
    assert torch.equal(n_colossi, torch.tensor([1, 0, 2, 2])[sp.task_id])
