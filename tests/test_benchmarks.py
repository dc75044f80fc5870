"""The benchmarks' reference implementations compute what they are compared against."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from trama_cli.nets.agent import IndexedExtra, RNNAgent

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import train_throughput  # noqa: E402


def test_the_grucell_loop_reference_is_the_same_agent():
    """QMIX's update is reported as a ratio to a GRUCell loop; both must be the same function, with or
    without a method's extra input."""
    torch.manual_seed(0)
    loop = train_throughput.GRUCellLoopAgent(10 + 3, n_actions=4, hidden_dim=8)
    plain = RNNAgent(10 + 3, n_actions=4, hidden_dim=8)
    plain.load_state_dict({k: v for k, v in loop.state_dict().items() if not k.startswith("cell.")})
    x, h0 = torch.randn(2, 6, 3, 10), torch.randn(2, 3, 8)
    k = torch.randint(0, 2, (2, 6, 3))
    steps = torch.full((2,), 6)  # every step needed; passed as the learner passes it
    for extra in (torch.randn(2, 6, 3, 3), IndexedExtra(torch.randn(2, 3), k)):
        q_loop, h_loop = loop.unroll(x, h0, "auto", extra, steps)
        q, h = plain.unroll(x, h0, "auto", extra, steps)
        torch.testing.assert_close(q_loop, q)
        torch.testing.assert_close(h_loop, h)


def test_clustering_quality_from_runs_reports_the_rounds_each_run_logged(tmp_path, capsys):
    import clustering_quality
    import pytest
    import run_factory as rf

    from trama_cli import schema

    ts = [100_000, 130_000, 160_000]
    rounds = {schema.CLUSTER_ACCEPTED: (ts, [1, 0, 1]), schema.CLUSTER_CODES_IN_USE: (ts, [117, 136, 149]),
              schema.CLUSTER_ARI: (ts, [0.38, 0.35, 0.34]), schema.CLUSTER_NMI: (ts, [0.43, 0.40, 0.39]),
              schema.CLUSTER_SILHOUETTE: (ts, [0.4, 0.39, 0.38]), schema.TEST_RETURN_MEAN: ([0, 150_000], [0, 1])}
    kept = {schema.CLUSTER_PRESERVED: (ts[1:], [0.95, 0.93])}
    released = rf.write_run(tmp_path, method="trama", seed=0, label="trama-released", metrics={**rounds, **kept})
    (released / "config.yaml").write_text((released / "config.yaml").read_text() + "preset: released\n")
    paper = rf.write_run(tmp_path, method="trama", seed=0, label="trama-paper", metrics=rounds)
    clustering_quality.main(["--from-runs", str(released), str(paper), "--clusterings", "2",
                             "--out", str(tmp_path / "out")])
    lines = (tmp_path / "out" / "clustering_quality.csv").read_text().splitlines()
    assert lines[0].startswith("preset,round,t_env,episode,wall_s,accepted,codes_in_use,ari,nmi,labels_kept")
    rows = [line.split(",") for line in lines[1:]]
    assert [(r[0], r[1], r[2]) for r in rows] == [("released", "1", "100000"), ("released", "2", "130000"),
                                                  ("paper", "1", "100000"), ("paper", "2", "130000")]
    assert rows[1][5] == "0.0" and float(rows[1][6]) == 136 and float(rows[1][9]) == pytest.approx(0.95)
    assert rows[2][9] == "nan"  # a first round keeps no labels from an earlier one
    assert "| released | 2 | 130000 | no | 136 | 0.350 |" in (tmp_path / "out" / "summary.md").read_text()

    qmix = rf.write_run(tmp_path, method="qmix", seed=0, metrics=rounds)
    with pytest.raises(SystemExit, match="is a qmix run; pass TRAMA runs"):
        clustering_quality.main(["--from-runs", str(qmix)])
    capsys.readouterr()


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory) -> Path:
    """A tiny TRAMA run that clustered (its latest checkpoint holds the buffer) and a tiny QMIX run."""
    from typer.testing import CliRunner

    from trama_cli.cli.app import app

    root = tmp_path_factory.mktemp("runs")
    small = ["--set", "test.episodes=2", "--set", "learner.batch_size_episodes=4", "--set", "buffer.capacity_episodes=12",
             "--set", "trama.n_codes=32", "--set", "trama.cluster_start_t_env=0", "--set", "trama.cluster_min_samples=8",
             "--set", "trama.classifier_epochs=5", "--set", "test.interval_steps=100000"]
    threads = torch.get_num_threads()  # module fixtures run before the per-test thread fixture
    torch.set_num_threads(1)
    for method in ("trama", "qmix"):
        result = CliRunner().invoke(app, ["train", "surcomb3", "--method", method, "--t-max", "300", "--batch-envs", "4",
                                          "--runs-dir", str(root), *small])
        assert result.exit_code == 0, result.output
    torch.set_num_threads(threads)
    return root / "surcomb3"


