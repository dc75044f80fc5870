"""The compiled GRU kernel against torch's nn.GRU, and the fallback rules of gru_unroll."""

from __future__ import annotations

import logging

import pytest
import torch
from torch import nn

from trama_cli.errors import UserError
from trama_cli.nets import gru_sequence
from trama_cli.nets.gru_sequence import gru_unroll, kernel_available

needs_kernel = pytest.mark.skipif(not kernel_available(), reason="the compiled GRU kernel does not build here")


def _loss_and_grads(rnn: nn.GRU, x: torch.Tensor, h0: torch.Tensor, kernel: str):
    out, h_t = gru_unroll(rnn, x, h0, kernel)
    # Weights on every output and on the final state, so that every gradient path is exercised.
    w_out = torch.linspace(-1.0, 1.0, out.shape[-1])
    loss = (out * w_out).sum() + (h_t**2).sum()
    return out, h_t, torch.autograd.grad(loss, [x, h0, *rnn.parameters()])


@needs_kernel
@pytest.mark.parametrize(("n", "t", "i", "h"), [(7, 1, 3, 4), (33, 9, 5, 16), (160, 40, 64, 64)])
def test_kernel_matches_torch_gru_outputs_and_gradients(n, t, i, h):
    torch.manual_seed(0)
    rnn = nn.GRU(i, h, batch_first=True)
    x = torch.randn(t, n, i, requires_grad=True)  # time-major
    h0 = torch.randn(n, h, requires_grad=True)
    out_a, ht_a, grads_a = _loss_and_grads(rnn, x, h0, "aten")
    out_c, ht_c, grads_c = _loss_and_grads(rnn, x, h0, "cpp")
    torch.testing.assert_close(out_c, out_a, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ht_c, ht_a, rtol=1e-5, atol=1e-5)
    for name, g_c, g_a in zip(["x", "h0", "w_ih", "w_hh", "b_ih", "b_hh"], grads_c, grads_a, strict=True):
        scale = g_a.abs().max().clamp(min=1.0)
        assert float((g_c - g_a).abs().max() / scale) < 1e-5, name


@needs_kernel
@pytest.mark.parametrize("steps", [[9, 9, 6, 6, 1, 1, 0], [4, 9, 0, 6, 12, 1, 3]], ids=["sorted", "unsorted"])
def test_kernel_skipping_steps_past_each_row_matches_torch_gru_where_needed(steps):
    """With `steps`, what a row needs (its first steps outputs) and every gradient of a loss on them are
    those of the full unroll; past its steps a row holds its last state."""
    torch.manual_seed(4)
    t, n, i, h = 9, 7, 5, 8
    rnn = nn.GRU(i, h)
    x = torch.randn(t, n, i, requires_grad=True)
    h0 = torch.randn(n, h, requires_grad=True)
    steps_t = torch.tensor(steps)
    needed = (torch.arange(t)[:, None] < steps_t[None, :]).float()[..., None]  # [T, N, 1]
    w_out = torch.linspace(-1.0, 1.0, h)
    results = []
    for kernel, s in (("aten", None), ("cpp", steps_t)):
        out, _ = gru_unroll(rnn, x, h0, kernel, steps=s)
        grads = torch.autograd.grad((out * w_out * needed).sum(), [x, h0, *rnn.parameters()])
        results.append((out, grads))
    (out_a, grads_a), (out_c, grads_c) = results
    torch.testing.assert_close(out_c * needed, out_a * needed, rtol=1e-5, atol=1e-5)
    for name, g_c, g_a in zip(["x", "h0", "w_ih", "w_hh", "b_ih", "b_hh"], grads_c, grads_a, strict=True):
        scale = g_a.abs().max().clamp(min=1.0)
        assert float((g_c - g_a).abs().max() / scale) < 1e-5, name
    if steps == sorted(steps, reverse=True):  # exactly the running rows were computed: the rest held still
        for row, k in enumerate(steps):
            last = out_c[k - 1, row] if k > 0 else h0[row]
            for step in range(k, t):
                torch.testing.assert_close(out_c[step, row], last)


@needs_kernel
def test_kernel_without_grad_matches_and_final_state_is_last_output():
    torch.manual_seed(1)
    rnn = nn.GRU(6, 8, batch_first=True)
    x, h0 = torch.randn(12, 5, 6), torch.randn(5, 8)
    with torch.no_grad():
        out_c, ht_c = gru_unroll(rnn, x, h0, "cpp")
        out_a, ht_a = gru_unroll(rnn, x, h0, "aten")
    torch.testing.assert_close(out_c, out_a, rtol=1e-5, atol=1e-5)
    assert torch.equal(ht_c, out_c[-1])
    assert not out_c.requires_grad


