"""LAGMA (Na and Moon, ICML 2024) as a `Method` on QMIX (the released code's mixer).

(a) a VQ-VAE on the global state (TRAMA's network, nets/vqvae.py) with the coverage loss over LAGMA's timestep
    index set J(t) (trama/coverage.py), its own Adam, a step every n episodes and at every update during the
    warm-up; (b) the extended codebook (baselines/lagma_memory.py): per code a FIFO of returns-to-go whose mean
    is C_q, and per code the top-k code sequences by return; (c) the latent goal-guided intrinsic reward.

Per sampled episode (codes z_t from the current encoder, returns R_t), from the warm-up's end on: every
`sequence_every_steps` steps the sequence z_t..z_T is offered to z_t's top-k and a reference sequence tau* is
drawn from z_t's memory; on the steps between, a transition into a new code (z_{t+1} != z_t) that lies on tau*
earns r^I_t = gamma max(C_q(z_{t+1}) - Q^-_tot(s_{t+1}), 0), added to the TD target (`target_bonus` hook;
Q^-_tot(s_{t+1}) is the learner's bootstrap value). No other transition earns anything.
"""

from __future__ import annotations

from typing import Any

import torch

from trama_cli import schema
from trama_cli.baselines.lagma_memory import CodeValues, GoalSequences
from trama_cli.baselines.returns import returns_to_go
from trama_cli.config import Config
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.episodes import Episodes, state_mask
from trama_cli.learn.methods import EnvSpec
from trama_cli.methods.factorisation import QMIX
from trama_cli.nets.optimisers import Adam
from trama_cli.nets.vqvae import StateVQVAE, codes_in_use
from trama_cli.trama.coverage import batch_coverage_weights
from trama_cli.trama.vqvae_step import vqvae_step

GOAL_VALUE_FIELD = "lagma_goal_value"  # [B, T] C_q of the reached goal code (0 where none)
GOAL_REACHED_FIELD = "lagma_goal_reached"  # [B, T] bool


