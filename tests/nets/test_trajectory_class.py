"""Predictor pi_zeta, class representation f_g and classifier f_psi: shapes, recurrence, learning, gradients."""

from __future__ import annotations

import pytest
import torch

from trama_cli.nets.trajectory_class import (
    ClassPredictor,
    ClassRepresentation,
    TrajectoryClassifier,
    mask_inactive_classes,
    predictor_accuracy,
    predictor_loss,
    select_class,
)

F_IN, K = 10, 3


@pytest.mark.parametrize(("B", "T", "A"), [(2, 7, 3), (1, 4, 1), (3, 1, 5), (0, 3, 2)])
def test_unroll_equals_step_by_step(B: int, T: int, A: int) -> None:
    torch.manual_seed(0)
    net = ClassPredictor(F_IN, K, hidden_dim=8)
    x = torch.randn(B, T, A, F_IN)
    h0 = torch.randn(B, A, 8)
    logits, h_T = net(x, h0)
    assert logits.shape == (B, T, A, K) and h_T.shape == (B, A, 8)
    h = h0
    for t in range(T):
        step_logits, h = net.step(x[:, t], h)
        assert torch.allclose(step_logits, logits[:, t], atol=1e-6)
    assert torch.allclose(h, h_T, atol=1e-6)


def test_agents_are_independent_sequences() -> None:
    torch.manual_seed(0)
    net = ClassPredictor(F_IN, K, hidden_dim=8)
    x = torch.randn(2, 5, 3, F_IN)
    logits, _ = net(x)
    x2 = x.clone()
    x2[:, :, 1] += 1.0  # change agent 1 only
    logits2, _ = net(x2)
    assert torch.allclose(logits[:, :, [0, 2]], logits2[:, :, [0, 2]]) and not torch.allclose(
        logits[:, :, 1], logits2[:, :, 1]
    )
    # history matters: the same input at t=4 gives different logits after a different past
    x3 = x.clone()
    x3[:, 0] = 0.0
    assert not torch.allclose(net(x3)[0][:, 4], logits[:, 4])


def test_predictor_loss_falls_on_a_fixed_labelled_batch() -> None:
    torch.manual_seed(0)
    B, T, A = 12, 6, 3
    labels = torch.arange(B) % K
    # each class shows up in the observations with noise; the first step is uninformative
    x = torch.randn(B, T, A, F_IN) * 0.5
    x[:, 1:, :, 0] += labels[:, None, None].float()
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[0, 4:] = False
    net = ClassPredictor(F_IN, K, hidden_dim=16)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = None
    for _ in range(80):
        loss = predictor_loss(net(x)[0], labels, mask)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first


def test_predictor_loss_reductions_masking_and_unlabelled() -> None:
    torch.manual_seed(0)
    B, T, A = 4, 5, 2
    logits = torch.randn(B, T, A, K)
    labels = torch.tensor([0, 2, -1, 1])
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[3, 2:] = False
    ce = torch.nn.functional.cross_entropy(
        logits.reshape(-1, K), labels.clamp(min=0).repeat_interleave(T * A), reduction="none"
    )
    valid = (mask[..., None].expand(B, T, A) & (labels[:, None, None] >= 0)).reshape(-1)
    assert torch.allclose(predictor_loss(logits, labels, mask), ce[valid].sum() / B)
    assert torch.allclose(predictor_loss(logits, labels, mask, reduction="mean"), ce[valid].mean())
    garbage = logits.clone()
    garbage[2] = 100.0  # unlabelled episode
    garbage[3, 2:] = -50.0  # padded steps
    assert torch.allclose(predictor_loss(garbage, labels, mask), predictor_loss(logits, labels, mask))
    assert predictor_loss(logits, torch.full((B,), -1), mask) == 0


def test_predictor_accuracy_per_timestep() -> None:
    logits = torch.zeros(2, 3, 2, K)
    logits[0, :, :, 1] = 1.0  # episode 0 always predicts class 1
    logits[1, 0, 0, 2] = 1.0  # episode 1: agent 0 right at t=0 only (label 2), others argmax 0
    labels = torch.tensor([1, 2])
    mask = torch.tensor([[True, True, False], [True, True, False]])
    acc = predictor_accuracy(logits, labels, mask)
    assert acc[0] == pytest.approx(3 / 4) and acc[1] == pytest.approx(2 / 4) and torch.isnan(acc[2])


