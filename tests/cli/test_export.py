"""`trama export`: the merged CSV names every row's run; the marl-eval JSON has the shape marl-eval's
pipeline indexes (every run of an environment with the same step names, absolute_metrics last) and the
values of metrics.csv and the eval rows."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import run_factory as rf
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.cli.app import app


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    for method, seeds, level in (("qmix", (0, 1), 0.2), ("trama", (0, 1), 0.4)):
        for seed in seeds:
            points = 11 if seed == 0 else 12  # seed 1 tested once more: curves get cut to 11 steps
            ts, up = rf.ramp(100_000 + (seed * 10_000), points)
            evals = {f"ood_{task}": rf.eval_rows(task, [level + seed, level], [1, 0]) for task in ("surcomb4", "ood1")}
            rf.write_run(root, method=method, seed=seed, n_cl=4, t_env=ts[-1], eval_rows=evals,
                         metrics={schema.TEST_RETURN_MEAN: (ts, [level * u for u in up]),
                                  schema.TEST_WON_MEAN: (ts, [level / 2 * u for u in up])})
    return root


def test_marl_eval_json_has_the_shape_marl_eval_indexes(runs, tmp_path):
    result = invoke("export", runs, "--out", tmp_path / "out.json")
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "out.json").read_text())
    assert list(data) == ["trama-sim", "trama-sim-eval"]
    train = data["trama-sim"]["surcomb4"]
    assert list(train) == ["qmix", "trama"] and list(train["qmix"]) == ["run_0", "run_1"]
    names = {tuple(run) for group in train.values() for run in group.values()}
    assert names == {tuple([f"step_{i}" for i in range(11)] + ["absolute_metrics"])}  # shared, absolute last
    assert "cut to their first 11 tests (the longest run has 12)" in result.output
    step = train["trama"]["run_0"]["step_10"]
    assert step == {"step_count": 100_000, "episode_return": [pytest.approx(0.4)], "win_rate": [pytest.approx(0.2)]}
    assert train["trama"]["run_1"]["absolute_metrics"] == {"episode_return": [1.4, 0.4], "win_rate": [1.0, 0.0]}
    evaluated = data["trama-sim-eval"]
    assert list(evaluated) == ["ood1", "surcomb4"]
    ood = evaluated["ood1"]["qmix"]["run_1"]
    assert list(ood) == ["step_0", "absolute_metrics"] and ood["step_0"]["step_count"] == 110_000
    assert ood["absolute_metrics"] == {"episode_return": [1.2, 0.2], "win_rate": [1.0, 0.0]}


def test_marl_eval_warns_where_marl_eval_would_not_read_it_whole(runs, tmp_path):
    extra = rf.write_run(runs, method="qplex", seed=0, metrics=rf.trama_metrics())  # one run, no eval rows
    result = invoke("export", runs, "--out", tmp_path / "out.json")
    assert result.exit_code == 0, result.output
    assert f"{extra} has no eval rows of its own task surcomb4" in result.output
    assert ("marl-eval needs the same number of runs per algorithm and task in trama-sim; runs per task: "
            "qmix 2, qplex 1, trama 2") in result.output
    # qplex was never evaluated, so no task of the eval environment has it: that environment is consistent.
    assert "marl-eval needs every algorithm on every task of trama-sim-eval" not in result.output
    assert "absolute_metrics" not in json.loads((tmp_path / "out.json").read_text())["trama-sim"]["surcomb4"]["qplex"]["run_0"]


def test_runs_of_two_training_tasks_evaluated_on_one_task_are_all_kept(runs, tmp_path):
    # a resurcomb4 QMIX model also evaluated on ood1; TRAMA only on surcomb4's tasks; a label with a comma
    ts, up = rf.ramp()
    rf.write_run(runs, task="resurcomb4", method="qmix", seed=0, t_env=ts[-1],
                 eval_rows={"ood_ood1": rf.eval_rows("ood1", [5.0, 5.1], [1, 1])},
                 metrics={schema.TEST_RETURN_MEAN: (ts, up), schema.TEST_WON_MEAN: (ts, up)})
    rf.write_run(runs, method="qmix", label="qmix,big", seed=0, t_env=ts[-1],
                 eval_rows={"ood_surcomb4": rf.eval_rows("surcomb4", [1.0], [1])},
                 metrics={schema.TEST_RETURN_MEAN: (ts, up), schema.TEST_WON_MEAN: (ts, up)})
    result = invoke("export", runs, "--out", tmp_path / "out.json")
    assert result.exit_code == 0, result.output
    ood1 = json.loads((tmp_path / "out.json").read_text())["trama-sim-eval"]["ood1"]
    returns = sorted(r["absolute_metrics"]["episode_return"] for r in ood1["qmix"].values())
    assert returns == [[0.2, 0.2], [1.2, 0.2], [5.0, 5.1]]  # surcomb4 seeds 0 and 1, and the resurcomb4 model
    assert "qmix;big" in json.loads((tmp_path / "out.json").read_text())["trama-sim"]["surcomb4"]
    assert "algorithm names with commas: qmix,big exported with ';' instead" in result.output
    assert "marl-eval needs every algorithm on every task of trama-sim: " in result.output  # resurcomb4: qmix only
    assert "marl-eval needs every algorithm on every task of trama-sim-eval: " in result.output


def test_csv_names_every_row_by_its_run(runs, tmp_path):
    assert invoke("export", runs, "--out", tmp_path / "all.csv").exit_code == 0
    df = pd.read_csv(tmp_path / "all.csv")
    assert list(df.columns) == ["task", "group", "run", "seed", *schema.METRICS_COLUMNS]
    assert set(df["run"]) == {f"surcomb4/{m}/{m}_seed{s}" for m in ("qmix", "trama") for s in (0, 1)}
    one = df[(df["run"] == "surcomb4/trama/trama_seed1") & (df["key"] == schema.TEST_RETURN_MEAN)]
    assert len(one) == 12 and one["value"].iloc[-1] == pytest.approx(0.4)


@pytest.mark.parametrize(("args", "message"), [
    (["--out", "x.txt"], "cannot tell the format from --out's suffix '.txt'"),
    (["--out", "x.json", "--format", "parquet"], "unknown --format 'parquet'"),
    (["--out", "x.file/out.json"], "is a file, not a folder"),
])
def test_bad_arguments_exit_2_and_write_nothing(runs, tmp_path, args, message):
    (tmp_path / "x.file").write_text("a file")
    result = invoke("export", runs, *[str(tmp_path / a) if a.startswith("x.") else a for a in args])
    assert result.exit_code == 2 and message in result.output
    assert [p.name for p in tmp_path.glob("x.*")] == ["x.file"] and (tmp_path / "x.file").read_text() == "a file"


def test_an_existing_file_is_replaced_whole(runs, tmp_path):
    out = tmp_path / "out.json"
    out.write_text("old")
    assert invoke("export", runs, "--out", out).exit_code == 0
    assert json.loads(out.read_text())["trama-sim"]
    assert invoke("export", tmp_path / "missing", "--out", out).exit_code == 2
    assert json.loads(out.read_text())["trama-sim"]  # a failed export leaves the file as it was
