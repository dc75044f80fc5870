"""RMSprop and Adam: torch's own update functions (`torch.optim.rmsprop.rmsprop`, `torch.optim.adam.adam`, the
functions torch.optim.RMSprop and torch.optim.Adam call) without torch.optim.Optimizer around them.

Why: constructing any torch.optim.Optimizer imports torch._dynamo (its methods are wrapped to keep
torch.compile out): 1.3 s of every process that builds a learner or a method with an optimiser of its own
(a 30k-step run's 3%, each `trama evaluate`'s start). The same function on the same state gives the same
numbers. `param_groups`, `state` (keyed by parameter) and `state_dict` keep torch.optim's layout and format,
so checkpoints written by either load into the other, and code that reads an optimiser's state
(trama/classifier_numpy.py) works on both.

One parameter group, no weight decay, momentum, centring, amsgrad or maximize: what the learners and the
methods here use.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch.optim.adam import adam
from torch.optim.rmsprop import rmsprop


class _FunctionalOptimiser:
    """What both share: one parameter group, per-parameter state created at a parameter's first gradient."""

    name = ""
    state_keys: tuple[str, ...] = ()
    # settings torch.optim stores in its group; a state_dict with another value is refused
    fixed: dict[str, Any] = {}

    def __init__(self, params: Iterable[torch.nn.Parameter], settings: dict[str, Any]) -> None:
        self.param_groups = [{**settings, **self.fixed, "params": list(params)}]
        self.state: dict[torch.Tensor, dict[str, torch.Tensor]] = {}

    @property
    def params(self) -> list[torch.Tensor]:
        return self.param_groups[0]["params"]

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    def _live(self) -> list[torch.Tensor]:
        """The parameters with a gradient, their state created on the first one."""
        live = [p for p in self.params if p.grad is not None]
        for p in live:
            if p not in self.state:
                # the step count on the host, as torch.optim keeps it when not capturable
                self.state[p] = {"step": torch.tensor(0.0, device="cpu")} | {
                    k: torch.zeros_like(p, memory_format=torch.preserve_format) for k in self.state_keys
                }
        return live

    def _lists(self, live: list[torch.Tensor]) -> list[list[torch.Tensor]]:
        return [[self.state[p][k] for p in live] for k in self.state_keys]

    def state_dict(self) -> dict[str, Any]:
        """torch.optim's state_dict for the same parameters and settings."""
        index = {id(p): i for i, p in enumerate(self.params)}
        state = {index[id(p)]: {k: v.clone() for k, v in s.items()} for p, s in self.state.items()}
        group = {k: v for k, v in self.param_groups[0].items() if k != "params"}
        return {"state": dict(sorted(state.items())), "param_groups": [{**group, "params": list(range(len(self.params)))}]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """A state_dict of this class or of its torch.optim namesake over the same parameter list (the
        settings come from it, as torch's load_state_dict takes them)."""
        groups = state_dict["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise ValueError(f"{self.name} state for {sum(len(g['params']) for g in groups)} parameters in "
                             f"{len(groups)} groups; this optimiser has {len(self.params)} in one")
        group = groups[0]
        for key, value in self.fixed.items():
            if key in group and bool(group[key]) != bool(value):
                raise ValueError(f"{self.name} state with {key}={group[key]!r}; this optimiser uses {value!r}")
        settings = {k: v for k, v in group.items() if k != "params" and k not in self.fixed}
        self.param_groups[0].update(settings)
        self.state = {}
        for slot, index in enumerate(group["params"]):
            entry = state_dict["state"].get(index)
            if entry is None:
                continue
            p = self.params[slot]
            step = entry["step"]
            self.state[p] = {"step": torch.as_tensor(step, dtype=torch.float32, device="cpu").clone()}
            for k in self.state_keys:
                self.state[p][k] = entry[k].to(device=p.device, dtype=p.dtype).clone()


class RMSprop(_FunctionalOptimiser):
    """RMSprop without momentum, centring or weight decay (what PyMARL's learners use)."""

    name = "RMSprop"
    state_keys = ("square_avg",)
    fixed = {"momentum": 0, "centered": False, "weight_decay": 0, "capturable": False, "foreach": None,
             "maximize": False, "differentiable": False}

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float, alpha: float = 0.99, eps: float = 1e-8) -> None:
        super().__init__(params, {"lr": lr, "alpha": alpha, "eps": eps})

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        live, g = self._live(), self.param_groups[0]
        (square_avgs,) = self._lists(live)
        rmsprop(
            live, [p.grad for p in live], square_avgs, [], [], [self.state[p]["step"] for p in live], foreach=None,
            lr=g["lr"], alpha=g["alpha"], eps=g["eps"], weight_decay=0.0, momentum=0.0, centered=False,
            maximize=False, differentiable=False, capturable=False, has_complex=any(torch.is_complex(p) for p in live),
        )


class Adam(_FunctionalOptimiser):
    """Adam without weight decay or amsgrad (torch.optim.Adam's defaults otherwise)."""

    name = "Adam"
    state_keys = ("exp_avg", "exp_avg_sq")
    fixed = {"weight_decay": 0, "amsgrad": False, "maximize": False, "foreach": None, "capturable": False,
             "differentiable": False, "fused": None, "decoupled_weight_decay": False}

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float = 1e-3,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        super().__init__(params, {"lr": lr, "betas": tuple(betas), "eps": eps})

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        live, g = self._live(), self.param_groups[0]
        exp_avgs, exp_avg_sqs = self._lists(live)
        beta1, beta2 = g["betas"]
        adam(
            live, [p.grad for p in live], exp_avgs, exp_avg_sqs, [], [self.state[p]["step"] for p in live],
            foreach=None, capturable=False, differentiable=False, fused=None, has_complex=any(torch.is_complex(p) for p in live),
            amsgrad=False, beta1=beta1, beta2=beta2, lr=g["lr"], weight_decay=0.0, eps=g["eps"], maximize=False,
        )