def test_classifier_inputs_compares_both_modes_on_a_runs_buffer(tiny_runs, tmp_path, capsys):
    import classifier_inputs

    # Classes a unit apart far from the origin: raw inputs saturate f_psi's ReLUs, standardised ones do not.
    g = torch.Generator().manual_seed(0)
    y = torch.randint(4, (640,), generator=g)
    x = torch.tensor([[0.0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1]])[y] + 0.1 * torch.randn(640, 4, generator=g)
    rows = classifier_inputs.compare(x + 100, y, 4, {"classifier_batch_size": 32}, seeds=1)
    accuracy = {r["inputs"]: r["accuracy"] for r in rows}
    assert accuracy["standardised"] == 1.0 and accuracy["raw"] < 0.5

    run = tiny_runs / "trama" / "trama_seed0"
    embeddings, cfg, t_env = classifier_inputs.run_embeddings(run)
    latest = run / "checkpoints" / str(t_env)
    stored = int(torch.load(latest / "buffer.pt", weights_only=True)["size"])
    assert t_env >= 300 and stored >= 8  # the latest checkpoint, and every episode its buffer holds
    assert embeddings.shape == (stored, cfg["trama"]["latent_dim"])
    classifier_inputs.main([str(run), "--seeds", "2", "--out", str(tmp_path / "out")])
    frame = (tmp_path / "out" / "classifier_inputs.csv").read_text().splitlines()
    assert frame[0] == "run,t_env,embedding,n,inputs,seed,accuracy,train_loss,fit_s" and len(frame) == 1 + 2 * 2
    assert "| trama_seed0 |" in (tmp_path / "out" / "summary.md").read_text()
    with pytest.raises(SystemExit, match="is a qmix run"):
        classifier_inputs.main([str(tiny_runs / "qmix" / "qmix_seed0")])
    capsys.readouterr()


