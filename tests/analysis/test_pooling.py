"""Which runs plots and tables pool: by config (label + the fields that differ), with one warning line per
thing pooling hides (duplicate seeds, a label split by config, runs of very different length)."""

from __future__ import annotations

import pandas as pd
import pytest
import run_factory as rf
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.analysis.runs_index import config_groups, differing_fields, find_runs, group_name
from trama_cli.cli.app import app


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def warnings_in(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("warning:")]


def curve(t_max: int = 100_000, level: float = 1.0) -> dict:
    ts, vs = rf.ramp(t_max)
    return {schema.TEST_RETURN_MEAN: (ts, [level * v for v in vs]), schema.TEST_WON_MEAN: (ts, vs)}


def test_runs_of_one_label_that_differ_in_config_are_separate_groups(tmp_path, capsys):
    root = tmp_path / "runs"
    rf.write_run(root, method="trama", seed=1, n_cl=4, run_id="a", metrics=curve())
    rf.write_run(root, method="trama", seed=2, n_cl=4, run_id="b", metrics=curve())
    rf.write_run(root, method="trama", seed=1, n_cl=6, run_id="c", metrics=curve(), config={"learner": {"lr": 1e-3}})
    runs = find_runs([root])
    assert differing_fields(runs) == ["learner.lr", "trama.n_cl"]  # in Config's order
    assert [group_name(r, runs) for r in runs] == ["trama lr=0.0005 n_cl=4", "trama lr=0.0005 n_cl=4",
                                                   "trama lr=0.001 n_cl=6"]  # 0.0005: Config's learner.lr
    groups = config_groups(runs)
    assert {k: [r.run_id for r in v] for k, v in groups.items()} == {
        ("surcomb4", "trama lr=0.0005 n_cl=4"): ["a", "b"], ("surcomb4", "trama lr=0.001 n_cl=6"): ["c"]}
    (line,) = warnings_in(capsys.readouterr().err)
    assert "differ in learner.lr, trama.n_cl" in line and "2 groups" in line


def test_an_unset_n_cl_is_the_papers_value_and_a_missing_field_its_default(tmp_path):
    root = tmp_path / "runs"
    rf.write_run(root, method="trama", seed=1, n_cl=None, run_id="a")  # surcomb4's paper n_cl: 4
    rf.write_run(root, method="trama", seed=2, n_cl=4, run_id="b", config={"learner": {"lr": 5e-4}})
    assert differing_fields(find_runs([root])) == []


def test_another_methods_config_section_does_not_split_a_methods_runs(tmp_path):
    """lagma.* means nothing to a TRAMA run (0281ae7 wrote its defaults, later commits null = auto): two TRAMA
    runs differing only there pool; two LAGMA runs differing there do not, nor do LAGMA runs in trama.* (LAGMA
    reads TRAMA's VQ-VAE settings)."""
    root = tmp_path / "runs"
    rf.write_run(root, method="trama", seed=1, n_cl=4, run_id="a", config={"lagma": {"n_codes": 256}})
    rf.write_run(root, method="trama", seed=2, n_cl=4, run_id="b", config={"lagma": {"n_codes": None}})
    assert differing_fields(find_runs([root])) == []
    other = tmp_path / "lagma"
    rf.write_run(other, method="lagma", seed=1, run_id="c", config={"lagma": {"n_codes": 256}, "trama": {"n_codes": 64}})
    rf.write_run(other, method="lagma", seed=2, run_id="d", config={"lagma": {"n_codes": 64}, "trama": {"n_codes": 32}})
    assert differing_fields(find_runs([other])) == ["trama.n_codes", "lagma.n_codes"]


def test_duplicate_seeds_warn_and_the_curve_says_what_it_pools(tmp_path):
    root = tmp_path / "runs"
    for run_id in ("x", "y", "z"):
        rf.write_run(root, method="trama", seed=0, n_cl=4, run_id=run_id, metrics=curve())
    res = invoke("plot", "learning-curves", root, "--out", tmp_path / "fig")
    assert res.exit_code == 0, res.output
    (line,) = warnings_in(res.output)
    assert "trama on surcomb4: 3 runs share seed 0 (x, y, z)" in line
    df = pd.read_csv(tmp_path / "fig" / "learning_curves.csv")
    assert set(df["n_runs"]) == {3}


