"""EMC (Zheng et al., NeurIPS 2021) as a `Method` on QPLEX.

Two additions to QPLEX's TD learning (B episodes, T transitions, A agents, n actions):
- curiosity: a second, extrinsic VDN Q-network Q^ext (its own learner, extrinsic reward only) and a predictor
  Q~ of the agent's shape learn side by side; the intrinsic reward of transition t is
  beta x mean_i ||Q~_i(tau_{t+1}) - Q_i^ext(tau_{t+1})||_2 (released code: the predictor learns 10 x a soft-updated
  copy of Q^ext, `emc.curiosity_target=soft_target_x10`); it is added to QPLEX's TD target through the
  `target_bonus` hook, and beta decays by 0.9 every 100k env steps as in the released code;
- episodic memory (baselines/episodic_memory.py): each stored episode writes H(phi(s_t)) <- max(H, R_t) with R_t the
  discounted extrinsic return-to-go (0 at the final state); a sampled transition whose next state is in memory
  also regresses Q_tot towards r_t + gamma H(phi(s_{t+1})) with weight lambda (`q_tot_loss` hook). Both the memory
  write and the lookup read states from the replay buffer, so their keys agree exactly.
Everything EMC keeps (memory, the extrinsic learner, the soft copy, the predictor and its optimiser, beta and
its decay clock) is in `state_dict`, so --resume continues exactly.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn

from trama_cli import schema
from trama_cli.baselines.episodic_memory import EpisodicMemory
from trama_cli.baselines.returns import returns_to_go
from trama_cli.config import Config
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.episodes import Episodes, state_mask
from trama_cli.learn.learner import QLearner, batch_agent_inputs
from trama_cli.learn.methods import EnvSpec
from trama_cli.methods.factorisation import QPLEX, VDN
from trama_cli.nets.agent import RNNAgent, agent_input_dim
from trama_cli.nets.optimisers import Adam

INTRINSIC_FIELD = "emc_intrinsic"  # [B, T] intrinsic reward of each sampled transition
MEMORY_TARGET_FIELD = "emc_memory_target"  # [B, T] r_t + gamma H(phi(s_{t+1})) (0 where not found)
MEMORY_FOUND_FIELD = "emc_memory_found"  # [B, T] bool: the next state is in memory (and the transition real)


def prediction_errors(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """||Q~_i - Q_i||_2 over actions: prediction, target [B, T, A, n] (the Q-vectors at t+1) -> [B, T, A]."""
    return torch.linalg.vector_norm(prediction - target, dim=-1)


def curiosity_reward(errors: torch.Tensor, mask: torch.Tensor, beta: float) -> torch.Tensor:
    """beta x the mean over agents of the prediction errors [B, T, A] -> [B, T], 0 on padded steps (mask [B, T])."""
    return beta * errors.mean(-1) * mask.to(errors.dtype)


def episodic_targets(reward: torch.Tensor, next_value: torch.Tensor, gamma: float) -> torch.Tensor:
    """r_t + gamma H(phi(s_{t+1})): reward, next_value [B, T] -> [B, T]."""
    return reward + gamma * next_value


def episodic_loss(q_tot: torch.Tensor, target: torch.Tensor, found: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over real transitions of (y_mem - Q_tot)^2 where the next state is in memory; elsewhere the target is
    Q_tot itself (no gradient), as the released code: all [B, T]."""
    y = torch.where(found, target, q_tot.detach())
    m = mask.to(q_tot.dtype)
    return ((y - q_tot) * m).pow(2).sum() / m.sum().clamp(min=1.0)


