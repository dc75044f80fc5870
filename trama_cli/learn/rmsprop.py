"""The learner's RMSprop: torch's own update (`torch.optim.rmsprop.rmsprop`, the function torch.optim.RMSprop
calls) without torch.optim.Optimizer around it.

Why: the Optimizer class's methods are wrapped to keep torch.compile out, and the wrapper imports
torch._dynamo on first use: 1.3 s of every process that builds a learner (a 30k-step QPLEX run's 3%, each
`trama evaluate`'s start). The same function on the same state gives the same numbers; `state_dict` is
torch.optim.RMSprop's format, so checkpoints written by either load into the other.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch.optim.rmsprop import rmsprop


class RMSprop:
    """RMSprop without momentum, centring or weight decay (what PyMARL's learners use): one parameter group."""

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float, alpha: float, eps: float) -> None:
        self.params = list(params)
        self.lr, self.alpha, self.eps = lr, alpha, eps
        self.square_avg: list[torch.Tensor | None] = [None] * len(self.params)
        self.steps: list[torch.Tensor | None] = [None] * len(self.params)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient (its state created at its first)."""
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        for i in live:
            if self.square_avg[i] is None:
                p = self.params[i]
                self.square_avg[i] = torch.zeros_like(p, memory_format=torch.preserve_format)
                self.steps[i] = torch.tensor(0.0)  # on the host, as torch.optim keeps it when not capturable
        rmsprop(
            [self.params[i] for i in live], [self.params[i].grad for i in live], [self.square_avg[i] for i in live],
            [], [], [self.steps[i] for i in live], foreach=None, lr=self.lr, alpha=self.alpha, eps=self.eps,
            weight_decay=0.0, momentum=0.0, centered=False, maximize=False, differentiable=False, capturable=False,
            has_complex=any(torch.is_complex(self.params[i]) for i in live),
        )

    def state_dict(self) -> dict[str, Any]:
        """torch.optim.RMSprop's state_dict for the same parameters and settings."""
        state = {
            i: {"step": self.steps[i].clone(), "square_avg": self.square_avg[i].clone()}
            for i in range(len(self.params)) if self.square_avg[i] is not None
        }
        group = {"lr": self.lr, "momentum": 0, "alpha": self.alpha, "eps": self.eps, "centered": False,
                 "weight_decay": 0, "capturable": False, "foreach": None, "maximize": False, "differentiable": False,
                 "params": list(range(len(self.params)))}
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """A state_dict of this class or of torch.optim.RMSprop over the same parameter list (lr, alpha and eps
        come from it, as torch's load_state_dict takes them)."""
        groups = state_dict["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise ValueError(f"RMSprop state for {sum(len(g['params']) for g in groups)} parameters in {len(groups)} "
                             f"groups; this learner has {len(self.params)} in one")
        group = groups[0]
        if group.get("momentum", 0) or group.get("centered", False) or group.get("weight_decay", 0):
            raise ValueError("RMSprop state with momentum, centring or weight decay; this learner uses none")
        self.lr, self.alpha, self.eps = group["lr"], group["alpha"], group["eps"]
        for slot, index in enumerate(group["params"]):
            entry = state_dict["state"].get(index)
            p = self.params[slot]
            if entry is None:
                self.square_avg[slot], self.steps[slot] = None, None
                continue
            self.square_avg[slot] = entry["square_avg"].to(device=p.device, dtype=p.dtype).clone()
            step = entry["step"]
            self.steps[slot] = (step if isinstance(step, torch.Tensor) else torch.tensor(float(step))).float().cpu().clone()
