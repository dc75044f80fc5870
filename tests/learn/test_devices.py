"""Devices: resolution, every tensor made on a named device, checkpoints across devices, the CLI's --device.

The machine these tests were written on has no GPU, so the CPU tests check the device plumbing itself:
a training run under `torch.device("meta")` as the default device puts every tensor the code makes
without naming a device on "meta", where it has no data (reading it fails, mixing it with a CPU tensor
fails). A run that completes under it, with real numbers, made each of its tensors on the device it was
given (cfg.device, the env's, or the host), which is what a run on CUDA needs. CUDA-only tests are skipped
where no GPU is present.
"""

from __future__ import annotations

import io
import json
import math
import shutil
from contextlib import contextmanager
from dataclasses import replace

import pytest
import torch
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.cli.app import app
from trama_cli.config import Config, apply_overrides, validate
from trama_cli.devices import HOST, cpu_name, resolve_device, resolve_devices
from trama_cli.errors import UserError
from trama_cli.learn.build import build, default_env_factory
from trama_cli.learn.episodes import Episodes
from trama_cli.learn.evaluate import evaluate_run
from trama_cli.learn.loop import train
from trama_cli.nets.gru_sequence import gru_unroll, resolved_kernel_on
from trama_cli.runs import RunFolder, read_metrics

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
without_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without CUDA")

TRAMA_TINY = [
    "trama.n_cl=3", "trama.n_codes=32", "trama.cluster_start_t_env=0", "trama.cluster_min_samples=24",
    "trama.cluster_interval_episodes=24", "trama.classifier_epochs=20",
]


def comparable(rows):
    """metrics.csv without the wall-clock column and the throughput rows (machine timing)."""
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in rows if r["key"] != schema.CHARTS_SPS]


# --- resolution --------------------------------------------------------------------------------------------


def test_auto_resolves_to_cuda_only_where_cuda_is_available(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu"
    with pytest.raises(UserError, match="CUDA is not available here; use --device cpu"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("auto") == "cuda"
    assert resolve_device("cuda:0") == "cuda:0"
    with pytest.raises(UserError, match="1 CUDA device"):
        resolve_device("cuda:1")
    cfg = resolve_devices(Config(device="auto", env=replace(Config().env, sim_device="auto")))
    assert (cfg.device, cfg.env.sim_device) == ("cuda", "cuda")


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "mps", ""])
def test_unknown_devices_are_rejected_with_the_choices(name):
    with pytest.raises(UserError, match="auto, cpu, cuda or cuda:N"):
        resolve_device(name)
    with pytest.raises(UserError, match="auto, cpu, cuda or cuda:N"):
        validate(Config(device=name))


def test_the_gru_unroll_takes_torch_gru_off_the_cpu_and_the_cpu_kernel_only_on_it():
    assert resolved_kernel_on("auto", "cuda:0") == "aten"
    assert resolved_kernel_on("aten", "cuda") == "aten"
    with pytest.raises(UserError, match="runs on the CPU only"):
        resolved_kernel_on("cpp", "cuda")
    # Off the CPU (here: shapes only, on "meta") "auto" runs torch's GRU and "cpp" refuses.
    rnn = torch.nn.GRU(8, 8).to("meta")
    x, h0 = torch.empty(5, 3, 8, device="meta"), torch.empty(3, 8, device="meta")
    out, h_t = gru_unroll(rnn, x, h0, "auto", torch.tensor([5, 4, 2], device="meta"))
    assert (out.device.type, tuple(out.shape), tuple(h_t.shape)) == ("meta", (5, 3, 8), (3, 8))
    with pytest.raises(UserError, match="float32 on the CPU only"):
        gru_unroll(rnn, x, h0, "cpp")


