"""nets/optimisers.py: torch.optim.RMSprop's and torch.optim.Adam's numbers and state_dicts, without importing
torch._dynamo."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from trama_cli.nets.optimisers import Adam, RMSprop


def _params(seed: int) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(shape, generator=g)) for shape in ((64, 30), (64,), (5, 64), (3, 3))]


def _grads(params, step: int, skip: int | None = None) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if i == skip else torch.randn(p.shape, generator=g)


# (ours, torch's, settings, state keys, settings of another optimiser to load into)
PAIRS = {
    "rmsprop": (RMSprop, torch.optim.RMSprop, {"lr": 5e-4, "alpha": 0.99, "eps": 1e-5}, ("square_avg",),
                {"lr": 0.1, "alpha": 0.5, "eps": 1.0}),
    "adam": (Adam, torch.optim.Adam, {"lr": 3e-3, "betas": (0.8, 0.99), "eps": 1e-6}, ("exp_avg", "exp_avg_sq"),
             {"lr": 0.5}),
}


def _stepped(name: str, seed: int, steps: range, skip_until: int, skip: int):
    """Both optimisers of a pair over the same parameters and gradients (parameter `skip` has none before
    step `skip_until`), their parameters checked equal after every step."""
    ours_cls, theirs_cls, settings, _, _ = PAIRS[name]
    ours, theirs = _params(seed), _params(seed)
    a, b = ours_cls(ours, **settings), theirs_cls(theirs, **settings)
    for step in steps:
        for ps in (ours, theirs):
            _grads(ps, step, skip if step < skip_until else None)
        a.step()
        b.step()
        for p, q in zip(ours, theirs, strict=True):
            assert torch.equal(p, q)
    return ours, a, theirs, b


@pytest.mark.parametrize("name", PAIRS)
def test_the_same_updates_as_torch_optim_bit_for_bit(name):
    # a parameter without a gradient is left alone, its state created at its first
    ours, a, _, _ = _stepped(name, 0, range(6), skip_until=3, skip=2)
    assert float(a.state[ours[2]]["step"]) == 3.0 and float(a.state[ours[0]]["step"]) == 6.0
    # the layout trama/classifier_numpy.py reads: one group of settings, state keyed by parameter
    assert a.param_groups[0]["params"] == ours and a.param_groups[0]["eps"] == PAIRS[name][2]["eps"]
    a.zero_grad()
    assert all(p.grad is None for p in ours)


@pytest.mark.parametrize("name", PAIRS)
def test_state_dicts_load_across_both_ways_and_continue_identically(name):
    ours_cls, theirs_cls, settings, keys, other = PAIRS[name]
    ours, a, theirs, b = _stepped(name, 1, range(3), skip_until=3, skip=3)
    sd_a, sd_b = a.state_dict(), b.state_dict()
    assert sd_a["param_groups"] == sd_b["param_groups"]
    assert sd_a["state"].keys() == sd_b["state"].keys() == {0, 1, 2}
    for i in sd_a["state"]:
        for key in ("step", *keys):
            assert torch.equal(sd_a["state"][i][key], sd_b["state"][i][key])
    # torch's checkpoint into ours (an old run resumed), ours into torch's
    c_params = [p.detach().clone().requires_grad_(True) for p in theirs]
    d_params = [p.detach().clone().requires_grad_(True) for p in ours]
    c, d = ours_cls(c_params, **other), theirs_cls(d_params, **other)
    c.load_state_dict(sd_b)
    d.load_state_dict(sd_a)
    assert c.param_groups[0]["lr"] == settings["lr"]  # the settings come from the state_dict, as torch's
    for step in range(3, 5):
        for ps in (c_params, d_params):
            _grads(ps, step)
        c.step()
        d.step()
    for p, q in zip(c_params, d_params, strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="this optimiser has 3"):
        ours_cls(_params(2)[:3], **settings).load_state_dict(sd_b)


@pytest.mark.parametrize("method", ["qplex", "trama"])
def test_a_learner_update_does_not_import_torch_dynamo(method):
    code = f"""
import sys
from trama_cli.learn.build import build, default_env_factory
from trama_cli.learn.experiment import resolve_new_config
from trama_cli.learn.runner import run_episodes
c = build(resolve_new_config("surcomb4", "{method}", 0, 1000, 2, []), default_env_factory("sim", "cpu"))
episodes, _ = run_episodes(c.env, c.agent, c.method, epsilon=1.0, test=False, generator=c.explore_gen)
c.buffer.insert(episodes)
from trama_cli.learn.loop import Counters, update_once
update_once(c, Counters(), c.buffer.sample(2, c.sample_gen), 0, 0)
if "{method}" == "trama":  # its VQ-VAE's and f_psi's Adams
    import torch
    c.method.vqvae_step(c.buffer.sample(2, c.sample_gen))
    c.method.classifier.fit(torch.randn(40, c.method.classifier.latent_dim), torch.arange(40) % 3, 3)
print("dynamo" if "torch._dynamo" in sys.modules else "none")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "none"


def test_adam_refuses_a_state_dict_with_settings_it_does_not_implement():
    params = _params(5)
    amsgrad = torch.optim.Adam([p.detach().clone().requires_grad_(True) for p in params], amsgrad=True)
    with pytest.raises(ValueError, match="amsgrad"):
        Adam(params).load_state_dict(amsgrad.state_dict())


def test_a_loaded_step_count_lives_on_the_host_as_torch_keeps_it_whatever_the_default_device():
    params = _params(6)
    theirs = torch.optim.Adam([p.detach().clone().requires_grad_(True) for p in params])
    for p in theirs.param_groups[0]["params"]:
        p.grad = torch.ones_like(p)
    theirs.step()
    sd = theirs.state_dict()
    sd["state"][0]["step"] = 1  # a plain number, as older torch releases wrote it
    with torch.device("meta"):
        ours = Adam(params)
        ours.load_state_dict(sd)
    steps = [ours.state[p]["step"] for p in params]
    assert all(s.device.type == "cpu" and s.dtype == torch.float32 and float(s) == 1.0 for s in steps)