def test_select_class_samples_from_softmax_in_training_and_argmax_at_test() -> None:
    logits = torch.log(torch.tensor([0.7, 0.2, 0.1])).expand(20000, 3)
    picks = select_class(logits, greedy=False, generator=torch.Generator().manual_seed(0))
    freq = torch.bincount(picks, minlength=3).float() / 20000
    assert torch.allclose(freq, torch.tensor([0.7, 0.2, 0.1]), atol=0.015)
    again = select_class(logits, greedy=False, generator=torch.Generator().manual_seed(0))
    assert torch.equal(picks, again)
    assert (select_class(logits, greedy=True) == 0).all()


def q_like_loss(rep: ClassRepresentation, k: torch.Tensor) -> torch.Tensor:
    head = torch.nn.Linear(rep.out_dim, 1)
    return head(rep(k)).pow(2).mean()


def test_gradient_reaches_f_g_unless_frozen() -> None:
    torch.manual_seed(0)
    k = torch.tensor([[0, 1], [2, 1]])
    rep = ClassRepresentation(K, dim=32)
    assert rep(k).shape == (2, 2, 32)
    q_like_loss(rep, k).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in rep.parameters())
    frozen = ClassRepresentation(K, dim=32, frozen=True)
    assert not any(p.requires_grad for p in frozen.parameters())
    q_like_loss(frozen, k).backward()
    assert all(p.grad is None for p in frozen.parameters())


def test_predictor_steps_leave_each_episodes_needed_logits_alone() -> None:
    from trama_cli.nets.gru_sequence import kernel_available

    torch.manual_seed(0)
    net = ClassPredictor(F_IN, K)
    x = torch.randn(3, 6, 2, F_IN)
    steps = torch.tensor([2, 6, 0])
    needed = (torch.arange(6)[None, :] < steps[:, None])[..., None, None].float()
    full, _ = net(x)
    for kernel in ("aten", "cpp") if kernel_available() else ("aten",):
        logits, _ = net(x, kernel=kernel, steps=steps)
        torch.testing.assert_close(logits * needed, full * needed, rtol=1e-5, atol=1e-5)


def test_table_rows_are_the_class_representations() -> None:
    torch.manual_seed(0)
    for rep in (ClassRepresentation(K, dim=32), ClassRepresentation(K, mode="one_hot")):
        table = rep.table()
        assert table.shape == (K, rep.out_dim)
        torch.testing.assert_close(table[torch.tensor([2, 0, 1])], rep(torch.tensor([2, 0, 1])))


def test_one_hot_ablation_is_the_one_hot() -> None:
    rep = ClassRepresentation(K, mode="one_hot")
    assert rep.out_dim == K and not list(rep.parameters())
    assert torch.equal(rep(torch.tensor([2, 0])), torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))


def test_classifier_shapes_and_standardisation() -> None:
    torch.manual_seed(0)
    clf = TrajectoryClassifier(4, K)
    e = torch.randn(7, 4) * 50 + 100
    clf.set_input_stats(e)
    assert clf(e).shape == (7, K)
    z = (e - clf.in_mean) / clf.in_std
    assert torch.allclose(z.mean(0), torch.zeros(4), atol=1e-4)
    with pytest.raises(ValueError, match="latent_dim=4"):
        clf(torch.zeros(2, 3))


def test_predictor_shape_errors_say_expected_and_got() -> None:
    net = ClassPredictor(F_IN, K, hidden_dim=8)
    with pytest.raises(ValueError, match=r"\[B, T, A, F\] with F=10"):
        net(torch.zeros(2, 3, F_IN))
    with pytest.raises(ValueError, match=r"hidden state must be \[2, 3, 8\]"):
        net.step(torch.zeros(2, 3, F_IN), torch.zeros(2, 8))


def test_inactive_classes_are_never_chosen_and_leave_the_loss_finite() -> None:
    torch.manual_seed(0)
    logits = torch.randn(2, 4, 3, 6, requires_grad=True)
    masked = mask_inactive_classes(logits, 4)
    picks = select_class(
        masked.expand(50, 2, 4, 3, 6).reshape(-1, 6), greedy=False, generator=torch.Generator().manual_seed(0)
    )
    assert picks.max() < 4 and (select_class(masked, greedy=True) < 4).all()
    loss = predictor_loss(masked, torch.tensor([3, 1]), torch.ones(2, 4, dtype=torch.bool))
    loss.backward()
    assert (
        torch.isfinite(loss) and torch.isfinite(logits.grad).all() and logits.grad[..., 4:].abs().max() == 0
    )
    assert mask_inactive_classes(logits, 6) is logits