def test_episodes_move_every_tensor_once_and_keep_slots_on_the_host():
    b, t, a = 2, 3, 2
    ep = Episodes(
        obs=torch.rand(b, t + 1, a, 4), state=torch.rand(b, t + 1, 5), avail=torch.ones(b, t + 1, a, 3, dtype=torch.bool),
        actions=torch.zeros(b, t, a, dtype=torch.long), reward=torch.rand(b, t), terminated=torch.zeros(b, t, dtype=torch.bool),
        filled=torch.ones(b, t, dtype=torch.bool), lengths=torch.tensor([3, 2]), task_ids=torch.tensor([0, 1]),
        fields={"label": torch.tensor([-1, 2])}, slots=torch.tensor([7, 3]),
    )
    assert ep.to("cpu") is ep
    moved = ep.to("meta")
    tensors = [moved.obs, moved.state, moved.avail, moved.actions, moved.reward, moved.terminated, moved.filled,
               moved.lengths, moved.task_ids, moved.fields["label"]]
    assert {x.device.type for x in tensors} == {"meta"}
    assert [x.shape for x in tensors[:3]] == [ep.obs.shape, ep.state.shape, ep.avail.shape]
    assert moved.slots is ep.slots and moved.slots.device == HOST


# --- every tensor on a named device ------------------------------------------------------------------------


def _cue_factory(task, n_envs, seed):
    from trama_cli.envs.matrix_game import CueMatchEnv

    return CueMatchEnv(n_envs, seed, n_agents=2, n_actions=4)


def tiny_run_config(make_config, method, *, task="cue_match", t_max=700, extra=()):
    cfg = make_config(method, t_max=t_max, extra=["device=cpu", *extra])
    if task != "cue_match":  # a short run of the simulator: four envs, batches of four
        cfg = apply_overrides(replace(cfg, task=task, batch_envs=4),
                              ["learner.batch_size_episodes=4", "test.episodes=4", "trama.cluster_min_samples=8",
                               "trama.cluster_interval_episodes=8"])
    return cfg


def tensors_of(obj):
    """Every tensor of a module or optimiser (parameters, buffers, optimiser state)."""
    if isinstance(obj, torch.nn.Module):
        return list(obj.parameters()) + list(obj.buffers())
    state = obj.state_dict()["state"]  # torch.optim's and the learner's RMSprop (nets/optimisers.py) alike
    return [v for entry in state.values() for v in entry.values() if isinstance(v, torch.Tensor) and v.dim() > 0]


@pytest.mark.parametrize(
    "method, task, t_max",
    [("qplex", "cue_match", 500), ("trama", "cue_match", 500), ("trama", "surcomb4", 200), ("emc", "cue_match", 500),
     ("lagma", "cue_match", 500)],
)
def test_a_run_makes_every_tensor_on_a_named_device(tmp_path, make_config, method, task, t_max):
    cfg = tiny_run_config(make_config, method, task=task, t_max=t_max, extra=TRAMA_TINY if method == "trama" else [])
    factory = _cue_factory if task == "cue_match" else default_env_factory("sim", "cpu")
    run = RunFolder.create(tmp_path / "run", cfg)
    seen = {}
    import trama_cli.learn.loop as loop

    real_build = loop.build

    def keep(cfg_, env_factory):
        seen["c"] = real_build(cfg_, env_factory)
        return seen["c"]

    with pytest.MonkeyPatch.context() as mp, torch.device("meta"):
        mp.setattr(loop, "build", keep)
        counters = train(cfg, run, factory)
    assert counters.t_env >= t_max
    rows = read_metrics(run.metrics_path)
    td = [float(r["value"]) for r in rows if r["key"] == "train/td_loss"]
    assert td and all(math.isfinite(v) for v in td)
    if method == "trama":
        assert any(r["key"] == schema.CLUSTER_SILHOUETTE for r in rows)  # clustering and f_psi ran too
    c = seen["c"]
    owners = [c.agent, c.learner.mixer, c.learner.target_agent, c.learner.target_mixer, c.learner.optimiser]
    if method == "trama":
        m = c.method
        owners += [m.predictor, m.class_repr, m.target_class_repr, m.vqvae, m.vq_optimiser]
    devices = {x.device for owner in owners for x in tensors_of(owner)}
    assert devices == {torch.device(cfg.device)}
    if method == "trama":  # f_psi trains in numpy on the host, whatever the device
        assert {x.device for x in tensors_of(c.method.classifier.model)} == {HOST}
    assert {x.device for x in (c.buffer.obs, c.buffer.state, c.buffer.actions, *c.buffer.fields.values())} == {HOST}
    info = json.loads(run.run_json_path.read_text())
    assert (info["device"], info["device_name"], info["sim_device"]) == ("cpu", cpu_name(), "cpu")


