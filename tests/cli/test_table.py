"""`trama table KIND` on synthetic run folders and benchmark CSVs: CSV/Markdown/LaTeX with the statistic named."""


import pandas as pd
import pytest
import run_factory as rf
from typer.testing import CliRunner

from trama_cli.cli.app import app

TABLE_COLUMNS = ["table", "statistic", "row", "column", "mean", "spread", "n", "best", "note"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _cell(df, row, column):
    return df[(df["row"] == row) & (df["column"] == column)].iloc[0]


def test_ood_table_from_existing_eval_rows(tmp_path):
    root = tmp_path / "runs"
    for seed, (r_id, r_ood) in enumerate([(2.0, 1.0), (4.0, 1.0)], start=1):
        rf.write_run(root, method="qmix", seed=seed, eval_rows={
            "ood_surcomb4": rf.eval_rows("surcomb4", [r_id, r_id], [1, 0]),
            "ood_ood1": rf.eval_rows("ood1", [r_ood, r_ood], [0, 0]),
            "evaluate_latest": rf.eval_rows("surcomb4", [100.0], [1])})  # not matched by the default glob
        rf.write_run(root, method="trama", seed=seed, n_cl=4, eval_rows={
            "ood_surcomb4": rf.eval_rows("surcomb4", [5.0, 5.0], [1, 1], [0.9, 0.7]),
            "ood_ood1": rf.eval_rows("ood1", [0.5, 0.5], [0, 0], [0.4, 0.2])})
    out = tmp_path / "tables"
    res = invoke("table", "ood", root, "--out", out, "--tasks", "ood1,id", "--reps", 200)
    assert res.exit_code == 0, res.output
    ret = pd.read_csv(out / "ood_return.csv")
    assert list(ret.columns) == TABLE_COLUMNS
    assert ret["row"].drop_duplicates().tolist() == ["ood1", "ID (surcomb4)"]  # --tasks order
    c = _cell(ret, "ID (surcomb4)", "qmix")
    assert (c["mean"], c["spread"], c["n"]) == (3.0, 1.0, 2)
    assert bool(_cell(ret, "ID (surcomb4)", "trama")["best"]) and bool(_cell(ret, "ood1", "qmix")["best"])
    assert "mean ± std across 2 models" in (out / "ood_return.md").read_text()
    conf = pd.read_csv(out / "ood_confidence.csv")
    assert _cell(conf, "ood1", "trama share < 0.5")["mean"] == 1.0
    assert _cell(conf, "ID (surcomb4)", "trama confidence")["mean"] == pytest.approx(0.8)


def test_training_time_table_hours_and_fastest_marked(tmp_path):
    root = tmp_path / "runs"
    rf.write_run(root, method="qmix", seed=1, wall_s=3600, t_env=2_000_000)
    rf.write_run(root, method="qmix", seed=2, wall_s=3 * 3600, t_env=2_000_000)
    rf.write_run(root, method="trama", seed=1, wall_s=1800, t_env=2_000_000)
    res = invoke("table", "training-time", root, "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "t" / "training_time.csv")
    q = _cell(df, "surcomb4 (2M)", "qmix")
    assert (q["mean"], q["spread"]) == (2.0, 1.0)
    assert bool(_cell(df, "surcomb4 (2M)", "trama")["best"])  # fewer hours is better
    assert "wall time each run recorded" in (tmp_path / "t" / "training_time.tex").read_text()
    runs = pd.read_csv(tmp_path / "t" / "training_time_runs.csv")  # the runs behind each cell
    assert sorted(zip(runs["label"], runs["seed"], runs["hours"], strict=True)) == [
        ("qmix", 1, 1.0), ("qmix", 2, 3.0), ("trama", 1, 0.5)]
    assert runs.loc[runs["label"] == "trama", "env_steps_per_s"].item() == pytest.approx(2_000_000 / 1800)


def test_training_time_of_an_interrupted_run_comes_from_its_metrics(tmp_path):
    """Stopped before its first checkpoint, a run's run.json still says 0 s; its metrics rows say more."""
    root = tmp_path / "runs"
    ts = [0, 5_000, 15_000]
    rf.write_run(root, method="qmix", seed=1, wall_s=7200, t_env=15_000)
    interrupted = rf.write_run(root, method="qmix", seed=2, wall_s=0, t_env=0,
                               metrics={"test/return_mean": (ts, [0.0, 0.1, 0.2])})
    metrics = pd.read_csv(interrupted / "metrics.csv")
    metrics["wall_s"] = [0.0, 1800.0, 3600.0]  # the clock of each logged row
    metrics.to_csv(interrupted / "metrics.csv", index=False)
    rf.write_run(root, method="vdn", seed=1, wall_s=0, t_env=0)  # nothing recorded at all
    res = invoke("table", "training-time", root, "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "t" / "training_time.csv")
    q = _cell(df, "surcomb4 (15k)", "qmix")
    assert (q["mean"], q["n"]) == (1.5, 2)  # (2 h + 1 h) / 2, not (2 h + 0 h) / 2
    assert "vdn" not in set(df["column"])
    assert "recorded no training time" in res.output and "vdn" in res.output


def test_prediction_accuracy_table(tmp_path):
    root = tmp_path / "runs"
    for seed in (1, 2):
        rf.write_run(root, method="trama", seed=seed, n_cl=4, metrics=rf.trama_metrics(level=0.3 * seed))
    res = invoke("table", "prediction-accuracy", root, "--out", tmp_path / "t", "--t-env", "100k")
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "t" / "prediction_accuracy_100k.csv")
    assert list(df.columns) == TABLE_COLUMNS
    # t_episode 30 at the end: min(1, level + 0.3 + 0.1) for levels 0.3, 0.6 -> 0.7, 1.0
    c = _cell(df, "surcomb4", "t_episode=30")
    assert c["mean"] == pytest.approx(0.85) and c["spread"] == pytest.approx(0.15)
    assert not (tmp_path / "t" / "prediction_accuracy.png").exists()  # tables only; `plot` makes the heatmap


def test_computational_costs_from_benchmark_csv(tmp_path):
    bench = tmp_path / "bench.csv"
    bench.write_text(
        "benchmark,case,metric,value,unit\n"
        "trama_costs,clustering M=5000,time_per_call,0.20,s\n"
        "trama_costs,clustering M=5000,time_per_call,0.30,s\n"
        "trama_costs,classifier,time_per_call,1.5,s\n"
    )
    res = invoke("table", "computational-costs", bench, "--out", tmp_path / "t")
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "t" / "computational_costs.csv")
    c = _cell(df, "trama_costs / clustering M=5000", "time_per_call [s]")
    assert c["mean"] == pytest.approx(0.25) and c["spread"] == pytest.approx(0.05) and c["n"] == 2
    assert "1.5000" in (tmp_path / "t" / "computational_costs.md").read_text()


@pytest.mark.parametrize(
    ("args", "fragment"),
    [(("bogus", "{runs}"), "unknown table kind 'bogus'"), ((), "trama table KIND"), (("ood",), "no run folders given"),
     (("ood", "{runs}"), "no eval/ood_*.csv rows"), (("prediction-accuracy", "{runs}"), "no TRAMA runs"),
     (("computational-costs", "{bad_csv}"), "lacks columns"), (("ood", "{runs}", "--tasks", "ood0"), "unknown task")],
)
def test_bad_input_one_line_exit_2(tmp_path, monkeypatch, args, fragment):
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")  # no ./runs to fall back on
    runs = tmp_path / "runs"
    rf.write_run(runs, method="qmix")
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("a,b\n1,2\n")
    out = tmp_path / "out"
    res = invoke("table", *[a.format(runs=runs, bad_csv=bad_csv) for a in args], "--out", out)
    assert res.exit_code == 2
    assert fragment in res.output and res.output.strip().count("\n") == 0
    assert not out.exists()
