"""A PettingZoo `ParallelEnv` over the embedded simulator (extra `trama-cli[pettingzoo]`).

    from trama_cli.envs.compat.pettingzoo import parallel_env
    env = parallel_env("surcomb4")
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample(mask=observations[a]["action_mask"]) for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

Agents are `agent_0` ... `agent_{A-1}` and stay for the whole episode, as SMAC's do: a dead agent's action
mask allows only no-op (0). Each observation is a dict with `observation` (SMACv2's vector) and
`action_mask` (int8); `state()` is SMACv2's global state. Every agent gets the team reward. An episode cut by
the time limit is a truncation, any other end a termination. Unavailable actions raise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from trama_cli.envs import make_env
from trama_cli.envs.compat import require
from trama_cli.tasks import Task, get_task

require("pettingzoo", "pettingzoo")
from gymnasium import spaces  # noqa: E402  (pettingzoo brings gymnasium)
from pettingzoo import ParallelEnv  # noqa: E402


class SimParallelEnv(ParallelEnv):
    metadata = {"name": "trama_sim_v0", "render_modes": []}

    def __init__(self, task: str | Task, *, seed: int = 0, device: str = "cpu") -> None:
        self.task = get_task(task) if isinstance(task, str) else task
        self._device = device
        self._seed = int(seed)
        self._env = make_env(self.task, 1, self._seed, device, validate_actions=True)
        info = self._env.env_info
        self.possible_agents = [f"agent_{i}" for i in range(self.task.n_agents)]
        self.agents: list[str] = []
        n_obs, n_act, n_state = int(info["obs_shape"]), int(info["n_actions"]), int(info["state_shape"])
        self._obs_space = spaces.Dict({
            "observation": spaces.Box(-np.inf, np.inf, (n_obs,), np.float32),
            "action_mask": spaces.Box(0, 1, (n_act,), np.int8),
        })
        self._act_space = spaces.Discrete(n_act)
        self.state_space = spaces.Box(-np.inf, np.inf, (n_state,), np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = self._env.obs()[0].cpu().numpy().astype(np.float32)
        mask = self._env.avail_actions()[0].cpu().numpy().astype(np.int8)
        return {a: {"observation": obs[i], "action_mask": mask[i]} for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:  # a fresh simulator: the same seed gives the same episodes
            self._seed = int(seed)
            self._env = make_env(self.task, 1, self._seed, self._device, validate_actions=True)
        self._env.reset()
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended; call reset() first")
        acts = torch.tensor([[int(actions[a]) for a in self.possible_agents]], dtype=torch.long)
        result = self._env.step(acts)
        reward = float(result.reward[0])
        ended = bool(result.terminated[0])
        timeout = bool(result.info["episode_limit"][0])
        info = {"battle_won": bool(result.info["battle_won"][0]), "dead_allies": int(result.info["dead_allies"][0]),
                "dead_enemies": int(result.info["dead_enemies"][0])}
        agents = self.agents
        obs = self._observations()
        rewards = {a: reward for a in agents}
        terminations = {a: ended and not timeout for a in agents}
        truncations = {a: timeout for a in agents}
        infos = {a: dict(info) for a in agents}
        if ended:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self._env.state()[0].cpu().numpy().astype(np.float32)

    def close(self) -> None:
        """Nothing to end: no StarCraft II process runs."""

    def render(self) -> None:
        raise NotImplementedError("render is not available: the embedded simulator draws no game screen")


def parallel_env(task: str | Task, **kwargs: Any) -> SimParallelEnv:
    """PettingZoo's constructor convention: `parallel_env(task, seed=0, device="cpu")`."""
    return SimParallelEnv(task, **kwargs)
