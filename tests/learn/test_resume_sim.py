"""Resume on the embedded simulator is exact: the env's generator and per-env reward scale are checkpointed."""

from __future__ import annotations

from trama_cli.config import Config, apply_overrides
from trama_cli.envs import make_env
from trama_cli.learn.loop import train
from trama_cli.runs import RunFolder, read_metrics

SMALL = [
    "explore.epsilon_anneal_steps=500",
    "learner.batch_size_episodes=4",
    "learner.target_update_interval_episodes=8",
    "buffer.capacity_episodes=64",
    "test.interval_steps=300",
    "test.episodes=4",
    "log.interval_steps=200",
    "checkpoint.interval_steps=400",
]


def comparable(rows):
    # Wall-clock values cannot repeat; everything else must.
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows if not r["key"].startswith("charts/")]


def sim_factory(task, n_envs, seed):
    return make_env(task, n_envs, seed)


def test_resume_on_the_simulator_equals_an_uninterrupted_run(tmp_path):
    cfg = apply_overrides(Config(task="surcomb3", method="vdn", seed=3, t_max=900, batch_envs=4), SMALL)
    full = RunFolder.create(tmp_path / "full", cfg)
    train(cfg, full, sim_factory)

    part = RunFolder.create(tmp_path / "part", cfg)
    stopped = train(cfg, part, sim_factory, should_stop=lambda c: c.last_ckpt_t > 0)
    assert 0 < stopped.t_env < cfg.t_max
    train(cfg, part, sim_factory, resume=True)
    resumed_rows = comparable(read_metrics(part.metrics_path))
    assert any(r["key"] == "test/return_mean" and int(r["t_env"]) > stopped.t_env for r in resumed_rows)
    assert resumed_rows == comparable(read_metrics(full.metrics_path))
