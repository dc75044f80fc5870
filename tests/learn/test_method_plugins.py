"""A method added in one module plus one registry line (tests/plugins/toy_method.py) is a full method: it is in
`trama train --help`, trains, resumes exactly, round-trips, and its hooks act in rollouts and the learner."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from trama_cli import methods
from trama_cli.learn.build import build, default_env_factory
from trama_cli.learn.experiment import resolve_new_config
from trama_cli.learn.runner import run_episodes

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"


@pytest.fixture
def toy():
    sys.path.insert(0, str(PLUGINS))
    import toy_method

    yield toy_method
    methods.unregister("toy")
    sys.modules.pop("toy_method", None)
    sys.path.remove(str(PLUGINS))


def test_a_plugin_named_in_the_environment_is_in_the_help_and_trains(tmp_path):
    env = {**os.environ, "TRAMA_PLUGINS": "toy_method", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(PLUGINS), os.environ.get("PYTHONPATH", "")])}
    cli = [sys.executable, "-m", "trama_cli.cli.app"]
    shown = subprocess.run([*cli, "train", "--help"], capture_output=True, text=True, env={**env, "COLUMNS": "200"})
    assert shown.returncode == 0 and "toy" in shown.stdout
    done = subprocess.run([*cli, "train", "surcomb4", "--method", "toy", "--t-max", "300", "--batch-envs", "2",
                           "--runs-dir", str(tmp_path), "--set", "learner.batch_size_episodes=4"],
                          capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "surcomb4" / "toy" / "toy_seed0" / "metrics.csv").is_file()
    gone = subprocess.run([*cli, "train", "surcomb4", "--method", "toy"], capture_output=True, text=True,
                          env={k: v for k, v in env.items() if k != "TRAMA_PLUGINS"})
    assert gone.returncode == 2 and "unknown method 'toy'" in gone.stderr


def test_a_method_registered_at_test_time_passes_every_methods_checks(tmp_path, toy):
    from test_every_method import check_trains_resumes_and_round_trips

    assert "toy" in methods.method_names()
    check_trains_resumes_and_round_trips(tmp_path, "toy")


def test_the_toy_hooks_act_in_rollouts_and_in_the_learner(toy, monkeypatch):
    cfg = resolve_new_config("surcomb4", "toy", 0, 1000, 4, ["learner.batch_size_episodes=4"])
    c = build(cfg, default_env_factory("sim", "cpu"))
    assert c.agent.hidden_dim == 16 and c.agent.input_dim == c.spec.obs_dim + c.spec.n_actions + c.spec.n_agents + 1
    episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
    # Random exploration never stops an agent that could do anything else.
    avail = episodes.avail[:, :-1]
    could_else = avail.clone()
    could_else[..., toy.STOP] = False
    chose_stop = (episodes.actions == toy.STOP) & could_else.any(-1) & episodes.filled[..., None]
    assert int(chose_stop.sum()) == 0 and int((episodes.actions > 1).sum()) > 0
    # The learner's max ranges over the same restricted actions.
    seen = []
    monkeypatch.setattr(type(c.method), "learn_avail", lambda self, batch: seen.append(1) or toy.without_stop(batch.avail))
    c.buffer.insert(episodes)
    c.learner.update(c.buffer.sample(4, c.sample_gen))
    assert seen
    assert torch.equal(toy.without_stop(torch.tensor([[False, True, False]])), torch.tensor([[False, True, False]]))
