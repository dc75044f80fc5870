"""`trama export-model`: a small weights-only file that evaluates exactly as the checkpoint it came from."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from trama_cli.errors import UserError
from trama_cli.learn.evaluate import evaluate_run
from trama_cli.learn.experiment import export_model, resume_run
from trama_cli.learn.loop import train
from trama_cli.runs import MODEL_FILE, RunFolder

CLUSTERING = ["trama.n_cl=3", "trama.n_codes=32", "trama.cluster_start_t_env=0", "trama.cluster_min_samples=40",
              "trama.cluster_interval_episodes=40", "trama.classifier_epochs=50"]


def summary_folder(run: RunFolder, dest: Path) -> Path:
    """What results/ keeps of a run: config, provenance, metrics and the model file; no checkpoints."""
    dest.mkdir()
    for name in ("config.yaml", "run.json", "metrics.csv", MODEL_FILE):
        shutil.copy(run.path / name, dest / name)
    return dest


@pytest.mark.parametrize("method, extra", [("trama", CLUSTERING), ("qmix", [])])
def test_a_model_file_evaluates_as_its_checkpoint(tmp_path, make_config, make_cue_factory, method, extra):
    factory = make_cue_factory()
    cfg = make_config(method, t_max=900, extra=extra)
    run = RunFolder.create(tmp_path / "run", cfg)
    train(cfg, run, factory)
    path, t_env, size = export_model(run.path, env_factory=factory)
    assert path == run.path / MODEL_FILE and size == path.stat().st_size and size < 1_000_000
    assert t_env == max(run.checkpoint_steps())
    saved = torch.load(path, weights_only=True)
    assert set(saved) == {"format", "method", "spec", "t_env", "config", "agent", "method_policy"}
    assert not any("optimiser" in k for k in saved["method_policy"])  # greedy evaluation needs no optimiser
    summary = summary_folder(run, tmp_path / "summary")
    modes = ["predicted", "oracle", "fixed-1"] if method == "trama" else ["predicted"]
    for mode in modes:
        want = evaluate_run(run.path, episodes=16, seed=2, env_factory=factory, class_input=mode)
        got = evaluate_run(summary, episodes=16, seed=2, env_factory=factory, class_input=mode)  # latest -> model.pt
        assert got.equals(want), mode
    explicit = evaluate_run(run.path, episodes=16, seed=2, env_factory=factory, checkpoint="model")
    assert explicit.equals(evaluate_run(run.path, episodes=16, seed=2, env_factory=factory))
    with pytest.raises(UserError, match="keeps no replay buffer or optimiser"):
        resume_run(run.path, None, "model")


class RunsCode:
    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_a_model_file_that_would_run_code_is_refused(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    cfg = make_config("qmix", t_max=300)
    run = RunFolder.create(tmp_path / "run", cfg)
    train(cfg, run, factory)
    export_model(run.path, env_factory=factory)
    summary = summary_folder(run, tmp_path / "summary")
    bomb = RunsCode()
    bomb.marker = str(tmp_path / "code-ran")
    torch.save({"format": "trama-model-1", "payload": bomb}, summary / MODEL_FILE)
    with pytest.raises(UserError, match="corrupt or unreadable"):
        evaluate_run(summary, episodes=4, env_factory=factory)
    assert not (tmp_path / "code-ran").exists()
    torch.load(summary / MODEL_FILE, weights_only=False)  # the payload is real: a full unpickle runs it
    assert (tmp_path / "code-ran").exists()
    # A folder with neither checkpoints nor a model file says how to make one.
    (summary / MODEL_FILE).unlink()
    with pytest.raises(UserError, match="no checkpoint yet"):
        evaluate_run(summary, episodes=4, env_factory=factory)
    with pytest.raises(UserError, match="has no model.pt; write one with `trama export-model"):
        evaluate_run(summary, episodes=4, env_factory=factory, checkpoint="model")
