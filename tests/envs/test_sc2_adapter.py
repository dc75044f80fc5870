"""The sc2 backend's worker processes and batched env, run against the SMACv2 stand-in (sc2_standin.py).

The same worker and env code as with the real game; only the wrapper factory differs.
"""

from __future__ import annotations

import _thread
import multiprocessing as mp
import os
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch
from sc2_standin import DENSE_REWARD, StandInWrapper

from trama_cli.envs import make_env
from trama_cli.envs.sc2.capability import env_args
from trama_cli.envs.sc2.worker import WorkerError


def sc2_env(task: str, n_envs: int, seed: int = 0, reset_attempts: int = 5, **standin):
    return make_env(task, n_envs, seed, backend="sc2", wrapper_factory=partial(StandInWrapper, **standin),
                    reset_attempts=reset_attempts, timeout_s=30.0)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")  # a zombie is gone too


def game_pids(pid_dir: Path) -> list[int]:
    return [int(p.read_text()) for p in pid_dir.glob("game_*")]


def assert_all_gone(pids: list[int]) -> None:
    assert pids and not any(alive(p) for p in pids), [p for p in pids if alive(p)]
    assert mp.active_children() == []


def test_obs_state_avail_stack_in_env_and_agent_order_and_seeds_repeat():
    runs = []
    for _ in range(2):  # same seed twice: same draws in every worker
        with sc2_env("resurcomb4", 2, seed=5) as env:
            obs, state, avail = env.obs(), env.state(), env.avail_actions()
            assert obs.shape == (2, 5, env.env_info["obs_shape"]) and obs.dtype == torch.float32
            assert state.shape == (2, env.env_info["state_shape"]) and state.dtype == torch.float32
            assert avail.shape == (2, 5, 11) and avail.dtype == torch.bool
            assert torch.equal(obs[:, :, 1], torch.arange(5.0).expand(2, 5))  # agent a's array is row a
            assert obs[0, 0, 2] != obs[1, 0, 2]  # each game has its own seed
            assert torch.equal(avail[0, 1], torch.tensor([False] + [True] * 5 + [False] * 5))
            assert env.env_info["unit_dim"] == 8 and env.env_info["n_enemies"] == 5
            ids = []
            for _ in range(6):
                # task id = spawned combination x start type, which the stand-in echoes in state[1:3]
                expected = env.state()[:, 1].long() * 2 + env.state()[:, 2].long()
                assert torch.equal(env.task_ids(), expected)
                ids += env.task_ids().tolist()
                env.reset()
            runs.append((ids, obs[:, 0, 2].tolist()))
    assert runs[0] == runs[1]
    assert len(set(runs[0][0])) > 2 and all(0 <= i < 8 for i in runs[0][0])
    assert mp.active_children() == []


def test_kills_only_reward_is_recomputed_from_cumulative_death_counts_and_frozen_envs_stay_put():
    script = [(0, 1, False), (1, 1, False), (1, 3, False), (2, 5, True)]
    with sc2_env("surcomb4", 1, script=script, max_reward=1030.0) as env:
        scale = 1030.0 / 20
        expected = [10 / scale, -5 / scale, 20 / scale, (-5 + 20 + 200) / scale]
        act = torch.ones(1, 5, dtype=torch.long)
        for t, want in enumerate(expected):
            res = env.step(act)
            assert res.reward.dtype == torch.float32
            assert res.reward.item() == pytest.approx(want) and res.reward.item() != DENSE_REWARD
            assert res.info["dead_allies"].item() == script[t][0] and res.info["dead_enemies"].item() == script[t][1]
            assert res.terminated.item() == (t == 3) and res.info["battle_won"].item() == (t == 3)
        obs = env.obs().clone()
        frozen = env.step(act)  # the stand-in asserts it is never stepped after the end
        assert frozen.reward.item() == 0.0 and frozen.terminated.item() and frozen.info["battle_won"].item()
        assert frozen.info["dead_enemies"].item() == 5 and torch.equal(env.obs(), obs)
        env.reset()  # counts restart with the episode: the first kill is worth one kill again
        assert env.step(act).reward.item() == pytest.approx(10 / scale)


def test_dense_tasks_keep_smacv2s_reward_and_timeouts_set_episode_limit():
    with sc2_env("5m_vs_6m", 1, script=[(0, 0, False)]) as env:  # nobody dies: a timeout at step 70
        rewards, res = [], None
        for _ in range(70):
            res = env.step(torch.ones(1, 5, dtype=torch.long))
            rewards.append(res.reward.item())
        assert rewards == [DENSE_REWARD] * 70
        assert res.terminated.item() and res.info["episode_limit"].item() and not res.info["battle_won"].item()


def test_reset_retries_when_the_wrapper_returns_none_or_raises():
    with sc2_env("surcomb4", 2, none_resets=1, raising_resets=1) as env:
        env.reset()  # first try raises, second returns None (CannotReset quirk), third works
        assert env.reset_attempts.tolist() == [3, 3]
        assert torch.equal(env.obs()[:, :, 1], torch.arange(5.0).expand(2, 5))
    env = sc2_env("surcomb4", 2, raising_resets=10, reset_attempts=3)
    pids = env.worker_pids
    with pytest.raises(WorkerError, match="reset failed 3 times"):
        env.reset()
    assert_all_gone(pids)


