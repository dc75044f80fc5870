"""The TRAMA method's hooks inside the training core: rollouts, learner losses and gradients, VQ-VAE schedule,
code sequences, clustering + labels, test metrics, checkpoints. Built on the cue-match env (seconds)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from trama_cli import schema
from trama_cli.errors import UserError
from trama_cli.learn.build import build
from trama_cli.learn.checkpoint import saved_counters
from trama_cli.learn.counters import Counters
from trama_cli.learn.loop import after_store, train, update_once
from trama_cli.learn.runner import run_episodes
from trama_cli.methods.trama import (
    CLASS_FIELD,
    CODES_FIELD,
    LABEL_FIELD,
    TramaMethod,
    majority_class,
    state_mask,
)
from trama_cli.nets.agent import build_agent_inputs
from trama_cli.nets.mixers import QMixer, QPLEXMixer
from trama_cli.runs import STATE_FILE, RunFolder, load_checkpoint_file, read_metrics

TRAMA_TINY = [
    "trama.n_cl=3",
    "trama.n_codes=32",
    "trama.cluster_start_t_env=1000000000",  # tests call cluster() themselves
    "trama.cluster_min_samples=40",
    "trama.cluster_interval_episodes=40",
    "trama.classifier_epochs=50",
]


def _cfg(make_config, extra=None, t_max=1500, seed=0):
    return make_config("trama", t_max=t_max, seed=seed, extra=TRAMA_TINY + (extra or []))


def _filled_buffer(c, rounds=6):
    for _ in range(rounds):
        episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
        slots = c.buffer.insert(episodes)
        c.method.on_episodes_stored(c.buffer, slots, t_env=0, episode=0)  # codes only: the loop's schedule clusters
    return c


def test_mixer_choice_and_agent_input(make_config, make_cue_factory):
    for mixer, mixer_cls in (("qplex", QPLEXMixer), ("qmix", QMixer)):
        c = build(_cfg(make_config, [f"trama.mixer={mixer}"]), make_cue_factory())
        assert type(c.method) is TramaMethod and isinstance(c.learner.mixer, mixer_cls)
        # Q-network input = [obs, last action, agent id, g] with g 32-d (f_g) ...
        assert c.agent.input_dim == c.spec.obs_dim + c.spec.n_actions + c.spec.n_agents + 32
    # ... or the one-hot itself under the one-hot ablation
    c = build(_cfg(make_config, ["trama.class_repr=one_hot"]), make_cue_factory())
    assert c.method.extra_dim == 3


def test_rollout_samples_classes_in_training_and_takes_argmax_at_test(make_config, make_cue_factory):
    c = build(_cfg(make_config), make_cue_factory())
    m = c.method
    train_eps, _ = run_episodes(c.env, c.agent, m, epsilon=0.5, test=False, generator=c.explore_gen)
    test_eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    for eps in (train_eps, test_eps):
        cls = eps.fields[CLASS_FIELD][:, : eps.max_t].long()  # [B, T, A]
        acted = eps.filled[..., None].expand_as(cls)
        assert bool((cls[acted] >= 0).all() & (cls[acted] < 3).all()) and bool((cls[~acted] == -1).all())
    # Recompute pi_zeta over the test episodes: the recorded class is its argmax at every acting step.
    last = torch.cat([torch.full_like(test_eps.actions[:, :1], -1), test_eps.actions], dim=1)
    inputs = build_agent_inputs(test_eps.obs, last, c.spec.n_actions)[:, : test_eps.max_t]
    with torch.no_grad():
        greedy = m.predictor(inputs)[0].argmax(-1)
    acted = test_eps.filled[..., None].expand_as(greedy)
    assert torch.equal(test_eps.fields[CLASS_FIELD][:, : test_eps.max_t].long()[acted], greedy[acted])
    # Training rollouts sample: with an untrained predictor (near-uniform softmax) not every step is the argmax.
    last = torch.cat([torch.full_like(train_eps.actions[:, :1], -1), train_eps.actions], dim=1)
    inputs = build_agent_inputs(train_eps.obs, last, c.spec.n_actions)[:, : train_eps.max_t]
    with torch.no_grad():
        greedy = m.predictor(inputs)[0].argmax(-1)
    acted = train_eps.filled[..., None].expand_as(greedy)
    assert not torch.equal(train_eps.fields[CLASS_FIELD][:, : train_eps.max_t].long()[acted], greedy[acted])


def _class_inputs_seen(method):
    """Record the class the agents act on at every rollout step, read back from the g they are given: each
    agent's extra input must be exactly one row of f_g's table."""
    seen = []
    step = method.rollout_step

    def recording(inputs, state, ctx):
        extra, fields, state = step(inputs, state, ctx)
        with torch.no_grad():
            table = method.class_repr.table(extra.device)  # [K, E]
        match = (extra[..., None, :] == table).all(-1)  # [B, A, K]
        assert bool((match.sum(-1) == 1).all()), "an agent's g is not one class's f_g"
        seen.append(match.long().argmax(-1))
        return extra, fields, state

    method.rollout_step = recording
    return seen


def test_random_class_input_feeds_a_held_uniform_class_and_records_the_predictors(make_config, make_cue_factory):
    c = build(_cfg(make_config), make_cue_factory())
    m = c.method
    seen = _class_inputs_seen(m)
    m.set_class_input("random", torch.Generator().manual_seed(5))
    test_eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    drawn = torch.randint(3, test_eps.fields[CLASS_FIELD].shape[::2], generator=torch.Generator().manual_seed(5))
    # The agents act on one class per agent and episode, drawn from the given generator, at every step ...
    assert len(seen) == test_eps.max_t and all(torch.equal(k, drawn) for k in seen)
    assert len(set(drawn.flatten().tolist())) == 3  # uniform over the n_cl classes
    # ... while the recorded classes stay pi_zeta's argmax (its confidence is reported as usual).
    last = torch.cat([torch.full_like(test_eps.actions[:, :1], -1), test_eps.actions], dim=1)
    inputs = build_agent_inputs(test_eps.obs, last, c.spec.n_actions)[:, : test_eps.max_t]
    with torch.no_grad():
        greedy = m.predictor(inputs)[0].argmax(-1)
    acted = test_eps.filled[..., None].expand_as(greedy)
    recorded = test_eps.fields[CLASS_FIELD][:, : test_eps.max_t].long()
    assert torch.equal(recorded[acted], greedy[acted])
    assert not torch.equal(recorded[:, 0], drawn)
    # Training rollouts are never ablated: f_g gets exactly the recorded (sampled) classes.
    seen.clear()
    train_eps, _ = run_episodes(c.env, c.agent, m, epsilon=0.5, test=False, generator=c.explore_gen)
    classes = train_eps.fields[CLASS_FIELD].long()
    assert all(torch.equal(k[train_eps.filled[:, t]], classes[:, t][train_eps.filled[:, t]]) for t, k in enumerate(seen))
    with pytest.raises(UserError, match="unknown class input 'zero'"):
        m.set_class_input("zero")


def _greedy_classes(m, c, eps):
    last = torch.cat([torch.full_like(eps.actions[:, :1], -1), eps.actions], dim=1)
    inputs = build_agent_inputs(eps.obs, last, c.spec.n_actions)[:, : eps.max_t]
    with torch.no_grad():
        return m.predictor(inputs)[0].argmax(-1)  # [B, T, A]


def test_fixed_oracle_and_matched_random_class_inputs(make_config, make_cue_factory):
    c = build(_cfg(make_config), make_cue_factory())
    m = c.method
    seen = _class_inputs_seen(m)
    # fixed-<k>: every agent on k at every step; a class the run lacks is refused.
    m.set_class_input("fixed-2")
    eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    assert len(seen) == eps.max_t and all(bool((k == 2).all()) for k in seen)
    with pytest.raises(UserError, match="the run has classes 0..2"):
        m.set_class_input("fixed-3")
    # oracle: the class of each env's task id, from the table, held for the episode.
    seen.clear()
    table = torch.tensor([2, 0, 1, 1, 0, 2, 1, 0])
    m.set_class_input("oracle", oracle_classes=table)
    eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    want = table[eps.task_ids.long()][:, None].expand(-1, c.spec.n_agents)
    assert all(torch.equal(k, want) for k in seen)
    # matched-random: per agent and episode a held uniform class, or (with probability 1/n_cl) pi_zeta's own.
    seen.clear()
    m.set_class_input("matched-random", torch.Generator().manual_seed(7))
    eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    gen = torch.Generator().manual_seed(7)
    shape = (eps.obs.shape[0], c.spec.n_agents)
    drawn, keep = torch.randint(3, shape, generator=gen), torch.rand(shape, generator=gen) < 1 / 3
    assert 0 < int(keep.sum()) < keep.numel()
    greedy = _greedy_classes(m, c, eps)
    for t, k in enumerate(seen):
        live = eps.filled[:, t]
        assert torch.equal(k[live], torch.where(keep, greedy[:, t], drawn)[live])
    # The classes recorded are pi_zeta's in every mode.
    acted = eps.filled[..., None].expand_as(greedy)
    assert torch.equal(eps.fields[CLASS_FIELD][:, : eps.max_t].long()[acted], greedy[acted])


def test_constant_class_ablation_feeds_class_zero_everywhere_and_keeps_pi_zeta(make_config, make_cue_factory):
    c = build(_cfg(make_config, ["trama.constant_class=true"]), make_cue_factory())
    m = c.method
    seen = _class_inputs_seen(m)
    train_eps, _ = run_episodes(c.env, c.agent, m, epsilon=0.5, test=False, generator=c.explore_gen)
    test_eps, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    # Every rollout step, training and test, acts on class 0 ...
    assert len(seen) == train_eps.max_t + test_eps.max_t and all(bool((k == 0).all()) for k in seen)
    # ... while pi_zeta's classes are still recorded (a sampled mix in training, so not all zero).
    cls = train_eps.fields[CLASS_FIELD][:, : train_eps.max_t].long()
    assert len(set(cls[train_eps.filled[..., None].expand_as(cls)].tolist())) == 3
    # The learner's Q-networks see class 0 too, online and target, whatever was recorded.
    c.buffer.insert(train_eps)
    batch = c.buffer.sample(4, c.sample_gen)
    inputs = torch.zeros(*batch.obs.shape[:3], 1)
    for target in (False, True):
        assert bool((m.learn_extra(batch, inputs, target=target).index == 0).all())
    plain = build(_cfg(make_config), make_cue_factory()).method
    assert not bool((plain.learn_extra(batch, inputs, target=False).index == 0).all())


def test_training_rollouts_log_how_often_the_sampled_class_is_the_argmax(make_config, make_cue_factory):
    c = build(_cfg(make_config), make_cue_factory())
    m = c.method
    train_eps, _ = run_episodes(c.env, c.agent, m, epsilon=0.5, test=False, generator=c.explore_gen)
    # Recompute pi_zeta over the round: the share of acting agent-steps whose sample equals the argmax.
    last = torch.cat([torch.full_like(train_eps.actions[:, :1], -1), train_eps.actions], dim=1)
    inputs = build_agent_inputs(train_eps.obs, last, c.spec.n_actions)[:, : train_eps.max_t]
    with torch.no_grad():
        probs = torch.softmax(m.predictor(inputs)[0], -1)
    acted = train_eps.filled[..., None].expand(*probs.shape[:3])
    sampled = train_eps.fields[CLASS_FIELD][:, : train_eps.max_t].long()
    want_agree = float((sampled == probs.argmax(-1))[acted].double().mean())
    want_top = float(probs.max(-1).values[acted].double().mean())
    # A test round in between does not count (it takes the argmax).
    run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    c.buffer.insert(train_eps)
    rows = m.after_update(c.buffer.sample(4, c.sample_gen), 0, 0, c.buffer)
    assert rows[schema.TRAIN_CLASS_SAMPLE_IS_ARGMAX] == pytest.approx(want_agree, abs=1e-9)
    assert rows[schema.TRAIN_CLASS_TOP_PROB] == pytest.approx(want_top, rel=1e-6)
    assert 1 / 3 < want_top < 1 and 0 < want_agree < 1


def test_codes_stored_on_insert_and_refreshed_when_sampled(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=3)
    m = c.method
    stored = c.buffer.gather(torch.arange(len(c.buffer)))
    assert torch.equal(stored.fields[CODES_FIELD].long(), m.encode(stored))
    assert bool((stored.fields[CODES_FIELD][~state_mask(stored)] == -1).all())
    # After the encoder moves, a sampled episode gets its sequence re-encoded and written back.
    with torch.no_grad():
        for p in m.vqvae.encoder.parameters():
            p.add_(torch.randn_like(p))
    batch = c.buffer.sample(16, c.sample_gen)
    m.before_update(batch, t_env=0, episode=1)
    c.learner.update(batch)
    m.after_update(batch, 0, 1, c.buffer)
    again = c.buffer.gather(batch.slots)
    assert torch.equal(again.fields[CODES_FIELD].long(), m.encode(again))


def _update(c, counters, episode, t_env=0):
    """One learner update as the loop makes it (the schedule's VQ-VAE step and target copies included)."""
    batch = c.buffer.sample(16, c.sample_gen)
    values = update_once(c, counters, batch, t_env, episode)
    metrics = {k.removeprefix("train/"): v for k, v in values.items() if k.startswith("train/")}
    rows = {k: v for k, v in values.items() if not k.startswith("train/")}
    return batch, metrics, rows


def test_clustering_labels_buffer_trains_classifier_and_labels_new_episodes(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=6)
    m = c.method
    assert bool((c.buffer.fields[LABEL_FIELD][: len(c.buffer)] == -1).all()) and not m.classifier.trained
    rows = m.cluster(c.buffer)
    for key in (schema.CLUSTER_SILHOUETTE, schema.CLUSTER_N_CL, schema.CLUSTER_ARI, schema.CLUSTER_NMI,
                schema.CLUSTER_CLASSIFIER_LOSS):
        assert key in rows
    assert schema.CLUSTER_PRESERVED not in rows  # nothing to preserve the first time
    stored_codes = c.buffer.fields[CODES_FIELD][: len(c.buffer)].long()  # M >= len(buffer): every slot clustered
    assert rows[schema.CLUSTER_CODES_IN_USE] == len(set(stored_codes[stored_codes >= 0].tolist()))
    assert rows[schema.CLUSTER_ACCEPTED] == 1.0
    labels = c.buffer.fields[LABEL_FIELD][: len(c.buffer)].long()
    assert bool((labels >= 0).all() & (labels < 3).all()) and m.classifier.trained
    # Re-clustering the same sequences from the carried centroids keeps every label.
    again = m.cluster(c.buffer)
    assert again[schema.CLUSTER_PRESERVED] == 1.0
    assert torch.equal(c.buffer.fields[LABEL_FIELD][: len(c.buffer)].long(), labels)
    # Unlabelled sampled episodes get f_psi's class; labelled ones keep theirs.
    episodes, _ = run_episodes(c.env, c.agent, m, epsilon=1.0, test=False, generator=c.explore_gen)
    slots = c.buffer.insert(episodes)
    m.on_episodes_stored(c.buffer, slots, t_env=0, episode=0)
    batch = c.buffer.gather(torch.cat([slots, torch.tensor([0, 1])]))
    stored = batch.fields[LABEL_FIELD].clone()
    assert bool((stored[:-2] == -1).all())
    m.before_update(batch, 0, 1)
    filled = batch.fields[LABEL_FIELD]
    assert torch.equal(filled[-2:], stored[-2:].long())
    assert torch.equal(filled[:-2], m.label_with_classifier(m.encode(batch))[:-2])


def test_task_ids_never_reach_agents_or_labels(make_config, make_cue_factory):
    """Same seed, shuffled ground-truth task ids: identical classes, codes and cluster labels; only ARI moves."""
    outcomes = []
    for shuffle in (False, True):
        c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=6)
        if shuffle:
            c.buffer.task_ids[: len(c.buffer)] = c.buffer.task_ids[: len(c.buffer)].flip(0)
        rows = c.method.cluster(c.buffer)
        n = len(c.buffer)
        outcomes.append((c.buffer.fields[CLASS_FIELD][:n].clone(), c.buffer.fields[CODES_FIELD][:n].clone(),
                         c.buffer.fields[LABEL_FIELD][:n].clone(), rows[schema.CLUSTER_ARI]))
    for a, b in zip(outcomes[0][:3], outcomes[1][:3], strict=True):
        assert torch.equal(a, b)
    assert outcomes[0][3] != outcomes[1][3]


