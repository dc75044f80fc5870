"""J(t,k) against a literal transcription of the paper's Algorithm 2, J(t), and the batched weights."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
import torch

from trama_cli.trama.coverage import batch_coverage_weights, j_t, j_tk, jt_weights, jtk_weights


def algorithm2(n_c: int, T: int, t: int, n_cl: int, k: int, *, matlab_inclusive: bool) -> list[int]:
    """Paper Algorithm 2, line by line; k is 1-based as in the paper. `a : 1 : b` is a MATLAB range
    (b included); matlab_inclusive=False reads it half-open like the released code."""
    # lines 2-5 (t == 0): n_K and d are computed once and kept for the episode
    n_K = math.floor(n_c / n_cl)
    d = Fraction(n_K, T)  # exact real number
    i_s = n_K * (k - 1)  # line 7
    if d >= 1:  # line 8
        first, last = i_s + math.floor(d * t), i_s + math.floor(d * (t + 1))  # line 9
        return list(range(first, last + 1 if matlab_inclusive else last))
    return [i_s + math.floor(d * t)]  # line 11


GRID_N_C = [16, 64, 250, 256]
GRID_N_CL = [1, 2, 3, 4, 6, 8]
GRID_T = [1, 7, 32, 49, 64, 201]


@pytest.mark.parametrize("range_end", ["inclusive", "exclusive"])
def test_jtk_equals_algorithm2_over_grid_both_branches(range_end: str) -> None:
    branches = set()
    for n_c in GRID_N_C:
        for n_cl in GRID_N_CL:
            for T in GRID_T:
                branches.add((n_c // n_cl) / T >= 1)
                for k in range(1, n_cl + 1):
                    for t in range(T):
                        want = algorithm2(n_c, T, t, n_cl, k, matlab_inclusive=range_end == "inclusive")
                        want = [j for j in want if j < n_c]  # a codebook has no vector n_c
                        got = j_tk(t, k - 1, n_codes=n_c, n_cl=n_cl, T=T, range_end=range_end)
                        assert got == want, (n_c, n_cl, T, t, k)
    assert branches == {True, False}  # the grid exercises d >= 1 and d < 1


def test_exact_d_where_a_float_d_floors_wrongly() -> None:
    # n_K 64, T 49: d * T is exactly 64, but the float product 64/49*49 floors to 63
    assert math.floor(64 / 49 * 49) == 63
    assert j_tk(48, 0, n_codes=128, n_cl=2, T=49, range_end="exclusive") == [62, 63]
    assert j_tk(48, 0, n_codes=128, n_cl=2, T=49, range_end="inclusive") == [62, 63, 64]


def test_inclusive_end_drops_the_missing_code_only_at_the_last_class_and_step() -> None:
    # n_c 256, n_cl 4 -> n_K 64; T 32 -> d 2: the literal range at (t=31, k=4) ends at index 256
    literal = algorithm2(256, 32, 31, 4, 4, matlab_inclusive=True)
    assert literal[-1] == 256
    assert j_tk(31, 3, n_codes=256, n_cl=4, T=32) == literal[:-1]
    assert j_tk(31, 2, n_codes=256, n_cl=4, T=32) == algorithm2(256, 32, 31, 4, 3, matlab_inclusive=True)


@pytest.mark.parametrize("range_end", ["inclusive", "exclusive"])
@pytest.mark.parametrize(("n_c", "n_cl", "T"), [(256, 4, 201), (256, 6, 20), (64, 3, 64), (16, 8, 3)])
def test_dense_table_matches_index_sets(range_end: str, n_c: int, n_cl: int, T: int) -> None:
    w = jtk_weights(n_c, n_cl, T, range_end)
    assert w.shape == (T, n_cl, n_c)
    for t in range(T):
        for k in range(n_cl):
            idx = j_tk(t, k, n_codes=n_c, n_cl=n_cl, T=T, range_end=range_end)
            want = torch.zeros(n_c)
            want[idx] = 1 / len(idx)
            assert torch.allclose(w[t, k], want), (t, k)


def test_jt_covers_every_code_and_shares_codes_when_T_exceeds_codebook() -> None:
    T, n_c = 60, 256  # dn = 4, remainder 16
    sets = [j_t(t, n_codes=n_c, T=T) for t in range(T)]
    assert sorted(j for s in sets for j in s) == list(range(n_c))
    assert sets[0] == [0, 1, 2, 3, 240] and sets[59] == [236, 237, 238, 239]
    long_sets = [j_t(t, n_codes=16, T=40) for t in range(40)]  # dn = 0: one code per t, shared
    assert all(len(s) == 1 for s in long_sets) and {s[0] for s in long_sets} == set(range(16))
    assert torch.allclose(jt_weights(n_c, T).sum(-1), torch.ones(T))


def test_batch_weights_use_each_episode_label_and_random_class_when_unlabelled() -> None:
    labels = torch.tensor([2, 0, -1])
    T, n_c, n_cl = 30, 64, 4
    gen = torch.Generator().manual_seed(3)
    w = batch_coverage_weights(labels, T, n_codes=n_c, n_cl=n_cl, generator=gen)
    table = jtk_weights(n_c, n_cl, T)
    assert torch.equal(w[0], table[:, 2]) and torch.equal(w[1], table[:, 0])
    # unlabelled: each timestep's row is some class's row, not always the same class
    classes = [[k for k in range(n_cl) if torch.equal(w[2, t], table[t, k])] for t in range(T)]
    assert all(len(c) == 1 for c in classes) and len({c[0] for c in classes}) > 1
    again = batch_coverage_weights(
        labels, T, n_codes=n_c, n_cl=n_cl, generator=torch.Generator().manual_seed(3)
    )
    assert torch.equal(w, again)


def test_batch_weights_jt_fallback_and_jt_index() -> None:
    labels = torch.tensor([1, -1])
    w = batch_coverage_weights(labels, 10, n_codes=32, n_cl=2, unlabelled="jt")
    assert torch.equal(w[1], jt_weights(32, 10)) and torch.equal(w[0], jtk_weights(32, 2, 10)[:, 1])
    w_jt = batch_coverage_weights(labels, 10, n_codes=32, n_cl=2, index="jt")
    assert torch.equal(w_jt[0], w_jt[1]) and torch.equal(w_jt[0], jt_weights(32, 10))
    with pytest.raises(ValueError, match="< n_cl"):
        batch_coverage_weights(torch.tensor([2]), 10, n_codes=32, n_cl=2)
