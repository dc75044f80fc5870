"""A stand-in for SMACv2's StarCraftCapabilityEnvWrapper, following its documented API (spec §1.9), and
for SMAC v1's StarCraft2Env: built without a capability_config it is SMAC v1's class, whose
constructor refuses any argument outside its signature (SMAC_V1_PARAMETERS).

What it copies from the real wrapper: `__init__(**kwargs)` with the StarCraft2Env arguments; one
distribution per capability key built from the config (the wrapper injects env_key, n_units and
n_enemies) in `env_key_to_distribution_map`; `reset()` -> (list of A float32 obs arrays, state) and
`episode_config` = the merged draws; `step(actions)` -> (reward, terminated, info) with info keys
battle_won, dead_allies / dead_enemies (cumulative counts) and episode_limit (on timeouts, as
SMACv2 reports it with continuing_episode); `max_reward` fixed at the first reset; get_obs,
get_state, get_avail_actions (list of int lists), get_env_info, close. The sizes follow SMACv2's
formulas for the map's race and unit-type bits. On the SMAC v1 maps with type bits (1c3s5z, MMM2)
the obs and state carry the units' type bits where both classes write them (own feats, ally rows
of every agent, which all see each other at the start, and the state's ally and enemy rows), with
the id each class's `get_unit_type_id` gives (`type_id`); nothing else of the game is modelled.

What it scripts for tests: the deaths of each step (`script`), resets that return None or raise
first (`none_resets`, `raising_resets`), a slow step (`step_delay_s`), a failing step
(`fail_at_step`), and a fake game process (`pid_dir`: one child process per game, its pid written
there, ended by close() like SMACv2 ends SC2).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from trama_cli.envs.sc2.distributions import OURS

MAPS = {  # registry facts: (ally race, enemy race, unit_type_bits, episode limit, map_type)
    "10gen_protoss": ("P", "P", 3, 200, "protoss_gen"), "5m_vs_6m": ("T", "T", 0, 70, "marines"),
    "1c3s5z": ("P", "P", 3, 180, "colossi_stalkers_zealots"), "MMM2": ("T", "T", 3, 180, "MMM"),
}
SMAC_V1_UNITS = {  # the maps' units: allies in agent order (sorted by type id), enemies in raw order
    "5m_vs_6m": (("marine",) * 5, ("marine",) * 6),
    "1c3s5z": (("colossus",) + ("stalker",) * 3 + ("zealot",) * 5, ("colossus",) + ("stalker",) * 3 + ("zealot",) * 5),
    "MMM2": (("marauder",) * 2 + ("marine",) * 7 + ("medivac",), ("marine",) * 8 + ("marauder",) * 3 + ("medivac",)),
}
STOCK_TYPE = {"colossus": 4, "marine": 48, "marauder": 51, "medivac": 54, "zealot": 73, "stalker": 74}  # enemies
RL_TYPE_BASE = 1900  # a map's own *_RL ally types come after the stock ones, consecutive in alphabetical order
ENEMY_TYPE_ID = {  # get_unit_type_id's map_type chain (both classes): stock type -> id, anything else 2
    "colossi_stalkers_zealots": {4: 0, 74: 1}, "MMM": {51: 0, 48: 1},
}
SMAC_V1_PARAMETERS = frozenset((  # StarCraft2Env.__init__ of oxwhirl/smac d6aab33
    "map_name", "step_mul", "move_amount", "difficulty", "game_version", "seed", "continuing_episode",
    "obs_all_health", "obs_own_health", "obs_last_action", "obs_pathing_grid", "obs_terrain_height",
    "obs_instead_of_state", "obs_timestep_number", "state_last_action", "state_timestep_number", "reward_sparse",
    "reward_only_positive", "reward_death_value", "reward_win", "reward_defeat", "reward_negative_scale",
    "reward_scale", "reward_scale_rate", "replay_dir", "replay_prefix", "window_size_x", "window_size_y",
    "heuristic_ai", "heuristic_rest", "debug",
))
HP = {"stalker": 160.0, "zealot": 150.0, "colossus": 350.0}  # max health + shield
DENSE_REWARD = 0.125  # what "stock SMACv2" returns per step here; kills-only must not use it


def kill_one_enemy_per_step(n_agents: int, n_enemies: int) -> list[tuple[int, int, bool]]:
    """(dead_allies, dead_enemies, battle_won) after each step: an enemy dies per step; win at the last."""
    return [(0, k, k == n_enemies) for k in range(1, n_enemies + 1)]


class StandInWrapper:
    def __init__(self, *, script: list[tuple[int, int, bool]] | None = None, none_resets: int = 0,
                 raising_resets: int = 0, step_delay_s: float = 0.0, fail_at_step: int | None = None,
                 pid_dir: str | None = None, max_reward: float | None = None, **kwargs: Any) -> None:
        self.kwargs = kwargs
        self.smac_v1 = "capability_config" not in kwargs
        if self.smac_v1 and set(kwargs) - SMAC_V1_PARAMETERS:
            raise TypeError(f"StarCraft2Env got unexpected keyword arguments {sorted(set(kwargs) - SMAC_V1_PARAMETERS)}")
        self.map_name = kwargs["map_name"]
        race, enemy_race, self.type_bits, self.episode_limit, self.map_type = MAPS[self.map_name]
        self.units = SMAC_V1_UNITS.get(self.map_name)
        if self.smac_v1:
            self.capability_config: dict[str, Any] = {}
            self.n_agents, self.n_enemies = (len(side) for side in self.units)
        else:
            self.capability_config = kwargs["capability_config"]
            self.n_agents = self.capability_config["n_units"]
            self.n_enemies = self.capability_config["n_enemies"]
        self.shield_a, self.shield_e = int(race == "P"), int(enemy_race == "P")
        self.n_actions = 6 + self.n_enemies
        self.env_key_to_distribution_map: dict[str, Any] = {}
        for key, cfg in self.capability_config.items():
            if key in ("n_units", "n_enemies"):
                continue
            cfg = {**cfg, "env_key": key, "n_units": self.n_agents, "n_enemies": self.n_enemies}
            self.env_key_to_distribution_map[key] = OURS[cfg["dist_type"]](cfg)
        self.script = script or kill_one_enemy_per_step(self.n_agents, self.n_enemies)
        self.none_resets, self.raising_resets = none_resets, raising_resets
        self.step_delay_s, self.fail_at_step = step_delay_s, fail_at_step
        self.pid_dir, self.fixed_max_reward = pid_dir, max_reward
        self.seed = kwargs["seed"]
        self.game: subprocess.Popen | None = None
        self.episode_count = 0
        self.episode_config: dict[str, Any] = {}
        self.max_reward = self.n_enemies * 10 + 200.0
        self.t = 0
        self.done = False

    # -------------------------------------------------------------- documented API
    def reset(self) -> tuple[list[np.ndarray], np.ndarray] | None:
        if self.game is None and self.pid_dir is not None:  # SMACv2 launches SC2 at the first reset
            self.game = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
            (Path(self.pid_dir) / f"game_{self.game.pid}").write_text(str(self.game.pid))
        if self.raising_resets > 0:
            self.raising_resets -= 1
            raise RuntimeError("SC2 protocol error while resetting")
        config: dict[str, Any] = {}
        for dist in self.env_key_to_distribution_map.values():
            config = {**config, **dist.generate()}
        self.episode_config = config
        if self.episode_count == 0:
            team = config.get("team_gen", {}).get("enemy_team", self.units[1] if self.units else [])
            self.max_reward = self.fixed_max_reward or self.max_reward + sum(HP.get(u, 45.0) for u in team)
        self.t, self.done = 0, False
        if self.none_resets > 0:  # the wrapper's CannotReset quirk: it reset, but returns None
            self.none_resets -= 1
            return None
        return self.get_obs(), self.get_state()

    def step(self, actions: list[int]) -> tuple[float, bool, dict[str, Any]]:
        assert not self.done, "a terminated game was stepped (frozen envs must not be)"
        assert len(actions) == self.n_agents and all(isinstance(a, int) for a in actions)
        if self.step_delay_s:
            if self.pid_dir is not None:  # tests wait on this marker, not on a guessed delay
                (Path(self.pid_dir) / f"stepping_{os.getpid()}").write_text(str(self.t))
            time.sleep(self.step_delay_s)
        if self.fail_at_step is not None and self.t + 1 >= self.fail_at_step:
            raise RuntimeError("the game crashed")
        dead_allies, dead_enemies, won = self.script[min(self.t, len(self.script) - 1)]
        self.t += 1
        info: dict[str, Any] = {"battle_won": won, "dead_allies": dead_allies, "dead_enemies": dead_enemies}
        lost = dead_allies == self.n_agents
        timeout = self.t >= self.episode_limit and not (won or lost)
        if timeout:
            info["episode_limit"] = True
        self.done = won or lost or timeout
        if self.done:
            self.episode_count += 1
        return DENSE_REWARD, self.done, info

    def get_obs(self) -> list[np.ndarray]:
        obs = []
        for a in range(self.n_agents):
            row = np.zeros(self.obs_size, dtype=np.float32)
            row[:3] = (self.t, a, self.seed % 1000)  # lets tests check the stacking order
            if self.units is not None and self.type_bits:
                t, nf_al = self.type_bits, 5 + self.shield_a + self.type_bits
                allies = 4 + self.n_enemies * (5 + self.shield_e + t)
                for i, j in enumerate(j for j in range(self.n_agents) if j != a):
                    row[allies + i * nf_al + 5 + self.shield_a + self.type_id(j, ally=True)] = 1.0
                own = allies + (self.n_agents - 1) * nf_al + 1 + self.shield_a + 2 * self.own_pos
                row[own + self.type_id(a, ally=True)] = 1.0
            obs.append(row)
        return obs

    def get_state(self) -> np.ndarray:
        state = np.zeros(self.state_size, dtype=np.float32)
        team = self.episode_config.get("team_gen", {}).get("id", 0)
        kind = self.episode_config.get("ally_start_positions", {}).get("id", 0)
        state[:3] = (self.t, team, kind)
        if self.units is not None and self.type_bits:
            t = self.type_bits
            nf_al, nf_en = 4 + self.shield_a + t, 3 + self.shield_e + t
            for j in range(self.n_agents):  # the type bits fill a row's last t slots
                state[(j + 1) * nf_al - t + self.type_id(j, ally=True)] = 1.0
            enemies = self.n_agents * nf_al
            for e in range(self.n_enemies):
                state[enemies + (e + 1) * nf_en - t + self.type_id(e, ally=False)] = 1.0
        return state

    def type_id(self, index: int, ally: bool) -> int:
        """`get_unit_type_id` of the class stood in for, on a SMAC v1 map with type bits.

        SMAC v1: an ally's id is its type minus the smallest ally type; an enemy's comes from the
        map_type chain. SMACv2 sets the ally id the same way, then runs the chain for allies too,
        where no RL type matches, so every ally gets id 2.
        """
        allies, enemies = self.units
        rl_types = sorted(set(allies))
        if ally:
            unit_type = RL_TYPE_BASE + rl_types.index(allies[index])
            if self.smac_v1:
                return unit_type - min(RL_TYPE_BASE + rl_types.index(u) for u in allies)
        else:
            unit_type = STOCK_TYPE[enemies[index]]
        return ENEMY_TYPE_ID[self.map_type].get(unit_type, 2)

    def get_avail_actions(self) -> list[list[int]]:
        return [[0, 1, 1, 1, 1, 1] + [int(a % 2 == 0)] * self.n_enemies for a in range(self.n_agents)]

    def get_env_info(self) -> dict[str, Any]:
        bits = [f"type_{i}" for i in range(self.type_bits)]
        return {"state_shape": self.state_size, "obs_shape": self.obs_size, "cap_shape": self.type_bits,
                "n_actions": self.n_actions, "n_agents": self.n_agents, "episode_limit": self.episode_limit,
                "agent_features": ["health", "energy/cooldown", "rel_x", "rel_y"] + ["shield"] * self.shield_a + bits,
                "enemy_features": ["health", "rel_x", "rel_y"] + ["shield"] * self.shield_e + bits}

    def close(self) -> None:
        if self.game is not None:
            self.game.kill()
            self.game.wait()
            self.game = None

    # -------------------------------------------------------------- SMACv2's size formulas
    @property
    def own_pos(self) -> int:
        return int(bool(self.kwargs.get("obs_own_pos", False)))  # SMAC v1 has no own position

    @property
    def obs_size(self) -> int:
        t = self.type_bits
        own = 1 + self.shield_a + 2 * self.own_pos + t
        return 4 + self.n_enemies * (5 + self.shield_e + t) + (self.n_agents - 1) * (5 + self.shield_a + t) + own

    @property
    def state_size(self) -> int:
        t = self.type_bits
        return (self.n_agents * (4 + self.shield_a + t) + self.n_enemies * (3 + self.shield_e + t)
                + self.n_agents * self.n_actions)
