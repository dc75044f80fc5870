"""The TD maths on hand-computed batches, masking, and learner invariants."""

from __future__ import annotations

import copy
from dataclasses import replace

import pytest
import torch

from trama_cli.config import Config
from trama_cli.learn.build import build
from trama_cli.learn.counters import Counters
from trama_cli.learn.episodes import Episodes
from trama_cli.learn.learner import QLearner, bootstrap_values, masked_td_loss, td_targets
from trama_cli.learn.loop import update_once
from trama_cli.learn.methods import EnvSpec
from trama_cli.learn.registry import build_method
from trama_cli.learn.runner import run_episodes
from trama_cli.nets.agent import RNNAgent, agent_input_dim

SPEC = EnvSpec(n_agents=2, n_actions=3, obs_dim=4, state_dim=7, episode_limit=5, unit_dim=3)


def test_double_q_target_on_a_hand_computed_batch():
    q_online = torch.tensor([[[[1.0, 5.0, 2.0], [3.0, 0.0, 9.0]]]])  # [B=1, T=1, A=2, n=3]
    q_target = torch.tensor([[[[10.0, 20.0, 30.0], [7.0, 8.0, 100.0]]]])
    avail = torch.tensor([[[[True, True, False], [True, True, False]]]])
    chosen, best_max, best = bootstrap_values(q_online, q_target, avail, double_q=True)
    # online argmax over available: agent 0 -> 1, agent 1 -> 0 (9.0 is unavailable)
    assert best.tolist() == [[[1, 0]]]
    assert chosen.tolist() == [[[20.0, 7.0]]]
    assert best_max.tolist() == [[[20.0, 8.0]]]
    reward, terminated = torch.tensor([[1.0]]), torch.tensor([[False]])
    y = td_targets(reward, terminated, chosen.sum(-1), gamma=0.9)  # VDN: Q_tot = sum
    assert y.item() == pytest.approx(1.0 + 0.9 * 27.0)
    single, _, _ = bootstrap_values(q_online, q_target, avail, double_q=False)
    assert td_targets(reward, terminated, single.sum(-1), 0.9).item() == pytest.approx(1.0 + 0.9 * 28.0)
    assert td_targets(reward, torch.tensor([[True]]), chosen.sum(-1), 0.9).item() == pytest.approx(1.0)


def test_masked_td_loss_ignores_padded_steps():
    q_tot = torch.tensor([[1.0, 2.0, 100.0]])
    targets = torch.tensor([[0.0, 0.0, -100.0]])
    mask = torch.tensor([[True, True, False]])
    loss, td_abs = masked_td_loss(q_tot, targets, mask)
    assert loss.item() == pytest.approx((1 + 4) / 2)
    assert td_abs.item() == pytest.approx(1.5)


def make_batch(seed: int = 0, lengths=(3, 1), terminal=(True, False)) -> Episodes:
    g = torch.Generator().manual_seed(seed)
    b, t, a, n = len(lengths), max(lengths), SPEC.n_agents, SPEC.n_actions
    lengths_t = torch.tensor(lengths)
    filled = torch.arange(t)[None] < lengths_t[:, None]
    terminated = (torch.arange(t)[None] == (lengths_t - 1)[:, None]) & torch.tensor(terminal)[:, None]
    avail = torch.rand(b, t + 1, a, n, generator=g) > 0.3
    avail[..., 0] = True
    return Episodes(
        obs=torch.randn(b, t + 1, a, SPEC.obs_dim, generator=g),
        state=torch.randn(b, t + 1, SPEC.state_dim, generator=g),
        avail=avail,
        actions=torch.zeros(b, t, a, dtype=torch.long),
        reward=torch.randn(b, t, generator=g),
        terminated=terminated,
        filled=filled,
        lengths=lengths_t,
        task_ids=torch.zeros(b, dtype=torch.long),
    )


def make_learner(method: str = "qmix", seed: int = 0) -> QLearner:
    torch.manual_seed(seed)
    cfg = Config(method=method)
    cfg = replace(cfg, learner=replace(cfg.learner, target_update_interval_episodes=20))
    m = build_method(cfg, SPEC, torch.Generator().manual_seed(0))
    agent = RNNAgent(agent_input_dim(SPEC.obs_dim, SPEC.n_actions, SPEC.n_agents), SPEC.n_actions, 16)
    return QLearner(agent, m.build_mixer(), m, cfg.learner)


def loss_and_grads(learner: QLearner, batch: Episodes) -> tuple[float, list[torch.Tensor]]:
    """The TD loss of one update on a copy of the learner, and the gradient it left on each parameter."""
    learner = copy.deepcopy(learner)
    metrics = learner.update(batch)
    grads = [torch.zeros_like(p) if p.grad is None else p.grad.detach().clone() for p in learner.params]
    return metrics["td_loss"], grads


