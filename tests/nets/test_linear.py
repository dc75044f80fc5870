"""nets/linear.py: the oneDNN products give F.linear's values and gradients, padded rows change nothing, and
the switch routes each product where it says."""

from __future__ import annotations

import platform

import pytest
import torch
import torch.nn.functional as F

from trama_cli.errors import UserError
from trama_cli.nets import linear

needs_onednn = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch without oneDNN")


def on_onednn(y: torch.Tensor) -> bool:
    """Whether y's autograd graph has a product by oneDNN."""
    seen, todo = set(), [y.grad_fn]
    while todo:
        node = todo.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        if "OneDNN" in type(node).__name__:
            return True
        todo.extend(n for n, _ in node.next_functions)
    return False


def test_padded_rows_keep_small_counts_and_round_larger_ones_to_eight_sizes_per_octave():
    assert [linear.padded_rows(m) for m in (1, 37, 256)] == [1, 37, 256]
    assert linear.padded_rows(257) == 288  # 256..511 in steps of 32
    assert linear.padded_rows(288) == 288
    assert linear.padded_rows(1000) == 1024  # 512..1023 in steps of 64
    assert linear.padded_rows(7000) == 7168  # 4096..8191 in steps of 512
    sizes = {linear.padded_rows(m) for m in range(4097, 8193)}  # 4608, 5120, ..., 8192
    assert len(sizes) == 8 and all(linear.padded_rows(m) - m < m / 8 for m in range(257, 20000))


def test_resolved_names_and_their_errors(monkeypatch):
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: True)
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    assert linear.resolved("auto") == "onednn"
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert linear.resolved("auto") == "aten"  # not measured there: torch's default
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    assert linear.resolved("auto") == "aten"
    assert linear.resolved("aten") == "aten"
    with pytest.raises(UserError, match="no oneDNN; use learner.cpu_matmul=auto or aten"):
        linear.resolved("onednn")
    with pytest.raises(UserError, match="cpu_matmul must be one of"):
        linear.resolved("mkl")


def _values_and_grads(x, w, b, backend):
    linear.use(backend)
    x, w = x.clone().requires_grad_(True), w.clone().requires_grad_(True)
    b = None if b is None else b.clone().requires_grad_(True)
    y = linear.linear(x, w, b)
    g = torch.Generator().manual_seed(5)
    upstream = torch.randn(y.shape, generator=g)
    (y * upstream).sum().backward()
    return y.detach(), x.grad, w.grad, None if b is None else b.grad, y.grad_fn


@needs_onednn
@pytest.mark.parametrize("rows", [300, 1000, 4097])  # padded to 320, 1024, 4608
@pytest.mark.parametrize("bias", [True, False])
def test_onednn_values_and_gradients_equal_f_linear(rows, bias):
    g = torch.Generator().manual_seed(rows)
    x, w = torch.randn(rows, 96, generator=g), torch.randn(80, 96, generator=g)
    b = torch.randn(80, generator=g) if bias else None
    ref = _values_and_grads(x, w, b, "aten")
    got = _values_and_grads(x, w, b, "onednn")
    assert "OneDNN" in type(got[4]).__name__ and "OneDNN" not in type(ref[4]).__name__  # 2-D: the node itself
    assert got[0].shape == (rows, 80)
    for a, r in zip(got[:4], ref[:4], strict=True):
        if r is None:
            assert a is None
            continue
        assert float((a - r).abs().max() / r.abs().max()) < 1e-5


@needs_onednn
def test_onednn_takes_batched_inputs_a_sliced_weight_and_inputs_without_gradient():
    """[B, T, F] inputs, a column slice of a weight (the agent's fc1 split, oneDNN's slow stride) and an input
    that needs no gradient: the values and the weight's gradient are F.linear's."""
    g = torch.Generator().manual_seed(1)
    x = torch.randn(6, 70, 50, generator=g)
    base = torch.randn(64, 58, generator=g)
    for backend in ("aten", "onednn"):
        linear.use(backend)
        w = base.clone().requires_grad_(True)
        y = linear.linear(x, w[:, :50])
        (y ** 2).sum().backward()
        if backend == "aten":
            ref_y, ref_grad = y.detach(), w.grad
        else:
            assert y.shape == (6, 70, 64) and y.is_contiguous() and on_onednn(y)
            assert float((y.detach() - ref_y).abs().max() / ref_y.abs().max()) < 1e-5
            assert float((w.grad - ref_grad).abs().max() / ref_grad.abs().max()) < 1e-5
            assert torch.all(w.grad[:, 50:] == 0)


