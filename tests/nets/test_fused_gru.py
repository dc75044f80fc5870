"""nets/fused_gru.py: one block-diagonal GRU call gives each GRU its own outputs and gradients."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from trama_cli.nets.fused_gru import fused_unroll


@pytest.mark.parametrize(("sizes", "t"), [((6, 4), 7), ((3, 5, 2), 1)])
def test_outputs_and_gradients_equal_separate_grus(sizes: tuple[int, ...], t: int) -> None:
    torch.manual_seed(0)
    n = 9
    grus = [nn.GRU(h + 1, h, batch_first=True).double() for h in sizes]
    xs = [torch.randn(n, t, h + 1, dtype=torch.double, requires_grad=True) for h in sizes]
    h0s = [torch.randn(n, h, dtype=torch.double) for h in sizes]
    weights = [torch.randn(n, t, h, dtype=torch.double) for h in sizes]
    fused = fused_unroll(grus, xs, h0s)
    separate = [g(x, h0[None]) for g, x, h0 in zip(grus, xs, h0s, strict=True)]
    for (out, h_t), (ref_out, ref_h) in zip(fused, separate, strict=True):
        torch.testing.assert_close(out, ref_out)
        torch.testing.assert_close(h_t, ref_h[0])
    leaves = [p for g in grus for p in g.parameters()] + xs

    def loss(outs: list[torch.Tensor]) -> torch.Tensor:
        return sum((o * w).sum() for o, w in zip(outs, weights, strict=True))

    ours = torch.autograd.grad(loss([o for o, _ in fused]), leaves)
    theirs = torch.autograd.grad(loss([o for o, _ in separate]), leaves)
    for a, b in zip(ours, theirs, strict=True):
        torch.testing.assert_close(a, b)


def test_draws_nothing_from_the_global_generator() -> None:
    grus = [nn.GRU(4, 4, batch_first=True), nn.GRU(4, 4, batch_first=True)]
    xs, h0s = [torch.zeros(2, 3, 4)] * 2, [torch.zeros(2, 4)] * 2
    before = torch.random.get_rng_state()
    fused_unroll(grus, xs, h0s)
    assert torch.equal(before, torch.random.get_rng_state())


def test_rejects_multi_layer_grus() -> None:
    with pytest.raises(ValueError, match="one-layer"):
        fused_unroll([nn.GRU(2, 2, num_layers=2, batch_first=True)], [torch.zeros(1, 1, 2)], [torch.zeros(1, 2)])