@pytest.mark.parametrize("method", ["vdn", "qmix", "qplex"])
def test_padded_steps_change_nothing(method):
    learner = make_learner(method)
    batch = make_batch()
    loss, grads = loss_and_grads(learner, batch)
    assert sum(float(g.abs().sum()) for g in grads) > 0  # a real update: the comparison below means something
    noisy = copy.deepcopy(batch)
    # Episode 1 has length 1: transitions t >= 1 and observation slots t >= 2 are padding.
    noisy.reward[1, 1:] = 1e3
    noisy.actions[1, 1:] = 2
    noisy.obs[1, 2:] = 55.0
    noisy.state[1, 2:] = -9.0
    noisy.avail[1, 2:] = True
    loss2, grads2 = loss_and_grads(learner, noisy)
    assert loss2 == pytest.approx(loss, rel=1e-6)
    for g, g2 in zip(grads, grads2, strict=True):
        torch.testing.assert_close(g, g2)


def test_a_real_step_does_change_the_loss():
    learner = make_learner("qmix")
    batch = make_batch()
    loss, grads = loss_and_grads(learner, batch)
    changed = copy.deepcopy(batch)
    changed.reward[1, 0] += 1.0
    loss2, grads2 = loss_and_grads(learner, changed)
    assert loss2 != pytest.approx(loss)
    assert any(not torch.allclose(g, g2) for g, g2 in zip(grads, grads2, strict=True))


def test_learner_targets_match_a_manual_computation():
    learner = make_learner("vdn")
    with torch.no_grad():
        for p in learner.target_agent.parameters():
            p.add_(0.3)
    batch = make_batch(lengths=(3, 2), terminal=(True, False))
    last = torch.cat([torch.full_like(batch.actions[:, :1], -1), batch.actions], dim=1)
    from trama_cli.nets.agent import build_agent_inputs

    x = build_agent_inputs(batch.obs, last, SPEC.n_actions)
    h0 = torch.zeros(2, SPEC.n_agents, 16)
    with torch.no_grad():
        q, _ = learner.agent.unroll(x, h0)
        qt, _ = learner.target_agent.unroll(x, h0)
    y = torch.zeros(2, 3)
    for b in range(2):
        for t in range(int(batch.lengths[b])):
            nxt = 0.0
            if not batch.terminated[b, t]:
                for a in range(SPEC.n_agents):
                    avail = batch.avail[b, t + 1, a]
                    best = int(q[b, t + 1, a].masked_fill(~avail, -1e9).argmax())
                    nxt += float(qt[b, t + 1, a, best])
            y[b, t] = batch.reward[b, t] + 0.99 * nxt
    expected_mean = float(y[batch.filled].mean())
    metrics = learner.update(batch)
    assert metrics["target_mean"] == pytest.approx(expected_mean, rel=1e-5)


def test_update_moves_online_nets_only_and_leaves_the_batch_untouched():
    learner = make_learner("qplex")
    batch = make_batch()
    before_batch = copy.deepcopy(batch)
    target_before = [p.clone() for p in learner.target_agent.parameters()] + [p.clone() for p in learner.target_mixer.parameters()]
    online_before = [p.clone() for p in learner.params]
    learner.update(batch)
    targets_after = list(learner.target_agent.parameters()) + list(learner.target_mixer.parameters())
    for p0, p1 in zip(target_before, targets_after, strict=True):
        torch.testing.assert_close(p0, p1)
    moved = [not torch.equal(p0, p1) for p0, p1 in zip(online_before, learner.params, strict=True)]
    assert all(moved)
    for name in ("obs", "state", "avail", "actions", "reward", "terminated", "filled"):
        assert torch.equal(getattr(batch, name), getattr(before_batch, name)), name


