"""`trama train` / `trama evaluate` in-process on the embedded simulator with a tiny configuration."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from trama_cli.cli.app import app
from trama_cli.config import Config, load_config_yaml
from trama_cli.runs import read_metrics

TINY = [
    "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2", "--set", "buffer.capacity_episodes=16",
    "--set", "checkpoint.interval_steps=100", "--set", "test.interval_steps=150", "--set", "log.interval_steps=100",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    runs = tmp_path_factory.mktemp("runs")
    result = CliRunner().invoke(
        app, ["train", "surcomb4", "--method", "qplex", "--t-max", "200", "--batch-envs", "2", "--seed", "3",
              "--runs-dir", str(runs), *TINY],
    )
    assert result.exit_code == 0, result.output
    return runs / "surcomb4" / "qplex" / "qplex_seed3"


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")}


def test_train_creates_the_run_folder(trained):
    for name in ("config.yaml", "run.json", "metrics.csv", "checkpoints/best/state.pt"):
        assert (trained / name).exists(), name
    from trama_cli.nets import linear
    from trama_cli.nets.gru_sequence import kernel_available

    info = json.loads((trained / "run.json").read_text())
    assert info["gru_kernel"] == ("cpp" if kernel_available() else "aten")  # what ran under learner.gru_kernel=auto
    assert info["cpu_matmul"] == linear.resolved("auto")  # learner.cpu_matmul=auto, as resolved on this machine
    assert info["torch_threads"] == 1  # tests pin one thread (conftest)
    cfg = load_config_yaml((trained / "config.yaml").read_text())
    d = Config()  # the defaults, then by hand what the command line and TINY ask for
    expected = replace(
        d, task="surcomb4", method="qplex", seed=3, t_max=200, batch_envs=2,
        explore=replace(d.explore, epsilon_anneal_steps=50_000),  # the paper's epsilon_T for surcomb4
        learner=replace(d.learner, batch_size_episodes=2), buffer=replace(d.buffer, capacity_episodes=16),
        checkpoint=replace(d.checkpoint, interval_steps=100), test=replace(d.test, episodes=2, interval_steps=150),
        log=replace(d.log, interval_steps=100),
        device="cuda" if torch.cuda.is_available() else "cpu",  # --device auto, resolved before config.yaml is written
    )
    assert cfg == expected
    assert info["device"].startswith(expected.device) and info["sim_device"] == "cpu"
    keys = {r["key"] for r in read_metrics(trained / "metrics.csv")}
    assert {"test/return_mean", "test/battle_won_mean", "train/epsilon"} <= keys
    assert any(k.startswith("test/return_mean/") for k in keys)  # per-task rows


def test_evaluate_writes_per_episode_rows(trained):
    result = CliRunner().invoke(app, ["evaluate", str(trained), "--episodes", "3", "--task", "ood1", "--seed", "1"])
    assert result.exit_code == 0, result.output
    assert "ood1: return" in result.output and "±" in result.output
    out = trained / "eval" / "latest_ood1_seed1.csv"
    lines = out.read_text().splitlines()
    assert lines[0].startswith("task,task_id,task_label,seed,episode,return,won,length,dead_allies,dead_enemies")
    assert len(lines) == 4


def test_resume_extends_a_finished_run(trained, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(trained, copy)
    before = read_metrics(copy / "metrics.csv")
    result = CliRunner().invoke(app, ["train", "--resume", str(copy), "--t-max", "300"])
    assert result.exit_code == 0, result.output
    after = read_metrics(copy / "metrics.csv")
    assert after[: len(before)] == before and len(after) > len(before)
    assert max(int(r["t_env"]) for r in after) >= 300


def bad_inputs(trained: Path, runs: Path) -> list[tuple[list[str], str]]:
    corrupt = runs / "corrupt"
    return [
        (["train", "surcomb4", "--method", "nope", "--runs-dir", str(runs)], "unknown method 'nope'"),
        (["train", "surcomb5", "--runs-dir", str(runs)], "unknown task 'surcomb5'"),
        (["train", "surcomb4", "--set", "learner.nope=1", "--runs-dir", str(runs)], "unknown config key"),
        (["train", "surcomb4", "--set", "learner.lr=fast", "--runs-dir", str(runs)], "learner.lr expects float"),
        (["train", "surcomb4", "--t-max", "-5", "--runs-dir", str(runs)], "t_max must be >= 1 (got -5); pass --t-max"),
        (["train", "surcomb4", "--set", "test.episodes=0", "--runs-dir", str(runs)],
         "test.episodes must be >= 1 (got 0); set --set test.episodes=<positive int>"),
        (["train", "surcomb4", "--set", "learner.gru_kernel=fast", "--runs-dir", str(runs)],
         "learner.gru_kernel must be auto, cpp or aten"),
        (["train", "surcomb4", "--set", "learner.cpu_matmul=mkl", "--runs-dir", str(runs)],
         "learner.cpu_matmul must be auto, onednn or aten (got 'mkl')"),
        (["train", "--resume", str(runs / "missing")], "is not a run folder"),
        (["evaluate", str(runs / "missing")], "is not a run folder"),
        (["train", "surcomb4", "--method", "qplex", "--seed", "3", "--runs-dir", str(trained.parents[2])], "already exists"),
        (["train", "--resume", str(corrupt)], "corrupt or unreadable"),
        (["evaluate", str(corrupt)], "corrupt or unreadable"),
        (["evaluate", str(trained), "--task", "5m_vs_6m", "--episodes", "1"], "use a task with the same shapes"),
        (["evaluate", str(trained), "--checkpoint", "123456"], "not found"),
        (["train", "--resume", str(trained), "--set", "seed=1"], "only --t-max"),
        (["train", "--resume", str(trained), "--t-max", "50"], "--t-max 50 is below the run's t_env"),
        (["train", "--resume", str(trained), "--checkpoint", "best"], "latest or a t_env step"),
        (["train", "--resume", str(trained), "--checkpoint", "7"], "checkpoint '7' not found"),
        (["train", "surcomb4", "--checkpoint", "100", "--runs-dir", str(runs)], "add --resume RUN_DIR"),
    ]


def test_bad_input_is_one_line_exit_2_and_changes_nothing(trained, tmp_path):
    import shutil

    runs = tmp_path / "runs"
    runs.mkdir()
    corrupt = runs / "corrupt"
    shutil.copytree(trained, corrupt)
    for step in (p for p in (corrupt / "checkpoints").iterdir() if p.name.isdigit()):  # none left to fall back to
        (step / "state.pt").write_bytes(b"garbage")
    cases = bad_inputs(trained, runs)
    before_runs, before_trained = snapshot(runs), snapshot(trained)
    for args, message in cases:
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and message in lines[0], (args, result.output)
        assert snapshot(runs) == before_runs, args
        assert snapshot(trained) == before_trained, args


def _without_the_gru_kernel(monkeypatch):
    from trama_cli.nets import gru_sequence

    monkeypatch.setattr(gru_sequence, "_state", {"ok": False, "error": "RuntimeError: no g++"})


def _without_onednn(monkeypatch):
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)


@pytest.mark.parametrize(("missing", "setting", "message"), [
    (_without_the_gru_kernel, "learner.gru_kernel=cpp", "could not be built (RuntimeError: no g++); use learner.gru_kernel=aten"),
    (_without_onednn, "learner.cpu_matmul=onednn", "this torch build has no oneDNN; use learner.cpu_matmul=auto or aten"),
])
def test_asking_for_a_kernel_this_machine_lacks_fails_before_any_write(missing, setting, message, monkeypatch, tmp_path):
    missing(monkeypatch)
    runs = tmp_path / "runs"
    result = CliRunner().invoke(app, ["train", "surcomb4", "--set", setting, "--runs-dir", str(runs), *TINY])
    assert result.exit_code == 2
    assert message in result.output
    assert not runs.exists()


def test_threads_sets_torchs_threads_for_the_run_and_is_recorded(tmp_path):
    before = torch.get_num_threads()
    try:
        runs = tmp_path / "runs"
        bad = CliRunner().invoke(app, ["train", "surcomb4", "--threads", "0", "--runs-dir", str(runs), *TINY])
        assert bad.exit_code == 2 and "--threads must be at least 1" in bad.output and not runs.exists()
        ok = CliRunner().invoke(
            app, ["train", "surcomb4", "--method", "vdn", "--t-max", "100", "--batch-envs", "2", "--threads", "2",
                  "--runs-dir", str(runs), *TINY],
        )
        assert ok.exit_code == 0, ok.output
        info = json.loads((runs / "surcomb4" / "vdn" / "vdn_seed0" / "run.json").read_text())
        assert info["torch_threads"] == 2
    finally:
        torch.set_num_threads(before)


def test_evaluate_falls_back_from_a_corrupt_latest_checkpoint_with_one_warning(trained, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(trained, copy)
    steps = sorted(int(p.name) for p in (copy / "checkpoints").iterdir() if p.name.isdigit())
    assert len(steps) >= 2, steps
    (copy / "checkpoints" / str(steps[-1]) / "state.pt").write_bytes(b"garbage")
    result = CliRunner().invoke(app, ["evaluate", str(copy), "--episodes", "2"])
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.output.splitlines() if ln.startswith("Warning:")]
    assert warnings == [f"Warning: {copy / 'checkpoints' / str(steps[-1]) / 'state.pt'} is corrupt or unreadable; "
                        f"using the checkpoint at t_env {steps[-2]}"]


def test_ood_eval_skips_a_run_without_a_checkpoint_with_one_warning(trained, tmp_path):
    import shutil

    from trama_cli.runs import RunFolder

    runs = tmp_path / "runs"
    shutil.copytree(trained, runs / "surcomb4" / "qplex" / "done")
    cfg = load_config_yaml((trained / "config.yaml").read_text())
    fresh = RunFolder.create(runs / "surcomb4" / "qplex" / "just_started", cfg)  # no checkpoint yet
    result = CliRunner().invoke(app, ["ood-eval", str(runs), "--tasks", "id", "--episodes", "2", "--reps", "100",
                                      "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    warnings = [ln for ln in result.output.splitlines() if ln.startswith("Warning:")]
    assert warnings == [f"Warning: not evaluated: {fresh.path} has no checkpoint yet; train longer or pick another run"]
    assert (runs / "surcomb4" / "qplex" / "done" / "eval" / "ood_surcomb4.csv").is_file()
    assert not fresh.eval_dir.exists()


def test_train_threads_default_to_one_unless_omp_num_threads_or_threads_say_otherwise(monkeypatch):
    from trama_cli.threads import train_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert train_threads(None) == 1
    assert train_threads(2) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert train_threads(None) == 2 and train_threads(1) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not a count: torch ignores it too
    assert train_threads(None) == 1


def test_the_default_thread_count_is_applied_and_run_json_records_the_thread_settings(tmp_path, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    torch.set_num_threads(2)  # as torch starts on a 2-core machine; conftest restores it
    runs = tmp_path / "runs"
    ok = CliRunner().invoke(app, ["train", "surcomb4", "--method", "vdn", "--t-max", "50", "--batch-envs", "2",
                                  "--runs-dir", str(runs), *TINY])
    assert ok.exit_code == 0, ok.output
    info = json.loads((runs / "surcomb4" / "vdn" / "vdn_seed0" / "run.json").read_text())
    assert info["torch_threads"] == 1
    assert info["torch_interop_threads"] == torch.get_num_interop_threads()
    assert info["openmp_env"]["OMP_WAIT_POLICY"] == "PASSIVE" and info["openmp_env"]["OMP_NUM_THREADS"] is None
    assert set(info["openmp_env"]) == {"OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_PROC_BIND",
                                       "MKL_NUM_THREADS"}