def test_predictor_and_f_g_gradients_and_frozen_option(make_config, make_cue_factory):
    for frozen in (False, True):
        c = _filled_buffer(build(_cfg(make_config, [f"trama.class_repr_frozen={str(frozen).lower()}"]),
                                 make_cue_factory()), rounds=6)
        m = c.method
        m.cluster(c.buffer)  # labels exist: the predictor's CE is active
        f_g_before = [p.detach().clone() for p in m.class_repr.parameters()]
        pred_before = [p.detach().clone() for p in m.predictor.parameters()]
        _, metrics, rows = _update(c, Counters(), 1)
        assert rows[schema.PREDICTOR_LOSS] > 0
        assert metrics["loss"] > metrics["td_loss"]  # 0.1 x CE is in the RL loss
        assert all(not torch.equal(a, b) for a, b in zip(pred_before, m.predictor.parameters(), strict=True))
        moved = [not torch.equal(a, b) for a, b in zip(f_g_before, m.class_repr.parameters(), strict=True)]
        assert all(moved) if not frozen else not any(moved)


def test_predictor_loss_is_zero_before_any_label(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=3)
    _, metrics, rows = _update(c, Counters(), 1)
    assert rows[schema.PREDICTOR_LOSS] == 0.0
    assert metrics["loss"] == pytest.approx(metrics["td_loss"], abs=1e-6)


