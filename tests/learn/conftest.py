"""Tiny configurations and the cue-match env so every learning test runs in seconds."""

from __future__ import annotations

import pytest

from trama_cli.config import Config, apply_overrides
from trama_cli.envs.matrix_game import CueMatchEnv
from trama_cli.learn.build import EnvFactory

TINY = [
    "explore.epsilon_anneal_steps=1000",
    "learner.batch_size_episodes=16",
    "learner.target_update_interval_episodes=20",
    "buffer.capacity_episodes=400",
    "test.interval_steps=500",
    "test.episodes=16",
    "log.interval_steps=250",
    "checkpoint.interval_steps=600",
    "checkpoint.keep_last=2",
    "lagma.reward_config=sparse",  # the cue-match env is no registry task
]


def tiny_config(
    method: str = "qmix", t_max: int = 1500, seed: int = 0, extra: list[str] | None = None
) -> Config:
    cfg = Config(task="cue_match", method=method, seed=seed, t_max=t_max, batch_envs=8)
    return apply_overrides(cfg, TINY + (extra or []))


def cue_factory(n_agents: int = 2, n_actions: int = 4) -> EnvFactory:
    return lambda task, n_envs, seed: CueMatchEnv(n_envs, seed, n_agents=n_agents, n_actions=n_actions)


@pytest.fixture
def make_config():
    """tiny_config(method, t_max, seed, extra) as a fixture (test folders have no packages to import from)."""
    return tiny_config


@pytest.fixture
def make_cue_factory():
    return cue_factory
