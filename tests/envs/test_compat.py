"""The framework wrappers (trama_cli/envs/compat/) return exactly the native simulator's vectors, end every
task's episodes with the native sizes, and pass their frameworks' own checks."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest
import torch

from trama_cli.envs import make_env
from trama_cli.envs.compat.smacv2 import StarCraft2Env
from trama_cli.errors import UserError
from trama_cli.tasks import TASKS

SCRIPTED = ["p5_vs_5", "surcomb4", "MMM2"]  # a SMACv2 task, a multi-task, a SMAC v1 map


def legal_actions(avail: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """[B, A] actions drawn uniformly among the available ones of avail [B, A, n] (the scripted sequence)."""
    weights = avail.float() + 1e-12 * (~avail).float()
    return torch.multinomial(weights.reshape(-1, avail.shape[-1]), 1, generator=gen).reshape(avail.shape[:2])


def native_episode(task: str, seed: int, n_envs: int = 1, steps: int = 80):
    """(obs, state, avail, reward, terminated) per step of the native env under the scripted actions."""
    env = make_env(task, n_envs, seed, validate_actions=True)
    env.reset()
    gen = torch.Generator().manual_seed(123)
    out = [(env.obs().clone(), env.state().clone(), env.avail_actions().clone(), None, None)]
    for _ in range(steps):
        actions = legal_actions(env.avail_actions(), gen)
        r = env.step(actions)
        out.append((env.obs().clone(), env.state().clone(), env.avail_actions().clone(), r.reward.clone(),
                    r.terminated.clone()))
        if bool(r.terminated.all()):
            break
    return out


@pytest.mark.parametrize("task", SCRIPTED)
def test_the_smacv2_api_class_equals_the_native_env_step_by_step(task):
    want = native_episode(task, seed=4)
    env = StarCraft2Env(task, seed=4)
    obs, state = env.reset()
    gen = torch.Generator().manual_seed(123)
    assert np.array_equal(np.stack(obs), want[0][0][0].numpy()) and np.array_equal(state, want[0][1][0].numpy())
    for w_obs, w_state, w_avail, w_reward, w_term in want[1:]:
        avail = torch.tensor(env.get_avail_actions(), dtype=torch.bool)[None]
        reward, terminated, info = env.step(legal_actions(avail, gen)[0].tolist())
        assert np.array_equal(np.stack(env.get_obs()), w_obs[0].numpy())
        assert np.array_equal(env.get_state(), w_state[0].numpy())
        assert env.get_avail_actions() == w_avail[0].int().tolist()
        assert reward == float(w_reward[0]) and terminated == bool(w_term[0])
        assert set(info) >= {"battle_won", "dead_allies", "dead_enemies"}
        if terminated:
            break
    assert all(isinstance(o, np.ndarray) and o.dtype == np.float32 for o in env.get_obs())


@pytest.mark.parametrize("task", SCRIPTED)
def test_the_pettingzoo_env_equals_the_native_env_step_by_step(task):
    from trama_cli.envs.compat.pettingzoo import parallel_env

    want = native_episode(task, seed=4)
    env = parallel_env(task, seed=4)
    observations, _ = env.reset()
    gen = torch.Generator().manual_seed(123)
    agents = env.possible_agents
    for w_obs, w_state, w_avail, w_reward, w_term in want[1:]:
        avail = torch.tensor(np.stack([observations[a]["action_mask"] for a in agents]), dtype=torch.bool)[None]
        actions = legal_actions(avail, gen)[0]
        observations, rewards, terminations, truncations, _ = env.step({a: int(actions[i]) for i, a in enumerate(agents)})
        assert np.array_equal(np.stack([observations[a]["observation"] for a in agents]), w_obs[0].numpy())
        assert np.array_equal(np.stack([observations[a]["action_mask"] for a in agents]), w_avail[0].numpy().astype(np.int8))
        assert np.array_equal(env.state(), w_state[0].numpy())
        assert set(rewards.values()) == {float(w_reward[0])}
        assert all(terminations[a] or truncations[a] for a in agents) == bool(w_term[0])
        if not env.agents:
            break


@pytest.mark.parametrize("task", SCRIPTED)
def test_the_torchrl_env_equals_the_native_env_step_by_step_batched(task):
    from tensordict import TensorDict

    from trama_cli.envs.compat.torchrl import SimEnv

    b = 3
    want = native_episode(task, seed=4, n_envs=b)
    env = SimEnv(task, batch_size=b, seed=4)
    td = env.reset()
    gen = torch.Generator().manual_seed(123)
    assert torch.equal(td["agents", "observation"], want[0][0]) and torch.equal(td["state"], want[0][1])
    for w_obs, w_state, w_avail, w_reward, w_term in want[1:]:
        actions = legal_actions(td["agents", "action_mask"], gen)
        step = TensorDict({"agents": TensorDict({"action": actions}, batch_size=(b, env.n_agents))}, batch_size=(b,))
        nxt = env.step(step)["next"]
        assert torch.equal(nxt["agents", "observation"], w_obs) and torch.equal(nxt["state"], w_state)
        assert torch.equal(nxt["agents", "action_mask"], w_avail)
        assert torch.equal(nxt["agents", "reward"][..., 0], w_reward[:, None].expand(b, env.n_agents))
        assert torch.equal(nxt["done"][:, 0], w_term) and torch.equal(nxt["agents", "done"][:, 0, 0], w_term)
        td = nxt
        if bool(w_term.all()):
            break


@pytest.mark.parametrize("task", sorted(TASKS))
def test_a_random_policy_episode_ends_through_every_wrapper_with_the_native_sizes(task):
    from trama_cli.envs.compat.pettingzoo import parallel_env
    from trama_cli.envs.compat.torchrl import SimEnv

    info = make_env(task, 1, 0).env_info
    limit = int(info["episode_limit"])
    # PyMARL's loop on the SMACv2-API class.
    env = StarCraft2Env(task, seed=1)
    got = env.get_env_info()
    assert {k: got[k] for k in ("state_shape", "obs_shape", "n_actions", "n_agents", "episode_limit")} == {
        k: info[k] for k in ("state_shape", "obs_shape", "n_actions", "n_agents", "episode_limit")}
    env.reset()
    rng = np.random.default_rng(0)
    terminated, steps = False, 0
    while not terminated:
        assert len(env.get_obs()) == info["n_agents"] and env.get_state().shape == (info["state_shape"],)
        actions = [int(rng.choice(np.flatnonzero(env.get_avail_agent_actions(i)))) for i in range(env.n_agents)]
        _, terminated, step_info = env.step(actions)
        steps += 1
    assert steps <= limit and env.get_stats()["battles_game"] == 1
    assert ("episode_limit" in step_info) == (steps == limit and not step_info["battle_won"])
    # PettingZoo.
    pz = parallel_env(task, seed=1)
    observations, _ = pz.reset()
    assert pz.state().shape == (info["state_shape"],)
    while pz.agents:
        observations, *_ = pz.step({a: pz.action_space(a).sample(mask=observations[a]["action_mask"]) for a in pz.agents})
    assert observations["agent_0"]["observation"].shape == (info["obs_shape"],)
    # TorchRL: every one of B episodes ends within the limit.
    trl = SimEnv(task, batch_size=2, seed=1)
    rollout = trl.rollout(limit + 1, break_when_any_done=False)
    assert rollout["agents", "observation"].shape[-2:] == (info["n_agents"], info["obs_shape"])
    assert bool(rollout["next", "done"].any(1).all())


def test_the_peers_own_checks_pass():
    from pettingzoo.test import parallel_api_test
    from torchrl.envs.utils import check_env_specs

    from trama_cli.envs.compat.pettingzoo import parallel_env
    from trama_cli.envs.compat.torchrl import SimEnv

    parallel_api_test(parallel_env("surcomb4", seed=0), num_cycles=250)
    parallel_api_test(parallel_env("MMM2", seed=0), num_cycles=250)
    check_env_specs(SimEnv("surcomb4", batch_size=4, seed=0))
    check_env_specs(SimEnv("1c3s5z", batch_size=1, seed=0))


def test_a_benchmarl_qmix_experiment_trains_on_the_simulator(tmp_path):
    pytest.importorskip("benchmarl")
    from benchmarl.algorithms import QmixConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from trama_cli.envs.compat.benchmarl import sim_task

    cfg = ExperimentConfig.get_from_yaml()
    cfg.loggers, cfg.render, cfg.evaluation, cfg.create_json, cfg.checkpoint_at_end = ["csv"], False, False, False, False
    cfg.max_n_frames, cfg.off_policy_collected_frames_per_batch, cfg.off_policy_n_envs_per_worker = 3000, 1000, 4
    cfg.off_policy_n_optimizer_steps, cfg.off_policy_train_batch_size, cfg.off_policy_memory_size = 5, 32, 5000
    cfg.save_folder = str(tmp_path)
    experiment = Experiment(task=sim_task("surcomb4"), algorithm_config=QmixConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), seed=0, config=cfg)
    experiment.run()
    assert experiment.total_frames == 3000 and experiment.n_iters_performed == 3
    logged = list(tmp_path.rglob("*.csv"))
    assert any("loss" in p.name for p in logged)  # the QMIX loss was logged: the learner ran


def test_capability_config_builds_the_smacv2_task_it_describes():
    cfg = {"n_units": 5, "n_enemies": 5,
           "team_gen": {"dist_type": "weighted_teams", "unit_types": ["stalker", "zealot", "colossus"],
                        "weights": [0.45, 0.45, 0.1], "exception_unit_types": [], "observe": True},
           "start_positions": {"dist_type": "surrounded_and_reflect", "p": 0.5, "map_x": 32, "map_y": 32}}
    ours = StarCraft2Env(map_name="10gen_protoss", capability_config=cfg, seed=2)
    default = StarCraft2Env("p5_vs_5", seed=2)
    assert ours.get_env_info() == default.get_env_info()
    assert all(np.array_equal(a, b) for a, b in zip(ours.reset()[0], default.reset()[0], strict=True))
    six = StarCraft2Env(map_name="10gen_zerg", capability_config={**cfg, "n_units": 6, "n_enemies": 7,
                                                                  "team_gen": {**cfg["team_gen"], "unit_types": ["zergling", "hydralisk"], "weights": [0.5, 0.5]}})
    assert six.n_agents == 6 and six.n_enemies == 7 and len(six.reset()[0]) == 6
    with pytest.raises(UserError, match="team_gen dist_type 'distribution_x' is not supported"):
        StarCraft2Env(map_name="10gen_protoss", capability_config={"team_gen": {"dist_type": "distribution_x"}})


def test_what_the_smacv2_api_class_refuses_says_why():
    env = StarCraft2Env("surcomb4", seed=0)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0] * 5)
    env.reset()
    with pytest.raises(Exception, match="is not available"):
        env.step([0] * 5)  # no-op is only for dead agents, as in SMAC
    with pytest.raises(NotImplementedError, match="render is not available"):
        env.render()
    with pytest.raises(NotImplementedError, match="save_replay is not available"):
        env.save_replay()
    with pytest.raises(UserError, match="unsupported argument"):
        StarCraft2Env("surcomb4", obs_all_health=False)
    assert StarCraft2Env("surcomb4", seed=7, window_size_x=1920).seed() == 7


@pytest.mark.parametrize(("module", "package", "extra"), [("pettingzoo", "pettingzoo", "pettingzoo"),
                                                           ("torchrl", "torchrl", "torchrl")])
def test_a_missing_framework_is_one_line_naming_the_extra(monkeypatch, module, package, extra):
    monkeypatch.setitem(sys.modules, package, None)  # import fails as if not installed
    monkeypatch.delitem(sys.modules, f"trama_cli.envs.compat.{module}", raising=False)
    with pytest.raises(UserError, match=rf"pip install 'trama-cli\[{extra}\]'"):
        importlib.import_module(f"trama_cli.envs.compat.{module}")
