"""RODE (Wang et al., ICLR 2021, "RODE: Learning Roles to Decompose Multi-Agent Tasks") as a `Method` on QMIX.

- Action representations: a forward model (baselines/rode_nets.py ActionEncoder) predicts each agent's next
  observation and the team reward from its observation, the others' actions and z of its own action; it trains
  (its own RMSprop) at every update until the first update with t_env > rode.role_update_t_env.
- Roles: that update clusters the representations z_a by k-means into action subsets (baselines/rode_roles.py),
  once; a role's representation is the mean z of its actions; the forward model is then frozen.
- Role selector: its own GRU trunk (every step) and Q^beta(h, rho) = z_rho . u(h), a decision every
  rode.role_interval = c episode steps, epsilon-greedy over the roles; its own QMIX mixer and targets, trained on
  c-step segments: y = the segment's summed reward + gamma Q^beta-_tot(next decision) (baselines/rode_targets.py).
- Role policies: the agent network (RodeAgent) is one GRU trunk with a head per role, Q(h, a) = z_a . head(h);
  actions are restricted to the current role's subset (`restrict_actions`), and the primitive level learns by
  QMIX's TD on the learner, its mixer the run's QMIX mixer.
One RMSprop step (the learner's) covers both levels: the role TD loss is this method's `extra_loss`.
The agent's current role travels as its last input column (extra_dim 1).
Paper-vs-released-code choices are rode.* config values (docs/baselines/rode.md).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from trama_cli import schema
from trama_cli.baselines.rode_nets import ActionEncoder, RecurrentTrunk, RodeAgent, RoleSelector
from trama_cli.baselines.rode_roles import (
    RoleSpace,
    cluster_actions,
    restrict_to_roles,
    rode_epsilon,
    role_latents,
    role_masks,
)
from trama_cli.baselines.rode_targets import (
    carried_roles,
    decision_slots,
    encoder_loss,
    next_decision_slots,
    role_td_targets,
    roles_per_slot,
)
from trama_cli.config import Config
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.episodes import BufferField, Episodes
from trama_cli.learn.learner import masked_td_loss
from trama_cli.learn.methods import EnvSpec, RolloutContext
from trama_cli.methods.factorisation import QMIX
from trama_cli.nets.agent import agent_input_dim, epsilon_greedy, greedy_actions
from trama_cli.nets.mixers import Mixer, QMixer
from trama_cli.nets.optimisers import RMSprop

ROLE_FIELD = "rode_role"  # [B, T+1, A] the role each agent acted under (-1 where it did not act)
# [B] True for an episode stored before the role space formed: its stored roles are placeholders (every action)
# whose indices now name clustered roles, so they say nothing about the roles it acted under.
BEFORE_ROLES_FIELD = "rode_before_roles"
MASKED = -1e7


@dataclass
class RoleState:
    """A rollout's role level: the role trunk's hidden state [B, A, H] and each agent's current role [B, A]."""

    h: torch.Tensor
    roles: torch.Tensor


def mix_roles(mixer: Mixer, q: torch.Tensor, state: torch.Tensor, roles: torch.Tensor) -> torch.Tensor:
    """Q^beta_tot: chosen role values q [B, R, A], states [B, R, S], roles [B, R, A] -> [B, R]."""
    b, r, a = q.shape
    onehot = F.one_hot(roles.reshape(b * r, a), mixer.n_actions).float()
    q_flat = q.reshape(b * r, a)
    return mixer(q_flat, state.reshape(b * r, -1), onehot, q_flat)[0].view(b, r)


