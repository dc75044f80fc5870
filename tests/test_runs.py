"""Run folders: ids, creation rules, atomic checkpoints, metrics truncation, config round trip."""

from __future__ import annotations

import pytest
import torch

from trama_cli.config import Config, apply_overrides, load_config_yaml
from trama_cli.errors import UserError
from trama_cli.runs import (
    MetricsWriter,
    RunFolder,
    default_run_id,
    load_checkpoint_file,
    read_metrics,
    run_dir_for,
)


def test_run_ids_are_deterministic_from_label_and_seed(tmp_path):
    assert default_run_id(Config(method="qmix", seed=1)) == "qmix_seed1"
    assert default_run_id(Config(method="qplex", seed=0, label="trama+no-init")) == "trama+no-init_seed0"
    assert default_run_id(Config(method="vdn", label="a b/c")) == "a-b-c_seed0"
    path = run_dir_for(tmp_path, Config(task="surcomb4", method="qmix", seed=2))
    assert path == tmp_path / "surcomb4" / "qmix" / "qmix_seed2"
    assert run_dir_for(tmp_path, Config(), name="mine").name == "mine"
    with pytest.raises(UserError, match="plain folder name"):
        run_dir_for(tmp_path, Config(), name="../x")


def test_create_writes_config_that_loads_back_equal_and_refuses_existing(tmp_path):
    cfg = apply_overrides(Config(seed=4), ["learner.lr=1e-4", "explore.epsilon_anneal_steps=123", "label=x"])
    run = RunFolder.create(tmp_path / "r", cfg, command=["trama", "train"])
    assert load_config_yaml(run.config_path.read_text()) == cfg
    info = run.read_run_json()
    assert info["command"] == ["trama", "train"] and "versions" in info and info["t_env"] == 0
    assert run.metrics_path.read_text() == "t_env,episode,wall_s,key,value\n"
    with pytest.raises(UserError, match="already exists; pass --resume"):
        RunFolder.create(tmp_path / "r", cfg)


def test_checkpoints_resolve_by_name_and_prune(tmp_path):
    run = RunFolder.create(tmp_path / "r", Config())
    for step in (10, 20, 30):
        run.save_checkpoint(step, {"step": step}, {"buf": torch.zeros(2)}, keep_last=2)
    assert run.checkpoint_steps() == [20, 30]
    assert run.resolve_checkpoint("latest").name == "30"
    assert run.resolve_checkpoint("20").name == "20"
    assert not (run.resolve_checkpoint("20") / "buffer.pt").exists()
    with pytest.raises(UserError, match="no best checkpoint"):
        run.resolve_checkpoint("best")
    run.save_best({"step": 5})
    run.save_best({"step": 6})
    assert load_checkpoint_file(run.resolve_checkpoint("best") / "state.pt") == {"step": 6}
    with pytest.raises(UserError, match="available: latest, best, 20, 30"):
        run.resolve_checkpoint("10")


