"""The recurrent agent and epsilon-greedy selection."""

from __future__ import annotations

import pytest
import torch

from trama_cli.nets.agent import (
    IndexedExtra,
    RNNAgent,
    build_agent_inputs,
    epsilon_at,
    epsilon_greedy,
    greedy_actions,
)
from trama_cli.nets.trajectory_class import ClassRepresentation


@pytest.mark.parametrize("n_agents", [1, 3])
def test_unroll_equals_stepping_with_carried_hidden_state(n_agents):
    torch.manual_seed(0)
    agent = RNNAgent(input_dim=6, n_actions=4, hidden_dim=8)
    x = torch.randn(2, 5, n_agents, 6)
    h0 = torch.randn(2, n_agents, 8)
    q_seq, h_seq = agent.unroll(x, h0)
    h = h0
    for t in range(5):
        q_t, h = agent.step(x[:, t], h)
        torch.testing.assert_close(q_t, q_seq[:, t])
    torch.testing.assert_close(h, h_seq)
    assert q_seq.shape == (2, 5, n_agents, 4)


def test_agents_differ_only_through_their_inputs():
    torch.manual_seed(0)
    agent = RNNAgent(input_dim=6, n_actions=4, hidden_dim=8)
    x = torch.randn(1, 3, 1, 6).expand(1, 3, 2, 6)  # two agents, identical inputs
    q, _ = agent.unroll(x, torch.zeros(1, 2, 8))
    torch.testing.assert_close(q[:, :, 0], q[:, :, 1])


@pytest.mark.parametrize(("mode", "frozen"), [("mlp", False), ("mlp", True), ("one_hot", False)])
def test_indexed_extra_equals_the_concatenated_input(mode, frozen):
    """fc1 over (table, class index) is fc1 over [inputs, table[k]]: same Q-values, same gradients for the
    agent and for f_g (none when frozen)."""
    torch.manual_seed(0)
    n_cl, f = 3, 6
    rep = ClassRepresentation(n_cl, dim=5, mode=mode, frozen=frozen)
    agent = RNNAgent(input_dim=f + rep.out_dim, n_actions=4, hidden_dim=8)
    x = torch.randn(2, 5, 3, f)
    k = torch.randint(0, n_cl, (2, 5, 3))
    h0 = torch.randn(2, 3, 8)
    grads = []
    for extra in (rep(k), IndexedExtra(rep.table(), k)):
        agent.zero_grad()
        rep.zero_grad()
        q, h = agent.unroll(x, h0, extra=extra)
        (q.pow(2).sum() + h.sum()).backward()
        grads.append((q.detach(), [p.grad.clone() for p in agent.parameters()],
                      [None if p.grad is None else p.grad.clone() for p in rep.parameters()]))
    (q_dense, agent_dense, rep_dense), (q_idx, agent_idx, rep_idx) = grads
    torch.testing.assert_close(q_idx, q_dense)
    for a, b in zip(agent_idx, agent_dense, strict=True):
        torch.testing.assert_close(a, b)
    for a, b in zip(rep_idx, rep_dense, strict=True):
        assert (a is None) == (b is None) == frozen
        if a is not None:
            torch.testing.assert_close(a, b)
    assert mode == "one_hot" or frozen or any(g.abs().sum() > 0 for g in rep_idx)
    # input_dim 6 + E, so F must be 6 whatever E is
    with pytest.raises(ValueError, match=r"RNNAgent: inputs has shape \(2, 5, 3, 5\), expected \(2, 5, 3, 6\)"):
        agent.unroll(x[..., :-1], h0, extra=IndexedExtra(rep.table(), k))


@pytest.mark.parametrize(("call", "message"), [
    (lambda ag, x, h: ag.unroll(x, h[:, :2]), r"h0 has shape \(2, 2, 8\), expected \(2, 3, 8\)"),
    (lambda ag, x, h: ag.unroll(x[0], h), r"inputs has shape \(5, 3, 6\), expected \[B, T, A, F\]"),
    (lambda ag, x, h: ag.unroll(x, h, steps=torch.ones(3)), r"steps has shape \(3,\), expected \(2,\)"),
    (lambda ag, x, h: ag.unroll(x[..., :4], h, extra=torch.zeros(2, 5, 3, 2)[:, :4]),
     r"extra has shape \(2, 4, 3, 2\), expected \(2, 5, 3, 2\)"),
    (lambda ag, x, h: ag.unroll(x[..., :4], h, extra=IndexedExtra(torch.zeros(3, 2), torch.zeros(2, 5, 2).long())),
     r"extra.index has shape \(2, 5, 2\), expected \(2, 5, 3\)"),
    (lambda ag, x, h: ag.step(x[:, 0, :2], h), r"h has shape \(2, 3, 8\), expected \(2, 2, 8\)"),
    (lambda ag, x, h: ag.step(x[:, 0, :, :5], h), r"inputs has shape \(2, 3, 5\), expected \(2, 3, 6\)"),
])
def test_wrong_shapes_name_the_tensor_expected_and_got(call, message):
    agent = RNNAgent(input_dim=6, n_actions=4, hidden_dim=8)
    with pytest.raises(ValueError, match="RNNAgent: " + message):
        call(agent, torch.zeros(2, 5, 3, 6), torch.zeros(2, 3, 8))


