"""Classifier f_psi training: separates well-separated clusters, labels only unlabelled episodes, checkpoints."""

from __future__ import annotations

import copy
import io

import pytest
import torch
import torch.nn.functional as F

from trama_cli.nets.trajectory_class import TrajectoryClassifier
from trama_cli.trama.classifier import ClassifierTrainer
from trama_cli.trama.classifier_numpy import train_relu_mlp


def blobs(n: int, seed: int, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    centers = torch.tensor([[0.0, 0, 0, 0], [6, 0, 0, 0], [0, 6, 0, 0], [0, 0, 6, 6]])
    labels = torch.randint(4, (n,), generator=g)
    return (centers[labels] + torch.randn(n, 4, generator=g)) * scale, labels


def test_separates_well_separated_clusters_on_held_out_points() -> None:
    for scale in (1.0, 40.0):  # sum embeddings are large; standardisation keeps training well posed
        x, y = blobs(800, seed=0, scale=scale)
        trainer = ClassifierTrainer(4, epochs=150, batch_size=None, seed=0)
        loss = trainer.fit(x, y, n_cl=4)
        x_test, y_test = blobs(400, seed=1, scale=scale)
        assert (trainer.predict(x_test) == y_test).float().mean() >= 0.97
        assert loss < 0.15


def test_raw_inputs_reach_the_network_unscaled_as_in_the_released_code() -> None:
    from trama_cli.trama.config import TramaConfig

    x, y = blobs(1024, seed=0, scale=0.1)  # mean embeddings: codebook-sized values
    raw = ClassifierTrainer.from_config(TramaConfig(classifier_inputs="raw"), seed=0)
    standardised = ClassifierTrainer.from_config(TramaConfig(), seed=0)
    raw.fit(x, y, n_cl=4)
    standardised.fit(x, y, n_cl=4)
    assert torch.equal(raw.model(x), raw.model.net(x))  # no scaling between the input and the MLP
    assert not torch.allclose(standardised.model(x), standardised.model.net(x))
    assert (raw.predict(x) == y).float().mean() >= 0.95


def test_minibatch_schedule_of_the_released_code_also_learns() -> None:
    x, y = blobs(256, seed=0)
    trainer = ClassifierTrainer(4, epochs=None, batch_size=32, seed=0)  # floor(256/32) = 8 epochs
    trainer.fit(x, y, n_cl=4)
    assert (trainer.predict(x) == y).float().mean() >= 0.95


def test_fill_missing_labels_only_unlabelled_entries() -> None:
    x, y = blobs(400, seed=0)
    trainer = ClassifierTrainer(4, epochs=100, batch_size=None, seed=0)
    labels = torch.tensor([3, -1, 0, -1])
    assert torch.equal(trainer.fill_missing(labels, x[:4]), labels)  # untrained: nothing to say yet
    assert torch.equal(trainer.predict(x[:4]), torch.full((4,), -1))
    trainer.fit(x, y, n_cl=4)
    filled = trainer.fill_missing(labels, x[:4])
    assert filled[0] == 3 and filled[2] == 0  # existing labels win, even where the classifier disagrees
    assert filled[1] == y[1] and filled[3] == y[3]


def test_rebuilds_when_n_cl_changes() -> None:
    x, y = blobs(200, seed=0)
    trainer = ClassifierTrainer(4, epochs=5, batch_size=None, seed=0)
    trainer.fit(x, y % 2, n_cl=2)
    assert trainer.model.n_cl == 2
    trainer.fit(x, y, n_cl=4)
    assert trainer.model.n_cl == 4 and trainer.predict(x).max() <= 3


def test_state_dict_round_trips_and_training_continues_identically() -> None:
    x, y = blobs(300, seed=0)
    a = ClassifierTrainer(4, epochs=20, batch_size=64, seed=3)
    a.fit(x, y, n_cl=4)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = ClassifierTrainer(4, epochs=20, batch_size=64, seed=0)
    b.load_state_dict(torch.load(buf))
    assert torch.equal(a.model(x), b.model(x))
    assert a.fit(x, y, n_cl=4) == b.fit(x, y, n_cl=4)
    assert torch.equal(a.model(x), b.model(x))
    empty = ClassifierTrainer(4)
    empty.load_state_dict(ClassifierTrainer(4).state_dict())
    assert not empty.trained


def test_same_seed_same_classifier() -> None:
    x, y = blobs(300, seed=0)
    losses = [ClassifierTrainer(4, epochs=10, batch_size=50, seed=1).fit(x, y, n_cl=4) for _ in range(2)]
    assert losses[0] == losses[1]


def test_label_batch_embeds_codes_and_fills_only_missing_labels() -> None:
    from trama_cli.nets.vqvae import PAD_CODE
    from trama_cli.trama.config import TramaConfig
    from trama_cli.trama.embedding import trajectory_embedding

    codebook = torch.tensor([[0.0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1]])
    # episodes of class c repeat code c: sum embeddings lie on separate rays
    g = torch.Generator().manual_seed(0)
    classes = torch.randint(1, 4, (300,), generator=g)
    lengths = torch.randint(3, 9, (300,), generator=g)
    codes = torch.where(torch.arange(10)[None] < lengths[:, None], classes[:, None], torch.tensor(PAD_CODE))
    trainer = ClassifierTrainer.from_config(TramaConfig(classifier_epochs=200), seed=0)
    trainer.fit(trajectory_embedding(codes, codebook), classes - 1, n_cl=3)
    labels = torch.tensor([-1, -1, 2, -1])
    got = trainer.label_batch(labels, codes[:4], codebook)
    want = (classes[:4] - 1).clone()
    want[2] = 2
    assert torch.equal(got, want)


def autograd_epochs(
    net: torch.nn.Module,
    opt: torch.optim.Adam,
    x: torch.Tensor,
    y: torch.Tensor,
    epochs: int,
    batch: int,
    gen: torch.Generator,
) -> list[float]:
    """Reference: the plain autograd loop (F.cross_entropy + torch.optim.Adam), per-epoch mean losses."""
    M, losses = x.shape[0], []
    for _ in range(epochs):
        order = torch.randperm(M, generator=gen) if batch < M else torch.arange(M)
        total = 0.0
        for start in range(0, M, batch):
            idx = order[start : start + batch]
            loss = F.cross_entropy(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * idx.numel()
        losses.append(total / M)
    return losses


def assert_close(got: torch.Tensor, want: torch.Tensor) -> None:
    # float32 tolerance, relative to the tensor's own scale (Adam's second moments are tiny)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5 * float(want.abs().max()))


def assert_same_training_state(fast: torch.nn.Module, fast_opt, ref: torch.nn.Module, ref_opt) -> None:
    for p_fast, p_ref in zip(fast.parameters(), ref.parameters(), strict=True):
        assert_close(p_fast.detach(), p_ref.detach())
        s_fast, s_ref = fast_opt.state[p_fast], ref_opt.state[p_ref]
        assert float(s_fast["step"]) == float(s_ref["step"])
        assert_close(s_fast["exp_avg"], s_ref["exp_avg"])
        assert_close(s_fast["exp_avg_sq"], s_ref["exp_avg_sq"])


def mlp_pair(
    lr: float,
) -> tuple[torch.nn.Sequential, torch.optim.Adam, torch.nn.Sequential, torch.optim.Adam]:
    torch.manual_seed(0)
    fast = TrajectoryClassifier(4, 3).net
    ref = copy.deepcopy(fast)
    return fast, torch.optim.Adam(fast.parameters(), lr=lr), ref, torch.optim.Adam(ref.parameters(), lr=lr)


@pytest.mark.parametrize("batch", [16, 70])  # 70 = 4 x 16 + a ragged 6; 70 = M: full batch, no shuffling
def test_numpy_loop_matches_autograd_adam_over_two_fits(batch: int) -> None:
    g = torch.Generator().manual_seed(5)
    x, y = torch.randn(70, 4, generator=g), torch.randint(3, (70,), generator=g)
    fast, fast_opt, ref, ref_opt = mlp_pair(lr=1e-3)
    for fit in range(2):  # the second fit continues from the first's Adam moments and step count
        got = train_relu_mlp(
            fast, fast_opt, x, y, epochs=4, batch=batch, generator=torch.Generator().manual_seed(fit)
        )
        want = autograd_epochs(ref, ref_opt, x, y, 4, batch, torch.Generator().manual_seed(fit))
        torch.testing.assert_close(torch.tensor(got), torch.tensor(want), rtol=1e-5, atol=0.0)
        assert_same_training_state(fast, fast_opt, ref, ref_opt)
    assert want[-1] < want[0]  # it did train


def test_torch_adam_continues_from_a_numpy_loop_checkpoint() -> None:
    g = torch.Generator().manual_seed(6)
    x, y = torch.randn(50, 4, generator=g), torch.randint(3, (50,), generator=g)
    fast, fast_opt, ref, ref_opt = mlp_pair(lr=1e-3)
    train_relu_mlp(fast, fast_opt, x, y, epochs=3, batch=8, generator=torch.Generator().manual_seed(0))
    buf = io.BytesIO()
    torch.save({"net": fast.state_dict(), "opt": fast_opt.state_dict()}, buf)
    buf.seek(0)
    saved = torch.load(buf)
    ref.load_state_dict(saved["net"])
    ref_opt.load_state_dict(saved["opt"])
    got = train_relu_mlp(fast, fast_opt, x, y, epochs=3, batch=8, generator=torch.Generator().manual_seed(1))
    want = autograd_epochs(ref, ref_opt, x, y, 3, 8, torch.Generator().manual_seed(1))
    torch.testing.assert_close(torch.tensor(got), torch.tensor(want), rtol=1e-5, atol=0.0)
    assert_same_training_state(fast, fast_opt, ref, ref_opt)


class AutogradTrainer(ClassifierTrainer):
    """The trainer with the reference loop in place of the numpy one (same weights, generators, schedule)."""

    def _train(
        self, x: torch.Tensor, y: torch.Tensor, epochs: int, batch: int, gen: torch.Generator
    ) -> float:
        return autograd_epochs(self.model, self.optimizer, x, y, epochs, batch, gen)[-1]


def test_trainer_matches_the_autograd_trainer_across_a_checkpoint() -> None:
    x, y = blobs(90, seed=2, scale=30.0)  # large raw embeddings: the trainer standardises them first
    fast, ref = ClassifierTrainer(4, batch_size=20, seed=4), AutogradTrainer(4, batch_size=20, seed=4)
    assert fast.fit(x, y, n_cl=4) == pytest.approx(ref.fit(x, y, n_cl=4), rel=1e-5)  # floor(90/20) = 4 epochs
    assert_same_training_state(fast.model.net, fast.optimizer, ref.model.net, ref.optimizer)
    buf = io.BytesIO()
    torch.save(fast.state_dict(), buf)
    buf.seek(0)
    resumed = AutogradTrainer(4, batch_size=20, seed=0)
    resumed.load_state_dict(torch.load(buf))
    assert fast.fit(x, y, n_cl=4) == pytest.approx(resumed.fit(x, y, n_cl=4), rel=1e-5)
    assert_same_training_state(fast.model.net, fast.optimizer, resumed.model.net, resumed.optimizer)