def test_corrupt_checkpoint_is_a_user_error(tmp_path):
    run = RunFolder.create(tmp_path / "r", Config())
    path = run.save_checkpoint(10, {"a": 1}, None, keep_last=3)
    (path / "state.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="corrupt or unreadable"):
        load_checkpoint_file(path / "state.pt")


def test_metrics_writer_appends_and_truncates_to_a_checkpointed_row_count(tmp_path):
    run = RunFolder.create(tmp_path / "r", Config())
    w = MetricsWriter(run.metrics_path)
    w.write(0, 0, 0.5, {"test/return_mean": 1.5, "test/return_std": 0.25})
    w.write(10, 2, 1.0, {"train/epsilon": 0.9})
    assert w.rows == 3
    w.close()
    with open(run.metrics_path, "a") as f:
        f.write("10,2,1.0,train/td_lo")  # a row cut by a crash
    w2 = MetricsWriter(run.metrics_path, keep_rows=2)
    assert w2.rows == 2
    w2.write(20, 3, 2.0, {"train/epsilon": 0.8})
    w2.close()
    rows = read_metrics(run.metrics_path)
    assert [(r["t_env"], r["key"], r["value"]) for r in rows] == [
        ("0", "test/return_mean", "1.5"),
        ("0", "test/return_std", "0.25"),
        ("20", "train/epsilon", "0.8"),
    ]


def test_metrics_csv_has_one_line_ending_even_after_resuming_a_crlf_file(tmp_path):
    run = RunFolder.create(tmp_path / "r", Config())
    w = MetricsWriter(run.metrics_path)
    w.write(0, 0, 0.5, {"test/return_mean": 1.5})
    w.close()
    assert run.metrics_path.read_bytes() == b"t_env,episode,wall_s,key,value\n0,0,0.500,test/return_mean,1.5\n"
    # Rows as an older trama wrote them (the csv module's CRLF default) after an LF header.
    with open(run.metrics_path, "ab") as f:
        f.write(b"5,1,0.600,train/epsilon,0.9\r\n7,2,0.700,train/epsilon,0.8\r\n")
    w2 = MetricsWriter(run.metrics_path, keep_rows=2)
    w2.write(9, 3, 0.8, {"train/epsilon": 0.7})
    w2.close()
    assert run.metrics_path.read_bytes() == (
        b"t_env,episode,wall_s,key,value\n0,0,0.500,test/return_mean,1.5\n5,1,0.600,train/epsilon,0.9\n"
        b"9,3,0.800,train/epsilon,0.7\n")


def test_config_overrides_are_type_checked():
    cfg = apply_overrides(Config(), ["learner.lr=1e-4", "t_max=5e4", "explore.epsilon_anneal_steps=null"])
    assert cfg.learner.lr == 1e-4 and cfg.t_max == 50_000 and cfg.explore.epsilon_anneal_steps is None
    for bad, message in [
        ("learner.nope=1", "unknown config key 'learner.nope'"),
        ("nosection.x=1", "unknown config key 'nosection.x'"),
        ("learner.lr=fast", "learner.lr expects float"),
        ("seed=1.5", "seed expects int"),
        ("learner.double_q=3", "learner.double_q expects bool"),
        ("learner=3", "is a section"),
        ("seed", "must look like section.key=value"),
    ]:
        with pytest.raises(UserError, match=message):
            apply_overrides(cfg, [bad])


def test_a_creation_cut_off_half_way_leaves_no_run_folder(tmp_path, monkeypatch):
    # A process killed while creating its run (a sweep's child getting SIGTERM as it starts) must not leave a
    # folder that a resume, a sweep or ood-eval would take for a run without its config.yaml.
    from trama_cli import runs
    from trama_cli.analysis.runs_index import find_runs

    path = tmp_path / "surcomb4" / "qmix" / "qmix_seed0"
    real_write = runs.atomic_write_text

    def dies_after_the_config(target, text):
        real_write(target, text)
        if target.name == "config.yaml":
            raise KeyboardInterrupt

    monkeypatch.setattr(runs, "atomic_write_text", dies_after_the_config)
    with pytest.raises(KeyboardInterrupt):
        RunFolder.create(path, Config(task="surcomb4", method="qmix"))
    assert not path.exists()
    assert list(path.parent.iterdir()) == []  # the half-made staging folder is gone too
    monkeypatch.undo()

    # A staging folder left by a SIGKILL is never read as a run; the real one, once created, is.
    leftover = path.parent / ".creating-qmix_seed0.999"
    leftover.mkdir()
    (leftover / "config.yaml").write_text("task: surcomb4\n")
    run = RunFolder.create(path, Config(task="surcomb4", method="qmix"))
    assert load_config_yaml(run.config_path.read_text()) == Config(task="surcomb4", method="qmix")
    assert [r.path for r in find_runs([tmp_path])] == [path]


def test_each_session_records_the_code_it_ran(tmp_path):
    # A resume may run other code than the start did: run.json names the commit of every session.
    import subprocess
    from pathlib import Path

    import trama_cli

    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(trama_cli.__file__).parent, capture_output=True,
                          text=True).stdout.strip() or None
    run = RunFolder.create(tmp_path / "r", Config(), command=["trama", "train"])
    run.write_run_json(command=["trama", "train", "--resume"], t_env=10, wall_s=1.0)
    sessions = run.read_run_json()["commands"]
    assert [s["command"][-1] for s in sessions] == ["train", "--resume"]
    assert all(s["git_commit"] == head for s in sessions)
    assert all(isinstance(s["git_dirty"], bool) for s in sessions) or head is None


def test_a_config_written_before_cpu_matmul_existed_reads_as_torchs_own_products(tmp_path):
    """Old run folders (committed results among them) resume and evaluate with the products they trained with;
    a config that names the setting keeps it, and one with no learner section gets the default."""
    from trama_cli.config import config_to_yaml

    text = config_to_yaml(Config(task="surcomb4"))
    assert "cpu_matmul: auto" in text
    old = text.replace("  cpu_matmul: auto\n", "")
    assert "cpu_matmul" not in old
    assert load_config_yaml(old).learner.cpu_matmul == "aten"
    assert load_config_yaml(text).learner.cpu_matmul == "auto"
    assert load_config_yaml(text.replace("cpu_matmul: auto", "cpu_matmul: onednn")).learner.cpu_matmul == "onednn"
    assert load_config_yaml("task: surcomb4\n").learner.cpu_matmul == "auto"