def test_vqvae_steps_on_schedule_and_logs_every_update(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config, ["trama.vqvae_update_interval_episodes=3"]), make_cue_factory()), 3)
    m = c.method
    stepped = []
    counters = Counters()
    for episode in range(1, 8):
        before = [p.detach().clone() for p in m.vqvae.parameters()]
        _, _, rows = _update(c, counters, episode)
        stepped.append(any(not torch.equal(a, b) for a, b in zip(before, m.vqvae.parameters(), strict=True)))
        assert schema.VQ_CODES_IN_USE in rows
        # Every update reports the losses of the latest VQ-VAE step (none before the first one).
        vq_keys = (schema.VQ_RECON, schema.VQ_VQ, schema.VQ_COMMIT, schema.VQ_COVERAGE)
        assert all(k in rows for k in vq_keys) == any(stepped)
        if stepped[-1]:
            last_step = {k: rows[k] for k in vq_keys}
        elif any(stepped):
            assert {k: rows[k] for k in vq_keys} == last_step
    assert stepped == [False, False, True, False, False, True, False]


def test_target_f_g_follows_the_learner_target_copies(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=6)  # target interval 20 episodes
    m = c.method
    m.cluster(c.buffer)
    counters = Counters()
    for episode in (5, 10, 21):
        _update(c, counters, episode)
        same_agent = all(torch.equal(a, b) for a, b in zip(c.learner.agent.parameters(),
                                                             c.learner.target_agent.parameters(), strict=True))
        same_fg = all(torch.equal(a, b) for a, b in zip(m.class_repr.parameters(),
                                                          m.target_class_repr.parameters(), strict=True))
        assert same_agent == same_fg == (episode == 21)