def test_targets_are_copied_every_interval_episodes(make_config, make_cue_factory):
    c = build(make_config("qmix"), make_cue_factory())  # tiny config: interval 20 episodes
    episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
    c.buffer.insert(episodes)
    batch = c.buffer.sample(4, c.sample_gen)
    counters = Counters()
    update_once(c, counters, batch, t_env=0, episode=5)
    assert not all(torch.equal(a, b) for a, b in zip(c.agent.parameters(), c.learner.target_agent.parameters(), strict=True))
    update_once(c, counters, batch, t_env=0, episode=20)
    for a, b in zip(c.agent.state_dict().values(), c.learner.target_agent.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    assert counters.last_target_copy_episode == 20


def test_state_dict_round_trips_to_equal_values():
    learner = make_learner("qplex")
    learner.update(make_batch())
    other = make_learner("qplex", seed=9)
    other.load_state_dict(learner.state_dict())
    for (k, a), b in zip(learner.state_dict()["agent"].items(), other.state_dict()["agent"].values(), strict=True):
        torch.testing.assert_close(a, b, msg=k)
    m1, m2 = learner.update(make_batch(1)), other.update(make_batch(1))
    assert m1["td_loss"] == pytest.approx(m2["td_loss"], rel=1e-6)


@pytest.mark.parametrize("method", ["qmix", "qplex"])
def test_compiled_gru_kernel_gives_the_same_update_as_torch_gru(method):
    from trama_cli.nets.gru_sequence import kernel_available

    if not kernel_available():
        pytest.skip("the compiled GRU kernel does not build here")
    learner = make_learner(method)
    # The kernel skips padded steps (all of them when episodes come longest first, as sampled; some otherwise).
    for batch in (make_batch(), make_batch(lengths=(1, 4, 2), terminal=(True, False, False))):
        runs = {}
        for kernel in ("aten", "cpp"):
            other = copy.deepcopy(learner)
            other.cfg = replace(other.cfg, gru_kernel=kernel)
            runs[kernel] = loss_and_grads(other, batch)
        assert runs["cpp"][0] == pytest.approx(runs["aten"][0], rel=1e-5)
        for p_cpp, p_aten in zip(runs["cpp"][1], runs["aten"][1], strict=True):
            torch.testing.assert_close(p_cpp, p_aten, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("method", ["qmix", "qplex"])
def test_packed_unrolls_give_the_update_of_the_full_grid(method, monkeypatch):
    """The learner's unrolls run on the episodes' own slots only (nets/agent.py `steps`); the loss and every
    gradient equal those of unrolling the whole padded grid, to float rounding (1e-5 relative)."""
    learner = make_learner(method)
    batch = make_batch(seed=3, lengths=(6, 4, 4, 1), terminal=(True, False, True, True))
    packed_loss, packed_grads = loss_and_grads(learner, batch)
    full_unroll = RNNAgent.unroll
    monkeypatch.setattr(RNNAgent, "unroll", lambda self, x, h0, kernel="auto", extra=None, steps=None:
                        full_unroll(self, x, h0, kernel, extra, None))
    grid_loss, grid_grads = loss_and_grads(learner, batch)
    assert sum(float(g.abs().sum()) for g in grid_grads) > 0
    assert packed_loss == pytest.approx(grid_loss, rel=1e-5)
    for g, g_grid in zip(packed_grads, grid_grads, strict=True):
        assert float((g - g_grid).abs().max() / g_grid.abs().max().clamp(min=1e-8)) < 1e-5


def test_qplex_attention_regulariser_is_a_mean_over_the_whole_grid_as_in_dmaq_qatten():
    """The released learner's regulariser averages over every [B, T] slot of s_0..s_{T-1}: real transitions, each
    shorter episode's final state and zero padding (logits 0), not over real transitions only. Padding left in
    our buffer is never read."""
    learner = make_learner("qplex")
    learner.mixer.attention_reg_coef = 0.001
    batch = make_batch(lengths=(4, 2, 1), terminal=(True, True, False))
    b, t = batch.filled.shape
    grid = batch.state[:, :-1].clone()
    for i, length in enumerate(batch.lengths.tolist()):
        grid[i, length + 1:] = 0.0  # PyMARL's padding: zeros past each episode's final state
    want = learner.mixer.attention_regulariser(grid.reshape(b * t, -1))
    assert want > 0
    n = SPEC.n_actions
    q, q_target = torch.randn(b, t + 1, SPEC.n_agents, n), torch.randn(b, t + 1, SPEC.n_agents, n)
    avail = batch.avail.clone()
    terms = learner._q_tot_td(batch, q, q_target, avail)
    torch.testing.assert_close(terms.aux, want)
    noisy = copy.deepcopy(batch)
    noisy.state[1, 3:] = 77.0  # past episode 1's final state (slot 2): garbage our buffer may hold there
    torch.testing.assert_close(learner._q_tot_td(noisy, q, q_target, avail).aux, want)
    learner.mixer.attention_reg_coef = 0.0
    assert float(learner._q_tot_td(batch, q, q_target, avail).aux) == 0.0


@pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch without oneDNN")
@pytest.mark.parametrize("method", ["qmix", "qplex"])
def test_onednn_matmuls_give_the_update_of_atens(method, monkeypatch):
    """learner.cpu_matmul=onednn (nets/linear.py) changes an update's loss and gradients by float rounding only:
    every product of the agent, its GRU's input projection and the mixer on oneDNN, rows padded from 4 on."""
    from trama_cli.nets import linear

    monkeypatch.setattr(linear, "MIN_MACS", 0)
    monkeypatch.setattr(linear, "_EXACT_ROWS", 4)
    learner = make_learner(method)
    batch = make_batch(seed=4, lengths=(5, 3, 3, 1), terminal=(True, False, True, True))
    runs = {}
    for backend in ("aten", "onednn"):
        linear.use(backend)
        runs[backend] = loss_and_grads(learner, batch)
    assert sum(float(g.abs().sum()) for g in runs["aten"][1]) > 0
    assert runs["onednn"][0] == pytest.approx(runs["aten"][0], rel=1e-5)
    for g, g_aten in zip(runs["onednn"][1], runs["aten"][1], strict=True):
        assert float((g - g_aten).abs().max() / g_aten.abs().max().clamp(min=1e-8)) < 1e-5