def test_close_ends_every_worker_and_game(tmp_path):
    env = sc2_env("surcomb4", 2, pid_dir=str(tmp_path))
    env.step(torch.ones(2, 5, dtype=torch.long))
    pids = env.worker_pids + game_pids(tmp_path)
    assert len(pids) == 4 and all(alive(p) for p in pids)
    env.close()
    assert_all_gone(pids)
    env.close()  # idempotent
    with pytest.raises(WorkerError, match="closed"):
        env.step(torch.ones(2, 5, dtype=torch.long))


def test_a_failing_game_ends_every_worker_and_game(tmp_path):
    env = sc2_env("surcomb4", 2, fail_at_step=2, pid_dir=str(tmp_path))
    env.step(torch.ones(2, 5, dtype=torch.long))
    pids = env.worker_pids + game_pids(tmp_path)
    with pytest.raises(WorkerError, match="the game crashed"):
        env.step(torch.ones(2, 5, dtype=torch.long))
    assert_all_gone(pids)


def interrupt_main_once_stepping(pid_dir: Path, n_workers: int, timeout_s: float = 60.0) -> threading.Thread:
    """Ctrl-C to the main thread once every worker's stand-in has written that it is inside its step."""

    def wait_then_interrupt() -> None:
        deadline = time.monotonic() + timeout_s
        while len(list(pid_dir.glob("stepping_*"))) < n_workers and time.monotonic() < deadline:
            time.sleep(0.01)
        _thread.interrupt_main()  # what Ctrl-C does to the main thread

    thread = threading.Thread(target=wait_then_interrupt, daemon=True)
    thread.start()
    return thread


def test_ctrl_c_during_a_slow_step_ends_every_worker_and_game_at_once(tmp_path):
    # SIGINT raises here whatever the launch (tests/conftest.py interactive_sigint).
    env = sc2_env("surcomb4", 2, step_delay_s=20.0, pid_dir=str(tmp_path))
    env.reset()
    pids = env.worker_pids + game_pids(tmp_path)
    waiter = interrupt_main_once_stepping(tmp_path, n_workers=2)
    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        env.step(torch.ones(2, 5, dtype=torch.long))
    ended_after = time.monotonic() - start
    waiter.join()
    assert len(list(tmp_path.glob("stepping_*"))) == 2  # both workers were inside the slow step
    assert ended_after < 10.0  # without waiting the 20 s step out
    assert_all_gone(pids)


# Per-type ids on the SMAC v1 maps (smac_v1_maps.md §2.4): 1c3s5z colossus 0, stalker 1, zealot 2;
# MMM2 marauder 0, marine 1, medivac 2. Agents: colossus, 3 stalkers, 5 zealots / 2 marauders,
# 7 marines, a medivac; enemies: colossus, 3 stalkers, 5 zealots / 8 marines, 3 marauders, a medivac.
SMAC_V1_IDS = {
    "1c3s5z": ([0, 1, 1, 1, 2, 2, 2, 2, 2], [0, 1, 1, 1, 2, 2, 2, 2, 2]),
    "MMM2": ([0, 0, 1, 1, 1, 1, 1, 1, 1, 2], [1] * 8 + [0, 0, 0, 2]),
}


def type_ids(task, obs: torch.Tensor, state: torch.Tensor) -> dict[str, list]:
    """The one-hot type ids SMAC's layout puts in obs [A, F] and state [S] (-1 where a row has no bit):
    own feats, each agent's ally rows (other agents in increasing index), state ally and enemy rows."""
    a, e, t = task.n_agents, task.n_enemies, task.unit_type_bits
    sa, se = task.ally_shield_bits, task.enemy_shield_bits
    nf_al, nf_en = 5 + sa + t, 5 + se + t
    allies = 4 + e * nf_en
    own = allies + (a - 1) * nf_al + 1 + sa + 2 * task.obs_own_pos

    def ids(bits: torch.Tensor) -> list:
        return torch.where(bits.sum(-1) > 0, bits.argmax(-1), -1).tolist()

    ally_rows = obs[:, allies:allies + (a - 1) * nf_al].view(a, a - 1, nf_al)[..., 5 + sa:]
    s_al = state[:a * (4 + sa + t)].view(a, 4 + sa + t)[:, -t:]
    s_en = state[a * (4 + sa + t):a * (4 + sa + t) + e * (3 + se + t)].view(e, 3 + se + t)[:, -t:]
    return {"own": ids(obs[:, own:own + t]), "ally rows": ids(ally_rows), "state allies": ids(s_al),
            "state enemies": ids(s_en)}


@pytest.mark.parametrize("name", ["1c3s5z", "MMM2"])
def test_smac_v1_maps_give_the_simulators_per_type_bits_on_the_sc2_backend(name):
    task = make_env(name, 1, 0).task
    allies, enemies = SMAC_V1_IDS[name]
    expected = {"own": allies, "ally rows": [[j for k, j in enumerate(allies) if k != i] for i in range(len(allies))],
                "state allies": allies, "state enemies": enemies}
    sim = make_env(name, 1, 0)
    assert type_ids(task, sim.obs()[0], sim.state()[0]) == expected
    with sc2_env(name, 1) as env:  # the backend builds SMAC v1's class for these maps, as the paper ran them
        assert type_ids(task, env.obs()[0], env.state()[0]) == expected
    # SMACv2's class (a capability_config makes the stand-in that class) puts every ally on bit 2.
    v2 = StandInWrapper(**env_args(task), capability_config={"n_units": task.n_agents, "n_enemies": task.n_enemies},
                        seed=0)
    v2.reset()
    bug = type_ids(task, torch.from_numpy(np.stack(v2.get_obs())), torch.from_numpy(v2.get_state()))
    assert bug["own"] == bug["state allies"] == [2] * len(allies) and bug["state enemies"] == enemies