class RODE(QMIX):
    name = "rode"
    extra_dim = 1

    def __init__(self, cfg: Config, spec: EnvSpec, generator: torch.Generator) -> None:
        super().__init__(cfg, spec, generator)
        rc = self.rc = cfg.rode
        hidden = cfg.agent.hidden_dim
        self.n_heads = rc.max_roles(spec.n_actions)
        base = agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents)
        self.role_trunk = RecurrentTrunk(base, hidden)
        self.selector = RoleSelector(hidden, rc.action_latent_dim)
        self.role_mixer = QMixer(spec.n_agents, spec.state_dim, self.n_heads, cfg.mixer.embed_dim,
                                 cfg.mixer.hypernet_embed)
        self.role_space = RoleSpace(self.n_heads, spec.n_actions, rc.action_latent_dim, rc.initial_roles)
        self.target_role_trunk = copy.deepcopy(self.role_trunk).requires_grad_(False)
        self.target_selector = copy.deepcopy(self.selector).requires_grad_(False)
        self.target_role_mixer = copy.deepcopy(self.role_mixer).requires_grad_(False)
        self.encoder = ActionEncoder(spec.obs_dim, spec.n_agents, spec.n_actions, rc.action_latent_dim,
                                     rc.state_latent_dim)
        lc = cfg.learner
        self.encoder_optimiser = RMSprop(self.encoder.parameters(), lr=rc.encoder_lr, alpha=lc.optim_alpha,
                                                     eps=lc.optim_eps)
        self.agent: RodeAgent | None = None  # the learner's online agent, whose action_latents the role space sets
        self.t_env = 0  # the t_env of the next training round (on_episodes_stored)
        self.epsilon_restart_t: int | None = None
        self.roles_formed = False
        self.sync_pending = False
        self.encoder_losses: dict[str, float] = {}
        self._learn: dict[str, torch.Tensor] = {}
        self._rows: dict[str, float] = {}

    # --- networks ------------------------------------------------------------------------------------------
    def build_agent(self, input_dim: int) -> nn.Module:
        trained = None if self.rc.train_added_heads else self.rc.initial_roles
        self.agent = RodeAgent(input_dim, self.spec.n_actions, self.cfg.agent.hidden_dim, self.n_heads,
                               self.rc.action_latent_dim, trained)
        return self.agent

    def rl_modules(self) -> list[nn.Module]:
        return [self.role_trunk, self.selector, self.role_mixer]

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [(self.role_trunk, self.target_role_trunk), (self.selector, self.target_selector),
                (self.role_mixer, self.target_role_mixer)]

    def buffer_fields(self) -> dict[str, BufferField]:
        return {ROLE_FIELD: BufferField(shape=(self.spec.n_agents,), dtype=torch.int8, fill=-1, per_step=True),
                BEFORE_ROLES_FIELD: BufferField(shape=(), dtype=torch.bool, fill=False, per_step=False)}

    def sync_targets(self) -> bool:
        due, self.sync_pending = self.sync_pending, False
        return due

    # --- rollouts ------------------------------------------------------------------------------------------
    def epsilons(self) -> tuple[float, float]:
        """(action epsilon, role epsilon) of the next training round."""
        rc, ex = self.rc, self.cfg.explore
        at = lambda finish: rode_epsilon(self.t_env, self.epsilon_restart_t, ex.epsilon_start, finish,  # noqa: E731
                                         rc.epsilon_anneal_steps, rc.epsilon_anneal_steps_after_roles)
        return at(ex.epsilon_finish), at(rc.role_epsilon_finish)

    def rollout_epsilon(self, epsilon: float) -> float:
        return self.epsilons()[0]

    def rollout_begin(self, n_envs: int, test: bool) -> RoleState:
        a = self.spec.n_agents
        h = torch.zeros(n_envs, a, self.cfg.agent.hidden_dim, device=self.device)
        return RoleState(h, torch.zeros(n_envs, a, dtype=torch.long, device=self.device))

    def rollout_step(self, inputs: torch.Tensor, state: RoleState,
                     ctx: RolloutContext) -> tuple[torch.Tensor, dict[str, torch.Tensor], RoleState]:
        state.h = self.role_trunk.step(inputs, state.h)
        if ctx.t % self.rc.role_interval == 0:  # the episode's step, not t_env
            q = self.selector(state.h, self.role_space.latents)  # [B, A, K]
            active = self.role_space.active().expand_as(q)
            if ctx.test:
                state.roles = greedy_actions(q, active)
            else:
                state.roles = epsilon_greedy(q, active, self.epsilons()[1], self.generator)
        return state.roles.to(inputs.dtype)[..., None], {ROLE_FIELD: state.roles}, state

    def restrict_actions(self, avail: torch.Tensor, state: RoleState, ctx: RolloutContext) -> torch.Tensor:
        return restrict_to_roles(avail, state.roles, self.role_space.masks)

    def explore_avail(self, avail: torch.Tensor, restricted: torch.Tensor, state: RoleState,
                      ctx: RolloutContext) -> torch.Tensor:
        return restricted if self.rc.restrict_exploration else avail

    def on_episodes_stored(self, buffer: ReplayBuffer, slots: torch.Tensor, t_env: int, episode: int) -> dict[str, float]:
        self.t_env = t_env
        if self.epsilon_restart_t is None and t_env > self.rc.role_update_t_env:
            self.epsilon_restart_t = t_env  # the released schedules restart at their first use past the update step
        return {}

    # --- learner -------------------------------------------------------------------------------------------
    def learn_extra(self, batch: Episodes, inputs: torch.Tensor, target: bool) -> torch.Tensor:
        """Unrolls the (online or target) role level over the batch, kept for `extra_loss`; returns each slot's
        role [B, T+1, A, 1] for the role policies' heads."""
        rc = self.rc
        trunk, selector = (self.target_role_trunk, self.target_selector) if target else (self.role_trunk, self.selector)
        b, t1, a, _ = inputs.shape
        h0 = torch.zeros(b, a, self.cfg.agent.hidden_dim, device=inputs.device)
        steps = None if rc.role_bootstrap == "released" else batch.lengths + 1  # released reads padded slots too
        q = selector(trunk.unroll(inputs, h0, self.cfg.learner.gru_kernel, steps), self.role_space.latents)
        self._learn["target_q" if target else "q"] = q  # [B, T+1, A, K]
        stale = self._before_roles(batch)
        if rc.learner_roles == "stored":
            roles = carried_roles(batch.fields[ROLE_FIELD], batch.lengths)
            if bool(stale.any()):  # no role they acted under exists any more: the selector picks one, as "reselect"
                roles = torch.where(stale.to(q.device)[:, None, None], self._reselect(q, t1), roles)
        else:
            roles = self._reselect(q, t1)
        if not target:
            self._learn["roles"] = roles
        return roles.to(inputs.dtype)[..., None]

    def _reselect(self, q: torch.Tensor, t1: int) -> torch.Tensor:
        """Roles re-selected at the decision slots, epsilon-greedy, by the selector whose Q is `q` [B, T+1, A, K]."""
        rc = self.rc
        qd = q[:, torch.arange(0, t1, rc.role_interval, device=q.device)].detach()
        decided = epsilon_greedy(qd, self.role_space.active().expand_as(qd), rc.learner_role_epsilon, self.generator)
        return roles_per_slot(decided, t1, rc.role_interval)

    def _before_roles(self, batch: Episodes) -> torch.Tensor:
        """[B] bool: the batch's episodes stored before the role space formed (BEFORE_ROLES_FIELD)."""
        flag = batch.fields.get(BEFORE_ROLES_FIELD)
        device = batch.lengths.device
        return torch.zeros(batch.batch_size, dtype=torch.bool, device=device) if flag is None else flag.bool().to(device)

    def learn_avail(self, batch: Episodes) -> torch.Tensor:
        if not self.rc.restrict_targets:
            return batch.avail
        return restrict_to_roles(batch.avail, self._learn["roles"], self.role_space.masks)

    def extra_loss(self, batch: Episodes, inputs: torch.Tensor,
                   mask: torch.Tensor) -> tuple[torch.Tensor | None, dict[str, float]]:
        """The role selector's TD loss over the batch's c-step segments."""
        loss, target_mean = self.role_td_loss(batch, mask)
        self._learn = {}  # this update's unrolls are used up
        self._rows = {schema.RODE_ROLE_TD_LOSS: float(loss.detach()), schema.RODE_ROLE_TARGET_MEAN: target_mean}
        return loss, {}

    def role_td_loss(self, batch: Episodes, mask: torch.Tensor) -> tuple[torch.Tensor, float]:
        """(masked mean squared role TD error, mean role target) from the unrolls of `learn_extra`."""
        rc, c = self.rc, self.rc.role_interval
        q, q_target = self._learn["q"], self._learn["target_q"]  # [B, T+1, A, K]
        b, t = batch.reward.shape
        a, k = q.shape[2:]
        starts = decision_slots(t, c).to(q.device)
        seg_mask = mask[:, starts]  # [B, R]: the segment starts at a real step
        if rc.learner_roles == "stored":  # an episode from before the roles chose none of them: no role-level target
            seg_mask = seg_mask & ~self._before_roles(batch).to(seg_mask.device)[:, None]
        stored = carried_roles(batch.fields[ROLE_FIELD], batch.lengths)[:, starts]  # [B, R, A]
        chosen = q[:, starts].gather(-1, stored[..., None]).squeeze(-1)
        chosen = torch.where(seg_mask[..., None], chosen, 0.0)
        q_tot = mix_roles(self.role_mixer, chosen, batch.state[:, starts], stored)
        with torch.no_grad():
            nxt = next_decision_slots(batch.lengths, t, c, rc.role_bootstrap)  # [B, R]
            at_next = nxt[..., None, None].expand(-1, -1, a, k)
            inactive = ~self.role_space.active()
            online_next = q.detach().gather(1, at_next).masked_fill(inactive, MASKED)
            target_next = q_target.gather(1, at_next).masked_fill(inactive, MASKED)
            best = (online_next if self.cfg.learner.double_q else target_next).argmax(-1)  # [B, R, A]
            value = target_next.gather(-1, best[..., None]).squeeze(-1)
            if rc.role_bootstrap == "released":
                value[:, -1] = 0.0  # the released code's appended all-zero block
            value = torch.where(seg_mask[..., None], value, 0.0)
            state_next = batch.state.gather(1, nxt[..., None].expand(-1, -1, batch.state.shape[-1]))
            q_next = mix_roles(self.target_role_mixer, value, state_next, best)
            targets = role_td_targets(batch.reward, batch.terminated, q_next, c, self.cfg.learner.gamma)
        loss, _ = masked_td_loss(q_tot, targets, seg_mask)
        m = seg_mask.float()
        return loss, float((targets * m).sum() / m.sum().clamp(min=1))

    # --- the forward model and the role space ---------------------------------------------------------------
    def after_update(self, batch: Episodes, t_env: int, episode: int, buffer: ReplayBuffer) -> dict[str, float]:
        if not self.roles_formed:
            self.encoder_step(batch)
            if t_env > self.rc.role_update_t_env:
                self.form_roles()
                stored = torch.arange(len(buffer))
                buffer.set_field(BEFORE_ROLES_FIELD, stored, torch.ones(len(stored), dtype=torch.bool))
        eps, role_eps = self.epsilons()
        return {**self._rows, **self.encoder_losses, schema.RODE_N_ROLES: float(self.role_space.n_roles),
                schema.RODE_EPSILON: eps, schema.RODE_ROLE_EPSILON: role_eps}

    def encoder_step(self, batch: Episodes) -> None:
        """One optimiser step of the forward model on the batch's transitions."""
        rc = self.rc
        obs_pred, reward_pred = self.encoder(batch.obs[:, :-1], batch.actions, batch.filled)
        loss, obs_term = encoder_loss(obs_pred, batch.obs[:, 1:], reward_pred, batch.reward,
                                      batch.filled if rc.encoder_mask_padding else None, rc.encoder_reward_coef,
                                      rc.encoder_obs_loss == "squared")
        self.encoder_optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.encoder.parameters(), self.cfg.learner.grad_norm_clip)
        self.encoder_optimiser.step()
        self.encoder_losses = {schema.RODE_ENCODER_LOSS: float(loss.detach()),
                               schema.RODE_ENCODER_OBS_LOSS: float(obs_term.detach())}

    def form_roles(self) -> None:
        """Cluster the action representations into the role space (once), freeze them, and have the learner
        copy every target before its next update."""
        rc = self.rc
        with torch.no_grad():
            z = self.encoder.action_latents()
        labels = cluster_actions(z, rc.n_role_clusters, rc.kmeans_n_init, rc.kmeans_seed)
        masks = role_masks(labels, min(rc.n_role_clusters, self.spec.n_actions), rc.role_subsets)
        self.role_space.set(masks, role_latents(masks, z))
        self.agent.action_latents.copy_(z)
        self.roles_formed = True
        self.sync_pending = True

    # --- checkpoints ---------------------------------------------------------------------------------------
    def _policy_modules(self) -> dict[str, nn.Module]:
        return {"role_trunk": self.role_trunk, "selector": self.selector, "role_space": self.role_space}

    def policy_state_dict(self) -> dict[str, Any]:
        return {name: module.state_dict() for name, module in self._policy_modules().items()}

    def load_policy_state_dict(self, state: dict[str, Any]) -> None:
        for name, module in self._policy_modules().items():
            module.load_state_dict(state[name])

    def _trained_modules(self) -> dict[str, Any]:
        return {**self._policy_modules(), "role_mixer": self.role_mixer, "target_role_trunk": self.target_role_trunk,
                "target_selector": self.target_selector, "target_role_mixer": self.target_role_mixer,
                "encoder": self.encoder, "encoder_optimiser": self.encoder_optimiser}

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            **{name: module.state_dict() for name, module in self._trained_modules().items()},
            "t_env": self.t_env,
            "epsilon_restart_t": self.epsilon_restart_t,
            "roles_formed": self.roles_formed,
            "sync_pending": self.sync_pending,
            "encoder_losses": dict(self.encoder_losses),
            "rows": dict(self._rows),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        for name, module in self._trained_modules().items():
            module.load_state_dict(state[name])
        self.t_env = int(state["t_env"])
        self.epsilon_restart_t = None if state["epsilon_restart_t"] is None else int(state["epsilon_restart_t"])
        self.roles_formed = bool(state["roles_formed"])
        self.sync_pending = bool(state["sync_pending"])
        self.encoder_losses = dict(state["encoder_losses"])
        self._rows = dict(state["rows"])