def test_adaptive_n_cl_masks_inactive_classes(make_config, make_cue_factory):
    c = build(_cfg(make_config, ["trama.n_cl=2", "trama.adaptive_n_cl=true", "trama.n_cl_max=6"]), make_cue_factory())
    assert c.method.k_max == 6 and c.method.n_cl == 2
    episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
    assert int(episodes.fields[CLASS_FIELD].max()) <= 1


def test_test_metrics_and_eval_columns(make_config, make_cue_factory):
    c = _filled_buffer(build(_cfg(make_config), make_cue_factory()), rounds=6)
    m = c.method
    episodes, _ = run_episodes(c.test_env, c.agent, m, epsilon=0.0, test=True, generator=c.explore_gen)
    assert m.test_metrics(episodes) == {}  # no classifier yet: no accuracy to report
    m.cluster(c.buffer)
    metrics = m.test_metrics(episodes)
    labels = m.label_with_classifier(m.encode(episodes))
    cls0 = episodes.fields[CLASS_FIELD][:, 0].long()  # every episode acts at t = 0
    assert metrics[schema.pred_acc_key(0)] == pytest.approx(float((cls0 == labels[:, None]).float().mean()))
    cols = m.eval_columns(episodes)
    assert set(cols) == set(schema.TRAMA_EVAL_COLUMNS)


