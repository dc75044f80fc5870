"""`trama rollout`: summaries overall and per task id; bad input is one line and exit code 2."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from trama_cli.cli.app import app


def test_rollout_reports_overall_and_per_task_stats():
    res = CliRunner().invoke(app, ["rollout", "ReSurComb4", "--policy", "scripted", "--episodes", "20",
                                   "--seed", "3", "--batch", "8", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["overall"]["episodes"] == 20
    assert sum(v["episodes"] for v in out["per_task"].values()) == 20
    assert all("|" in k for k in out["per_task"])
    wins = sum(v["win_rate"] * v["episodes"] for v in out["per_task"].values())
    assert abs(wins / 20 - out["overall"]["win_rate"]) < 1e-9
    again = CliRunner().invoke(app, ["rollout", "resurcomb4", "--policy", "scripted", "--episodes", "20",
                                     "--seed", "3", "--batch", "8", "--json"])
    assert json.loads(again.stdout) == out  # same seed, same numbers
    table = CliRunner().invoke(app, ["rollout", "surcomb3", "--episodes", "4"])
    assert table.exit_code == 0 and "overall" in table.stdout


def test_unknown_task_is_one_line_and_exit_code_two():
    res = CliRunner().invoke(app, ["rollout", "surcom4"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "surcomb4" in lines[0] and "trama tasks" in lines[0]
    res = CliRunner().invoke(app, ["rollout", "surcomb4", "--episodes", "0"])
    assert res.exit_code == 2 and "--episodes" in res.output