class EMC(QPLEX):
    name = "emc"

    def __init__(self, cfg: Config, spec: EnvSpec, generator: torch.Generator) -> None:
        super().__init__(cfg, spec, generator)
        e = cfg.emc
        self.ec = e
        self.memory = EpisodicMemory(e.memory_capacity, e.key_dim, spec.state_dim, generator)
        in_dim = agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents)
        hidden = cfg.agent.hidden_dim
        ext_agent = RNNAgent(in_dim, spec.n_actions, hidden)
        vdn = VDN(cfg, spec, generator)
        self.ext_learner = QLearner(ext_agent, vdn.build_mixer(), vdn, cfg.learner)
        self.soft_target = copy.deepcopy(ext_agent).requires_grad_(False)
        self.predictor = RNNAgent(in_dim, spec.n_actions, hidden)
        self.predictor_optimiser = Adam(self.predictor.parameters(), lr=cfg.learner.lr)
        self.curiosity_coef = e.curiosity_coef
        self.last_decay_t_env = 0
        self._rows: dict[str, float] = {}

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return self.ext_learner.target_pairs()  # the extrinsic VDN's targets follow the main learner's schedule

    def to(self, device: torch.device) -> EMC:
        """`Method.to`, and the extrinsic VDN's networks, which its learner holds (not an attribute module)."""
        super().to(device)
        for online, target in self.ext_learner.target_pairs():
            online.to(self.device)
            target.to(self.device)
        return self

    # --- memory writes -------------------------------------------------------------------------------------
    def on_episodes_stored(self, buffer: ReplayBuffer, slots: torch.Tensor, t_env: int, episode: int) -> dict[str, float]:
        episodes = buffer.gather(slots)
        returns = returns_to_go(episodes.reward, episodes.filled, self.cfg.learner.gamma)  # [B, T+1]
        valid = state_mask(episodes)  # s_0 .. s_length
        self.memory.update(self.memory.key(episodes.state[valid]), returns[valid])
        return {}

    # --- per update ----------------------------------------------------------------------------------------
    def before_update(self, batch: Episodes, t_env: int, episode: int) -> None:
        kernel = self.cfg.learner.gru_kernel
        mask = batch.filled
        inputs = batch_agent_inputs(batch, self.spec.n_actions)
        b, _, a, _ = inputs.shape
        h0 = self.predictor.initial_state(b * a, inputs.device).view(b, a, -1)
        slots = batch.lengths + 1
        with torch.no_grad():
            if self.ec.curiosity_target == "soft_target_x10":
                target, _ = self.soft_target.unroll(inputs, h0, kernel, None, slots)
                target = 10.0 * target
            else:
                target, _ = self.ext_learner.agent.unroll(inputs, h0, kernel, None, slots)
        prediction, _ = self.predictor.unroll(inputs, h0, kernel, None, slots)
        error = prediction_errors(prediction[:, 1:], target[:, 1:])  # [B, T, A]
        m = mask.to(error.dtype)[..., None].expand_as(error)
        predictor_loss = (error * m).sum() / m.sum().clamp(min=1.0)  # mean over real agent-steps
        batch.fields[INTRINSIC_FIELD] = curiosity_reward(error.detach(), mask, self.curiosity_coef)
        self.predictor_optimiser.zero_grad(set_to_none=True)
        predictor_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.predictor.parameters(), self.cfg.learner.grad_norm_clip)
        self.predictor_optimiser.step()

        ext = self.ext_learner.update(batch)  # the extrinsic VDN, on the environment's reward only
        tau = self.ec.soft_update_tau
        with torch.no_grad():
            for soft, online in zip(self.soft_target.parameters(), self.ext_learner.agent.parameters(), strict=True):
                soft.mul_(1.0 - tau).add_(online, alpha=tau)
        intrinsic_mean = float(batch.fields[INTRINSIC_FIELD].sum() / mask.sum().clamp(min=1))
        coef = self.curiosity_coef
        if t_env - self.last_decay_t_env >= self.ec.curiosity_decay_every_steps:
            # The released code's schedule: multiply until the floor is passed, then hold the floor.
            floor = self.ec.curiosity_decay_floor
            self.curiosity_coef = self.curiosity_coef * self.ec.curiosity_decay_rate if self.curiosity_coef > floor else floor
            self.last_decay_t_env = t_env

        # Episodic targets: the next state's highest return, for real transitions only.
        next_states = batch.state[:, 1:][mask]  # [R, S]
        values, found = self.memory.lookup(self.memory.key(next_states))
        next_value = torch.zeros_like(batch.reward)
        found_bt = torch.zeros_like(mask)
        next_value[mask], found_bt[mask] = values.to(next_value.dtype), found
        batch.fields[MEMORY_TARGET_FIELD] = episodic_targets(batch.reward, next_value, self.cfg.learner.gamma)
        batch.fields[MEMORY_FOUND_FIELD] = found_bt
        n_real = max(int(mask.sum()), 1)
        self._rows = {
            schema.EMC_INTRINSIC: intrinsic_mean,
            schema.EMC_CURIOSITY_COEF: coef,
            schema.EMC_PREDICTOR_LOSS: float(predictor_loss.detach()),
            schema.EMC_EXT_TD_LOSS: ext["td_loss"],
            schema.EMC_MEMORY_HIT: float(found.sum()) / n_real,
            schema.EMC_MEMORY_SIZE: float(len(self.memory)),
        }

    def target_bonus(self, batch: Episodes, bootstrap: torch.Tensor, mask: torch.Tensor) -> torch.Tensor | None:
        return batch.fields[INTRINSIC_FIELD]

    def q_tot_loss(
        self, batch: Episodes, q_tot: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor | None, dict[str, float]]:
        loss = self.ec.memory_coef * episodic_loss(
            q_tot, batch.fields[MEMORY_TARGET_FIELD], batch.fields[MEMORY_FOUND_FIELD], mask
        )
        self._rows[schema.EMC_MEMORY_LOSS] = float(loss.detach())
        return loss, {}

    def after_update(self, batch: Episodes, t_env: int, episode: int, buffer: ReplayBuffer) -> dict[str, float]:
        return dict(self._rows)

    # --- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "memory": self.memory.state_dict(),
            "ext_learner": self.ext_learner.state_dict(),
            "soft_target": self.soft_target.state_dict(),
            "predictor": self.predictor.state_dict(),
            "predictor_optimiser": self.predictor_optimiser.state_dict(),
            "curiosity_coef": self.curiosity_coef,
            "last_decay_t_env": self.last_decay_t_env,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.memory.load_state_dict(state["memory"])
        self.ext_learner.load_state_dict(state["ext_learner"])
        self.soft_target.load_state_dict(state["soft_target"])
        self.predictor.load_state_dict(state["predictor"])
        self.predictor_optimiser.load_state_dict(state["predictor_optimiser"])
        self.curiosity_coef = float(state["curiosity_coef"])
        self.last_decay_t_env = int(state["last_decay_t_env"])