def test_majority_class_by_hand():
    classes = torch.tensor([[[0, 1], [1, 1], [-1, -1]], [[2, 2], [0, 0], [0, 0]]])  # [B=2, T=3, A=2]
    filled = torch.tensor([[True, True, False], [True, True, False]])
    majority, share = majority_class(classes, filled, 3)
    # Episode 2 ties class 2 (seen first) with class 0, 2 votes each: the lower class wins.
    assert majority.tolist() == [1, 0]
    assert majority[0] == 1 and share[0] == pytest.approx(0.75) and share[1] == pytest.approx(0.5)
    empty_major, empty_share = majority_class(classes, torch.zeros(2, 3, dtype=torch.bool), 3)
    assert empty_major.tolist() == [-1, -1] and bool(torch.isnan(empty_share).all())


def test_state_dict_round_trip(make_config, make_cue_factory):
    cfg = _cfg(make_config)
    c = _filled_buffer(build(cfg, make_cue_factory()), rounds=6)
    c.method.cluster(c.buffer)
    _update(c, Counters(), 1)
    state = c.method.state_dict()
    fresh = build(cfg, make_cue_factory()).method
    assert isinstance(fresh, TramaMethod)
    fresh.load_state_dict(state)
    again = fresh.state_dict()
    for key in ("predictor", "class_repr", "target_class_repr", "vqvae"):
        for name, tensor in state[key].items():
            assert torch.equal(tensor, again[key][name]), (key, name)
    assert torch.equal(state["clusterer"]["centroids"], again["clusterer"]["centroids"])
    assert state["counters"] == again["counters"]
    probe = torch.randn(7, 4)
    assert torch.equal(c.method.classifier.predict(probe), fresh.classifier.predict(probe))


