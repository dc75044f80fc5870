"""The core API (trama_cli/api.py): the same run as the CLI, and the README's example runs."""

from __future__ import annotations

import re
from pathlib import Path

import torch
from typer.testing import CliRunner

import trama_cli
from trama_cli.cli.app import app
from trama_cli.config import Config, apply_overrides
from trama_cli.runs import read_metrics

SMALL = ["test.episodes=2", "learner.batch_size_episodes=2", "buffer.capacity_episodes=16",
         "test.interval_steps=300", "log.interval_steps=100", "checkpoint.interval_steps=100000"]
README = Path(__file__).resolve().parents[1] / "README.md"


def comparable(path: Path) -> list[tuple[str, str, str, str]]:
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in read_metrics(path) if not r["key"].startswith("charts/")]


def test_python_train_equals_trama_train_on_metrics_csv(tmp_path):
    cli = ["train", "surcomb4", "--method", "qmix", "--t-max", "1200", "--batch-envs", "2", "--seed", "3",
           "--runs-dir", str(tmp_path / "cli")]
    for item in SMALL:
        cli += ["--set", item]
    result = CliRunner().invoke(app, cli)
    assert result.exit_code == 0, result.output
    torch.set_num_threads(2)  # the API trains on its own thread count and puts this one back
    cfg = apply_overrides(Config(task="surcomb4", method="qmix", t_max=1200, batch_envs=2, seed=3), SMALL)
    run = trama_cli.train(cfg, runs_dir=tmp_path / "api")
    assert torch.get_num_threads() == 2
    assert run.path == tmp_path / "api" / "surcomb4" / "qmix" / "qmix_seed3"
    ours, theirs = comparable(run.metrics_path), comparable(tmp_path / "cli" / "surcomb4" / "qmix" / "qmix_seed3" / "metrics.csv")
    assert ours == theirs and len(ours) > 20
    # resume continues exactly as `trama train --resume` does
    more = trama_cli.resume(run.path, t_max=1800)
    cli_more = CliRunner().invoke(app, ["train", "--resume", str(tmp_path / "cli" / "surcomb4" / "qmix" / "qmix_seed3"),
                                        "--t-max", "1800"])
    assert cli_more.exit_code == 0, cli_more.output
    assert comparable(more.metrics_path) == comparable(tmp_path / "cli" / "surcomb4" / "qmix" / "qmix_seed3" / "metrics.csv")


def test_the_readme_example_runs(tmp_path, monkeypatch):
    section = README.read_text().split("## From Python", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    assert len(code.strip().splitlines()) == 5
    monkeypatch.chdir(tmp_path)
    fast = code.replace("t_max=20_000", "t_max=600").replace("episodes=32", "episodes=4")
    assert fast != code  # the budget above is the README's, made small here
    namespace: dict = {}
    exec(compile(fast, "README.md", "exec"), namespace)  # noqa: S102 - the README's own example
    rows = namespace["rows"]
    assert len(rows) == 4 and set(rows["task"]) == {"ood1"}
    assert (tmp_path / "runs" / "surcomb4" / "qmix" / "qmix_seed0" / "metrics.csv").is_file()
