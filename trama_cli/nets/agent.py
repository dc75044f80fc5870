"""The parameter-shared recurrent Q-network and epsilon-greedy action selection.

Input per agent and step = [obs, last-action one-hot, agent-id one-hot, extra] -> 64 -> ReLU -> GRU(64)
-> n_actions. `extra` is a method's per-agent vector (TRAMA's 32-d class representation g; empty for
the baselines). The recurrence never depends on Q-values, so a whole batch of sequences is unrolled by
one GRU call (nets/gru_sequence.py; a rollout step by ATen's fused `gru_cell`); the hidden state is always passed in and
returned, nothing is cached on the module.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli.nets.gru_sequence import SlotPacking, gru_unroll, gru_unroll_packed
from trama_cli.nets.linear import Linear, add_linear
from trama_cli.nets.shapes import check_shapes


def agent_input_dim(obs_dim: int, n_actions: int, n_agents: int, extra_dim: int = 0) -> int:
    return obs_dim + n_actions + n_agents + extra_dim


def build_agent_inputs(
    obs: torch.Tensor, last_actions: torch.Tensor, n_actions: int, extra: torch.Tensor | None = None
) -> torch.Tensor:
    """Concatenate the agent inputs over any leading dims.

    obs [..., A, F] float, last_actions [..., A] long (-1 = none, e.g. at t=0), extra [..., A, E] or None
    -> [..., A, F + n_actions + A + E].
    """
    n_agents = obs.shape[-2]
    # -1 (no previous action) becomes an all-zero one-hot.
    onehot = F.one_hot(last_actions.clamp(min=0).long(), n_actions).to(obs.dtype)
    onehot = onehot * (last_actions >= 0).unsqueeze(-1).to(obs.dtype)
    ids = torch.eye(n_agents, dtype=obs.dtype, device=obs.device).expand(*obs.shape[:-1], n_agents)
    parts = [obs, onehot, ids]
    if extra is not None:
        parts.append(extra.to(obs.dtype))
    return torch.cat(parts, dim=-1)


@dataclass(frozen=True)
class IndexedExtra:
    """An extra agent input that takes one of K vectors: `table` [K, E] and, per slot, the row it uses
    (`index` [..., A] long). TRAMA's g = f_g(one_hot(k)) is one: fc1 then works on K rows instead of one per
    (episode, step, agent), and neither the concatenated input nor its gradient is ever built."""

    table: torch.Tensor
    index: torch.Tensor


Extra = torch.Tensor | IndexedExtra | None


class RNNAgent(nn.Module):
    """Q_i(tau, .) for every agent, shared parameters; the agent id one-hot in the input tells agents apart."""

    def __init__(self, input_dim: int, n_actions: int, hidden_dim: int = 64) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.hidden_dim = hidden_dim
        self.n_actions = n_actions
        self.fc1 = Linear(input_dim, hidden_dim)
        self.rnn = nn.GRU(hidden_dim, hidden_dim, batch_first=True)
        self.fc2 = Linear(hidden_dim, n_actions)

    @property
    def device(self) -> torch.device:
        """Where the network's parameters are (the run's device)."""
        return self.fc1.weight.device

    def initial_state(self, n: int, device: torch.device | str | None = None) -> torch.Tensor:
        """Zeros [n, H] on `device` (None: the network's)."""
        device = self.device if device is None else device
        return torch.zeros(n, self.hidden_dim, device=device)

    def unroll(
        self,
        inputs: torch.Tensor,
        h0: torch.Tensor,
        kernel: str = "auto",
        extra: Extra = None,
        steps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """inputs [B, T, A, F], h0 [B, A, H] -> (q [B, T, A, n_actions], h_T [B, A, H]); `kernel`: see
        nets/gru_sequence.py. `extra`: the method's input after F (a tensor [B, T, A, E] or an IndexedExtra),
        or None when `inputs` already hold all input_dim features. `steps` [B]: how many leading steps of
        each episode are needed (on the CPU the unroll then runs on those slots only: q past them is zero and
        h_T is each episode's state after its steps; elsewhere q past them and h_T are unspecified; episodes longest first skip
        the most work)."""
        if inputs.dim() != 4:
            raise ValueError(f"RNNAgent: inputs has shape {tuple(inputs.shape)}, expected [B, T, A, F]")
        b, t, a, _ = inputs.shape
        self._check(inputs, h0, extra, steps)
        if steps is not None and inputs.device.type == "cpu":  # elsewhere finding the slots would cost a sync
            return self._unroll_packed(inputs, h0, kernel, extra, steps)
        return self._unroll_grid(inputs, h0, kernel, extra, steps)

    def _unroll_grid(
        self, inputs: torch.Tensor, h0: torch.Tensor, kernel: str, extra: Extra, steps: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`unroll` over the whole [B, T] grid (the GRU still skips rows past their `steps`)."""
        b, t, a, _ = inputs.shape
        # fc1 first (64 < F features to move), then [B, T, A, H] -> [T, B*A, H]: one GRU call for all sequences.
        x = F.relu(self._fc1(inputs, extra)).transpose(0, 1).reshape(t, b * a, self.hidden_dim)
        row_steps = None if steps is None else steps.repeat_interleave(a)  # rows are episode-major: b * A + agent
        out, h_t = gru_unroll(self.rnn, x, h0.reshape(b * a, self.hidden_dim), kernel, row_steps)  # [T, B*A, H]
        q = self.fc2(out).view(t, b, a, self.n_actions).transpose(0, 1)
        return q, h_t.reshape(b, a, self.hidden_dim)

    def _unroll_packed(
        self, inputs: torch.Tensor, h0: torch.Tensor, kernel: str, extra: Extra, steps: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`unroll` with `steps`: fc1, the GRU's input projection and fc2 run on the needed slots only (the
        same maths per slot; q is zero past each episode's steps, h_T each row's state after its own steps)."""
        b, t, a, _ = inputs.shape
        packing = SlotPacking.episodes(steps, t, a)
        if isinstance(extra, torch.Tensor):
            extra = packing.take(extra)
        elif isinstance(extra, IndexedExtra):
            extra = IndexedExtra(extra.table, packing.take(extra.index))
        x = F.relu(self._fc1(packing.take(inputs), extra))  # [P, H]
        h0_rows = h0.reshape(b * a, self.hidden_dim)
        out = gru_unroll_packed(self.rnn, x, h0_rows, packing, kernel)
        q = packing.put(self.fc2(out))
        return q, packing.final_state(out, h0_rows).view(b, a, self.hidden_dim)

    def _check(self, inputs: torch.Tensor, h: torch.Tensor, extra: Extra, steps: torch.Tensor | None) -> None:
        """Shapes of an unroll's arguments: inputs [B, T, A, F], h [B, A, H], the extra's E = input_dim - F."""
        b, t, a = inputs.shape[:3]
        e = 0 if extra is None else extra.shape[-1] if isinstance(extra, torch.Tensor) else extra.table.shape[-1]
        expected = {"inputs": (inputs, (b, t, a, self.input_dim - e)), "h0": (h, (b, a, self.hidden_dim))}
        if isinstance(extra, torch.Tensor):
            expected["extra"] = (extra, (b, t, a, e))
        elif isinstance(extra, IndexedExtra):
            expected["extra.index"] = (extra.index, (b, t, a))
        if steps is not None:
            expected["steps"] = (steps, (b,))
        check_shapes(type(self).__name__, expected)

    def _fc1(self, inputs: torch.Tensor, extra: Extra) -> torch.Tensor:
        """fc1 of [inputs, extra] [..., F(+E)] -> [..., H]."""
        if isinstance(extra, torch.Tensor):
            inputs = torch.cat([inputs, extra], dim=-1)
        if not isinstance(extra, IndexedExtra):
            return self.fc1(inputs)
        f = inputs.shape[-1]
        w = self.fc1.weight
        # fc1(cat(x, table[k])) = x W_x^T + (table W_e^T + b)[k]: the class part is K rows, picked per slot by a
        # one-hot matmul, whose backward is one [K, N] x [N, H] product (an indexed gather's is a slow scatter).
        per_row = F.linear(extra.table, w[:, f:], self.fc1.bias)  # [K, H]
        pick = F.one_hot(extra.index.reshape(-1), per_row.shape[0]).to(per_row.dtype)  # [N, K]
        pre = add_linear(pick @ per_row, inputs.reshape(-1, f), w[:, :f])
        return pre.view(*inputs.shape[:-1], self.hidden_dim)

    def step(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: inputs [B, A, F], h [B, A, H] -> (q [B, A, n_actions], h' [B, A, H])."""
        b, a = inputs.shape[:2]
        check_shapes(type(self).__name__, {"inputs": (inputs, (b, a, self.input_dim)), "h": (h, (b, a, self.hidden_dim))})
        x = F.relu(self.fc1(inputs)).reshape(b * a, self.hidden_dim)
        h_next = gru_step(self.rnn, x, h.reshape(b * a, self.hidden_dim))
        return self.fc2(h_next).view(b, a, self.n_actions), h_next.view(b, a, self.hidden_dim)


def gru_step(rnn: nn.GRU, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """One step of a one-layer `nn.GRU` on x [N, I], h [N, H] -> h' [N, H], by ATen's fused cell: the same
    maths as `rnn(x[:, None], h[None])` with a third of the dispatch overhead, which dominates at rollout sizes."""
    return torch.gru_cell(x, h, rnn.weight_ih_l0, rnn.weight_hh_l0, rnn.bias_ih_l0, rnn.bias_hh_l0)


def epsilon_at(t_env: int, start: float, finish: float, anneal_steps: int) -> float:
    """Linear anneal from `start` to `finish` over `anneal_steps` env steps, then constant."""
    frac = min(max(t_env, 0) / anneal_steps, 1.0)
    return start + frac * (finish - start)


def greedy_actions(q: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """q [..., n], avail [..., n] bool -> [...] long: argmax over available actions."""
    return q.masked_fill(~avail, float("-inf")).argmax(dim=-1)


def epsilon_greedy(
    q: torch.Tensor, avail: torch.Tensor, epsilon: float, generator: torch.Generator,
    explore_avail: torch.Tensor | None = None,
) -> torch.Tensor:
    """q [B, A, n], avail [B, A, n] bool -> actions [B, A] long.

    With probability epsilon an agent picks uniformly among its available actions (`explore_avail` when given,
    e.g. all the env's actions where `avail` is a role's subset), else greedily among `avail`.
    Random numbers are drawn for every agent at every call, so the stream does not depend on epsilon.
    """
    greedy = greedy_actions(q, avail)
    # Drawn where the generator lives (the host, trama_cli/devices.py), so the draws do not depend on q's device.
    explore = torch.rand(q.shape[:-1], generator=generator, device=generator.device).to(q.device) < epsilon
    # Uniform over available actions: random scores on available ones, argmax.
    scores = torch.rand(q.shape, generator=generator, device=generator.device).to(q.device)
    scores = scores.masked_fill(~(avail if explore_avail is None else explore_avail), -1.0)
    random_actions = scores.argmax(dim=-1)
    return torch.where(explore, random_actions, greedy)