@needs_kernel
def test_kernel_is_deterministic():
    torch.manual_seed(2)
    rnn = nn.GRU(4, 8, batch_first=True)
    x, h0 = torch.randn(6, 9, 4, requires_grad=True), torch.randn(9, 8, requires_grad=True)
    first = _loss_and_grads(rnn, x, h0, "cpp")
    second = _loss_and_grads(rnn, x, h0, "cpp")
    assert torch.equal(first[0], second[0])
    assert all(torch.equal(a, b) for a, b in zip(first[2], second[2], strict=True))


def test_auto_falls_back_to_torch_when_the_kernel_cannot_be_built(monkeypatch, caplog):
    monkeypatch.setattr(gru_sequence, "_state", {})

    def broken_load(**_kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr("torch.utils.cpp_extension.load", broken_load)
    torch.manual_seed(3)
    rnn = nn.GRU(4, 8, batch_first=True)
    x, h0 = torch.randn(5, 3, 4), torch.randn(3, 8)
    with caplog.at_level(logging.WARNING):
        out, h_t = gru_unroll(rnn, x, h0, "auto")
    ref, ref_t = rnn(x.transpose(0, 1), h0[None])  # the batch-first module on the same sequences
    assert torch.equal(out, ref.transpose(0, 1)) and torch.equal(h_t, ref_t[0])
    assert "no compiler here" in caplog.text
    with pytest.raises(UserError, match="could not be built.*learner.gru_kernel=aten"):
        gru_unroll(rnn, x, h0, "cpp")


def test_kernel_choice_is_checked():
    rnn = nn.GRU(4, 8, batch_first=True)
    x, h0 = torch.randn(5, 3, 4), torch.randn(3, 8)
    with pytest.raises(UserError, match="unknown GRU kernel 'fast'"):
        gru_unroll(rnn, x, h0, "fast")
    with pytest.raises(UserError, match="float32 on the CPU only"):
        gru_unroll(rnn.double(), x.double(), h0.double(), "cpp")
    # auto quietly uses torch's GRU where the kernel does not apply
    out, _ = gru_unroll(rnn, x.double(), h0.double(), "auto")
    assert out.dtype == torch.float64


def test_builds_are_cached_under_torch_extensions_dir_when_set(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    assert gru_sequence.build_root() == str(tmp_path)
    monkeypatch.delenv("TORCH_EXTENSIONS_DIR")
    assert gru_sequence.build_root().endswith("torch_extensions")


def test_a_stale_build_lock_is_removed_and_a_fresh_one_kept(tmp_path):
    import os
    import time

    build = gru_sequence._build_dir(str(tmp_path), "AVX2")
    assert build.parent == tmp_path and f"torch{torch.__version__.split('+')[0]}" in build.name
    # binaries for different SIMD levels never share a folder (a cache shared by different CPUs)
    assert gru_sequence._build_dir(str(tmp_path), "AVX512") != build
    lock = build / "lock"
    lock.touch()
    gru_sequence._build_dir(str(tmp_path), "AVX2")
    assert lock.exists()  # another process may be building right now
    old = time.time() - gru_sequence.STALE_LOCK_S - 60
    os.utime(lock, (old, old))
    gru_sequence._build_dir(str(tmp_path), "AVX2")
    assert not lock.exists()


@needs_kernel
def test_loading_the_kernel_leaves_the_processs_float_mode_alone():
    # -ffast-math must not bring in flush-to-zero for the whole process (gcc's crtfastmath on some linkers).
    kernel_available()
    tiny = torch.tensor([1e-40], dtype=torch.float32)
    assert float(tiny * 0.5) > 0.0


@needs_kernel
@pytest.mark.parametrize("matmul", ["aten", "onednn"])
@pytest.mark.parametrize("steps", [[9, 9, 6, 6, 1, 1, 0], [5, 5, 5], [3, 0, 0]], ids=["mixed", "equal", "one-row"])
def test_packed_kernel_matches_torch_gru_on_every_packed_slot_with_gradients(steps, matmul, monkeypatch):
    """The packed kernel reads and writes only the slots inside each row's steps; its outputs there, and every
    gradient of a loss on them (inputs, h0, weights), are those of torch's GRU over the full grid. With its
    products on oneDNN too (steps of one row on MKL), the weight gradient's operands padded with 5 zero rows."""
    from trama_cli.nets import linear
    from trama_cli.nets.gru_sequence import SlotPacking, gru_unroll_packed

    if matmul == "onednn" and not torch.backends.mkldnn.is_available():
        pytest.skip("torch without oneDNN")
    linear.use(matmul)
    monkeypatch.setattr(linear, "MIN_MACS", 2 * 3 * 8 * 8)  # steps of 2 rows or more on oneDNN
    monkeypatch.setattr(linear, "padded_rows", lambda m: m + 5)
    torch.manual_seed(5)
    t, n, i, h = 9, len(steps), 5, 8
    rnn = nn.GRU(i, h)
    packing = SlotPacking(torch.tensor(steps), t)
    assert packing.time_major.numel() == sum(steps)
    x_packed = torch.randn(sum(steps), i, requires_grad=True)
    h0 = torch.randn(n, h, requires_grad=True)
    w_out = torch.linspace(-1.0, 1.0, h)
    out_c = gru_unroll_packed(rnn, x_packed, h0, packing, "cpp")
    grads_c = torch.autograd.grad((out_c * w_out).pow(2).sum(), [x_packed, h0, *rnn.parameters()])
    out_full, _ = gru_unroll(rnn, packing.unpack(x_packed), h0, "aten")
    out_a = packing.pack(out_full)
    grads_a = torch.autograd.grad((out_a * w_out).pow(2).sum(), [x_packed, h0, *rnn.parameters()])
    torch.testing.assert_close(out_c, out_a, rtol=1e-5, atol=1e-5)
    for name, g_c, g_a in zip(["x", "h0", "w_ih", "w_hh", "b_ih", "b_hh"], grads_c, grads_a, strict=True):
        scale = g_a.abs().max().clamp(min=1.0)
        assert float((g_c - g_a).abs().max() / scale) < 1e-5, name
    with torch.no_grad():
        torch.testing.assert_close(gru_unroll_packed(rnn, x_packed, h0, packing, "cpp"), out_c.detach())
    # each row's state after its own steps (h0 where it has none)
    expected = torch.stack([out_full[k - 1, row] if k > 0 else h0[row] for row, k in enumerate(steps)])
    torch.testing.assert_close(packing.final_state(out_c, h0), expected, rtol=1e-5, atol=1e-5)


def test_slot_packing_orders_slots_time_major_and_maps_them_to_the_batch_layout():
    """Rows are episode-major (episode * A + agent); slot (t, row) packs in time-major order, and the batch-major
    index points at the same (episode, step, agent) of a [B, T, A] layout."""
    from trama_cli.nets.gru_sequence import SlotPacking

    steps = torch.tensor([3, 3, 1, 1])  # 2 episodes x 2 agents: episode 0 runs 3 steps, episode 1 one
    packing = SlotPacking(steps, 3)
    assert packing.active.tolist() == [4, 2, 2]
    assert packing.time_major.tolist() == [0, 1, 2, 3, 4, 5, 8, 9]
    # (t=0: rows 0-3) (t=1: rows 0, 1) (t=2: rows 0, 1) in a [B=2, T=3, A=2] layout: (b*T + t)*A + agent
    assert packing.batch_major(2).tolist() == [0, 1, 6, 7, 2, 3, 4, 5]
    grid = torch.arange(12.0).view(3, 4, 1)
    torch.testing.assert_close(packing.pack(grid).squeeze(1), torch.tensor([0.0, 1, 2, 3, 4, 5, 8, 9]))
    back = packing.unpack(packing.pack(grid))
    assert back[1, 2:].abs().sum() == 0 and back[2, 2:].abs().sum() == 0  # slots not computed are zero
    torch.testing.assert_close(back[0], grid[0])


def test_kernels_from_different_sources_build_into_different_folders(tmp_path, monkeypatch):
    """Two checkouts with different kernel sources (a benchmark's reference worktree and HEAD) keep one cached
    build each; the same source always finds its own."""
    build = gru_sequence._build_dir(str(tmp_path), "AVX2")
    other = tmp_path / "gru_kernel.cpp"
    other.write_text(gru_sequence._SOURCE.read_text() + "\n// changed\n")
    monkeypatch.setattr(gru_sequence, "_SOURCE", other)
    changed = gru_sequence._build_dir(str(tmp_path), "AVX2")
    assert changed != build and changed == gru_sequence._build_dir(str(tmp_path), "AVX2")
