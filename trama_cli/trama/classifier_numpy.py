"""f_psi's training loop written out in numpy: forward, backward and torch's Adam step on flat float32 buffers.

f_psi trains for thousands of tiny minibatch steps per clustering (the released schedule), where eager
PyTorch spends nearly all its time in per-op dispatch and autograd bookkeeping, not in arithmetic. This loop
computes the same maths as `F.cross_entropy` (mean over the minibatch) followed by `torch.optim.Adam` with
its defaults (betas, eps, bias correction; no weight decay, amsgrad or maximize), with the same minibatches
in the same order; tests/trama/test_trama_classifier.py checks it against that autograd loop.

The module's parameters and the optimiser's state (nets/optimisers.py's Adam or torch.optim.Adam: the same
layout) stay where torch keeps them: `PackedAdam` copies them into
flat buffers for one fit and back afterwards, so `state_dict`s and checkpoints keep torch's format.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from trama_cli.nets.optimisers import Adam


class PackedAdam:
    """Parameters, gradients and Adam moments of a list of parameters, each packed into one flat float32
    array (shapes [P]) with per-parameter views, for the duration of one training call."""

    def __init__(self, optimizer: Adam | torch.optim.Adam) -> None:
        if len(optimizer.param_groups) != 1:
            raise ValueError("expected an Adam optimiser with a single parameter group")
        group = optimizer.param_groups[0]
        if group["weight_decay"] != 0 or group["amsgrad"] or group["maximize"]:
            raise ValueError("only Adam without weight decay, amsgrad or maximize is written out here")
        self.optimizer, self.params = optimizer, list(group["params"])
        self.lr, (self.beta1, self.beta2), self.eps = float(group["lr"]), group["betas"], float(group["eps"])
        states = [optimizer.state.get(p, {}) for p in self.params]
        steps = {float(s["step"]) for s in states if s}
        if len(steps) > 1 or (steps and not all(states)):
            raise ValueError("the optimiser's parameters are at different Adam steps")
        self.step = int(steps.pop()) if steps else 0
        self.param = self._pack(self.params)
        # a parameter without state has not stepped yet: torch would start its moments at zero
        self.exp_avg, self.exp_avg_sq = (
            self._pack(
                [s[name] if s else torch.zeros_like(p) for p, s in zip(self.params, states, strict=True)]
            )
            for name in ("exp_avg", "exp_avg_sq")
        )
        self.grad = np.zeros_like(self.param)
        self._denom = np.empty_like(self.param)
        # torch applies these scalars to float32 tensors as float32
        self._beta2, self._eps = np.float32(self.beta2), np.float32(self.eps)
        self._one_minus_beta1, self._one_minus_beta2 = np.float32(1 - self.beta1), np.float32(1 - self.beta2)

    def _pack(self, tensors: list[torch.Tensor]) -> np.ndarray:
        return torch.cat([t.detach().float().cpu().reshape(-1) for t in tensors]).numpy()

    def views(self, flat: np.ndarray) -> list[np.ndarray]:
        """Per-parameter views (each in its parameter's shape) into one of the flat arrays."""
        out, start = [], 0
        for p in self.params:
            out.append(flat[start : start + p.numel()].reshape(p.shape))
            start += p.numel()
        return out

    def update(self) -> None:
        """One Adam step from self.grad, in torch's order of operations (optim/adam.py, single tensor)."""
        self.step += 1
        m, v, g, denom = self.exp_avg, self.exp_avg_sq, self.grad, self._denom
        m += self._one_minus_beta1 * (g - m)  # exp_avg.lerp_(grad, 1 - beta1)
        v *= self._beta2  # exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        v += self._one_minus_beta2 * (g * g)
        bias_correction1 = 1 - self.beta1**self.step
        bias_correction2_sqrt = (1 - self.beta2**self.step) ** 0.5
        np.sqrt(v, out=denom)
        denom /= np.float32(bias_correction2_sqrt)
        denom += self._eps
        self.param += np.float32(-self.lr / bias_correction1) * (m / denom)

    def store(self) -> None:
        """Write the packed parameters and moments back into the module and the optimiser's state."""
        with torch.no_grad():
            for p, value, m, v in zip(
                self.params,
                self.views(self.param),
                self.views(self.exp_avg),
                self.views(self.exp_avg_sq),
                strict=True,
            ):
                p.copy_(torch.from_numpy(value))
                self.optimizer.state[p] = {
                    "step": torch.tensor(float(self.step), device=p.device),  # as torch.optim.Adam keeps it
                    "exp_avg": torch.from_numpy(m.copy()),
                    "exp_avg_sq": torch.from_numpy(v.copy()),
                }


def linear_layers(net: nn.Sequential) -> list[nn.Linear]:
    """The Linear layers of a Linear -> ReLU -> ... -> Linear stack (the shape this loop differentiates)."""
    layers = list(net)
    linears, relus = layers[0::2], layers[1::2]
    if not all(isinstance(m, nn.Linear) for m in linears) or not all(isinstance(m, nn.ReLU) for m in relus):
        raise ValueError("expected alternating Linear and ReLU layers, ending in a Linear")
    if len(linears) != len(relus) + 1:
        raise ValueError("expected alternating Linear and ReLU layers, ending in a Linear")
    return linears


def train_relu_mlp(
    net: nn.Sequential,
    optimizer: Adam | torch.optim.Adam,
    x: torch.Tensor,
    y: torch.Tensor,
    *,
    epochs: int,
    batch: int,
    generator: torch.Generator,
) -> list[float]:
    """Cross-entropy training of `net` (Linear/ReLU stack, parameters all in `optimizer`) on inputs x [M, d]
    (already as the net sees them) and labels y [M] long in [0, K).

    Each epoch takes `torch.randperm(M, generator=generator)` (no shuffling when batch >= M) and steps once per
    minibatch of `batch`, the last one smaller where batch does not divide M. Returns each epoch's mean loss.
    """
    linears = linear_layers(net)
    if [p for m in linears for p in (m.weight, m.bias)] != list(optimizer.param_groups[0]["params"]):
        raise ValueError("the optimiser must hold exactly the net's weights and biases, in order")
    packed = PackedAdam(optimizer)
    params, grads = packed.views(packed.param), packed.views(packed.grad)
    weights, biases = params[0::2], params[1::2]
    weight_grads, bias_grads = grads[0::2], grads[1::2]
    inputs = x.detach().float().cpu().numpy()
    n_classes = linears[-1].out_features
    one_hot = np.eye(n_classes, dtype=np.float32)[y.cpu().numpy()]  # [M, K]
    M = inputs.shape[0]
    losses = []
    for _ in range(epochs):
        order = torch.randperm(M, generator=generator, device=generator.device).numpy() if batch < M else np.arange(M)
        # the epoch's samples in minibatch order, so that each minibatch is a slice
        epoch_inputs, epoch_targets = inputs[order], one_hot[order]  # [M, d], [M, K]
        total = 0.0
        for start in range(0, M, batch):
            target = epoch_targets[start : start + batch]  # [n, K]
            n = target.shape[0]
            activations = [epoch_inputs[start : start + batch]]  # input of each layer, [n, width]
            for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
                h = activations[-1] @ w.T
                h += b
                if i < len(weights) - 1:
                    np.maximum(h, 0, out=h)
                    activations.append(h)
            # log-softmax as torch computes it: shift by the row maximum
            h -= np.maximum.reduce(h, 1, keepdims=True)
            exp = np.exp(h)
            norm = np.add.reduce(exp, 1, keepdims=True)
            total -= float(np.vdot(h - np.log(norm), target))  # sum of -log p(label); the loss is this / n
            delta = exp / norm  # d(mean cross-entropy)/d(logits) = (softmax - one_hot) / n
            delta -= target
            delta /= np.float32(n)
            for i in range(len(weights) - 1, -1, -1):
                a = activations[i]
                np.matmul(delta.T, a, out=weight_grads[i])
                np.add.reduce(delta, 0, out=bias_grads[i])
                if i > 0:
                    delta = delta @ weights[i]
                    delta *= a > 0
            packed.update()
        losses.append(total / M)
    packed.store()
    return losses