def latent_goals(
    codes: torch.Tensor,
    lengths: torch.Tensor,
    returns: torch.Tensor,
    code_values: torch.Tensor,
    memory: GoalSequences,
    every: int,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Store sequences and find the transitions that reach a latent goal.

    codes [B, T+1] long, lengths [B], returns [B, T+1], code_values C_q [C] -> (C_q(z_{t+1}) [B, T], reached
    [B, T] bool); `memory` is updated in episode order, then step order, as the released code does."""
    b, t1 = codes.shape
    reached = torch.zeros(b, t1 - 1, dtype=torch.bool)
    value = torch.zeros(b, t1 - 1)
    rows, rets, cq = codes.tolist(), returns.tolist(), code_values.tolist()
    for i in range(b):
        reference: set[int] = set()
        previous = -1
        for t in range(int(lengths[i]) + 1):  # state slots s_0 .. s_length
            z = rows[i][t]
            if t % every == 0:
                memory.push(z, rets[i][t], codes[i, t : int(lengths[i]) + 1])
                drawn = memory.sample(z, generator)
                reference = set(drawn.tolist()) if drawn is not None else reference
            elif z != previous and z in reference:
                reached[i, t - 1] = True
                value[i, t - 1] = cq[z]
            previous = z
    return value.to(codes.device), reached.to(codes.device)


def goal_bonus(goal_value: torch.Tensor, reached: torch.Tensor, bootstrap: torch.Tensor, gamma: float) -> torch.Tensor:
    """r^I = gamma max(C_q(z_{t+1}) - Q^-_tot(s_{t+1}), 0) where a goal is reached, else 0; all [B, T]."""
    return gamma * torch.clamp(goal_value - bootstrap, min=0.0) * reached.to(bootstrap.dtype)


class LAGMA(QMIX):
    name = "lagma"

    def __init__(self, cfg: Config, spec: EnvSpec, generator: torch.Generator) -> None:
        super().__init__(cfg, spec, generator)
        g = cfg.lagma.resolved(None)  # task_defaults.resolve filled "auto"; an explicit dense/sparse fills here
        self.lc = g
        self.vqvae = StateVQVAE(spec.state_dim, latent_dim=g.latent_dim, n_codes=g.n_codes, hidden_dim=g.vqvae_hidden_dim)
        self.vq_optimiser = Adam(self.vqvae.parameters(), lr=g.vqvae_lr)
        self.code_values = CodeValues(g.n_codes, g.value_buffer_size)
        self.sequences = GoalSequences(g.n_codes, g.top_k_sequences, spec.episode_limit + 1)
        self.last_vq_step_episode = 0
        self.last_value_episode = 0
        self._last_vq_losses: dict[str, float] = {}
        self._rows: dict[str, float] = {}

    def before_update(self, batch: Episodes, t_env: int, episode: int) -> None:
        real = state_mask(batch)
        # The release also stores the batch's padded slots (the zero state's code, return 0): lagma.store_padding.
        mask = torch.ones_like(real) if self.lc.store_padding else real
        codes = self.vqvae.encode_codes(batch.state, mask)  # [B, T+1], -1 where not stored
        self._rows = {schema.VQ_CODES_IN_USE: float(codes_in_use(torch.where(real, codes, -1)))}
        if t_env < self.lc.warmup_t_env:
            batch.fields.pop(GOAL_REACHED_FIELD, None)
            return
        returns = returns_to_go(batch.reward, batch.filled, self.cfg.learner.gamma)  # [B, T+1]
        valid = codes >= 0
        if episode - self.last_value_episode >= self.lc.value_update_interval_episodes:
            self.code_values.push(codes[valid], returns[valid])
            self.last_value_episode = episode
        lengths = torch.full_like(batch.lengths, codes.shape[1] - 1) if self.lc.store_padding else batch.lengths
        value, reached = latent_goals(
            codes, lengths, returns, self.code_values.values(), self.sequences, self.lc.sequence_every_steps,
            self.generator,
        )
        batch.fields[GOAL_VALUE_FIELD], batch.fields[GOAL_REACHED_FIELD] = value, reached
        n_real = max(int(batch.filled.sum()), 1)
        self._rows[schema.LAGMA_GOAL_HIT] = float((reached & batch.filled).sum()) / n_real
        self._rows[schema.LAGMA_SEQUENCES] = float(len(self.sequences))

    def target_bonus(self, batch: Episodes, bootstrap: torch.Tensor, mask: torch.Tensor) -> torch.Tensor | None:
        if GOAL_REACHED_FIELD not in batch.fields:
            return None
        bonus = goal_bonus(batch.fields[GOAL_VALUE_FIELD], batch.fields[GOAL_REACHED_FIELD], bootstrap, self.cfg.learner.gamma)
        self._rows[schema.LAGMA_INTRINSIC] = float((bonus * mask).sum() / mask.sum().clamp(min=1))
        return bonus

    def after_update(self, batch: Episodes, t_env: int, episode: int, buffer: ReplayBuffer) -> dict[str, float]:
        g = self.lc
        if t_env <= g.warmup_t_env or episode - self.last_vq_step_episode >= g.vqvae_update_interval_episodes:
            if episode - self.last_vq_step_episode >= g.vqvae_update_interval_episodes:
                self.last_vq_step_episode = episode
            self._vqvae_step(batch)
        return {**self._rows, **self._last_vq_losses}

    def _vqvae_step(self, batch: Episodes) -> None:
        g = self.lc
        t1 = batch.state.shape[1]
        unlabelled = torch.full((batch.batch_size,), -1, dtype=torch.long, device=batch.state.device)
        weights = batch_coverage_weights(unlabelled, t1, n_codes=g.n_codes, n_cl=1, index="jt")  # LAGMA's J(t)
        self._last_vq_losses = vqvae_step(
            self.vqvae, self.vq_optimiser, batch.state, state_mask(batch), weights, vq_coef=g.vq_coef,
            commit_coef=g.commit_coef, coverage_coef=g.coverage_coef, reduction=g.vqvae_loss_reduction,
            codebook_grad=g.codebook_vq_grad,
        )

    # --- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "vqvae": self.vqvae.state_dict(),
            "vq_optimiser": self.vq_optimiser.state_dict(),
            "code_values": self.code_values.state_dict(),
            "sequences": self.sequences.state_dict(),
            "last_vq_step_episode": self.last_vq_step_episode,
            "last_value_episode": self.last_value_episode,
            "last_vq_losses": dict(self._last_vq_losses),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.vqvae.load_state_dict(state["vqvae"])
        self.vq_optimiser.load_state_dict(state["vq_optimiser"])
        self.code_values.load_state_dict(state["code_values"])
        self.sequences.load_state_dict(state["sequences"])
        self.last_vq_step_episode = int(state["last_vq_step_episode"])
        self.last_value_episode = int(state["last_value_episode"])
        self._last_vq_losses = dict(state["last_vq_losses"])