def test_resume_continues_exactly(tmp_path, make_config, make_cue_factory):
    """A TRAMA run stopped at a checkpoint and resumed writes the same metrics as an uninterrupted run."""
    cfg = _cfg(make_config, ["trama.cluster_start_t_env=0", "trama.cluster_min_samples=24", "trama.cluster_interval_episodes=24"], t_max=700)
    straight = RunFolder.create(tmp_path / "straight", cfg)
    train(cfg, straight, make_cue_factory())
    parted = RunFolder.create(tmp_path / "parted", cfg)
    train(cfg, parted, make_cue_factory(), should_stop=lambda k: k.t_env >= 600)
    train(cfg, parted, make_cue_factory(), resume=True)

    def values(run):
        return [(r["t_env"], r["key"], r["value"]) for r in read_metrics(run.metrics_path)
                if not r["key"].startswith("charts/")]

    a, b = values(straight), values(parted)
    assert any(k == schema.CLUSTER_SILHOUETTE for _, k, _ in a)
    assert a == b


SCHEDULE_COUNTERS = ("last_vq_step_episode", "last_cluster_episode", "last_cluster_t_env", "ever_clustered")


def as_saved_before_the_loop_kept_the_schedule(state):
    """A checkpoint state in the earlier layout: the target-copy counter in the learner's state (and a copy as
    TRAMA's f_g counter), the VQ-VAE and clustering counters in TRAMA's method state."""
    counters = dict(state["counters"])
    target_copy = counters.pop("last_target_copy_episode")
    state["learner"]["last_target_update_episode"] = target_copy
    state["method_state"]["counters"].update({k: counters.pop(k) for k in SCHEDULE_COUNTERS},
                                             last_target_copy_episode=target_copy)
    state["counters"] = counters
    return state


