"""learn/rmsprop.py: torch.optim.RMSprop's numbers and state_dict, without importing torch._dynamo."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from trama_cli.learn.rmsprop import RMSprop


def _params(seed: int) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(shape, generator=g)) for shape in ((64, 30), (64,), (5, 64), (3, 3))]


def _grads(params, step: int, skip: int | None = None) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if i == skip else torch.randn(p.shape, generator=g)


def test_the_same_updates_as_torch_optim_rmsprop_bit_for_bit():
    ours, theirs = _params(0), _params(0)
    a = RMSprop(ours, lr=5e-4, alpha=0.99, eps=1e-5)
    b = torch.optim.RMSprop(theirs, lr=5e-4, alpha=0.99, eps=1e-5)
    for step in range(6):
        skip = 2 if step < 2 else None  # a parameter without a gradient is left alone, its state created later
        _grads(ours, step, skip)
        _grads(theirs, step, skip)
        a.step()
        b.step()
        for p, q in zip(ours, theirs, strict=True):
            assert torch.equal(p, q)
    a.zero_grad()
    assert all(p.grad is None for p in ours)


def test_state_dicts_load_across_both_ways_and_continue_identically():
    ours, theirs = _params(1), _params(1)
    a = RMSprop(ours, lr=1e-3, alpha=0.9, eps=1e-6)
    b = torch.optim.RMSprop(theirs, lr=1e-3, alpha=0.9, eps=1e-6)
    for step in range(3):
        _grads(ours, step, skip=3)
        _grads(theirs, step, skip=3)
        a.step()
        b.step()
    sd_a, sd_b = a.state_dict(), b.state_dict()
    assert sd_a["param_groups"] == sd_b["param_groups"]
    assert sd_a["state"].keys() == sd_b["state"].keys() == {0, 1, 2}
    for i in sd_a["state"]:
        for key in ("step", "square_avg"):
            assert torch.equal(sd_a["state"][i][key], sd_b["state"][i][key])
    # torch's checkpoint into ours (an old run resumed), ours into torch's
    c_params, d_params = [p.detach().clone().requires_grad_(True) for p in theirs], [p.detach().clone().requires_grad_(True) for p in ours]
    c = RMSprop(c_params, lr=0.1, alpha=0.5, eps=1.0)
    c.load_state_dict(sd_b)
    d = torch.optim.RMSprop(d_params, lr=0.1, alpha=0.5, eps=1.0)
    d.load_state_dict(sd_a)
    for step in range(3, 5):
        for ps in (c_params, d_params):
            _grads(ps, step)
        c.step()
        d.step()
    for p, q in zip(c_params, d_params, strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="this learner has 3"):
        RMSprop(_params(2)[:3], lr=1e-3, alpha=0.9, eps=1e-6).load_state_dict(sd_b)


def test_a_learner_update_does_not_import_torch_dynamo():
    code = """
import sys
from trama_cli.learn.build import build, default_env_factory
from trama_cli.learn.experiment import resolve_new_config
from trama_cli.learn.runner import run_episodes
c = build(resolve_new_config("surcomb4", "qplex", 0, 1000, 2, []), default_env_factory("sim", "cpu"))
episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
c.buffer.insert(episodes)
c.learner.update(c.buffer.sample(2, c.sample_gen))
print("dynamo" if "torch._dynamo" in sys.modules else "none")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "none"
