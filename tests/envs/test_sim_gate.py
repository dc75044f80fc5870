"""The batched obs_enemies/enemy_tags gate equals SMACv2's sequential get_obs loop (spec §1.4.3)."""

from __future__ import annotations

import pytest
import torch

from trama_cli.envs.sim.features import enemy_gate
from trama_cli.envs.sim.state import SimState


def _reference(alive_a, alive_e, in_sight, tagger, order, wipe):
    """SMACv2 get_obs() with prob_obs_enemy = 1, one env, written as the original loop."""
    n_a, n_e = len(alive_a), len(alive_e)
    tags = [None if t < 0 else t for t in tagger]
    obs_enemies = [[1 if tags[e] is not None else 0] * n_a for e in range(n_e)]
    rows = [[0] * n_e for _ in range(n_a)]
    for a in order:
        if not alive_a[a]:
            continue
        built = [0] * n_e
        for e in range(n_e):
            if in_sight[a][e] and tags[e] is None:
                tags[e] = a
                obs_enemies[e] = [1] * n_a
            if obs_enemies[e][a] == 0:
                if wipe:
                    built[: e + 1] = [0] * (e + 1)  # the acknowledged bug: everything built so far
                continue
            built[e] = int(alive_e[e] and in_sight[a][e])
        rows[a] = built
    return rows, [-1 if t is None else t for t in tags]


@pytest.mark.parametrize("gate", ["smacv2_bug", "per_row"])
def test_closed_form_gate_matches_the_sequential_loop(gate):
    g = torch.Generator().manual_seed(11)
    b, a, e = 400, 5, 5
    alive = torch.rand(b, a + e, generator=g) < 0.8
    dist = torch.rand(b, a, e, generator=g) * 14
    sight = torch.full((b, a), 9.0)
    tagger = torch.where(torch.rand(b, e, generator=g) < 0.3, torch.randint(0, a, (b, e), generator=g), -1)
    s = SimState(**{k: None for k in SimState.__dataclass_fields__})  # only alive and tagger are read
    s.alive, s.tagger = alive, tagger.clone()
    lay = type("L", (), {"n_agents": a, "gate": gate})()
    state = g.get_state()
    opened = enemy_gate(s, lay, sight, dist, g)
    replay = torch.Generator().manual_seed(0)
    replay.set_state(state)
    order = torch.rand(b, a, generator=replay).argsort(1)
    in_sight = alive[:, :a, None] & (dist < 9.0)
    visible = opened & in_sight & alive[:, None, a:]
    for i in range(b):
        rows, tags = _reference(alive[i, :a].tolist(), alive[i, a:].tolist(), in_sight[i].tolist(),
                                tagger[i].tolist(), order[i].tolist(), wipe=gate == "smacv2_bug")
        assert visible[i].long().tolist() == rows, i
        assert s.tagger[i].tolist() == tags, i
