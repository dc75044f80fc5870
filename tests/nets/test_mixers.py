"""Mixer invariants: QMIX monotonicity, QPLEX IGM, shape guards, gradients, empty batches."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
import torch.nn.functional as F

from trama_cli.nets.mixers import QMixer, QPLEXMixer, VDNMixer

N_ACTIONS = 3


def make(kind: str, n_agents: int, state_dim: int = 12, unit_dim: int = 2):
    if kind == "vdn":
        return VDNMixer(n_agents, state_dim, N_ACTIONS)
    if kind == "qmix":
        return QMixer(n_agents, state_dim, N_ACTIONS, embed_dim=8, hypernet_embed=16)
    return QPLEXMixer(n_agents, state_dim, N_ACTIONS, unit_dim=unit_dim, embed_dim=8, hypernet_embed=16, attention_reg_coef=0.001)


def inputs(n: int, n_agents: int, state_dim: int = 12, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    q_all = torch.randn(n, n_agents, N_ACTIONS, generator=g)
    actions = torch.randint(0, N_ACTIONS, (n, n_agents), generator=g)
    q = q_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    return q, torch.randn(n, state_dim, generator=g), F.one_hot(actions, N_ACTIONS).float(), q_all.max(-1).values


@pytest.mark.parametrize("n_agents", [1, 3, 5])
def test_qmix_is_monotonic_in_every_agent_utility(n_agents):
    torch.manual_seed(1)
    mixer = make("qmix", n_agents)
    q, state, onehot, q_max = inputs(256, n_agents)
    q.requires_grad_(True)
    q_tot, _ = mixer(q, state, onehot, q_max)
    (grad,) = torch.autograd.grad(q_tot.sum(), q)
    assert grad.shape == (256, n_agents)
    assert (grad >= 0).all()
    assert (grad > 0).any()


@pytest.mark.parametrize("n_agents", [2, 3])
def test_qplex_joint_greedy_action_is_the_per_agent_greedy_actions(n_agents):
    torch.manual_seed(2)
    mixer = make("qplex", n_agents)
    g = torch.Generator().manual_seed(3)
    for _trial in range(10):
        q_all = torch.randn(1, n_agents, N_ACTIONS, generator=g)
        state = torch.randn(1, 12, generator=g)
        q_max = q_all.max(-1).values
        joint = list(itertools.product(range(N_ACTIONS), repeat=n_agents))
        acts = torch.tensor(joint)  # [J, A]
        q = q_all.expand(len(joint), -1, -1).gather(-1, acts.unsqueeze(-1)).squeeze(-1)
        q_tot, _ = mixer(q, state.expand(len(joint), -1), F.one_hot(acts, N_ACTIONS).float(), q_max.expand(len(joint), -1))
        best_joint = joint[int(q_tot.argmax())]
        assert best_joint == tuple(q_all[0].argmax(-1).tolist())


def test_vdn_is_the_sum_of_utilities():
    q, state, onehot, q_max = inputs(7, 4)
    q_tot, aux = make("vdn", 4)(q, state, onehot, q_max)
    torch.testing.assert_close(q_tot, q.sum(-1))
    assert float(aux) == 0.0


@pytest.mark.parametrize("kind", ["qmix", "qplex"])
def test_every_parameter_gets_a_gradient(kind):
    torch.manual_seed(4)
    mixer = make(kind, 3)
    q, state, onehot, q_max = inputs(32, 3)
    q_tot, aux = mixer(q, state, onehot, q_max)
    (q_tot.pow(2).mean() + aux).backward()
    for name, p in mixer.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kind", ["vdn", "qmix", "qplex"])
def test_empty_batch_gives_empty_output(kind):
    q, state, onehot, q_max = inputs(0, 3)
    q_tot, _ = make(kind, 3)(q, state, onehot, q_max)
    assert q_tot.shape == (0,)


def test_shape_guard_names_expected_and_got():
    q, state, onehot, q_max = inputs(4, 3, state_dim=11)
    with pytest.raises(ValueError, match=r"state has shape \(4, 11\), expected \(4, 12\)"):
        make("qmix", 3)(q, state, onehot, q_max)


def test_qplex_attention_regulariser_is_an_option():
    torch.manual_seed(5)
    q, state, onehot, q_max = inputs(8, 3)
    with_reg = QPLEXMixer(3, 12, N_ACTIONS, unit_dim=2, attention_reg_coef=0.001)
    without = QPLEXMixer(3, 12, N_ACTIONS, unit_dim=2)
    without.load_state_dict(with_reg.state_dict())
    q1, aux1 = with_reg(q, state, onehot, q_max)
    q2, aux2 = without(q, state, onehot, q_max)
    torch.testing.assert_close(q1, q2)
    assert float(aux1.detach()) > 0 and float(aux2) == 0


def test_qplex_attention_logits_are_per_head_query_key_products():
    """Qatten: per head h, query = relu(state W_s) W_q[h], key_a = (agent a's state features) W_k[h], logit =
    query . key_a. Checked head by head and agent by agent against the contracted form, gradients included."""
    torch.manual_seed(3)
    n_agents, unit_dim = 3, 2
    mixer = QPLEXMixer(n_agents, 12, N_ACTIONS, unit_dim=unit_dim, embed_dim=8, hypernet_embed=16)
    state = torch.randn(7, 12)
    _, _, logits = mixer.attention_weights(state)
    hidden = mixer.query(state).view(7, mixer.n_heads, mixer.hypernet_embed)
    expected = torch.stack([
        torch.stack([
            ((hidden[:, h] @ mixer.query_out[h]) * (state[:, a * unit_dim:(a + 1) * unit_dim] @ mixer.keys[h])).sum(-1)
            for a in range(n_agents)
        ], dim=-1)
        for h in range(mixer.n_heads)
    ], dim=1)  # [N, H, A]
    torch.testing.assert_close(logits, expected)
    grads = [torch.autograd.grad(x.pow(2).sum(), (mixer.query_out, mixer.keys)) for x in (logits, expected)]
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b)


def test_qplex_attention_weights_are_the_head_sum_of_softmaxes_over_agents():
    """w_a = sum_h exp(l_ha / sqrt(D)) / sum_b exp(l_hb / sqrt(D)) + 1e-10, from the returned logits [N, H, A],
    in float64: the fast layout (a softmax over a middle dimension) changes the weights by rounding only."""
    torch.manual_seed(6)
    mixer = QPLEXMixer(5, 40, N_ACTIONS, unit_dim=6, embed_dim=8, hypernet_embed=16)
    w, _, logits = mixer.attention_weights(torch.randn(33, 40))
    scaled = logits.double() / math.sqrt(mixer.embed_dim)
    e = (scaled - scaled.amax(-1, keepdim=True)).exp()
    want = (e / e.sum(-1, keepdim=True)).sum(1) + 1e-10
    assert logits.shape == (33, mixer.n_heads, 5)
    torch.testing.assert_close(w.double(), want, rtol=1e-6, atol=0)