def test_steps_leave_each_episodes_needed_q_values_alone():
    """`steps` lets the GRU skip an episode's padding; the Q-values of its needed steps stay the same."""
    from trama_cli.nets.gru_sequence import kernel_available

    torch.manual_seed(0)
    agent = RNNAgent(input_dim=6, n_actions=4, hidden_dim=8)
    x, h0 = torch.randn(3, 7, 2, 6), torch.randn(3, 2, 8)
    steps = torch.tensor([7, 4, 1])
    needed = (torch.arange(7)[None, :] < steps[:, None])[..., None, None].float()  # [B, T, 1, 1]
    q_all, _ = agent.unroll(x, h0)
    for kernel in ("aten", "cpp") if kernel_available() else ("aten",):
        q, _ = agent.unroll(x, h0, kernel, steps=steps)
        torch.testing.assert_close(q * needed, q_all * needed, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("extra_kind", ["none", "tensor", "indexed"])
def test_steps_pack_the_unroll_with_the_same_q_values_and_gradients(extra_kind):
    """With `steps` the agent runs fc1, the GRU and fc2 on the needed slots only; the Q-values there and the
    gradient of a loss on them (every parameter, the extra's table) equal the full grid's to float rounding, and
    q is zero past each episode's steps."""
    from trama_cli.nets.agent import IndexedExtra
    from trama_cli.nets.gru_sequence import kernel_available

    torch.manual_seed(3)
    b, t, a, f, e = 4, 9, 3, 6, 2
    agent = RNNAgent(input_dim=f + (e if extra_kind != "none" else 0), n_actions=5, hidden_dim=8)
    x, h0 = torch.randn(b, t, a, f), torch.randn(b, a, 8)
    table = torch.randn(3, e, requires_grad=True)
    index = torch.randint(0, 3, (b, t, a))
    extra = {"none": None, "tensor": table[index], "indexed": IndexedExtra(table, index)}[extra_kind]
    steps = torch.tensor([9, 6, 6, 2])
    needed = (torch.arange(t)[None, :] < steps[:, None])[..., None, None].float()  # [B, T, 1, 1]
    weights = torch.linspace(-1.0, 1.0, 5)
    params = [*agent.parameters(), table]

    def q_and_grads(kernel, s):
        full_extra = extra if extra_kind != "tensor" else table[index]  # a fresh graph for each call
        q, _ = agent.unroll(x, h0, kernel, full_extra, s)
        loss = ((q * needed * weights) ** 2).sum()
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        return q, [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads, strict=True)]

    q_ref, grads_ref = q_and_grads("aten", None)
    for kernel in ("aten", "cpp") if kernel_available() else ("aten",):
        q, grads = q_and_grads(kernel, steps)
        torch.testing.assert_close(q * needed, q_ref * needed, rtol=1e-5, atol=1e-5)
        assert float((q.detach() * (1 - needed)).abs().max()) == 0.0
        for g, g_ref in zip(grads, grads_ref, strict=True):
            assert float((g - g_ref).abs().max() / g_ref.abs().max().clamp(min=1e-6)) < 1e-5


def test_agent_inputs_layout():
    obs = torch.arange(2 * 3 * 2, dtype=torch.float).view(2, 3, 2)  # [B=2, A=3, F=2]
    last = torch.tensor([[-1, 0, 2], [1, 1, 1]])
    extra = torch.full((2, 3, 1), 7.0)
    x = build_agent_inputs(obs, last, n_actions=3, extra=extra)
    assert x.shape == (2, 3, 2 + 3 + 3 + 1)
    torch.testing.assert_close(x[0, 0, 2:5], torch.zeros(3))  # no previous action -> zero one-hot
    torch.testing.assert_close(x[0, 2, 2:5], torch.tensor([0.0, 0.0, 1.0]))
    torch.testing.assert_close(x[1, 1, 5:8], torch.tensor([0.0, 1.0, 0.0]))  # agent id
    assert float(x[1, 2, 8]) == 7.0


def test_epsilon_schedule_is_linear_then_flat():
    assert epsilon_at(0, 1.0, 0.05, 50_000) == 1.0
    assert epsilon_at(25_000, 1.0, 0.05, 50_000) == pytest.approx(0.525)
    assert epsilon_at(50_000, 1.0, 0.05, 50_000) == pytest.approx(0.05)
    assert epsilon_at(10**7, 1.0, 0.05, 50_000) == pytest.approx(0.05)


def test_epsilon_greedy_never_picks_unavailable_actions():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(64, 3, 5)
    avail = torch.rand(64, 3, 5, generator=g) > 0.5
    avail[..., 2] = True
    for eps in (0.0, 0.5, 1.0):
        a = epsilon_greedy(q, avail, eps, g)
        assert avail.gather(-1, a.unsqueeze(-1)).all()


def test_epsilon_zero_is_greedy_and_one_is_uniform():
    g = torch.Generator().manual_seed(0)
    q = torch.tensor([[[0.0, 5.0, 1.0, 9.0]]]).expand(4000, 1, 4)
    avail = torch.tensor([True, True, True, False]).expand(4000, 1, 4)
    assert (epsilon_greedy(q, avail, 0.0, g) == 1).all()
    assert (greedy_actions(q, avail) == 1).all()
    counts = torch.bincount(epsilon_greedy(q, avail, 1.0, g).flatten(), minlength=4).float() / 4000
    assert counts[3] == 0
    torch.testing.assert_close(counts[:3], torch.full((3,), 1 / 3), atol=0.04, rtol=0)
