"""`trama cluster` in-process on a tiny TRAMA run of the simulator."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score
from typer.testing import CliRunner

from trama_cli.analysis.cluster_report import ASSIGNMENT_COLUMNS
from trama_cli.cli.app import app

TINY = [
    "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=4", "--set", "buffer.capacity_episodes=32",
    "--set", "checkpoint.interval_steps=100000", "--set", "test.interval_steps=100000", "--set", "log.interval_steps=100",
    "--set", "trama.cluster_start_t_env=0", "--set", "trama.cluster_min_samples=8", "--set", "trama.n_codes=64",
    "--set", "trama.cluster_interval_episodes=4", "--set", "trama.classifier_epochs=20",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    threads = torch.get_num_threads()  # module fixtures run before any per-test thread fixture
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    for method in ("trama", "qmix"):
        result = CliRunner().invoke(app, ["train", "surcomb3", "--method", method, "--t-max", "300", "--batch-envs", "4",
                                          "--runs-dir", str(root), *(TINY if method == "trama" else TINY[:12])])
        assert result.exit_code == 0, result.output
    yield root
    torch.set_num_threads(threads)


def _trama(root: Path) -> Path:
    return root / "surcomb3" / "trama" / "trama_seed0"


def test_cluster_writes_assignments_centroids_summary_and_figure(runs):
    run = _trama(runs)
    result = CliRunner().invoke(app, ["cluster", str(run), "--episodes", "12"])
    assert result.exit_code == 0, result.output
    folders = [p for p in (run / "clusters").iterdir() if not p.name.startswith(".")]
    assert len(folders) == 1
    out = folders[0]
    frame = pd.read_csv(out / "assignments.csv")
    assert list(frame.columns) == ASSIGNMENT_COLUMNS and len(frame) == 12
    summary = json.loads((out / "summary.json").read_text())
    # Trained centroids are reused at the run's n_cl (surcomb3: 4), so classes keep their training meaning.
    assert summary["init"] == "trained_centroids" and summary["n_cl"] == 4
    assert summary["ari"] == pytest.approx(adjusted_rand_score(frame["task_id"], frame["label"]))
    assert summary["nmi"] == pytest.approx(normalized_mutual_info_score(frame["task_id"], frame["label"]))
    assert summary["prediction_agreement"] == pytest.approx((frame["label"] == frame["pred_majority_class"]).mean())
    assert frame["label"].between(0, 3).all() and frame["pred_majority_class"].between(0, 3).all()
    assert set(frame["task_label"]) <= {"3s2z|surrounded", "2c3z|surrounded", "2c3s|surrounded"}
    centroids = pd.read_csv(out / "centroids.csv")
    assert list(centroids.columns) == ["class", "c0", "c1", "c2", "c3"] and len(centroids) == 4
    assert (out / "embedding.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_embedding_draws_what_cluster_wrote(runs, tmp_path):
    """The chain train -> cluster -> plot embedding on a real run, checked against cluster's own files."""
    from matplotlib.image import imread
    from sklearn.decomposition import PCA

    from trama_cli import schema

    run = _trama(runs)
    result = CliRunner().invoke(app, ["cluster", str(run), "--episodes", "9", "--seed", "5"])
    assert result.exit_code == 0, result.output
    (out,) = (run / "clusters").glob("[0-9]*_ep9_k4_seed5")
    assert list(json.loads((out / "summary.json").read_text())) == schema.CLUSTER_SUMMARY_KEYS
    assignments = pd.read_csv(out / "assignments.csv")
    latents, codebook = pd.read_csv(out / "latents.csv"), pd.read_csv(out / "codebook.csv")
    xs = ["x0", "x1", "x2", "x3"]  # the VQ-VAE latent size d = 4 of the centroids above
    assert list(latents.columns) == ["episode", "t", *xs] and list(codebook.columns) == ["code", *xs]
    assert len(codebook) == 64  # trama.n_codes=64
    # One latent per valid state: t = 0..length of each episode (the final state included).
    for row in assignments.itertuples():
        assert sorted(latents.loc[latents["episode"] == row.episode, "t"]) == list(range(row.length + 1))

    result = CliRunner().invoke(app, ["plot", "embedding", str(run)])  # the newest cluster output of the run
    assert result.exit_code == 0, result.output
    img = imread(run / "figures" / "embedding.png")
    assert float(img[..., :3].std()) > 0.01
    frame = pd.read_csv(run / "figures" / "embedding.csv")
    assert list(frame.columns) == ["kind", "episode", "t", "label", "pc1", "pc2", "task_id", "task_label"]
    states, codes = frame[frame["kind"] == "state"], frame[frame["kind"] == "codebook"]
    assert len(states) == (assignments["length"] + 1).sum() and len(codes) == 64
    by_episode = assignments.set_index("episode")
    assert states["label"].tolist() == by_episode.loc[states["episode"], "label"].tolist()
    # The paper's view: one PCA fitted on the states' latents together with the codebook vectors.
    pca = PCA(n_components=2, random_state=0).fit(pd.concat([latents[xs], codebook[xs]]).to_numpy())
    assert states[["pc1", "pc2"]].to_numpy() == pytest.approx(pca.transform(latents[xs].to_numpy()), abs=1e-6)
    assert codes[["pc1", "pc2"]].to_numpy() == pytest.approx(pca.transform(codebook[xs].to_numpy()), abs=1e-6)
    # Given the folder itself, with --pdf and --out.
    result = CliRunner().invoke(app, ["plot", "embedding", str(out), "--pdf", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "embedding.pdf").read_bytes()[:4] == b"%PDF"
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "embedding.csv"), frame)


