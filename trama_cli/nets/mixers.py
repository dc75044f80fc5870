"""Mixing networks: Q_tot from per-agent utilities and the global state, batched over N = B*T rows.

`Mixer.forward` guards shapes once (expected vs got), subclasses implement `mix`. Every mixer gets the
same inputs: chosen utilities q [N, A], state [N, S], the joint action one-hot [N, A, n_actions] and the
per-agent max utilities q_max [N, A] (only QPLEX's advantage term uses the last two). It returns
(q_tot [N], aux_loss scalar); aux_loss is QPLEX's optional attention regulariser, else 0.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli.nets.linear import Linear
from trama_cli.nets.shapes import check_shapes


class Mixer(nn.Module):
    """Base class: validates shapes, then calls `mix`."""

    def __init__(self, n_agents: int, state_dim: int, n_actions: int) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.state_dim = state_dim
        self.n_actions = n_actions

    def forward(
        self, q: torch.Tensor, state: torch.Tensor, actions_onehot: torch.Tensor, q_max: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n = q.shape[0]
        expected = {
            "q": (q, (n, self.n_agents)),
            "state": (state, (n, self.state_dim)),
            "actions_onehot": (actions_onehot, (n, self.n_agents, self.n_actions)),
            "q_max": (q_max, (n, self.n_agents)),
        }
        check_shapes(type(self).__name__, expected)
        q_tot, aux = self.mix(q, state, actions_onehot, q_max)
        if tuple(q_tot.shape) != (n,):
            raise ValueError(f"{type(self).__name__}.mix returned shape {tuple(q_tot.shape)}, expected {(n,)}")
        return q_tot, aux

    def mix(
        self, q: torch.Tensor, state: torch.Tensor, actions_onehot: torch.Tensor, q_max: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class VDNMixer(Mixer):
    """Q_tot = sum_i Q_i (no parameters)."""

    def mix(
        self, q: torch.Tensor, state: torch.Tensor, actions_onehot: torch.Tensor, q_max: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return q.sum(dim=-1), q.new_zeros(())


class QMixer(Mixer):
    """QMIX: a monotonic 2-layer mixing net whose weights come from hypernetworks of the state.

    abs() on the hypernetwork outputs keeps dQ_tot/dQ_i >= 0, so the joint greedy action is the
    per-agent greedy one.
    """

    def __init__(
        self, n_agents: int, state_dim: int, n_actions: int, embed_dim: int = 32, hypernet_embed: int = 64
    ) -> None:
        super().__init__(n_agents, state_dim, n_actions)
        self.embed_dim = embed_dim
        self.hyper_w1 = nn.Sequential(
            Linear(state_dim, hypernet_embed), nn.ReLU(), Linear(hypernet_embed, embed_dim * n_agents)
        )
        self.hyper_w2 = nn.Sequential(Linear(state_dim, hypernet_embed), nn.ReLU(), Linear(hypernet_embed, embed_dim))
        self.hyper_b1 = Linear(state_dim, embed_dim)
        # V(s) instead of a bias for the last layer.
        self.v = nn.Sequential(Linear(state_dim, embed_dim), nn.ReLU(), Linear(embed_dim, 1))

    def mix(
        self, q: torch.Tensor, state: torch.Tensor, actions_onehot: torch.Tensor, q_max: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        n = q.shape[0]
        w1 = self.hyper_w1(state).abs().view(n, self.n_agents, self.embed_dim)  # [N, A, E]
        b1 = self.hyper_b1(state)  # [N, E]
        # Broadcast-and-sum instead of bmm: [N] tiny matrix products are slow as bmm on CPU.
        hidden = F.elu((q.unsqueeze(-1) * w1).sum(dim=1) + b1)  # [N, E]
        w2 = self.hyper_w2(state).abs()  # [N, E]
        q_tot = (hidden * w2).sum(dim=-1) + self.v(state).view(n)
        return q_tot, q.new_zeros(())


class QPLEXMixer(Mixer):
    """QPLEX as the authors' `dmaq_qatten`: Qatten weights for the value part, DMAQ-SI weights for advantages.

    Q~_i = w_i(s) Q_i + V(s)/A with w_i = sum over heads of softmax attention over agents (keys from each
    agent's own state features, the first A*unit_dim entries of the state). Then
    Q_tot = sum_i Q~_i + sum_i sg(Q~_i - Q~max_i) (lambda_i(s, a) - 1), lambda_i > 0, so that
    argmax_a Q_tot = per-agent argmax (IGM).
    """

    def __init__(
        self,
        n_agents: int,
        state_dim: int,
        n_actions: int,
        unit_dim: int,
        embed_dim: int = 32,
        hypernet_embed: int = 64,
        n_heads: int = 4,
        n_kernels: int = 4,
        attention_reg_coef: float = 0.0,
    ) -> None:
        super().__init__(n_agents, state_dim, n_actions)
        if unit_dim * n_agents > state_dim:
            raise ValueError(f"unit_dim {unit_dim} x {n_agents} agents exceeds the state width {state_dim}")
        self.unit_dim = unit_dim
        self.embed_dim = embed_dim
        self.n_heads = n_heads
        self.attention_reg_coef = attention_reg_coef
        # Attention (Qatten_Weight): one query net and one key projection per head, stacked into single layers.
        self.query = nn.Sequential(
            Linear(state_dim, hypernet_embed * n_heads),
            nn.ReLU(),
        )
        self.query_out = nn.Parameter(torch.empty(n_heads, hypernet_embed, embed_dim))
        self.keys = nn.Parameter(torch.empty(n_heads, unit_dim, embed_dim))
        self.v = nn.Sequential(Linear(state_dim, embed_dim), nn.ReLU(), Linear(embed_dim, 1))
        # Advantage weights (DMAQ_SI_Weight, 1-layer hypernets), all kernels in one layer each.
        self.kernel_key = Linear(state_dim, n_kernels)
        self.kernel_agents = Linear(state_dim, n_kernels * n_agents)
        self.kernel_action = Linear(state_dim + n_agents * n_actions, n_kernels * n_agents)
        self.n_kernels = n_kernels
        self.hypernet_embed = hypernet_embed
        # Same init as n_heads separate nn.Linear(.., bias=False) layers.
        for p in (self.query_out, self.keys):
            for h in range(n_heads):
                nn.init.kaiming_uniform_(p.data[h].T, a=math.sqrt(5))

    def attention_weights(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """state [N, S] -> (w [N, A] > 0, v [N], logits [N, H, A])."""
        n = state.shape[0]
        hidden = self.query(state).view(n, self.n_heads, self.hypernet_embed)  # [N, H, Eh]
        units = state[:, : self.n_agents * self.unit_dim].reshape(n, self.n_agents, self.unit_dim)  # [N, A, U]
        # logit = query . key with query = hidden W_q, key = units W_k. W_q W_k^T is contracted first (U unit
        # features < D embedding dims), so neither the queries nor the per-agent keys [N, H, A, D] are built.
        w_qk = torch.matmul(self.query_out, self.keys.transpose(1, 2))  # [H, Eh, U]
        qk = torch.einsum("nhe,heu->nhu", hidden, w_qk)  # [N, H, U]
        # Agents in the middle, heads innermost: ATen vectorises a softmax across the dimensions inside the one
        # it normalises, but runs one over a last dimension of A = 5 row by row (~3x slower here). The same
        # logits; the weights equal up to rounding.
        logits = torch.einsum("nau,nhu->nah", units, qk)  # [N, A, H]
        weights = torch.softmax(logits / math.sqrt(self.embed_dim), dim=1).sum(dim=2) + 1e-10  # [N, A]
        return weights, self.v(state).view(n), logits.transpose(1, 2)

    def lambda_weights(self, state: torch.Tensor, actions_onehot: torch.Tensor) -> torch.Tensor:
        """state [N, S], actions_onehot [N, A, n] -> lambda [N, A] > 0."""
        n = state.shape[0]
        key = self.kernel_key(state).abs().unsqueeze(-1) + 1e-10  # [N, K, 1]
        agents = torch.sigmoid(self.kernel_agents(state)).view(n, self.n_kernels, self.n_agents)
        state_action = torch.cat([state, actions_onehot.reshape(n, self.n_agents * self.n_actions)], dim=-1)
        action = torch.sigmoid(self.kernel_action(state_action)).view(n, self.n_kernels, self.n_agents)
        return (key * agents * action).sum(dim=1)

    def mix(
        self, q: torch.Tensor, state: torch.Tensor, actions_onehot: torch.Tensor, q_max: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        w, v, logits = self.attention_weights(state)
        bias = (v / self.n_agents).unsqueeze(-1)
        q_t = w * q + bias  # [N, A]
        q_max_t = w * q_max + bias
        lam = self.lambda_weights(state, actions_onehot)
        # Advantages are stop-gradient (as in dmaq_qatten): only lambda learns from the advantage term.
        adv = ((q_t - q_max_t).detach() * (lam - 1.0)).sum(dim=-1)
        q_tot = q_t.sum(dim=-1) + adv
        return q_tot, self._regulariser(logits)

    def attention_regulariser(self, state: torch.Tensor) -> torch.Tensor:
        """The attention regulariser alone over these state rows [N, S] (as `mix` returns it for its rows)."""
        return self._regulariser(self.attention_weights(state)[2])

    def _regulariser(self, logits: torch.Tensor) -> torch.Tensor:
        """coef x the sum over heads of the mean squared logit over rows and agents (dmaq_qatten's
        attend_mag_regs); logits [N, H, A]."""
        if self.attention_reg_coef > 0 and logits.shape[0] > 0:
            return self.attention_reg_coef * logits.pow(2).mean(dim=(0, 2)).sum()
        return logits.new_zeros(())
