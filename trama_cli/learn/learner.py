"""The value-factorisation learner: double-Q one-step TD on Q_tot, one update per call.

Shapes: B episodes, T transitions (T+1 observation slots), A agents, n actions.
The pure functions below are the maths (tested on hand-computed batches); `QLearner` wires them to the
agent, the mixer, the method's hooks, the optimiser and the target networks. A method may replace the TD step
itself (`Method.td_loss`: RiskQ's distributional quantile loss); the rest of the update stays the same.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli.config import LearnerConfig
from trama_cli.learn.episodes import Episodes
from trama_cli.learn.methods import AgentValues, Method, TDTerms
from trama_cli.nets.agent import RNNAgent, build_agent_inputs
from trama_cli.nets.mixers import Mixer
from trama_cli.nets.optimisers import RMSprop


def chosen_q(q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """q [B, T, A, n], actions [B, T, A] long -> Q_i(a_i) [B, T, A]."""
    return q.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def bootstrap_values(
    q_online_next: torch.Tensor, q_target_next: torch.Tensor, avail_next: torch.Tensor, double_q: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-agent bootstrap values at t+1.

    q_online_next, q_target_next [B, T, A, n], avail_next [B, T, A, n] bool ->
    (Q^-_i(a*) [B, T, A], max_a Q^-_i [B, T, A], a* [B, T, A]); a* = argmax of the online net over
    available actions (double Q) or of the target net.
    """
    masked_target = q_target_next.masked_fill(~avail_next, -1e7)
    if double_q:
        best = q_online_next.detach().masked_fill(~avail_next, -1e7).argmax(dim=-1)
    else:
        best = masked_target.argmax(dim=-1)
    return chosen_q(masked_target, best), masked_target.max(dim=-1).values, best


def td_targets(reward: torch.Tensor, terminated: torch.Tensor, q_tot_next: torch.Tensor, gamma: float) -> torch.Tensor:
    """y_t = r_t + gamma (1 - terminated_t) Q^-_tot(t+1); all [B, T]."""
    return reward + gamma * (1.0 - terminated.float()) * q_tot_next


