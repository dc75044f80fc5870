"""Reward arithmetic per mode, per-env scaling and SMACv2's termination order (spec §1.6)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from sim_helpers import act, ally, build, enemy

from trama_cli.envs import make_env
from trama_cli.envs.sim.env import SimEnv
from trama_cli.tasks import get_task

STOP, T0 = 1, 6
ZEALOT_TOTAL = 150.0  # hp + shield


def _with(task: str, **changes) -> object:
    return dataclasses.replace(get_task(task), **changes)


def _kill_one_of_two(task):
    # An ally stalker kills a 1-HP zealot at once; a second zealot is far away (no win yet).
    units = [ally("stalker", 10.0, 10.0), enemy("zealot", 15.0, 10.0, health=1.0, shield=0.0),
             enemy("zealot", 30.0, 30.0)]
    return SimEnv.from_units(task, units, validate_actions=True)


def test_kills_only_enemy_death_is_ten_scaled():
    env = _kill_one_of_two(get_task("surcomb4"))
    max_reward = 2 * 10 + 200 + 2 * ZEALOT_TOTAL
    res = env.step(act(env, T0))
    assert res.reward.item() == pytest.approx(10 / (max_reward / 20))
    assert not res.terminated.item()


def test_kills_only_ally_death_is_minus_five_and_win_adds_two_hundred():
    env = build("surcomb4", [ally("stalker", 10.0, 10.0), ally("zealot", 10.5, 11.0, health=1.0, shield=0.0),
                             enemy("stalker", 12.0, 11.0)])
    max_reward = 10 + 200 + 160
    res = env.step(act(env, STOP, STOP))  # the enemy shoots the nearest ally, the 1-HP zealot
    assert res.reward.item() == pytest.approx(-5 / (max_reward / 20))
    env = build("surcomb4", [ally("stalker", 10.0, 10.0), enemy("zealot", 15.0, 10.0, health=1.0, shield=0.0)])
    res = env.step(act(env, T0))
    assert res.reward.item() == pytest.approx((10 + 200) / ((10 + 200 + ZEALOT_TOTAL) / 20))
    assert res.terminated.item() and res.info["battle_won"].item()


def test_dense_reward_counts_damage_and_kills_and_clips_at_zero():
    task = _with("surcomb4", reward_mode="dense", reward_only_positive=True)
    env = _kill_one_of_two(task)
    res = env.step(act(env, T0))
    assert res.reward.item() == pytest.approx((1 + 10) / ((20 + 200 + 2 * ZEALOT_TOTAL) / 20))
    # Only an ally takes damage: only-positive clips the step at 0.
    env = SimEnv.from_units(task, [ally("zealot", 10.0, 10.0), enemy("stalker", 15.0, 10.0)], validate_actions=True)
    res = env.step(act(env, 3))  # walk south, out of nothing; the enemy stalker fires at the zealot
    assert env.s.shield[0, 0].item() < 50
    assert res.reward.item() == 0.0


def test_dense_without_only_positive_subtracts_half_the_damage_taken():
    task = _with("surcomb4", reward_mode="dense", reward_only_positive=False)
    env = SimEnv.from_units(task, [ally("zealot", 10.0, 10.0), enemy("stalker", 15.0, 10.0)], validate_actions=True)
    res = env.step(act(env, 3))
    taken = 50 - env.s.shield[0, 0].item()
    assert res.reward.item() == pytest.approx(-0.5 * taken / ((10 + 200 + 160) / 20))


def test_sparse_reward_is_plus_one_on_a_win_scaled_too():
    task = _with("surcomb4", reward_mode="sparse")
    env = SimEnv.from_units(task, [ally("stalker", 10.0, 10.0), enemy("zealot", 15.0, 10.0, health=1.0, shield=0.0)])
    res = env.step(act(env, T0))
    assert res.reward.item() == pytest.approx(1 / ((10 + 200 + ZEALOT_TOTAL) / 20))


def test_max_reward_is_fixed_per_env_at_its_first_reset():
    env = make_env("surcomb4", 64, seed=3)
    first = env.s.max_reward.clone()
    totals = (env.st.hp[:, 5:] + env.st.shield[:, 5:]).sum(1)
    assert torch.allclose(first, 5 * 10 + 200 + totals)
    assert len(set(first.tolist())) > 1  # envs drew different teams, so different scales
    env.reset()
    assert torch.equal(env.s.max_reward, first)
    assert not torch.equal((env.st.hp[:, 5:] + env.st.shield[:, 5:]).sum(1), totals)


def test_mutual_kill_is_a_draw_on_protoss_and_a_loss_on_terran():
    env = build("surcomb4", [ally("stalker", 10.0, 10.0, health=1.0, shield=0.0),
                             enemy("stalker", 14.0, 10.0, health=1.0, shield=0.0)])
    res = env.step(act(env, T0))
    assert res.terminated.item() and not res.info["battle_won"].item()
    assert res.reward.item() == pytest.approx(5 / ((10 + 200 + 160) / 20))  # +10 kill - 5 death, no bonus
    env = build("t5_vs_5", [ally("marine", 10.0, 10.0, health=1.0), enemy("marine", 14.0, 10.0, health=1.0)])
    res = env.step(act(env, T0))
    assert res.terminated.item() and not res.info["battle_won"].item()


def test_terran_medivac_only_rules():
    lose = build("t5_vs_5", [ally("medivac", 5.0, 5.0), ally("marine", 10.0, 10.0, health=1.0),
                             enemy("marine", 14.0, 10.0)])
    res = lose.step(act(lose, STOP, STOP))
    assert res.terminated.item() and not res.info["battle_won"].item()  # only a medivac left: lost
    win = build("t5_vs_5", [ally("marine", 10.0, 10.0), enemy("marine", 14.0, 10.0, health=1.0),
                            enemy("medivac", 25.0, 25.0)])
    res = win.step(act(win, T0))
    assert res.terminated.item() and res.info["battle_won"].item()  # only an enemy medivac left: won


def test_timeout_ends_the_episode_with_the_limit_flag():
    task = _with("surcomb4", episode_limit=3)
    env = SimEnv.from_units(task, [ally("stalker", 1.0, 1.0), enemy("stalker", 31.0, 31.0)])
    for i in range(3):
        res = env.step(act(env, STOP))
        assert res.terminated.item() == (i == 2)
    assert res.info["episode_limit"].item() and not res.info["battle_won"].item()


def test_finished_envs_are_frozen_and_not_validated():
    env = build("surcomb4", [[ally("stalker", 10.0, 10.0), enemy("zealot", 15.0, 10.0, health=1.0, shield=0.0)],
                             [ally("stalker", 1.0, 1.0), enemy("zealot", 30.0, 30.0)]])
    res = env.step(torch.tensor([[T0], [STOP]]))
    assert res.terminated.tolist() == [True, False]
    obs0 = env.obs()[0].clone()
    res = env.step(torch.tensor([[99], [STOP]]))  # env 0's (invalid) action is ignored
    assert res.reward[0].item() == 0.0 and res.terminated.tolist() == [True, False]
    assert torch.equal(env.obs()[0], obs0)
    env.reset(torch.tensor([True, False]))
    assert env.s.steps.tolist() == [0, 2] and env.s.alive[0].all()


def test_smac_v1_only_positive_takes_abs_where_smacv2_clips():
    # An enemy medivac heals its marine: the enemy "loses" negative HP. SMAC v1 rewards |delta|.
    units = [ally("marine", 2.0, 12.0), enemy("marine", 25.0, 16.0, health=20.0), enemy("medivac", 26.0, 16.0)]
    v1 = SimEnv.from_units(get_task("MMM2"), units)
    max_reward = 2 * 10 + 200 + 45 + 150
    res = v1.step(act(v1, STOP))
    assert v1.s.hp[0, 1].item() == pytest.approx(24.5)
    assert res.reward.item() == pytest.approx(4.5 / (max_reward / 20))
    clip = SimEnv.from_units(_with("MMM2", only_positive_rule="clip"), units)
    assert clip.step(act(clip, STOP)).reward.item() == 0.0


def test_medivac_state_feature_is_energy_over_200():
    env = build("t5_vs_5", [ally("medivac", 10.0, 10.0, energy=100.0), ally("marine", 11.0, 10.0, cooldown=3.0),
                            enemy("marine", 30.0, 30.0)])
    st = env.state()[0]
    assert st[1].item() == pytest.approx(100 / 200) and st[7 + 1].item() == pytest.approx(3 / 15)
