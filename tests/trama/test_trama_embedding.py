"""Trajectory embedding from code-index sequences: sum (paper Eq. 6) and mean (released code)."""

from __future__ import annotations

import pytest
import torch

from trama_cli.nets.vqvae import PAD_CODE
from trama_cli.trama.embedding import trajectory_embedding

P = PAD_CODE


def test_sum_and_mean_over_valid_steps_only() -> None:
    codebook = torch.tensor([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
    codes = torch.tensor([[0, 1, 1, P], [2, P, P, P], [P, P, P, P]])
    summed = trajectory_embedding(codes, codebook, "sum")
    assert torch.equal(summed, torch.tensor([[1.0, 4.0], [3.0, 3.0], [0.0, 0.0]]))
    mean = trajectory_embedding(codes, codebook, "mean")
    assert torch.allclose(mean, torch.tensor([[1 / 3, 4 / 3], [3.0, 3.0], [0.0, 0.0]]))


def test_sum_separates_lengths_mean_does_not() -> None:
    codebook = torch.randn(8, 4)
    short = torch.tensor([[5, 5, P, P]])
    long = torch.tensor([[5, 5, 5, 5]])
    assert not torch.allclose(trajectory_embedding(short, codebook), trajectory_embedding(long, codebook))
    assert torch.allclose(
        trajectory_embedding(short, codebook, "mean"), trajectory_embedding(long, codebook, "mean")
    )


def test_gradient_to_codebook_counts_visits() -> None:
    codebook = torch.randn(5, 3, requires_grad=True)
    codes = torch.tensor([[0, 2, 2, P], [2, 4, P, P]])
    trajectory_embedding(codes, codebook).sum().backward()
    assert torch.equal(codebook.grad[:, 0], torch.tensor([1.0, 0.0, 3.0, 0.0, 1.0]))


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="code indices"):
        trajectory_embedding(torch.tensor([[0, 9]]), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="mode"):
        trajectory_embedding(torch.tensor([[0]]), torch.zeros(4, 2), "median")
    with pytest.raises(ValueError, match=r"codes \[M, T\]"):
        trajectory_embedding(torch.tensor([0]), torch.zeros(4, 2))
