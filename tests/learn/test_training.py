"""End-to-end training on the cue-match game: learning, determinism, resume, checkpoints, evaluation."""

from __future__ import annotations

import pytest
import torch

from trama_cli import schema
from trama_cli.errors import UserError
from trama_cli.learn.evaluate import evaluate_run
from trama_cli.learn.loop import train
from trama_cli.learn.runner import run_episodes
from trama_cli.nets.agent import RNNAgent, agent_input_dim
from trama_cli.runs import RunFolder, read_metrics

TIMING_KEYS = {schema.CHARTS_SPS}


def comparable(rows):
    """metrics.csv without the wall-clock column and throughput rows (the only machine-timing values)."""
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in rows if r["key"] not in TIMING_KEYS]


def random_policy_return(factory, n_episodes=256):
    env = factory("cue_match", n_episodes, 123)
    from trama_cli.learn.methods import EnvSpec
    from trama_cli.methods.factorisation import VDN

    spec = EnvSpec.from_env_info(env.env_info)
    method = VDN(None, spec, torch.Generator())
    agent = RNNAgent(agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents), spec.n_actions, 8)
    _, stats = run_episodes(env, agent, method, epsilon=1.0, test=False, generator=torch.Generator().manual_seed(0))
    return float(stats.returns.mean()), float(stats.won.float().mean())


@pytest.mark.parametrize("method", ["vdn", "qmix"])
def test_method_learns_cue_match_and_beats_random(tmp_path, make_config, make_cue_factory, method):
    factory = make_cue_factory(n_agents=3, n_actions=5)  # random: wins ~1/64 per step
    cfg = make_config(method, t_max=2500)
    run = RunFolder.create(tmp_path / method, cfg)
    train(cfg, run, factory)
    rows = read_metrics(run.metrics_path)
    final = [float(r["value"]) for r in rows if r["key"] == schema.TEST_RETURN_MEAN][-1]
    won = [float(r["value"]) for r in rows if r["key"] == schema.TEST_WON_MEAN][-1]
    rand_return, rand_won = random_policy_return(factory)
    # Optimal return is 1.0 (win on step 1); random is about -0.55.
    assert final >= rand_return + 1.0, (final, rand_return)
    assert won >= 0.9 and rand_won < 0.2