def test_cluster_with_other_n_cl_is_fresh_and_deterministic(runs):
    run = _trama(runs)
    frames = []
    for _ in range(2):
        result = CliRunner().invoke(app, ["cluster", str(run), "--episodes", "10", "--n-cl", "3", "--seed", "1"])
        assert result.exit_code == 0, result.output
        # named by the resolved checkpoint step, so "latest" keeps meaning the same folder later
        (out,) = (run / "clusters").glob("[0-9]*_ep10_k3_seed1")
        assert json.loads((out / "summary.json").read_text())["init"] == "kmeans++"
        frames.append(pd.read_csv(out / "assignments.csv"))
    pd.testing.assert_frame_equal(frames[0], frames[1])
    assert frames[0]["label"].nunique() <= 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["cluster", "{missing}"], "is not a run folder"),
        (["cluster", "{qmix}"], "needs a run trained with --method trama"),
        (["cluster", "{trama}", "--episodes", "3", "--n-cl", "3"], "must exceed the number of classes"),
        (["cluster", "{trama}", "--n-cl", "1"], "--n-cl must be an integer >= 2"),
        (["cluster", "{trama}", "--n-cl", "auto"], "give `trama cluster` a number K >= 2"),
        (["cluster", "{trama}", "--checkpoint", "12345"], "not found"),
        (["evaluate", "{trama}", "--class-input", "zero"], "--class-input: unknown mode 'zero'"),
        (["evaluate", "{qmix}", "--class-input", "random"], "applies to TRAMA runs only; this run is qmix"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(runs, tmp_path, args, message):
    paths = {"missing": str(tmp_path / "nope"), "qmix": str(runs / "surcomb3" / "qmix" / "qmix_seed0"),
             "trama": str(_trama(runs))}
    before = sorted(p.name for p in (_trama(runs) / "clusters").iterdir()) if (_trama(runs) / "clusters").exists() else []
    result = CliRunner().invoke(app, [a.format(**paths) for a in args])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0]
    after = sorted(p.name for p in (_trama(runs) / "clusters").iterdir()) if (_trama(runs) / "clusters").exists() else []
    assert after == before


def test_evaluate_fills_the_trama_columns(runs):
    run = _trama(runs)
    result = CliRunner().invoke(app, ["evaluate", str(run), "--episodes", "4"])
    assert result.exit_code == 0, result.output
    (out,) = (run / "eval").glob("latest_*.csv")
    frame = pd.read_csv(out)
    assert frame["pred_majority_class"].between(0, 3).all()
    # the majority's share of (agent, step) predictions: at least 1/n_cl, at most 1
    assert frame["pred_confidence"].between(0.25, 1.0).all()


def test_evaluate_with_a_random_class_input_writes_its_own_rows(runs):
    run = _trama(runs)
    result = CliRunner().invoke(app, ["evaluate", str(run), "--episodes", "4", "--class-input", "random"])
    assert result.exit_code == 0, result.output
    out = run / "eval" / "class-random_latest_surcomb3_seed0.csv"
    assert str(out) in result.output.replace("\n", "")
    frame = pd.read_csv(out)
    assert len(frame) == 4 and (frame["class_input"] == "random").all()
    assert frame["pred_confidence"].between(0.25, 1.0).all()  # still pi_zeta's own predictions