def test_a_checkpoint_with_the_schedule_in_learner_and_method_resumes_exactly(tmp_path, make_config, make_cue_factory):
    cfg = _cfg(make_config, ["trama.cluster_start_t_env=0", "trama.cluster_min_samples=24", "trama.cluster_interval_episodes=24"], t_max=700)
    straight = RunFolder.create(tmp_path / "straight", cfg)
    train(cfg, straight, make_cue_factory())
    parted = RunFolder.create(tmp_path / "parted", cfg)
    stopped = train(cfg, parted, make_cue_factory(), should_stop=lambda k: k.t_env >= 600)
    # Every schedule counter is past its start, so one read back as 0 would move a copy, step or clustering.
    assert stopped.last_target_copy_episode > 0 and stopped.last_vq_step_episode > 0 and stopped.ever_clustered
    latest = parted.checkpoints_dir / str(parted.checkpoint_steps()[-1]) / STATE_FILE
    torch.save(as_saved_before_the_loop_kept_the_schedule(load_checkpoint_file(latest)), latest)
    train(cfg, parted, make_cue_factory(), resume=True)

    def values(run):
        return [(r["t_env"], r["key"], r["value"]) for r in read_metrics(run.metrics_path)
                if not r["key"].startswith("charts/")]

    assert values(straight) == values(parted)


def test_recorded_classes_repeat_the_last_class_after_the_end():
    from trama_cli.learn.episodes import Episodes
    from trama_cli.methods.trama import recorded_classes

    cls = torch.tensor([[[0, 1], [2, 2], [-1, -1], [-1, -1]], [[1, 0], [-1, -1], [-1, -1], [-1, -1]]])  # [2, T+1=4, 2]
    z = torch.zeros(2, 4)
    batch = Episodes(obs=z[..., None, None], state=z[..., None], avail=z[..., None, None].bool(),
                     actions=torch.zeros(2, 3, 2, dtype=torch.long), reward=z[:, :3], terminated=z[:, :3].bool(),
                     filled=z[:, :3].bool(), lengths=torch.tensor([2, 1]), task_ids=torch.zeros(2, dtype=torch.long),
                     fields={CLASS_FIELD: cls})
    assert recorded_classes(batch).tolist() == [[[0, 1], [2, 2], [2, 2], [2, 2]], [[1, 0], [1, 0], [1, 0], [1, 0]]]


def test_adaptive_n_cl_moves_within_bounds_during_training(tmp_path, make_config, make_cue_factory):
    cfg = _cfg(make_config, ["trama.n_cl=2", "trama.adaptive_n_cl=true", "trama.n_cl_max=5", "trama.cluster_start_t_env=0",
                             "trama.cluster_interval_episodes=40"], t_max=700)
    run = RunFolder.create(tmp_path / "run", cfg)
    train(cfg, run, make_cue_factory())
    n_cl = [float(r["value"]) for r in read_metrics(run.metrics_path) if r["key"] == schema.CLUSTER_N_CL]
    assert len(set(n_cl)) > 1 and all(2 <= k <= 5 for k in n_cl)  # it moved, one step at a time
    assert all(abs(a - b) <= 1 for a, b in zip(n_cl, n_cl[1:], strict=False))


def test_released_t_env_interval_clusters_when_due_and_survives_a_checkpoint(make_config, make_cue_factory):
    extra = ["trama.cluster_start_t_env=0", "trama.cluster_interval_episodes=1000000", "trama.cluster_interval_t_env=100"]
    c = _filled_buffer(build(_cfg(make_config, extra), make_cue_factory()), rounds=6)
    slots = torch.tensor([0])
    counters = Counters()
    assert after_store(c, counters, slots, t_env=1000, episode=1)  # the first: as soon as allowed
    restored = build(_cfg(make_config, extra), make_cue_factory()).method
    restored.load_state_dict(c.method.state_dict())
    checkpointed = saved_counters({"counters": dataclasses.asdict(counters)})  # the loop's checkpoint round trip
    for run, run_counters in ((c, counters), (dataclasses.replace(c, method=restored), checkpointed)):
        # n_psi far away: due by the t_env interval alone, 100 steps after the last
        assert not after_store(run, run_counters, slots, t_env=1099, episode=2)
        assert schema.CLUSTER_ACCEPTED in after_store(run, run_counters, slots, t_env=1100, episode=3)
