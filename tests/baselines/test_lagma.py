"""LAGMA's parts against hand-computed values: the per-code return FIFOs (C_q), the top-k goal-reaching sequence
memory, and the latent goal-guided intrinsic reward (given only on reaching a stored latent goal)."""

from __future__ import annotations

import pytest
import torch

from trama_cli.baselines.lagma_memory import CodeValues, GoalSequences
from trama_cli.methods.lagma import goal_bonus, latent_goals


def test_code_values_are_the_mean_of_the_last_m_returns_per_code():
    v = CodeValues(n_codes=3, size=2)
    v.push(torch.tensor([0, 0, 1, 0]), torch.tensor([1.0, 2.0, 4.0, 3.0]))  # code 0 gets 1, 2, 3: keeps 2, 3
    assert v.values().tolist() == [2.5, 4.0, 0.0]  # code 2 never seen: 0
    v.push(torch.tensor([0]), torch.tensor([10.0]))  # FIFO: 2 drops out
    v.push(torch.tensor([1]), torch.tensor([6.0]))
    assert v.values().tolist() == [6.5, 5.0, 0.0]
    restored = CodeValues(3, 2)
    restored.load_state_dict(v.state_dict())
    for x in (v, restored):
        x.push(torch.tensor([0]), torch.tensor([0.0]))
    assert v.values().tolist() == restored.values().tolist() == [5.0, 5.0, 0.0]


def test_goal_memory_keeps_the_top_k_sequences_by_return():
    m = GoalSequences(n_codes=4, k=2, max_len=5)
    m.push(1, 1.0, torch.tensor([1, 2]))
    m.push(1, 3.0, torch.tensor([1, 3]))
    m.push(1, 2.0, torch.tensor([1, 0, 2]))  # replaces the return-1 sequence
    m.push(1, 0.5, torch.tensor([1, 1]))  # lower than both kept: refused
    kept = sorted((float(p), m.seqs[1, j][m.seqs[1, j] >= 0].tolist()) for j, p in enumerate(m.priority[1]))
    assert kept == [(2.0, [1, 0, 2]), (3.0, [1, 3])]
    m.push(1, 2.0, torch.tensor([1, 2, 2, 2]))  # a tie replaces the lowest with the newer one
    kept = sorted((float(p), m.seqs[1, j][m.seqs[1, j] >= 0].tolist()) for j, p in enumerate(m.priority[1]))
    assert kept == [(2.0, [1, 2, 2, 2]), (3.0, [1, 3])] and len(m) == 2
    g = torch.Generator().manual_seed(0)
    drawn = {tuple(m.sample(1, g).tolist()) for _ in range(40)}
    assert drawn == {(1, 2, 2, 2), (1, 3)} and m.sample(0, g) is None


def test_intrinsic_reward_only_on_transitions_into_a_new_code_of_the_reference_sequence():
    memory = GoalSequences(n_codes=10, k=1, max_len=6)
    memory.push(5, 100.0, torch.tensor([5, 7, 9]))  # the goal-reaching sequence from code 5
    memory.push(8, 100.0, torch.tensor([8, 1]))
    codes = torch.tensor([[5, 5, 7, 8, 7, 9]])  # s_0 .. s_5, length 5
    returns = torch.tensor([[6.0, 5.0, 4.0, 3.0, 2.0, 0.0]])
    c_q = torch.arange(10, dtype=torch.float32) / 2  # C_q(z) = z / 2
    value, reached = latent_goals(codes, torch.tensor([5]), returns, c_q, memory, every=3,
                                  generator=torch.Generator().manual_seed(0))
    # t=0 stores (refused: return 6 < 100) and draws tau* = (5, 7, 9); t=1 stays on code 5: nothing; t=2 enters
    # code 7, on tau*: a goal (transition 1); t=3 stores and draws (8, 1); t=4 (7) and t=5 (9) are off it.
    assert reached[0].tolist() == [False, True, False, False, False]
    assert value[0].tolist() == [0.0, 3.5, 0.0, 0.0, 0.0]
    bootstrap = torch.tensor([[9.0, 1.0, 0.0, 0.0, 0.0]])
    bonus = goal_bonus(value, reached, bootstrap, gamma=0.9)
    assert bonus[0].tolist() == pytest.approx([0.0, 0.9 * (3.5 - 1.0), 0.0, 0.0, 0.0])
    assert goal_bonus(value, reached, torch.full((1, 5), 4.0), gamma=0.9).abs().sum() == 0  # C_q below Q^-: none


def test_latent_goals_store_the_episode_sub_sequences_with_their_returns():
    memory = GoalSequences(n_codes=4, k=3, max_len=5)
    codes = torch.tensor([[0, 1, 2, 3, 0], [3, 3, -1, -1, -1]])
    returns = torch.tensor([[4.0, 3.0, 2.0, 1.0, 0.0], [1.5, 0.0, 0.0, 0.0, 0.0]])
    latent_goals(codes, torch.tensor([4, 1]), returns, torch.zeros(4), memory, every=2,
                 generator=torch.Generator().manual_seed(0))
    stored = {(z, float(memory.priority[z, j]), tuple(memory.seqs[z, j][memory.seqs[z, j] >= 0].tolist()))
              for z in range(4) for j in range(int(memory.count[z]))}
    # Episode 0 stores at t = 0, 2, 4; episode 1 (s_0, s_1) at t = 0 only.
    assert stored == {(0, 4.0, (0, 1, 2, 3, 0)), (2, 2.0, (2, 3, 0)), (0, 0.0, (0,)), (3, 1.5, (3, 3))}
