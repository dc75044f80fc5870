"""A toy method as a plug-in: one module and one `register` line (TRAMA_PLUGINS=toy_method imports it).

QMIX whose agents get one extra input (the fraction of the episode elapsed) and may never choose "stop"
(action 1) while another action is available: it uses the agent-network, extra-input and action-restriction
hooks of the contract, in rollouts and in the learner alike."""

from __future__ import annotations

from typing import Any

import torch

from trama_cli.learn.methods import RolloutContext
from trama_cli.methods import MethodEntry, register
from trama_cli.methods.factorisation import QMIX
from trama_cli.nets.agent import RNNAgent

register(MethodEntry("toy", "toy_method:ToyMethod", "Toy: QMIX with a time input and no stop action", "C9"))

STOP = 1


def without_stop(avail: torch.Tensor) -> torch.Tensor:
    """avail [..., n] with "stop" removed wherever another action stays available."""
    others = avail.clone()
    others[..., STOP] = False
    return torch.where(others.any(-1, keepdim=True), others, avail)


class ToyMethod(QMIX):
    name = "toy"
    extra_dim = 1

    def build_agent(self, input_dim: int) -> torch.nn.Module:
        return RNNAgent(input_dim, self.spec.n_actions, 16)  # its own, narrower agent

    def rollout_step(self, inputs: torch.Tensor, state: Any, ctx: RolloutContext):
        b, a = inputs.shape[:2]
        elapsed = torch.full((b, a, 1), ctx.t / self.spec.episode_limit, device=inputs.device)
        return elapsed, {}, state

    def learn_extra(self, batch, inputs: torch.Tensor, target: bool) -> torch.Tensor:
        t = torch.arange(inputs.shape[1], device=inputs.device, dtype=inputs.dtype) / self.spec.episode_limit
        return t[None, :, None, None].expand(*inputs.shape[:3], 1)

    def restrict_actions(self, avail: torch.Tensor, state: Any, ctx: RolloutContext) -> torch.Tensor:
        return without_stop(avail)

    def learn_avail(self, batch) -> torch.Tensor:
        return without_stop(batch.avail)
