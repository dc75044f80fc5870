"""A TorchRL `EnvBase` over the embedded simulator, batched natively (extra `trama-cli[torchrl]`).

    from trama_cli.envs.compat.torchrl import SimEnv
    env = SimEnv("surcomb4", batch_size=512)          # 512 episodes stepped in one call
    rollout = env.rollout(200, break_when_any_done=False)

Keys follow TorchRL's multi-agent convention as BenchMARL reads it: a group "agents" of shape [B, A] with
`observation`, `action_mask` (bool), `action` (categorical, its spec masked by the current action mask, so
`rand_action` draws legal actions), `reward` (the team reward, one per agent) and `done` / `terminated` /
`truncated`; the same three done keys at the root ([B, 1]), and `state` (SMACv2's global state, [B, S]).
A time-out is `truncated`, any other end `terminated`. Envs whose episode ended are reset by TorchRL's
partial `_reset` (the simulator resets only those rows). Unavailable actions raise.
"""

from __future__ import annotations

from typing import Any

import torch

from trama_cli.envs import make_env
from trama_cli.envs.compat import require
from trama_cli.tasks import Task, get_task

require("torchrl", "torchrl")
from tensordict import TensorDict, TensorDictBase  # noqa: E402
from torchrl.data import Categorical, Composite, Unbounded  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

GROUP = "agents"
DONE_KEYS = ("done", "terminated", "truncated")


class SimEnv(EnvBase):
    """B = batch_size simulator episodes as one TorchRL env."""

    def __init__(self, task: str | Task, batch_size: int = 8, *, seed: int = 0, device: str = "cpu",
                 **options: Any) -> None:
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.task = get_task(task) if isinstance(task, str) else task
        self.sim = make_env(self.task, batch_size, seed, device, validate_actions=True, **options)
        info = self.sim.env_info
        b, a = batch_size, self.task.n_agents
        n_obs, n_act, n_state = int(info["obs_shape"]), int(info["n_actions"]), int(info["state_shape"])
        self.n_agents, self.n_actions = a, n_act
        self.group_map = {GROUP: [f"agent_{i}" for i in range(a)]}
        self.observation_spec = Composite({
            GROUP: Composite({
                "observation": Unbounded((b, a, n_obs), device=device),
                "action_mask": Categorical(2, (b, a, n_act), dtype=torch.bool, device=device),
            }, shape=(b, a)),
            "state": Unbounded((b, n_state), device=device),
        }, shape=(b,))
        self.action_spec = Composite({
            GROUP: Composite({"action": Categorical(n_act, (b, a), dtype=torch.long, device=device,
                                                    mask=torch.ones(b, a, n_act, dtype=torch.bool, device=device))},
                             shape=(b, a)),
        }, shape=(b,))
        self.reward_spec = Composite({GROUP: Composite({"reward": Unbounded((b, a, 1), device=device)}, shape=(b, a))},
                                     shape=(b,))
        flags = {k: Categorical(2, (b, 1), dtype=torch.bool, device=device) for k in DONE_KEYS}
        agent_flags = {k: Categorical(2, (b, a, 1), dtype=torch.bool, device=device) for k in DONE_KEYS}
        self.done_spec = Composite({**flags, GROUP: Composite(agent_flags, shape=(b, a))}, shape=(b,))

    def _blank(self) -> TensorDictBase:
        """An output tensordict whose group has the group's batch shape [B, A], as the specs say."""
        group = TensorDict({}, batch_size=(self.batch_size[0], self.n_agents), device=self.device)
        return TensorDict({GROUP: group}, batch_size=self.batch_size, device=self.device)

    def _observe(self, out: TensorDictBase) -> TensorDictBase:
        mask = self.sim.avail_actions()
        self.action_spec[GROUP, "action"].update_mask(mask.clone())
        out.set((GROUP, "observation"), self.sim.obs().clone())
        out.set((GROUP, "action_mask"), mask.clone())
        out.set("state", self.sim.state().clone())
        return out

    def _flags(self, out: TensorDictBase, terminated: torch.Tensor, truncated: torch.Tensor) -> TensorDictBase:
        b, a = self.batch_size[0], self.n_agents
        values = {"done": terminated | truncated, "terminated": terminated, "truncated": truncated}
        for key, v in values.items():
            out.set(key, v[:, None].clone())
            out.set((GROUP, key), v[:, None, None].expand(b, a, 1).clone())
        return out

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            if "_reset" in tensordict.keys():
                mask = tensordict.get("_reset").reshape(-1)
            elif (GROUP, "_reset") in tensordict.keys(True):
                mask = tensordict.get((GROUP, "_reset")).reshape(self.batch_size[0], -1).any(-1)
        self.sim.reset(None if mask is None else mask.to(self.sim.device))
        out = self._blank()
        none = torch.zeros(self.batch_size[0], dtype=torch.bool, device=self.device)
        return self._flags(self._observe(out), none, none)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        result = self.sim.step(tensordict.get((GROUP, "action")))
        timeout = result.info["episode_limit"].bool()
        out = self._blank()
        b, a = self.batch_size[0], self.n_agents
        out.set((GROUP, "reward"), result.reward[:, None, None].expand(b, a, 1).clone())
        return self._flags(self._observe(out), result.terminated & ~timeout, timeout)

    def _set_seed(self, seed: int | None) -> None:
        """A fresh simulator seeded by `seed` (the next reset draws from it)."""
        self.sim = make_env(self.task, self.batch_size[0], 0 if seed is None else int(seed), self.device,
                            validate_actions=True)
