"""What a run is built from, and the seeds it is built with: the env factory, the named random streams,
the networks, the method, the learner and the replay buffer.

Everything random derives from `cfg.seed` through named streams (`derive_seed`), so the same seed on the
same machine gives the same weights, episodes and samples: training (learn/loop.py), evaluation
(learn/evaluate.py) and the reports build through here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from trama_cli.config import Config
from trama_cli.devices import HOST, resolve_device
from trama_cli.envs import make_env
from trama_cli.envs.api import BatchedEnv
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.learner import QLearner
from trama_cli.learn.methods import EnvSpec, Method
from trama_cli.learn.registry import build_method
from trama_cli.nets import linear
from trama_cli.nets.agent import RNNAgent, agent_input_dim
from trama_cli.tasks import get_task

EnvFactory = Callable[[str, int, int], BatchedEnv]
"""(task name, n_envs, seed) -> a batched env."""

STREAMS = {"init": 0, "env": 1, "test_env": 2, "explore": 3, "sample": 4, "method": 5, "eval": 6, "class-input": 7}


def default_env_factory(backend: str = "sim", device: str = "cpu") -> EnvFactory:
    """Envs from the task registry on `backend`, the simulator on `device` (the CLI's factory; tests pass
    their own)."""

    def make(task: str, n_envs: int, seed: int) -> BatchedEnv:
        return make_env(get_task(task), n_envs, seed, device=resolve_device(device, "--sim-device"), backend=backend)

    return make


def derive_seed(seed: int, stream: str) -> int:
    """An independent 63-bit seed for a named random stream of the run."""
    state = np.random.SeedSequence(entropy=seed, spawn_key=(STREAMS[stream],)).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 ^ int(state[1])


@dataclass
class Components:
    """Everything a run is built from; `build` makes it from the config and an env factory."""

    cfg: Config
    spec: EnvSpec
    env: BatchedEnv
    test_env: BatchedEnv
    agent: RNNAgent
    method: Method
    learner: QLearner
    buffer: ReplayBuffer
    explore_gen: torch.Generator
    sample_gen: torch.Generator
    device: torch.device = HOST
    """Where the networks and the learner run (cfg.device)."""


def build_agent_and_method(cfg: Config, spec: EnvSpec) -> tuple[RNNAgent, Method, QLearner]:
    """Networks in a fixed order from the "init" stream, so the same seed gives the same weights, on any
    device: they are built on the host (its generator), then moved to cfg.device ("auto" resolved here)."""
    device = torch.device(resolve_device(cfg.device))
    # A setting of the process, like its thread count: every net built from here on rounds the same way.
    linear.use(cfg.learner.cpu_matmul)
    torch.manual_seed(derive_seed(cfg.seed, "init"))
    with HOST:
        method = build_method(cfg, spec, torch.Generator(HOST).manual_seed(derive_seed(cfg.seed, "method")))
        agent = method.build_agent(agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents, method.extra_dim))
        mixer = method.build_mixer()
    # Moved before the learner copies its targets and builds its optimiser, so both live on the device too.
    method.to(device)
    learner = QLearner(agent.to(device), mixer.to(device), method, cfg.learner)
    return agent, method, learner


def build(cfg: Config, env_factory: EnvFactory) -> Components:
    env = env_factory(cfg.task, cfg.batch_envs, derive_seed(cfg.seed, "env"))
    test_env = env_factory(cfg.task, cfg.test.episodes, derive_seed(cfg.seed, "test_env"))
    spec = EnvSpec.from_env_info(env.env_info)
    agent, method, learner = build_agent_and_method(cfg, spec)
    dtype = torch.float16 if cfg.buffer.obs_dtype == "float16" else torch.float32
    buffer = ReplayBuffer(
        cfg.buffer.capacity_episodes, spec.episode_limit, spec.n_agents, spec.obs_dim, spec.state_dim,
        spec.n_actions, obs_dtype=dtype, extra_fields=method.buffer_fields(),
    )
    return Components(
        cfg, spec, env, test_env, agent, method, learner, buffer,
        explore_gen=torch.Generator(HOST).manual_seed(derive_seed(cfg.seed, "explore")),
        sample_gen=torch.Generator(HOST).manual_seed(derive_seed(cfg.seed, "sample")),
        device=agent.device,
    )
