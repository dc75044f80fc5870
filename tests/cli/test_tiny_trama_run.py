"""Real tiny TRAMA runs whose clustering starts early (the README's --set fields): what `train` prints at
the start, `plot clustering` on runs that clustered once or several times, `trama cluster` on a checkpoint
taken before the first clustering."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.cli.app import app

SMALL = [
    "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=4", "--set", "buffer.capacity_episodes=32",
    "--set", "test.interval_steps=100000", "--set", "log.interval_steps=100", "--set", "trama.n_codes=64",
    "--set", "trama.classifier_epochs=20", "--set", "trama.cluster_min_samples=8",
    "--set", "checkpoint.interval_steps=150", "--set", "checkpoint.keep_last=10",
]
# "once" clusters at its first chance from t_env 300 and not again; "often" from the start, every 4 episodes.
ONCE = ["--set", "trama.cluster_start_t_env=300", "--set", "trama.cluster_interval_episodes=100000"]
OFTEN = ["--set", "trama.cluster_start_t_env=0", "--set", "trama.cluster_interval_episodes=4"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    threads = torch.get_num_threads()  # module fixtures run before the per-test thread fixture
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    outputs = {}
    for name, extra in (("once", ONCE), ("often", OFTEN)):
        res = invoke("train", "surcomb3", "--t-max", 600, "--batch-envs", 4, "--runs-dir", root, "--name", name,
                     *SMALL, *extra)
        assert res.exit_code == 0, res.output
        outputs[name] = res.output
    yield root, outputs
    torch.set_num_threads(threads)


def _run(root: Path, name: str) -> Path:
    return root / "surcomb3" / "trama" / name


def _cluster_steps(run: Path, key: str) -> list[int]:
    m = pd.read_csv(run / "metrics.csv")
    return sorted(m.loc[m["key"] == key, "t_env"].astype(int))


def test_train_prints_the_run_folder_and_a_config_line_first(runs):
    root, outputs = runs
    lines = outputs["once"].splitlines()
    assert lines[0] == f"run folder {_run(root, 'once')}"
    # surcomb3's paper n_cl is 4 (the paper's hyperparameter table); the rest are the options given.
    assert lines[1] == "surcomb3 | trama | qplex mixer, n_cl 4 | seed 0 | t_max 600 | batch_envs 4 | backend sim"


def test_the_fixture_runs_cluster_as_configured(runs):
    root, _ = runs
    once, often = _run(root, "once"), _run(root, "often")
    assert len(_cluster_steps(once, schema.CLUSTER_CLASSIFIER_LOSS)) == 1
    assert _cluster_steps(once, schema.CLUSTER_CLASSIFIER_LOSS)[0] >= 300
    assert _cluster_steps(once, schema.CLUSTER_PRESERVED) == []
    assert len(_cluster_steps(often, schema.CLUSTER_PRESERVED)) >= 1


def test_plot_clustering_on_a_run_that_clustered_once(runs, tmp_path):
    root, _ = runs
    res = invoke("plot", "clustering", _run(root, "once"), "--out", tmp_path)
    assert res.exit_code == 0, res.output
    assert "clustered only once" in res.output and "no preserved-label panel" in res.output
    df = pd.read_csv(tmp_path / "clustering.csv")
    assert set(df["key"]) == {schema.CLUSTER_CLASSIFIER_LOSS, schema.CLUSTER_ARI}
    assert (tmp_path / "clustering.png").stat().st_size > 1000
    # The ARI panel is the run's own ARI against the true unit combinations at its one clustering.
    ari = df[df["key"] == schema.CLUSTER_ARI]
    m = pd.read_csv(_run(root, "once") / "metrics.csv")
    logged = m[m["key"] == schema.CLUSTER_ARI]
    assert len(ari) == len(logged) == 1
    assert (int(ari["t_env"].iloc[0]), ari["mean"].iloc[0]) == (int(logged["t_env"].iloc[0]),
                                                                 pytest.approx(logged["value"].iloc[0]))


def test_plot_clustering_on_both_runs_keeps_each_what_it_logged(runs, tmp_path):
    root, _ = runs
    res = invoke("plot", "clustering", root, "--out", tmp_path)
    assert res.exit_code == 0, res.output
    df = pd.read_csv(tmp_path / "clustering.csv")
    # The runs differ in their clustering settings: two groups, never pooled as seeds of one.
    assert "differ in trama.cluster_interval_episodes, trama.cluster_start_t_env" in res.output
    often = "trama cluster_interval_episodes=4 cluster_start_t_env=0"
    once = "trama cluster_interval_episodes=100000 cluster_start_t_env=300"
    assert set(df.loc[df["key"] == schema.CLUSTER_PRESERVED, "label"]) == {often}
    assert set(df.loc[df["key"] == schema.CLUSTER_CLASSIFIER_LOSS, "label"]) == {often, once}
    last = df[(df["key"] == schema.CLUSTER_PRESERVED)].iloc[-1]
    m = pd.read_csv(_run(root, "often") / "metrics.csv")
    logged = m[m["key"] == schema.CLUSTER_PRESERVED].iloc[-1]
    assert (int(last["t_env"]), last["mean"]) == (int(logged["t_env"]), pytest.approx(logged["value"]))


def test_cluster_warns_on_a_checkpoint_from_before_the_first_clustering(runs):
    root, _ = runs
    run = _run(root, "once")
    first_clustering = _cluster_steps(run, schema.CLUSTER_CLASSIFIER_LOSS)[0]
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    early = steps[0]
    assert early < first_clustering  # checkpoint.interval_steps=150 < trama.cluster_start_t_env=300

    res = invoke("cluster", run, "--checkpoint", early, "--episodes", 6, "--n-cl", 2)
    assert res.exit_code == 0, res.output
    warnings = [line for line in res.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "had not clustered by this checkpoint" in warnings[0]
    assert "trama.cluster_start_t_env=300" in warnings[0]
    (out,) = (run / "clusters").glob(f"{early}_ep6_k2_seed0")
    assert (pd.read_csv(out / "assignments.csv")["classifier_label"] == -1).all()

    res = invoke("cluster", run, "--episodes", 6, "--n-cl", 2)  # latest: after the clustering
    assert res.exit_code == 0, res.output
    assert "warning:" not in res.output