def test_same_seed_same_metrics_and_different_seed_differs(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    outs = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        cfg = make_config("qplex", t_max=500, seed=seed)
        run = RunFolder.create(tmp_path / name, cfg)
        train(cfg, run, factory)
        outs.append(comparable(read_metrics(run.metrics_path)))
    assert outs[0] == outs[1]
    assert outs[0] != outs[2]


@pytest.mark.parametrize("cpu_matmul", ["aten", "onednn"])
def test_resume_after_interruption_continues_exactly(tmp_path, make_config, make_cue_factory, cpu_matmul, monkeypatch):
    """Also with every product on oneDNN (even this test's tiny ones, rows padded from 4 on)."""
    if cpu_matmul == "onednn":
        if not torch.backends.mkldnn.is_available():
            pytest.skip("torch without oneDNN")
        from trama_cli.nets import linear

        monkeypatch.setattr(linear, "MIN_MACS", 0)
        monkeypatch.setattr(linear, "_EXACT_ROWS", 4)
    factory = make_cue_factory()
    cfg = make_config("qmix", t_max=1000, extra=[f"learner.cpu_matmul={cpu_matmul}"])
    full = RunFolder.create(tmp_path / "full", cfg)
    train(cfg, full, factory)

    part = RunFolder.create(tmp_path / "part", cfg)
    stopped = train(cfg, part, factory, should_stop=lambda c: c.last_ckpt_t > 0)
    assert part.checkpoint_steps() == [stopped.t_env] and stopped.t_env < cfg.t_max
    # Rows logged after the checkpoint (none here, but a killed run may have some) are cut on resume;
    # simulate a half-written trailing row as a crash would leave it.
    with open(part.metrics_path, "a") as f:
        f.write(f"{stopped.t_env},999,1.0,test/return_mean,0.12")
    resumed = train(cfg, part, factory, resume=True)
    assert resumed.t_env == train_steps(full)
    assert comparable(read_metrics(part.metrics_path)) == comparable(read_metrics(full.metrics_path))


def train_steps(run: RunFolder) -> int:
    return run.checkpoint_steps()[-1]


def test_checkpoints_keep_last_k_with_buffer_only_in_latest_and_best(tmp_path, make_config, make_cue_factory):
    cfg = make_config("vdn", t_max=1000, extra=["checkpoint.interval_steps=300"])
    run = RunFolder.create(tmp_path / "r", cfg)
    counters = train(cfg, run, make_cue_factory())
    steps = run.checkpoint_steps()
    assert len(steps) == 2 and steps[-1] == counters.t_env
    assert (run.checkpoints_dir / str(steps[-1]) / "buffer.pt").is_file()
    assert not (run.checkpoints_dir / str(steps[0]) / "buffer.pt").exists()
    assert (run.checkpoints_dir / "best" / "state.pt").is_file()
    assert not [p for p in run.checkpoints_dir.iterdir() if p.name.startswith(".")]  # no temp leftovers


def test_evaluate_run_schema_and_determinism(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    cfg = make_config("qplex", t_max=600)
    run = RunFolder.create(tmp_path / "r", cfg)
    train(cfg, run, factory)
    frame = evaluate_run(run.path, episodes=70, seed=3, env_factory=factory)
    assert list(frame.columns[: len(schema.EVAL_COLUMNS)]) == schema.EVAL_COLUMNS
    assert set(schema.TRAMA_EVAL_COLUMNS) <= set(frame.columns) and frame["pred_confidence"].isna().all()
    assert len(frame) == 70 and frame["episode"].tolist() == list(range(70))
    assert set(frame["won"]) <= {0, 1} and (frame["length"] >= 1).all()
    assert (frame["task"] == "cue_match").all() and (frame["seed"] == 3).all()
    again = evaluate_run(run.path, episodes=70, seed=3, env_factory=factory, checkpoint="best")
    assert len(again) == 70
    same = evaluate_run(run.path, episodes=70, seed=3, env_factory=factory)
    assert frame.equals(same)


def test_evaluate_with_random_class_input_is_its_own_reproducible_rows(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    cfg = make_config("trama", t_max=600, extra=["trama.n_cl=3", "trama.n_codes=32"])
    run = RunFolder.create(tmp_path / "r", cfg)
    train(cfg, run, factory)
    predicted = evaluate_run(run.path, episodes=24, seed=1, env_factory=factory)
    ablated = evaluate_run(run.path, episodes=24, seed=1, env_factory=factory, class_input="random")
    assert "class_input" not in predicted.columns and (ablated["class_input"] == "random").all()
    assert ablated.equals(evaluate_run(run.path, episodes=24, seed=1, env_factory=factory, class_input="random"))
    # Same models, same eval seed, same tasks drawn: only the agents' class input differs.
    assert predicted["task_id"].tolist() == ablated["task_id"].tolist()
    assert predicted.equals(evaluate_run(run.path, episodes=24, seed=1, env_factory=factory))
    other = RunFolder.create(tmp_path / "q", make_config("qplex", t_max=300))
    train(other.load_config(), other, factory)
    with pytest.raises(UserError, match="applies to TRAMA runs only; this run is qplex"):
        evaluate_run(other.path, episodes=4, env_factory=factory, class_input="random")


def test_oracle_and_fixed_class_inputs_on_a_clustered_run(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    cfg = make_config("trama", t_max=900, extra=[
        "trama.n_cl=3", "trama.n_codes=32", "trama.cluster_start_t_env=0", "trama.cluster_min_samples=40",
        "trama.cluster_interval_episodes=40", "trama.classifier_epochs=50"])
    run = RunFolder.create(tmp_path / "r", cfg)
    train(cfg, run, factory)
    predicted = evaluate_run(run.path, episodes=24, seed=1, env_factory=factory)
    assert (predicted["classifier_class"] >= 0).all()  # f_psi labels every episode once the run clustered
    oracle = evaluate_run(run.path, episodes=24, seed=1, env_factory=factory, class_input="oracle")
    # The same draws, and per combination the majority of f_psi's classes of the predicted pass.
    assert oracle["task_id"].tolist() == predicted["task_id"].tolist() and (oracle["class_input"] == "oracle").all()
    for task_id, group in predicted.groupby("task_id"):
        counts = group["classifier_class"].value_counts()
        want = min(counts[counts == counts.max()].index)
        assert (oracle.loc[oracle["task_id"] == task_id, "oracle_class"] == want).all()
    fixed = evaluate_run(run.path, episodes=24, seed=1, env_factory=factory, class_input="fixed-1")
    assert (fixed["class_input"] == "fixed-1").all() and fixed["task_id"].tolist() == predicted["task_id"].tolist()
    assert fixed.equals(evaluate_run(run.path, episodes=24, seed=1, env_factory=factory, class_input="fixed-1"))


def test_evaluate_rejects_a_task_with_other_shapes(tmp_path, make_config, make_cue_factory):
    cfg = make_config("qmix", t_max=300)
    run = RunFolder.create(tmp_path / "r", cfg)
    train(cfg, run, make_cue_factory())
    with pytest.raises(UserError, match="n_agents=2, this task has 3"):
        evaluate_run(run.path, episodes=4, env_factory=make_cue_factory(n_agents=3))
    with pytest.raises(UserError, match="checkpoint '77' not found"):
        evaluate_run(run.path, episodes=4, env_factory=make_cue_factory(), checkpoint="77")


def test_resume_without_saved_buffer_keeps_the_metrics_prefix(tmp_path, make_config, make_cue_factory):
    factory = make_cue_factory()
    cfg = make_config("vdn", t_max=900, extra=["checkpoint.save_buffer=false"])
    run = RunFolder.create(tmp_path / "r", cfg)
    stopped = train(cfg, run, factory, should_stop=lambda c: c.last_ckpt_t > 0)
    assert not (run.checkpoints_dir / str(stopped.t_env) / "buffer.pt").exists()
    prefix = read_metrics(run.metrics_path)
    resumed = train(cfg, run, factory, resume=True)
    rows = read_metrics(run.metrics_path)
    assert resumed.t_env >= cfg.t_max > stopped.t_env
    assert rows[: len(prefix)] == prefix and len(rows) > len(prefix)
    assert int(rows[len(prefix)]["t_env"]) > stopped.t_env  # the first new row comes after the checkpoint