@needs_onednn
def test_small_products_and_other_dtypes_stay_on_aten():
    linear.use("onednn")
    small = linear.linear(torch.randn(40, 30, requires_grad=True), torch.randn(20, 30))  # 24k multiply-adds
    assert not on_onednn(small)
    big64 = linear.linear(torch.randn(2000, 64, dtype=torch.float64, requires_grad=True), torch.randn(64, 64, dtype=torch.float64))
    assert not on_onednn(big64)
    big = linear.linear(torch.randn(2000, 64, requires_grad=True), torch.randn(64, 64))
    assert on_onednn(big)
    batched = linear.linear(torch.randn(20, 100, 64, requires_grad=True), torch.randn(64, 64))
    assert on_onednn(batched) and batched.shape == (20, 100, 64)


def test_aten_backend_is_exactly_f_linear_and_torch_addmm():
    linear.use("aten")
    g = torch.Generator().manual_seed(2)
    x, w, b, c = (torch.randn(3000, 64, generator=g), torch.randn(64, 64, generator=g), torch.randn(64, generator=g),
                  torch.randn(3000, 64, generator=g))
    assert torch.equal(linear.linear(x, w, b), F.linear(x, w, b))
    assert torch.equal(linear.add_linear(c, x, w), torch.addmm(c, x, w.t()))


@needs_onednn
def test_add_linear_on_onednn_adds_the_addend():
    g = torch.Generator().manual_seed(3)
    x, w, c = torch.randn(3000, 64, generator=g), torch.randn(64, 64, generator=g), torch.randn(3000, 64, generator=g)
    linear.use("onednn")
    got = linear.add_linear(c, x, w)
    want = torch.addmm(c, x, w.t())
    assert float((got - want).abs().max() / want.abs().max()) < 1e-5


def test_linear_module_keeps_nn_linear_parameters_and_state_dict():
    torch.manual_seed(0)
    ours = linear.Linear(7, 5)
    torch.manual_seed(0)
    theirs = torch.nn.Linear(7, 5)
    assert ours.state_dict().keys() == theirs.state_dict().keys()
    for a, b in zip(ours.state_dict().values(), theirs.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def _trama_nets_loss(backend: str) -> tuple[float, list[torch.Tensor]]:
    """TRAMA's VQ-VAE loss plus its class predictor's and class representation's outputs on one backend;
    (loss, gradients of every parameter)."""
    from trama_cli.nets.trajectory_class import ClassPredictor, ClassRepresentation
    from trama_cli.nets.vqvae import StateVQVAE

    torch.manual_seed(0)
    vq, pred, rep = StateVQVAE(30, n_codes=16), ClassPredictor(20, 4), ClassRepresentation(4)
    g = torch.Generator().manual_seed(1)
    states, x = torch.randn(6, 9, 30, generator=g), torch.randn(3, 7, 5, 20, generator=g)
    mask = torch.ones(6, 9, dtype=torch.bool)
    mask[2, 5:] = False
    weights = torch.softmax(torch.randn(6, 9, 16, generator=g), -1)
    linear.use(backend)
    try:
        vq_loss, _ = vq.loss(states, mask, weights)
        logits, _ = pred(x, steps=torch.tensor([7, 4, 2]))
        g_k = rep(logits.argmax(-1))
        loss = vq_loss.total + logits.square().mean() + g_k.square().mean()
        params = [*vq.parameters(), *pred.parameters(), *rep.parameters()]
        for part in (vq_loss.total, logits, g_k):  # each net's own products
            assert on_onednn(part) == (backend == "onednn")
        return float(loss.detach()), list(torch.autograd.grad(loss, params, allow_unused=True))
    finally:
        linear.use("aten")


@needs_onednn
def test_trama_nets_products_run_on_onednn_and_give_atens_numbers(monkeypatch):
    monkeypatch.setattr(linear, "MIN_MACS", 0)
    monkeypatch.setattr(linear, "_EXACT_ROWS", 4)
    loss_aten, grads_aten = _trama_nets_loss("aten")
    loss_onednn, grads_onednn = _trama_nets_loss("onednn")
    assert loss_onednn == pytest.approx(loss_aten, rel=1e-5)
    for g, g_aten in zip(grads_onednn, grads_aten, strict=True):
        if g_aten is None:
            assert g is None
            continue
        assert float((g - g_aten).abs().max() / g_aten.abs().max().clamp(min=1e-8)) < 1e-5
