"""`--backend` on every command that builds envs: sc2 runs through the same commands (here on the SMACv2
stand-in), and without SMACv2 it is one error line, exit code 2, nothing written."""

from __future__ import annotations

import importlib.util
import json
import multiprocessing as mp
from pathlib import Path

import pytest
import torch
import yaml
from typer.testing import CliRunner

import trama_cli.envs.sc2 as sc2_backend
from trama_cli.cli.app import app

TINY = [
    "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2", "--set", "buffer.capacity_episodes=16",
    "--set", "checkpoint.interval_steps=40", "--set", "test.interval_steps=40", "--set", "log.interval_steps=20",
]
needs_no_smacv2 = pytest.mark.skipif(importlib.util.find_spec("smacv2") is not None,
                                     reason="smacv2 is installed here, so the missing-dependency path cannot run")


def invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def use_standin(monkeypatch) -> None:
    """Every sc2 env the CLI builds runs the stand-in wrapper (tests/envs/sc2_standin.py) in the real workers."""
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "envs"))  # spawned workers inherit sys.path
    real = sc2_backend.make_sc2_env
    monkeypatch.setattr(sc2_backend, "make_sc2_env", lambda *a, **kw: real(
        *a, **{"wrapper_factory": "sc2_standin:StandInWrapper", "timeout_s": 30.0, **kw}))


@needs_no_smacv2
def test_train_on_sc2_without_smacv2_is_one_line_and_leaves_no_run_folder(tmp_path):
    runs = tmp_path / "runs"
    res = invoke("train", "surcomb4", "--backend", "sc2", "--runs-dir", str(runs))
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and "pip install 'trama-cli[sc2]'" in res.output and "SC2PATH" in res.output
    assert not runs.exists() or not any(runs.rglob("*"))


@needs_no_smacv2
def test_rollout_on_sc2_without_smacv2_and_scripted_on_sc2_are_user_errors():
    res = invoke("rollout", "surcomb4", "--backend", "sc2")
    assert res.exit_code == 2 and "trama-cli[sc2]" in res.output
    res = invoke("rollout", "surcomb4", "--backend", "sc2", "--policy", "scripted")
    assert res.exit_code == 2 and "--policy random" in res.output


def test_unknown_backends_are_refused_before_any_write(tmp_path):
    res = invoke("train", "surcomb4", "--set", "env.backend=jax", "--runs-dir", str(tmp_path / "runs"))
    assert res.exit_code == 2 and "env.backend must be sim or sc2" in res.output
    assert invoke("train", "surcomb4", "--backend", "jax", "--runs-dir", str(tmp_path / "runs")).exit_code == 2
    assert not (tmp_path / "runs").exists()


def test_rollout_runs_on_the_sc2_backend(monkeypatch):
    use_standin(monkeypatch)
    res = invoke("rollout", "resurcomb4", "--backend", "sc2", "--episodes", "4", "--batch", "2", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["backend"] == "sc2" and out["overall"]["episodes"] == 4
    assert out["overall"]["win_rate"] == 1.0 and out["overall"]["length_mean"] == 5.0  # the stand-in's script
    assert mp.active_children() == []


def test_train_evaluate_cluster_and_ood_eval_on_the_sc2_backend(monkeypatch, tmp_path):
    torch.set_num_threads(1)
    use_standin(monkeypatch)
    runs = tmp_path / "runs"
    res = invoke("train", "surcomb4", "--backend", "sc2", "--method", "trama", "--t-max", "40", "--batch-envs", "2",
                 "--runs-dir", str(runs), *TINY)
    assert res.exit_code == 0, res.output
    run = runs / "surcomb4" / "trama" / "trama_seed0"
    assert yaml.safe_load((run / "config.yaml").read_text())["env"]["backend"] == "sc2"
    assert mp.active_children() == []  # preflight's and training's games were ended

    res = invoke("evaluate", str(run), "--episodes", "3")  # the run's backend: sc2
    assert res.exit_code == 0, res.output
    assert "win rate 1.000" in res.output  # every stand-in episode is a win
    sim = invoke("evaluate", str(run), "--episodes", "3", "--backend", "sim", "--seed", "1")  # same shapes on sim
    assert sim.exit_code == 0, sim.output
    res = invoke("cluster", str(run), "--episodes", "10", "--backend", "sc2")  # rounds of at most 8 games
    assert res.exit_code == 0, res.output
    assert any(line.startswith("10 episodes") for line in res.output.splitlines())
    # The stand-in's episodes are all alike: K-means finds fewer classes than n_cl, said in one line of ours.
    assert "fall into only" in res.output and "ConvergenceWarning" not in res.output
    res = invoke("ood-eval", str(runs), "--tasks", "ood1", "--episodes", "2", "--reps", "100",
                 "--out", str(tmp_path / "ood"))
    assert res.exit_code == 0, res.output
    assert (run / "eval" / "ood_ood1.csv").exists()
    assert mp.active_children() == []

    monkeypatch.undo()  # the real SMACv2 path again: not installed here
    if importlib.util.find_spec("smacv2") is None:
        before = sorted(p.name for p in (run / "eval").iterdir())
        for args in (("evaluate", str(run), "--seed", "9"), ("cluster", str(run), "--episodes", "8", "--seed", "9"),
                     ("ood-eval", str(runs), "--tasks", "ood2", "--episodes", "2", "--out", str(tmp_path / "o2"))):
            res = invoke(*args)
            assert res.exit_code == 2 and "trama-cli[sc2]" in res.output, (args, res.output)
        assert sorted(p.name for p in (run / "eval").iterdir()) == before
        assert not (tmp_path / "o2").exists()
