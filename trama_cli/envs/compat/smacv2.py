"""SMACv2's MultiAgentEnv API on the embedded simulator: a drop-in for PyMARL-family code.

    from trama_cli.envs.compat.smacv2 import StarCraft2Env
    env = StarCraft2Env("surcomb4", seed=0)        # or StarCraft2Env(map_name="10gen_protoss",
    env.reset()                                    #        capability_config={...}) as SMACv2's wrapper takes
    while not terminated:
        avail = env.get_avail_actions(); ...
        reward, terminated, info = env.step(actions)

One episode per instance (the batched simulator at B = 1), as these codebases expect. The vectors equal the
native env's step by step (tests/envs/test_compat.py). At B = 1 each step pays the simulator's per-op
overhead alone; batch with `trama_cli.envs.make_env` or the TorchRL env where the framework allows it.
Unavailable actions raise, as SMAC's own assertion does.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from trama_cli.envs import make_env
from trama_cli.errors import UserError
from trama_cli.tasks import RandomStarts, Task, WeightedTeams, get_task

_RACE_TASK = {"10gen_protoss": "p5_vs_5", "10gen_terran": "t5_vs_5", "10gen_zerg": "z5_vs_5"}


def task_from_capability_config(map_name: str, capability_config: dict[str, Any]) -> Task:
    """A SMACv2 `map_name` (10gen_<race>) plus its `capability_config` as one of our tasks: the race's
    SMACv2 default with the config's unit counts, `weighted_teams` distribution and `surrounded_and_reflect`
    start positions (the two distributions SMACv2 ships)."""
    if map_name not in _RACE_TASK:
        raise UserError(f"map_name {map_name!r} is not a SMACv2 map; use one of {', '.join(_RACE_TASK)} or a task name")
    base = get_task(_RACE_TASK[map_name])
    cfg = dict(capability_config)
    n_units, n_enemies = int(cfg.get("n_units", base.n_agents)), int(cfg.get("n_enemies", base.n_agents))
    teams = base.teams
    gen = cfg.get("team_gen")
    if gen is not None:
        if gen.get("dist_type") != "weighted_teams":
            raise UserError(f"team_gen dist_type {gen.get('dist_type')!r} is not supported; use weighted_teams")
        teams = WeightedTeams(tuple(gen["unit_types"]), tuple(float(w) for w in gen["weights"]),
                              tuple(gen.get("exception_unit_types", ())))
    starts = base.starts
    pos = cfg.get("start_positions")
    if pos is not None:
        if pos.get("dist_type") != "surrounded_and_reflect":
            raise UserError(f"start_positions dist_type {pos.get('dist_type')!r} is not supported; use surrounded_and_reflect")
        starts = RandomStarts(p_reflect=float(pos.get("p", 0.5)), dist_ratio=1.0)
    return dataclasses.replace(base, name=f"{map_name}_{n_units}_vs_{n_enemies}", n_agents=n_units,
                               n_enemies=n_enemies, teams=teams, starts=starts)


class StarCraft2Env:
    """SMACv2's env API (reset, step, get_obs, get_state, get_avail_actions, get_env_info, get_stats, ...).

    `task`: one of `trama tasks` (e.g. "surcomb4", "p5_vs_5", "MMM2"); or `map_name` + `capability_config`
    as SMACv2's `StarCraftCapabilityEnvWrapper(**env_args)` takes them. Other SMACv2 constructor arguments
    (reward and observation switches) are fixed by the task; unknown ones are refused rather than ignored,
    except those that only concern the StarCraft II process (`window_size_x`, `replay_dir`, ...)."""

    _SC2_ONLY = {"window_size_x", "window_size_y", "replay_dir", "replay_prefix", "game_version", "debug",
                 "heuristic_ai", "heuristic_rest", "continuing_episode", "move_amount", "step_mul"}

    def __init__(self, task: str | Task | None = None, *, map_name: str | None = None,
                 capability_config: dict[str, Any] | None = None, seed: int | None = None,
                 device: str = "cpu", **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - self._SC2_ONLY)
        if unknown:
            raise UserError(f"StarCraft2Env: unsupported argument(s) {', '.join(unknown)}; the task fixes them")
        if task is None and map_name is not None and map_name in _RACE_TASK:
            task = task_from_capability_config(map_name, capability_config or {})
        elif task is None:
            task = map_name
        if task is None:
            raise UserError("StarCraft2Env needs a task name (e.g. 'surcomb4') or map_name with capability_config")
        self._task = get_task(task) if isinstance(task, str) else task
        self._seed = 0 if seed is None else int(seed)
        self._device = device
        self._env = make_env(self._task, 1, self._seed, device, validate_actions=True)
        self.n_agents, self.n_enemies = self._task.n_agents, self._task.n_enemies
        self.episode_limit = self._task.episode_limit
        self.n_actions = int(self._env.env_info["n_actions"])
        self._terminated = True
        self.battles_won = self.battles_game = self.battles_draw = self.timeouts = 0
        self._episode_steps = 0

    # --- episode ---------------------------------------------------------------------------------------
    def reset(self) -> tuple[list[np.ndarray], np.ndarray]:
        self._env.reset()
        self._terminated, self._episode_steps = False, 0
        return self.get_obs(), self.get_state()

    def step(self, actions: Any) -> tuple[float, bool, dict[str, Any]]:
        if self._terminated:
            raise RuntimeError("step() after the episode terminated; call reset() first")
        acts = torch.as_tensor(np.asarray(actions, dtype=np.int64).reshape(1, self.n_agents))
        result = self._env.step(acts)
        self._episode_steps += 1
        terminated = bool(result.terminated[0])
        info: dict[str, Any] = {"battle_won": bool(result.info["battle_won"][0]),
                                "dead_allies": int(result.info["dead_allies"][0]),
                                "dead_enemies": int(result.info["dead_enemies"][0])}
        if bool(result.info["episode_limit"][0]):
            info["episode_limit"] = True
        if terminated:
            self._terminated = True
            self.battles_game += 1
            if info["battle_won"]:
                self.battles_won += 1
            elif info.get("episode_limit"):
                self.timeouts += 1
                self.battles_draw += 1
            elif info["dead_allies"] == self.n_agents and info["dead_enemies"] == self.n_enemies:
                self.battles_draw += 1
        return float(result.reward[0]), terminated, info

    # --- read-outs -------------------------------------------------------------------------------------
    def get_obs(self) -> list[np.ndarray]:
        obs = self._env.obs()[0].cpu().numpy().astype(np.float32)
        return [obs[i] for i in range(self.n_agents)]

    def get_obs_agent(self, agent_id: int) -> np.ndarray:
        return self.get_obs()[agent_id]

    def get_obs_size(self) -> int:
        return int(self._env.env_info["obs_shape"])

    def get_state(self) -> np.ndarray:
        return self._env.state()[0].cpu().numpy().astype(np.float32)

    def get_state_size(self) -> int:
        return int(self._env.env_info["state_shape"])

    def get_avail_actions(self) -> list[list[int]]:
        return self._env.avail_actions()[0].cpu().int().tolist()

    def get_avail_agent_actions(self, agent_id: int) -> list[int]:
        return self.get_avail_actions()[agent_id]

    def get_total_actions(self) -> int:
        return self.n_actions

    def get_env_info(self) -> dict[str, Any]:
        """What PyMARL-family runners read (state_shape, obs_shape, n_actions, n_agents, episode_limit) and
        SMACv2's extra keys (agent_features, enemy_features, cap_shape), plus n_enemies and unit_dim."""
        return dict(self._env.env_info)

    def get_stats(self) -> dict[str, Any]:
        games = self.battles_game
        return {"battles_won": self.battles_won, "battles_game": games, "battles_draw": self.battles_draw,
                "win_rate": self.battles_won / games if games else 0.0, "timeouts": self.timeouts, "restarts": 0}

    # --- housekeeping ----------------------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> int:
        """The seed; with an argument, a fresh simulator seeded by it (the next reset draws from it)."""
        if seed is not None:
            self._seed = int(seed)
            self._env = make_env(self._task, 1, self._seed, self._device, validate_actions=True)
            self._terminated = True
        return self._seed

    def close(self) -> None:
        """Nothing to end: no StarCraft II process runs."""

    def render(self, *args: Any, **kwargs: Any) -> None:
        raise NotImplementedError("render is not available: the embedded simulator draws no game screen")

    def save_replay(self) -> None:
        raise NotImplementedError("save_replay is not available: replays are StarCraft II files, and no game runs here")

    def full_restart(self) -> None:
        self.reset()