def test_runs_of_very_different_length_warn(tmp_path):
    root = tmp_path / "runs"
    rf.write_run(root, method="qmix", seed=1, metrics=curve(t_max=100_000))
    rf.write_run(root, method="qmix", seed=2, metrics=curve(t_max=15_000))
    rf.write_run(root, method="vdn", seed=1, metrics=curve(t_max=100_000))
    rf.write_run(root, method="vdn", seed=2, metrics=curve(t_max=60_000))  # within 2x: no warning
    res = invoke("plot", "learning-curves", root, "--out", tmp_path / "fig")
    assert res.exit_code == 0, res.output
    (line,) = warnings_in(res.output)
    assert "qmix on surcomb4 pools runs of very different length (last t_env 15,000 to 100,000" in line
    df = pd.read_csv(tmp_path / "fig" / "learning_curves.csv")
    assert df.loc[df["label"] == "qmix", "t_env"].max() == 15_000  # what both runs reached


def test_prediction_accuracy_is_labelled_with_the_t_env_its_rows_come_from(tmp_path):
    root = tmp_path / "runs"
    for seed in (1, 2):
        rf.write_run(root, method="trama", seed=seed, n_cl=4, metrics=rf.trama_metrics(t_max=15_000, points=4))
    res = invoke("table", "prediction-accuracy", root, "--out", tmp_path / "t")  # default targets 1M, 3M, 5M
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "t").glob("prediction_accuracy_*.md")) == ["prediction_accuracy_15k.md"]
    md = (tmp_path / "t" / "prediction_accuracy_15k.md").read_text()
    assert "(t_env=15k)" in md and "1M" in md.split("nearest to ")[1]  # the target, said as the target
    assert "t_env=1M)" not in md


def test_ood_eval_pools_models_by_config(tmp_path, monkeypatch):
    import sys
    import types

    module = types.ModuleType("trama_cli.learn.evaluate")

    def evaluate_run(run_dir, task=None, episodes=32, seed=0, checkpoint="latest"):
        return rf.eval_rows(task, [1.0] * episodes, [1] * episodes).assign(seed=seed)

    module.evaluate_run = evaluate_run
    monkeypatch.setitem(sys.modules, "trama_cli.learn.evaluate", module)
    root = tmp_path / "runs"
    rf.write_run(root, method="qmix", seed=1)
    rf.write_run(root, method="qmix", seed=2, config={"learner": {"lr": 1e-3}})
    res = invoke("ood-eval", root, "--tasks", "ood1", "--episodes", 2, "--out", tmp_path / "ood", "--reps", 200)
    assert res.exit_code == 0, res.output
    assert set(pd.read_csv(tmp_path / "ood" / "ood_episodes.csv")["label"]) == {"qmix lr=0.0005", "qmix lr=0.001"}
    written = [tmp_path / "ood" / "ood_return.md", *root.rglob("ood_ood1.csv")]
    plain = tmp_path / "plain.txt"
    plain.write_text("plain")  # the mode open() gives a new file here (umask), as trama's other outputs have
    assert {p.stat().st_mode & 0o777 for p in written} == {plain.stat().st_mode & 0o777}
    table = pd.read_csv(tmp_path / "ood" / "ood_return.csv")
    assert set(table["column"]) >= {"qmix lr=0.0005", "qmix lr=0.001"}
    assert any("differ in learner.lr" in line for line in warnings_in(res.output))


@pytest.mark.parametrize("umask", [0o022, 0o027])
def test_analysis_outputs_get_the_mode_a_plain_file_gets(tmp_path, umask):
    import os

    from trama_cli.analysis.outputs import write_csv_atomic, write_text_atomic

    old = os.umask(umask)
    try:
        write_csv_atomic(tmp_path / "a.csv", pd.DataFrame({"x": [1]}))
        write_text_atomic(tmp_path / "b.md", "hi")
        (tmp_path / "plain.txt").write_text("plain")
    finally:
        os.umask(old)
    expected = 0o666 & ~umask  # what open() creates under this umask: 0644 / 0640
    assert (tmp_path / "plain.txt").stat().st_mode & 0o777 == expected
    assert (tmp_path / "a.csv").stat().st_mode & 0o777 == expected
    assert (tmp_path / "b.md").stat().st_mode & 0o777 == expected