# --- checkpoints across devices ----------------------------------------------------------------------------


@contextmanager
def saved_as_cuda():
    """torch.save records every CPU storage as living on cuda:0, as a checkpoint written on a GPU does."""
    from torch import serialization

    def tagger(storage):
        return "cuda:0" if storage.device.type == "cpu" else None

    serialization.register_package(1, tagger, lambda storage, location: None)
    try:
        yield
    finally:
        serialization._package_registry[:] = [e for e in serialization._package_registry if e[1] is not tagger]


def retag_as_cuda(run: RunFolder) -> int:
    files = sorted(run.checkpoints_dir.rglob("*.pt"))
    for path in files:
        data = torch.load(path, map_location="cpu", weights_only=True)
        with saved_as_cuda():
            torch.save(data, path)
    return len(files)


def test_a_checkpoint_saved_on_cuda_resumes_and_evaluates_on_the_cpu(tmp_path, make_config):
    cfg = tiny_run_config(make_config, "trama", t_max=500, extra=TRAMA_TINY)
    run = RunFolder.create(tmp_path / "gpu_run", cfg)
    train(cfg, run, _cue_factory)
    shutil.copytree(run.path, tmp_path / "cpu_run")
    twin = RunFolder.open(tmp_path / "cpu_run")
    assert retag_as_cuda(run) >= 3  # latest state + buffer, best
    state = next(run.checkpoints_dir.rglob("state.pt"))
    if not torch.cuda.is_available():  # the files really say cuda: a plain load fails on this machine
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(state, weights_only=True)
        data = io.BytesIO(state.read_bytes())
        assert torch.load(data, map_location="cpu", weights_only=True)["format"] == 1

    frames = [evaluate_run(r.path, episodes=8, env_factory=_cue_factory, device="cpu") for r in (run, twin)]
    assert frames[0].equals(frames[1])
    longer = replace(cfg, t_max=800)
    for r in (run, twin):
        train(longer, r, _cue_factory, resume=True)
    assert comparable(read_metrics(run.metrics_path)) == comparable(read_metrics(twin.metrics_path))


# --- the CLI -----------------------------------------------------------------------------------------------


@without_cuda
def test_cli_device_cuda_without_cuda_is_one_line_and_exit_2(tmp_path, make_config):
    runs = tmp_path / "runs"
    result = CliRunner().invoke(app, ["train", "surcomb4", "--method", "qmix", "--device", "cuda", "--runs-dir", str(runs)])
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0 and "use --device cpu" in result.output
    assert not runs.exists()  # nothing written
    cfg = tiny_run_config(make_config, "qmix", t_max=100)
    run = RunFolder.create(tmp_path / "run", cfg)
    train(cfg, run, _cue_factory)
    for args in (["evaluate", str(run.path), "--device", "cuda"], ["evaluate", str(run.path), "--sim-device", "cuda"],
                 ["train", "--resume", str(run.path), "--device", "cuda"],
                 ["ood-eval", str(run.path), "--tasks", "id", "--device", "cuda", "--out", str(tmp_path / "ood")]):
        before = run.config_path.read_text()
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert result.output.strip().count("\n") == 0 and "CUDA is not available" in result.output
        assert run.config_path.read_text() == before and not run.eval_dir.exists() and not (tmp_path / "ood").exists()