def masked_td_loss(q_tot: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean squared TD error over real transitions only. q_tot, targets, mask [B, T] -> (loss, |td| mean)."""
    m = mask.float()
    n = m.sum().clamp(min=1.0)
    td = (q_tot - targets.detach()) * m  # padded steps contribute exactly zero
    return td.pow(2).sum() / n, td.abs().sum() / n


def grid_attention_regulariser(mixer: Mixer, batch: Episodes, aux_real: torch.Tensor, n_real: int) -> torch.Tensor:
    """QPLEX's attention regulariser as dmaq_qatten's learner takes it: a mean over the batch's whole [B, T] grid
    of states s_0..s_{T-1}, not over the n_real transitions the mixer saw (aux_real is their mean). The grid's
    other rows are each shorter episode's final state (slot `length`) and zero padding, whose logits are 0
    (the keys are linear in the padded, zero, unit features) and are not read here: our buffer's padding past an
    episode's own round is not guaranteed to be zeros, PyMARL's is."""
    b, t = batch.filled.shape
    short = (batch.lengths < t).nonzero().squeeze(1)
    total = aux_real * n_real
    if len(short):
        last = batch.state[short, batch.lengths[short]]  # [L, S]
        total = total + mixer.attention_regulariser(last) * len(short)
    return total / max(b * t, 1)


def batch_agent_inputs(batch: Episodes, n_actions: int) -> torch.Tensor:
    """The agents' base inputs over a batch [B, T+1, A, F]: previous actions shifted right by one step, -1 (no
    action) at t = 0."""
    last = torch.cat([torch.full_like(batch.actions[:, :1], -1), batch.actions], dim=1)  # [B, T+1, A]
    return build_agent_inputs(batch.obs, last, n_actions)


class QLearner:
    """Online + target agent and mixer, one RMSprop over agent, mixer and the method's RL modules."""

    def __init__(self, agent: RNNAgent, mixer: Mixer, method: Method, cfg: LearnerConfig) -> None:
        self.agent = agent
        self.mixer = mixer
        self.method = method
        self.cfg = cfg
        self.target_agent = copy.deepcopy(agent).requires_grad_(False)
        self.target_mixer = copy.deepcopy(mixer).requires_grad_(False)
        self.params = list(agent.parameters()) + list(mixer.parameters())
        for module in method.rl_modules():
            self.params += list(module.parameters())
        self.optimiser = RMSprop(self.params, lr=cfg.lr, alpha=cfg.optim_alpha, eps=cfg.optim_eps)
        self.updates = 0

    def update(self, batch: Episodes) -> dict[str, float]:
        """One gradient step on `batch`; the targets move only by `update_targets` (the loop's schedule, or first
        thing here when `Method.sync_targets` asks for it)."""
        if self.method.sync_targets():
            self.update_targets()
        b, _, a = batch.actions.shape
        base = batch_agent_inputs(batch, self.agent.n_actions)  # [B, T+1, A, F]
        h0 = self.agent.initial_state(b * a, batch.obs.device).view(b, a, self.agent.hidden_dim)
        extra = self.method.learn_extra(batch, base, target=False)
        # Slots 0..length of each episode are used (the last one for the bootstrap); the rest is padding.
        slots = batch.lengths + 1
        q, _ = self.agent.unroll(base, h0, self.cfg.gru_kernel, extra, slots)  # [B, T+1, A, n] (or a method's)
        with torch.no_grad():
            target_extra = self.method.learn_extra(batch, base, target=True)
            q_target, _ = self.target_agent.unroll(base, h0, self.cfg.gru_kernel, target_extra, slots)

        # Padded slots have no available action; let them "have" no-op so no -1e7 values leak into sums.
        avail = self.method.learn_avail(batch).clone()
        avail[..., 0] |= ~avail.any(dim=-1)
        terms = self.method.td_loss(batch, q, q_target, avail, self.mixer, self.target_mixer)
        if terms is None:
            terms = self._q_tot_td(batch, q, q_target, avail)
        mask = batch.filled  # [B, T]
        td_loss, td_abs, q_taken, targets = terms.td_loss, terms.td_abs, terms.q_taken, terms.targets
        loss = td_loss + terms.aux
        extra_loss, extra_metrics = self.method.extra_loss(batch, base, mask)
        if extra_loss is not None:
            loss = loss + extra_loss
        value_loss, value_metrics = self.method.q_tot_loss(batch, terms.q_tot, mask)
        if value_loss is not None:  # a second regression target for Q_tot (EMC's episodic-memory term)
            loss = loss + value_loss
            extra_metrics = {**extra_metrics, **value_metrics}

        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_norm_clip)
        self.optimiser.step()
        self.updates += 1

        m = mask.float()
        metrics = {
            "td_loss": float(td_loss.detach()),
            "loss": float(loss.detach()),
            "grad_norm": float(grad_norm),
            "td_error_abs": float(td_abs.detach()),
            "q_taken_mean": float((q_taken.detach().mean(-1) * m).sum() / m.sum().clamp(min=1)),
            "target_mean": float((targets * m).sum() / m.sum().clamp(min=1)),
        }
        metrics.update(extra_metrics)
        return metrics

    def _q_tot_td(self, batch: Episodes, q: torch.Tensor, q_target: torch.Tensor, avail: torch.Tensor) -> TDTerms:
        """The double-Q one-step TD on Q_tot (every method without its own `td_loss`); q, q_target [B, T+1, A, n]."""
        n_actions = self.agent.n_actions
        b, t, a = batch.actions.shape
        mask = batch.filled  # [B, T]
        q_taken = chosen_q(q[:, :-1], batch.actions)  # [B, T, A]
        q_max = q[:, :-1].detach().masked_fill(~avail[:, :-1], -1e7).max(dim=-1).values
        # The mixers work per (episode, step): mix only the real transitions, then scatter back to [B, T].
        real = mask.reshape(-1).nonzero().squeeze(1)  # [R]
        actions_onehot = F.one_hot(batch.actions.reshape(-1, a)[real], n_actions).float()  # [R, A, n]
        q_tot_real, aux = self.mixer(
            q_taken.reshape(-1, a)[real], batch.state[:, :-1].reshape(b * t, -1)[real], actions_onehot,
            q_max.reshape(-1, a)[real],
        )
        q_tot = q_tot_real.new_zeros(b * t).index_copy(0, real, q_tot_real)
        if getattr(self.mixer, "attention_reg_coef", 0.0) > 0:
            aux = grid_attention_regulariser(self.mixer, batch, aux, len(real))
        with torch.no_grad():
            tq_chosen, tq_max, best = bootstrap_values(q[:, 1:], q_target[:, 1:], avail[:, 1:], self.cfg.double_q)
            q_tot_next_real, _ = self.target_mixer(
                tq_chosen.reshape(-1, a)[real],
                batch.state[:, 1:].reshape(b * t, -1)[real],
                F.one_hot(best.reshape(-1, a)[real], n_actions).float(),
                tq_max.reshape(-1, a)[real],
            )
            q_tot_next = q_tot_next_real.new_zeros(b * t).index_copy(0, real, q_tot_next_real)
            targets = td_targets(batch.reward, batch.terminated, q_tot_next.view(b, t), self.cfg.gamma)
            self.method.agent_values(batch, AgentValues(q, q_target, q_taken, tq_chosen, self.target_mixer), mask)
            bonus = self.method.target_bonus(batch, q_tot_next.view(b, t), mask)
            if bonus is not None:  # intrinsic rewards (EMC's curiosity, LAGMA's latent-goal incentive)
                targets = targets + bonus * mask
        td_loss, td_abs = masked_td_loss(q_tot.view(b, t), targets, mask)
        return TDTerms(td_loss, td_abs, q_tot.view(b, t), q_taken, targets, aux)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """(online, target) modules: the agent's, the mixer's and every pair the method declares."""
        return [(self.agent, self.target_agent), (self.mixer, self.target_mixer), *self.method.target_pairs()]

    def update_targets(self) -> None:
        for online, target in self.target_pairs():
            target.load_state_dict(online.state_dict())

    def state_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "mixer": self.mixer.state_dict(),
            "target_agent": self.target_agent.state_dict(),
            "target_mixer": self.target_mixer.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        self.mixer.load_state_dict(state["mixer"])
        self.target_agent.load_state_dict(state["target_agent"])
        self.target_mixer.load_state_dict(state["target_mixer"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.updates = int(state["updates"])
