"""The benchmarks' reference implementations compute what they are compared against."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from trama_cli.nets.agent import IndexedExtra, RNNAgent

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import train_throughput  # noqa: E402


def test_the_grucell_loop_reference_is_the_same_agent():
    """QMIX's update is reported as a ratio to a GRUCell loop; both must be the same function, with or
    without a method's extra input."""
    torch.manual_seed(0)
    loop = train_throughput.GRUCellLoopAgent(10 + 3, n_actions=4, hidden_dim=8)
    plain = RNNAgent(10 + 3, n_actions=4, hidden_dim=8)
    plain.load_state_dict({k: v for k, v in loop.state_dict().items() if not k.startswith("cell.")})
    x, h0 = torch.randn(2, 6, 3, 10), torch.randn(2, 3, 8)
    k = torch.randint(0, 2, (2, 6, 3))
    steps = torch.full((2,), 6)  # every step needed; passed as the learner passes it
    for extra in (torch.randn(2, 6, 3, 3), IndexedExtra(torch.randn(2, 3), k)):
        q_loop, h_loop = loop.unroll(x, h0, "auto", extra, steps)
        q, h = plain.unroll(x, h0, "auto", extra, steps)
        torch.testing.assert_close(q_loop, q)
        torch.testing.assert_close(h_loop, h)