def test_cli_train_records_the_resolved_devices_in_config_yaml(tmp_path):
    from trama_cli.learn.experiment import resolve_new_config

    cfg = resolve_new_config("surcomb4", "qmix", 0, 100, 2, ["env.sim_device=auto"], device="auto")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert (cfg.device, cfg.env.sim_device) == (expected, expected)
    cfg = resolve_new_config("surcomb4", "qmix", 0, 100, 2, [], device="cpu", sim_device="cpu")
    assert (cfg.device, cfg.env.sim_device) == ("cpu", "cpu")


# --- on a GPU ----------------------------------------------------------------------------------------------


@needs_cuda
def test_cuda_run_resumes_on_the_cpu_and_evaluates_on_both(tmp_path, make_config):
    cfg = replace(tiny_run_config(make_config, "trama", t_max=500, extra=TRAMA_TINY), device="cuda")
    run = RunFolder.create(tmp_path / "run", cfg)
    c = build(cfg, _cue_factory)
    assert {p.device.type for p in c.agent.parameters()} == {"cuda"}
    train(cfg, run, _cue_factory)
    info = json.loads(run.run_json_path.read_text())
    assert info["device_name"] == torch.cuda.get_device_name(0) and info["device"].startswith("cuda")
    train(replace(cfg, device="cpu", t_max=700), run, _cue_factory, resume=True)
    assert json.loads(run.run_json_path.read_text())["device"] == "cpu"
    on_cpu = evaluate_run(run.path, episodes=8, env_factory=_cue_factory, device="cpu")
    on_gpu = evaluate_run(run.path, episodes=8, env_factory=_cue_factory, device="cuda")
    assert (on_cpu["return"] - on_gpu["return"]).abs().max() < 1e-4  # the same policy, up to float rounding


@needs_cuda
@pytest.mark.parametrize("method", ["qmix", "trama"])
def test_cuda_same_seed_same_metrics(tmp_path, make_config, method):
    cfg = replace(tiny_run_config(make_config, method, t_max=500, extra=TRAMA_TINY if method == "trama" else []),
                  device="cuda")
    rows = []
    for name in ("a", "b"):
        run = RunFolder.create(tmp_path / name, cfg)
        train(cfg, run, _cue_factory)
        rows.append(comparable(read_metrics(run.metrics_path)))
    assert rows[0] == rows[1]


def test_a_simulator_state_from_another_device_is_refused_and_the_resume_reseeds():
    from trama_cli.envs import make_env
    from trama_cli.learn.checkpoint import _load_env_state

    env = make_env("surcomb4", 2, 0)
    saved = env.resume_state()
    assert saved["device_type"] == "cpu" and _load_env_state(env, saved)
    before = env.gen.get_state().clone()
    with pytest.raises(ValueError, match="saved on cuda"):
        env.load_resume_state({**saved, "device_type": "cuda"})
    assert torch.equal(env.gen.get_state(), before)  # nothing half-restored
    assert not _load_env_state(env, {**saved, "device_type": "cuda"})  # restore() then reseeds the env
    assert not _load_env_state(env, None)


@needs_cuda
def test_cuda_simulator_run_resumes_with_the_simulator_on_the_cpu(tmp_path, make_config):
    cfg = tiny_run_config(make_config, "qmix", task="surcomb4", t_max=150)
    cfg = replace(cfg, device="cuda", env=replace(cfg.env, sim_device="cuda"))
    run = RunFolder.create(tmp_path / "run", cfg)
    train(cfg, run, default_env_factory("sim", "cuda"))
    assert json.loads(run.run_json_path.read_text())["sim_device"].startswith("cuda")
    moved = replace(cfg, t_max=300, env=replace(cfg.env, sim_device="cpu"))
    counters = train(moved, run, default_env_factory("sim", "cpu"), resume=True)
    assert counters.t_env >= 300 and json.loads(run.run_json_path.read_text())["sim_device"] == "cpu"