def test_cluster_factors_scores_the_stored_classes_against_each_partition(tiny_runs, tmp_path, capsys):
    import cluster_factors
    import numpy as np

    assert list(cluster_factors.quartiles(np.arange(8.0))) == [0, 0, 1, 1, 2, 2, 3, 3]
    run = tiny_runs / "trama" / "trama_seed0"
    scores, classes = cluster_factors.run_factors(run)
    assert [(s["labels"], s["against"]) for s in scores] == [
        (labels, against) for labels in ("last clustering", "K-means now")
        for against in ("unit combination", "length quartile", "return quartile")]
    assert all(-1.0 <= s["ari"] <= 1.0 and 0.0 <= s["nmi"] <= 1.0 for s in scores)
    latest = max((p for p in (run / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    buffer = torch.load(latest / "buffer.pt", weights_only=True)
    labelled = int((buffer["tensors"]["field.label"][: int(buffer["size"])] >= 0).sum())
    assert labelled > 0 and sum(c["episodes"] for c in classes) == labelled  # every labelled episode, once
    assert all(0.0 < c["top_combination_share"] <= 1.0 for c in classes)
    cluster_factors.main([str(run), "--out", str(tmp_path / "out")])
    assert "| trama_seed0 | last clustering |" in (tmp_path / "out" / "summary.md").read_text()
    capsys.readouterr()


def test_class_input_ablation_measures_return_gaps_and_action_changes(tiny_runs, tmp_path, monkeypatch, capsys):
    import class_input_ablation as cia
    import pandas as pd
    from typer.testing import CliRunner

    from trama_cli.analysis.runs_index import find_runs
    from trama_cli.cli.app import app

    run = tiny_runs / "trama" / "trama_seed0"
    res = CliRunner().invoke(app, ["ood-eval", str(run), "--tasks", "id,ood1", "--episodes", "3", "--class-input",
                                   "predicted,random", "--out", str(tmp_path / "ood"), "--reps", "200"])
    assert res.exit_code == 0, res.output
    gaps = cia.return_gaps(find_runs([run]), ["id", "ood1"])
    rows = pd.read_csv(run / "eval" / "ood_ood1.csv"), pd.read_csv(run / "eval" / "class-random_ood_ood1.csv")
    ood1 = gaps[gaps["task"] == "ood1"].iloc[0]
    assert len(gaps) == 2 and ood1["gap"] == pytest.approx(rows[0]["return"].mean() - rows[1]["return"].mean())
    assert cia.bootstrap_mean_gap(gaps, reps=200)[0] == pytest.approx(gaps["gap"].mean())

    # A Q-network blind to its class input changes no action; one dominated by it changes many.
    real_load = cia.load_policy

    def class_columns_scaled(by):
        def load(*args, **kwargs):
            policy = real_load(*args, **kwargs)
            extra = policy.method.extra_dim
            with torch.no_grad():
                policy.agent.fc1.weight[:, -extra:] *= by
            return policy
        return load

    monkeypatch.setattr(cia, "load_policy", class_columns_scaled(0.0))
    blind = cia.action_changes(run, "surcomb3", episodes=4, seed=0)
    assert blind["changed_mean"] == 0.0 and blind["replayed"] >= 0.99 and blind["agent_steps"] > 0
    monkeypatch.setattr(cia, "load_policy", class_columns_scaled(1000.0))
    assert cia.action_changes(run, "surcomb3", episodes=4, seed=0)["changed_max"] > 0.2
    monkeypatch.setattr(cia, "load_policy", real_load)
    cia.main([str(run), "--tasks", "id,ood1", "--episodes", "2", "--reps", "200", "--out", str(tmp_path / "out")])
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| trama | 1 |" in summary and "| surcomb3 |" in summary
    assert "| - (no CI: 1 model) |" in summary  # one model: no CI
    # The tables rebuild from the CSVs alone, under the command that measured them.
    cia.main(["--from-csv", str(tmp_path / "out"), "--reps", "200"])
    rebuilt = (tmp_path / "out" / "summary.md").read_text()
    assert rebuilt.splitlines()[0] == summary.splitlines()[0] and "Tables rebuilt from its CSVs" in rebuilt
    assert rebuilt.split("Tables rebuilt")[1].split("\n\n", 1)[1] == summary.split("\n\n", 1)[1]
    with pytest.raises(SystemExit, match="no return_gaps.csv"):
        cia.main(["--from-csv", str(tmp_path / "nowhere")])
    with pytest.raises(SystemExit, match="no TRAMA runs"):
        cia.main([str(tiny_runs / "qmix" / "qmix_seed0")])
    capsys.readouterr()


def test_train_ab_names_both_sides_commands_and_refuses_an_unknown_commit():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "train_ab.py"
    dry = subprocess.run([sys.executable, str(script), "HEAD", "--dry-run", "--t-max", "1234"], capture_output=True, text=True)
    assert dry.returncode == 0
    warm, *lines = dry.stdout.splitlines()
    # first an untimed run per side that builds what it compiles (the simulator's graphs), then the timed ones
    assert warm.startswith("TRAMA_SIM_COMPILE=1 ") and "--t-max 2000 --threads 1" in warm
    assert len(lines) == 2 and all("--t-max 1234 --threads 1" in line for line in lines)
    assert "trama.cluster_start_t_env=10000" in lines[1]
    cold = subprocess.run([sys.executable, str(script), "HEAD", "--dry-run", "--no-warm-up"], capture_output=True,
                          text=True)
    assert len(cold.stdout.splitlines()) == 2 and "TRAMA_SIM_COMPILE" not in cold.stdout
    bad = subprocess.run([sys.executable, str(script), "no-such-ref"], capture_output=True, text=True)
    assert bad.returncode == 2 and "is not a commit" in bad.stderr


def test_update_profile_counts_matrix_product_flops_and_groups_ops():
    """The update profile's GEMM rate and floor rest on these: FLOPs from the recorded shapes of each kind of
    product, and every op's time in exactly one group."""
    import update_profile as up

    assert up.gemm_flops("aten::mm", [[160, 64], [64, 192]]) == 2 * 160 * 64 * 192
    assert up.gemm_flops("aten::addmm", [[192], [7000, 108], [108, 64], [], []]) == 2 * 7000 * 108 * 64
    assert up.gemm_flops("aten::bmm", [[4, 1300, 64], [4, 64, 8]]) == 2 * 4 * 1300 * 64 * 8
    assert up.gemm_flops("mkldnn::_linear_pointwise", [[7168, 64], [192, 64], [], [], [], []]) == 2 * 7168 * 64 * 192
    assert up.gemm_flops("mkldnn::_linear_pointwise", [[192, 7168], [64, 7168], [], [], [], []]) == 2 * 7168 * 64 * 192
    assert up.group_of("mkldnn::_linear_pointwise") == "matmul"
    assert up.gemm_flops("aten::mm", [[], []]) == 0  # shapes not recorded: no FLOPs guessed
    assert up.gemm_flops("aten::add", [[3, 4], [3, 4]]) == 0
    events = [("aten::mm", 100.0, 2, [[10, 20], [20, 30]]), ("trama_gru::forward_packed", 50.0, 1, []),
              ("aten::_scaled_dot_product_flash_attention_for_cpu", 30.0, 1, []), ("aten::copy_", 20.0, 5, [])]
    us, flops = up.shares(events)
    assert us == {"matmul": 100.0, "attention": 30.0, "gru_kernel": 50.0, "other": 20.0}
    assert flops == 2 * (2 * 10 * 20 * 30)


def test_update_profile_measures_a_real_update(capsys):
    """One QPLEX update profiled end to end: the shares add up to one and the GEMM floor is above 1."""
    import update_profile as up

    up.profile_method("qplex", updates=1)
    rows = {line.split(",")[2]: float(line.split(",")[3]) for line in capsys.readouterr().out.splitlines()}
    shares = [rows[f"share_{g}"] for g in up.GROUPS]
    assert abs(sum(shares) - 1) < 1e-3 and rows["share_matmul"] > 0.2 and rows["share_attention"] == 0  # printed to 4 digits
    assert rows["gemm_floor"] == pytest.approx(1 / rows["share_matmul"], rel=2e-3) and rows["gemm_floor"] > 1


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch without oneDNN")
def test_update_profile_compares_the_two_matmul_libraries_on_the_same_learner(capsys):
    """--compare-matmuls: both libraries timed on the same batches; the printed ratio is aten's over oneDNN's."""
    import update_profile as up

    medians = up.compare_matmuls("qmix", rounds=1, updates=1)
    rows = {line.split(",")[2]: float(line.split(",")[3]) for line in capsys.readouterr().out.splitlines()}
    assert medians["aten"] > 0 and medians["onednn"] > 0
    assert rows["onednn_speedup"] == pytest.approx(medians["aten"] / medians["onednn"], rel=1e-3)


def test_train_ab_trama_clusters_several_times_within_its_30k_steps():
    """The A/B's TRAMA run must pay for K-means, f_psi and pi_zeta's cross-entropy: with the defaults (1,000
    sequences, every 500 episodes) a 30k-step run would never cluster."""
    import train_ab

    from trama_cli.learn.loop import clustering_due
    from trama_cli.trama.config import TramaConfig

    sets = dict(arg.removeprefix("trama.").split("=") for arg in train_ab.EXTRA["trama"] if arg != "--set")

    def clusterings(tc: TramaConfig, t_max: int = 30_000, steps_per_episode: int = 46, envs: int = 8) -> int:
        t_env = episode = last = done = 0
        while t_env < t_max:
            t_env, episode = t_env + envs * steps_per_episode, episode + envs
            if clustering_due(tc, episodes_since_clustering=episode - last, t_env_since_clustering=0, t_env=t_env,
                              n_sequences=episode, ever_clustered=done > 0):
                done, last = done + 1, episode
        return done

    assert clusterings(TramaConfig(**{k: int(v) for k, v in sets.items()})) >= 3
    assert clusterings(TramaConfig()) == 0
