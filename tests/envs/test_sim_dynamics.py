"""Physics on hand-built states: damage rule, splash, heal, regeneration, movement, orders (spec §2, §6)."""

from __future__ import annotations

import pytest
import torch
from sim_helpers import act, ally, build, enemy

NOOP, STOP, NORTH, SOUTH, EAST, WEST, T0, T1, T2 = range(9)


def test_stalker_shot_hits_shield_first():
    env = build("surcomb4", [ally("stalker", 10.0, 10.0), enemy("zealot", 16.0, 10.0)])
    env.step(act(env, T0))
    assert env.s.shield[0, 1].item() == pytest.approx(50 - 13)  # 13, no bonus vs light
    assert env.s.hp[0, 1].item() == 100.0


def test_zealot_double_hit_spills_through_shield_with_armor_per_hit():
    # 8 x 2 onto 5 shield, 80 hp, armor 1: hit 1 -> 5 absorbed, 3 - 1 = 2 HP; hit 2 -> 8 - 1 = 7 HP.
    env = build("surcomb4", [ally("zealot", 10.0, 10.0), enemy("stalker", 11.2, 10.0, shield=5.0)])
    env.step(act(env, T0))
    assert env.s.shield[0, 1].item() == 0.0
    assert env.s.hp[0, 1].item() == pytest.approx(80 - 9)


def test_marauder_bonus_vs_armored():
    env = build("t5_vs_5", [ally("marauder", 10.0, 10.0), enemy("marauder", 16.0, 10.0)])
    env.step(act(env, T0))
    assert env.s.hp[0, 1].item() == pytest.approx(125 - (20 - 1))


def test_colossus_line_splash_hits_units_across_the_shot_only():
    env = build("surcomb4", [
        ally("colossus", 10.0, 10.0),
        enemy("zealot", 16.0, 10.0),  # the target, 6 away
        enemy("zealot", 16.0, 11.0),  # on the beam (perpendicular offset 1 <= 1.4)
        enemy("zealot", 16.0, 13.0),  # beyond the beam's end
        enemy("zealot", 17.5, 10.0),  # behind the target, off the thin beam
    ])
    env.step(act(env, T0))
    shields = env.s.shield[0, 1:].tolist()
    assert shields == pytest.approx([50 - 30, 50 - 30, 50, 50])  # (10 + 5 light) x 2


def test_baneling_burst_kills_nearby_zerglings_and_itself():
    env = build("z5_vs_5", [
        ally("baneling", 10.0, 10.0), ally("hydralisk", 2.0, 2.0),
        enemy("zergling", 10.8, 10.0), enemy("zergling", 11.5, 11.0), enemy("zergling", 14.0, 10.0),
    ])
    res = env.step(act(env, T0, STOP))
    alive = env.s.alive[0].tolist()
    assert alive == [False, True, False, False, True]
    assert res.info["dead_enemies"].item() == 2 and res.info["dead_allies"].item() == 1


def test_medivac_heal_rate_and_energy():
    env = build("t5_vs_5", [ally("medivac", 10.0, 10.0), ally("marine", 11.0, 10.0, health=20.0),
                            enemy("marine", 30.0, 30.0)])
    env.step(act(env, T1, STOP))  # heal ally 1
    assert env.s.hp[0, 1].item() == pytest.approx(20 + 9 * 0.5)  # 9 HP per second, one step = 0.5 s
    assert env.s.energy[0, 0].item() == pytest.approx(50 - 4.5 / 3 + 0.5625 * 0.5)


def test_shields_regenerate_after_ten_seconds_without_damage():
    env = build("surcomb4", [ally("stalker", 1.0, 1.0, shield=10.0), enemy("stalker", 31.0, 31.0)])
    for _ in range(19):
        env.step(act(env, STOP))
    assert env.s.shield[0, 0].item() == 10.0  # 9.5 s
    for _ in range(3):
        env.step(act(env, STOP))
    assert 10.0 < env.s.shield[0, 0].item() <= 10.0 + 2.0 * 1.5  # 2 per second after 10 s


def test_move_covers_speed_times_half_a_second_and_stays_on_the_map():
    env = build("surcomb4", [ally("stalker", 10.0, 10.0), ally("zealot", 30.9, 20.0), enemy("zealot", 1.0, 30.0)])
    assert env.avail_actions()[0, 1, EAST]  # int(31.9) is still on the map
    env.step(act(env, NORTH, EAST))
    assert env.s.pos[0, 0].tolist() == pytest.approx([10.0, 10.0 + 2.9531 * 0.5])
    assert 31.5 < env.s.pos[0, 1, 0].item() < 32.0  # clamped at the edge


def test_overlapping_ground_units_are_pushed_apart():
    env = build("surcomb4", [ally("zealot", 10.0, 10.0), ally("zealot", 10.0, 10.0), enemy("zealot", 30.0, 30.0)])
    env.step(act(env, STOP, STOP))
    d = (env.s.pos[0, 0] - env.s.pos[0, 1]).norm().item()
    assert d == pytest.approx(1.0, abs=0.02)  # radius 0.5 + 0.5


def test_attack_walks_into_reach_then_hits_and_ends_when_the_target_dies():
    # Mask range 2 but melee reach 0.1 + 0.5 + 0.5: the zealot closes in and strikes in the same step.
    env = build("surcomb4", [ally("zealot", 10.0, 10.0), enemy("zealot", 11.9, 10.0, health=20.0, shield=0.0)])
    env.step(act(env, T0))
    assert env.s.hp[0, 1].item() == pytest.approx(20 - 2 * (8 - 1))
    assert env.s.pos[0, 0, 0].item() > 10.1  # it walked (the enemy zealot closes in too)
    for _ in range(3):
        if not env.s.alive[0, 1]:
            break
        env.step(act(env, T0))
    assert not env.s.alive[0, 1]
    assert env.s.order[0, 0].item() == 0  # the order ended with its target


def test_enemy_focuses_its_first_target_and_ground_units_never_target_air():
    env = build("t5_vs_5", [ally("medivac", 19.0, 10.0), ally("marine", 14.0, 10.0), ally("marine", 8.0, 10.0),
                            enemy("marauder", 20.0, 10.0)])
    env.step(act(env, STOP, STOP, STOP))
    assert env.s.order_target[0, 3].item() == 1  # nearest marine, not the (closer) medivac
    env.s.pos[0, 2] = torch.tensor([20.5, 10.0])  # the other marine now stands next to it
    env.step(act(env, STOP, STOP, STOP))
    assert env.s.order_target[0, 3].item() == 1  # keeps focusing until that ally dies


@pytest.mark.parametrize("ticks", [1, 2, 4])
def test_fewer_ticks_per_step_cover_the_same_eight_game_loops(ticks):
    units = [ally("stalker", 10.0, 10.0, shield=0.0), enemy("zealot", 30.0, 30.0)]
    env = build("surcomb4", units, ticks_per_step=ticks)
    ref = build("surcomb4", units)
    for e in (env, ref):
        for _ in range(3):
            e.step(act(e, NORTH))
    assert env.s.pos[0, 0].tolist() == pytest.approx(ref.s.pos[0, 0].tolist(), abs=1e-4)
    # The chasing enemy re-aims once per tick, so its path differs slightly.
    assert env.s.pos[0, 1].tolist() == pytest.approx(ref.s.pos[0, 1].tolist(), abs=0.1)
