"""The simulator as a BenchMARL task (extra `trama-cli[benchmarl]`), over the TorchRL env.

    from benchmarl.algorithms import QmixConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from trama_cli.envs.compat.benchmarl import sim_task
    Experiment(task=sim_task("surcomb4"), algorithm_config=QmixConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), seed=0, config=ExperimentConfig.get_from_yaml()).run()

The env is batched natively (BenchMARL's n_envs_per_worker episodes in one simulator call), so BenchMARL does
not wrap it in a SerialEnv. Keys as the TorchRL env documents; `state` is the mixer's global state and the
win rate is logged from `battle_won` as BenchMARL's SMACv2 task does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from trama_cli.envs.compat import require

require("benchmarl", "benchmarl")
from benchmarl.environments.common import TaskClass  # noqa: E402
from torchrl.data import Composite  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from trama_cli.envs.compat.torchrl import GROUP, SimEnv  # noqa: E402


class SimTask(TaskClass):
    """config: {"task": one of `trama tasks`, plus SimEnv options}."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any) -> Callable[[], EnvBase]:
        options = dict(self.config)
        task = options.pop("task", self.name)
        return lambda: SimEnv(task, batch_size=num_envs, seed=0 if seed is None else seed, device=device, **options)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return env.task.episode_limit

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _observations(self, env: EnvBase) -> Composite:
        return env.full_observation_spec_unbatched.clone()

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = self._observations(env)
        del spec[GROUP]
        return spec

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        spec = self._observations(env)
        del spec["state"]
        del spec[(GROUP, "observation")]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = self._observations(env)
        del spec["state"]
        del spec[(GROUP, "action_mask")]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "trama_sim"


def sim_task(task: str, **options: Any) -> SimTask:
    """A BenchMARL task of the simulator: `sim_task("surcomb4")`."""
    return SimTask(task, {"task": task, **options})
