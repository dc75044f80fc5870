"""`trama train --config FILE`: a run from a config.yaml, as `trama sweep` starts its runs."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from trama_cli.cli.app import app
from trama_cli.runs import read_metrics

SMALL = ["--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2", "--set", "buffer.capacity_episodes=16",
         "--set", "test.interval_steps=150", "--set", "log.interval_steps=50"]


def rows(path):
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in read_metrics(path) if not r["key"].startswith("charts/")]


def test_a_run_from_its_own_config_yaml_is_the_same_run(tmp_path):
    first = CliRunner().invoke(app, ["train", "surcomb3", "--method", "vdn", "--t-max", "300", "--batch-envs", "2",
                                     "--seed", "2", "--runs-dir", str(tmp_path / "a"), *SMALL])
    assert first.exit_code == 0, first.output
    src = tmp_path / "a" / "surcomb3" / "vdn" / "vdn_seed2"
    again = CliRunner().invoke(app, ["train", "--config", str(src / "config.yaml"), "--runs-dir", str(tmp_path / "b")])
    assert again.exit_code == 0, again.output
    copy = tmp_path / "b" / "surcomb3" / "vdn" / "vdn_seed2"
    assert rows(copy / "metrics.csv") == rows(src / "metrics.csv")
    other = CliRunner().invoke(app, ["train", "--config", str(src / "config.yaml"), "--runs-dir", str(tmp_path / "c"),
                                     "--seed", "3", "--t-max", "150", "--set", "learner.lr=0.001"])
    assert other.exit_code == 0, other.output
    cfg = (tmp_path / "c" / "surcomb3" / "vdn" / "vdn_seed3" / "config.yaml").read_text()
    assert "seed: 3" in cfg and "t_max: 150" in cfg and "lr: 0.001" in cfg


def test_config_mistakes_are_one_line_exit_2(tmp_path):
    missing = CliRunner().invoke(app, ["train", "--config", str(tmp_path / "none.yaml")])
    assert missing.exit_code == 2 and "--config" in missing.output and "cannot read it" in missing.output
    (tmp_path / "c.yaml").write_text("task: surcomb4\nmethod: qmix\n")
    both = CliRunner().invoke(app, ["train", "surcomb4", "--config", str(tmp_path / "c.yaml")])
    assert both.exit_code == 2 and "come from the file" in both.output
    (tmp_path / "bad.yaml").write_text("task: surcomb4\nmethod: qmix\nnot_a_field: 1\n")
    bad = CliRunner().invoke(app, ["train", "--config", str(tmp_path / "bad.yaml"), "--runs-dir", str(tmp_path / "r")])
    assert bad.exit_code == 2 and not (tmp_path / "r").exists()


def test_a_sweep_starts_each_run_from_its_resolved_config(tmp_path):
    res = CliRunner().invoke(app, ["sweep", "--tasks", "surcomb3", "--methods", "vdn", "--seeds", "0", "--t-max", "150",
                                   "--batch-envs", "2", "--runs-dir", str(tmp_path), *SMALL])
    assert res.exit_code == 0, res.output
    (sweep,) = (tmp_path / "sweeps").iterdir()
    (config,) = (sweep / "configs").iterdir()
    run = tmp_path / "surcomb3" / "vdn" / "vdn_seed0"
    assert config.read_text() == (run / "config.yaml").read_text()
    assert "--config" in json.loads((run / "run.json").read_text())["command"]
