"""Observation, state and availability blocks on hand-built units (spec §1.3-1.5)."""

from __future__ import annotations

import pytest
import torch
from sim_helpers import act, ally, build, enemy

STALKER_SIGHT, ZEALOT_SIGHT = 10.0, 9.0


def _scene(gate: str = "per_row"):
    # a0 stalker, a1 zealot (half health and shield); e0 stalker 4 east of a0; e1 zealot far away.
    return build("surcomb4", [
        ally("stalker", 10.0, 10.0, cooldown=7.0),
        ally("zealot", 12.0, 10.0, health=50.0, shield=25.0),
        enemy("stalker", 14.0, 10.0, health=40.0, shield=20.0),
        enemy("zealot", 25.0, 20.0),
    ], enemy_obs_gate=gate)


def test_obs_blocks_of_agent_zero_follow_smacv2_layout():
    env = _scene()
    assert env.env_info["obs_shape"] == 4 + 2 * 9 + 1 * 9 + 7
    o = env.obs()[0, 0]
    assert o[:4].tolist() == [1.0, 1.0, 1.0, 1.0]  # moves N S E W
    e0 = o[4:13]
    expect = [1.0, 4 / STALKER_SIGHT, 4 / STALKER_SIGHT, 0.0, 0.5, 0.25, 1.0, 0.0, 0.0]
    assert e0.tolist() == pytest.approx(expect)
    assert o[13:22].abs().sum() == 0  # e1 is beyond sight (dist 18 > 10): zero row
    a1 = o[22:31]  # the zealot ally: visible, 2 east, half health, half shield, type bit 1
    assert a1.tolist() == pytest.approx([1.0, 0.2, 0.2, 0.0, 0.5, 0.5, 0.0, 1.0, 0.0])
    own = o[31:]
    assert own.tolist() == pytest.approx([1.0, 1.0, 10 / 32, 10 / 32, 1.0, 0.0, 0.0])


def test_shootable_bit_uses_per_type_shoot_range_and_sight_normaliser():
    env = _scene()
    o = env.obs()[0, 1]  # the zealot: sight 9, mask range 2; e0 is 2 away
    e0 = o[4:13]
    assert e0[0] == 1.0
    assert e0[1].item() == pytest.approx(2 / ZEALOT_SIGHT)
    assert e0[2].item() == pytest.approx(2 / ZEALOT_SIGHT)
    assert o[22:31].tolist()[:4] == pytest.approx([1.0, 2 / ZEALOT_SIGHT, -2 / ZEALOT_SIGHT, 0.0])


def test_smacv2_gate_wipes_rows_before_an_unseen_enemy_and_per_row_does_not():
    bug, per_row = _scene("smacv2_bug"), _scene("per_row")
    assert per_row.obs()[0, 0, 4:13].abs().sum() > 0
    # e1 has never been within anyone's sight, so every row before it is wiped (smacv2 issue #50).
    assert bug.obs()[0, :, 4:22].abs().sum() == 0
    # Ally rows and own features are not gated.
    assert torch.equal(bug.obs()[0, :, 22:], per_row.obs()[0, :, 22:])


def test_gate_opens_once_every_later_enemy_was_spotted():
    env = build("surcomb4", [
        ally("stalker", 10.0, 10.0), ally("stalker", 24.0, 20.0),
        enemy("stalker", 14.0, 10.0), enemy("zealot", 25.0, 20.0),
    ], enemy_obs_gate="smacv2_bug")
    # a1 sees e1, so e1 is tagged and opened for everyone: a0's row e0 survives.
    assert env.obs()[0, 0, 4] == 1.0
    assert env.s.tagger[0].tolist() == [0, 1]


def test_state_rows_positions_cooldown_and_last_actions():
    env = _scene()
    st = env.state()[0]
    n = env.task.n_actions
    assert env.env_info["state_shape"] == 2 * 8 + 2 * 7 + 2 * n == st.numel()
    a0 = st[0:8]
    assert a0.tolist() == pytest.approx([1.0, 7 / 35, (10 - 16) / 32, (10 - 16) / 32, 1.0, 1.0, 0.0, 0.0])
    a1 = st[8:16]
    assert a1.tolist() == pytest.approx([0.5, 0.0, (12 - 16) / 32, (10 - 16) / 32, 0.5, 0.0, 1.0, 0.0])
    e0 = st[16:23]
    assert e0.tolist() == pytest.approx([0.5, (14 - 16) / 32, (10 - 16) / 32, 0.25, 1.0, 0.0, 0.0])
    assert st[30:].abs().sum() == 0  # no last actions right after reset
    env.step(act(env, 1, 2))  # stop, move north
    last = env.state()[0, 30:].view(2, n)
    assert last.argmax(1).tolist() == [1, 2] and last.sum().item() == 2.0


def test_dead_units_have_zero_rows_and_only_noop():
    env = _scene()
    env.s.hp[0, 1] = 0.0
    env.s.alive[0, 1] = False
    env.s.hp[0, 2] = 0.0
    env.s.alive[0, 2] = False
    env._refresh(None, tag_twice=False)
    assert env.obs()[0, 1].abs().sum() == 0
    assert env.avail_actions()[0, 1].tolist() == [True] + [False] * (env.task.n_actions - 1)
    st = env.state()[0]
    assert st[8:16].abs().sum() == 0 and st[16:23].abs().sum() == 0
    assert env.obs()[0, 0, 22:31].abs().sum() == 0  # dead ally row zero in a0's obs
    assert env.obs()[0, 0, 4:13].abs().sum() == 0  # dead enemy row zero


def test_moves_unavailable_at_map_edge_and_outside_the_corridor():
    env = build("surcomb4", [ally("stalker", 31.2, 31.5), enemy("stalker", 1.0, 1.0)])
    av = env.avail_actions()[0, 0]
    assert av[:6].tolist() == [False, True, False, True, False, True]  # north and east leave the map
    v1 = build("5m_vs_6m", [ally("marine", 10.0, 8.5), enemy("marine", 20.0, 16.0)])
    assert v1.avail_actions()[0, 0, 2:6].tolist() == [True, False, True, True]  # south: y < 8 is a cliff


def test_targets_available_within_shoot_range_only():
    env = build("surcomb4", [ally("stalker", 10.0, 10.0), enemy("zealot", 16.0, 10.0), enemy("zealot", 16.01, 11.0)])
    assert env.avail_actions()[0, 0, 6:].tolist() == [True, False]  # 6.0 <= 6 < 6.08


def test_medivac_heals_non_medivac_allies_only():
    env = build("t5_vs_5", [
        ally("medivac", 10.0, 10.0), ally("marine", 12.0, 10.0), ally("medivac", 11.0, 10.0),
        ally("marine", 20.0, 10.0), enemy("marine", 13.0, 10.0),
    ])
    n = env.task.n_actions
    assert n == 6 + 4  # terran A > E: slots for every ally
    med = env.avail_actions()[0, 0, 6:]
    assert med.tolist() == [False, True, False, False]  # not itself, not a medivac, marine 3 out of range 4
    marine = env.avail_actions()[0, 1, 6:]
    assert marine.tolist() == [True, False, False, False]  # the enemy marine 1 away
    # A medivac's enemy-row shootable bit is the heal bit of ally e (spec §1.4).
    assert env.obs()[0, 0, 4].item() == 0.0
