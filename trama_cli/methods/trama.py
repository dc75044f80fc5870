"""TRAMA as a `Method`: the value-factorisation learner plus the trajectory-class machinery (paper Alg. 1).

What each hook does (B episodes, T transitions / T+1 state slots, A agents, F base input, K classes):
- rollouts: pi_zeta runs first at every step; the class is sampled from its softmax (argmax at test),
  g = f_g(one_hot(k)) [B, A, E] is the agent's extra input and k is stored per step ("class").
- learner: the Q-networks are fed the *recorded* classes through f_g (online f_g carries TD gradients,
  a target copy the learner copies with its own, `target_pairs`); pi_zeta is re-run over the batch for its
  cross-entropy against the episode labels (weight lambda_zeta), in the RL optimiser.
- VQ-VAE on the global state, its own Adam: a loss and optimiser step when the loop says (every n_freq^vq
  episodes; every update reports the latest step's losses, so vqvae/... rows are those of the trained model). Code-index sequences are written when an episode is
  stored and refreshed (current encoder) whenever it is sampled.
- when the loop says (every n_psi episodes): K-means of trajectory embeddings with centroid carry-over, labels written to
  the buffer, classifier f_psi trained; f_psi labels sampled episodes that have no label yet.
The true task ids reach only ARI/NMI; nothing an agent sees depends on them.

Evaluation can ablate the class input (`trama ood-eval --class-input random`, `set_class_input`): the agents
then act on a class drawn uniformly per agent and episode while pi_zeta still runs, so the recorded classes and
its confidence stay the predictor's own. Comparing both on the same models and eval seeds measures how much
the trained policies rely on their trajectory-class input.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import nn

from trama_cli import schema
from trama_cli.config import Config
from trama_cli.errors import UserError
from trama_cli.learn.buffer import ReplayBuffer
from trama_cli.learn.episodes import BufferField, Episodes, state_mask
from trama_cli.learn.methods import EnvSpec, Method, RolloutContext
from trama_cli.nets.agent import IndexedExtra, agent_input_dim
from trama_cli.nets.optimisers import Adam
from trama_cli.nets.trajectory_class import (
    ClassPredictor,
    ClassRepresentation,
    class_probabilities,
    mask_inactive_classes,
    predictor_loss,
    sample_class,
    select_class,
)
from trama_cli.nets.vqvae import StateVQVAE, codes_in_use
from trama_cli.trama.classifier import ClassifierTrainer
from trama_cli.trama.clustering import ClusterResult, TrajectoryClusterer
from trama_cli.trama.config import parse_class_input
from trama_cli.trama.coverage import batch_coverage_weights
from trama_cli.trama.embedding import trajectory_embedding
from trama_cli.trama.vqvae_step import vqvae_step

CLASS_FIELD = "class"  # per step [T+1, A]: pi_zeta's class per agent, what it acted on unless ablated (-1 = not acting)
CODES_FIELD = "codes"  # per step [T+1]: VQ code index of each state (-1 past the end)
LABEL_FIELD = "label"  # per episode: trajectory class from the last clustering (-1 = none)


def recorded_classes(batch: Episodes) -> torch.Tensor:
    """The classes the agents acted on [B, T+1, A] long, as the Q-networks see them in the learner.

    The final state slot has no recorded class (the runner stops before acting there) and only feeds the
    bootstrap, which is masked unless time-limit ends bootstrap; it repeats the episode's last class, as
    do padded slots (masked everywhere)."""
    classes = batch.fields[CLASS_FIELD].long()
    b, _, a = classes.shape
    last = (batch.lengths - 1).clamp(min=0)[:, None, None].expand(b, 1, a)
    return torch.where(classes >= 0, classes, classes.gather(1, last)).clamp(min=0)


class TramaMethod(Method):
    """The TRAMA hooks on the mixer cfg.trama.mixer names (QPLEX, the paper's, or QMIX)."""

    name = "trama"
    scheduled = frozenset({"vqvae", "cluster"})

    def __init__(self, cfg: Config, spec: EnvSpec, generator: torch.Generator) -> None:
        super().__init__(cfg, spec, generator)
        t = cfg.trama
        self.tc = t
        self.mixer_kind = t.mixer
        if t.n_cl is None:
            raise ValueError("trama.n_cl is unresolved; pass the config through trama_cli.task_defaults.resolve")
        # Under adaptive n_cl the class networks are built for n_cl_max; inactive classes are masked.
        self.k_max = t.n_cl_max if t.adaptive_n_cl else t.n_cl
        if t.n_codes < self.k_max:
            raise UserError(f"trama.n_codes ({t.n_codes}) must be >= the number of classes ({self.k_max})")
        if t.n_codes > 32767:
            raise UserError(f"trama.n_codes ({t.n_codes}) must be <= 32767 (codes are stored as int16)")
        base_dim = agent_input_dim(spec.obs_dim, spec.n_actions, spec.n_agents)
        self.predictor = ClassPredictor(base_dim, self.k_max, hidden_dim=t.predictor_hidden_dim)
        self.class_repr = ClassRepresentation(
            self.k_max, dim=t.class_repr_dim, mode=t.class_repr, frozen=t.class_repr_frozen
        )
        self.target_class_repr = copy.deepcopy(self.class_repr).requires_grad_(False)
        self.extra_dim = self.class_repr.out_dim
        self.vqvae = StateVQVAE(
            spec.state_dim, latent_dim=t.latent_dim, n_codes=t.n_codes, hidden_dim=t.vqvae_hidden_dim
        )
        self.vq_optimiser = Adam(self.vqvae.parameters(), lr=t.vqvae_lr)
        sub_seed = int(torch.randint(2**31 - 1, (1,), generator=generator, device=generator.device))
        self.clusterer = TrajectoryClusterer.from_config(t, seed=sub_seed)  # owns the current n_cl from here on
        self.classifier = ClassifierTrainer.from_config(t, seed=sub_seed + 1)
        self.n_clusterings = 0
        self.last_cluster: ClusterResult | None = None
        self._last_predictor_loss = 0.0
        self._last_vq_losses: dict[str, float] = {}  # losses of the latest VQ-VAE step (none before the first)
        self._class_input = "predicted"  # evaluation only: set_class_input
        self._class_input_gen: torch.Generator | None = None
        self._oracle_classes: torch.Tensor | None = None
        # Training rollouts of the latest round: how often the sampled class was pi_zeta's argmax, and its
        # mean top probability (the tests act on the argmax, training on a sample).
        self._sampling = torch.zeros(3, dtype=torch.float64, device="cpu")  # agreements, top-probability sum, agent-steps

    @property
    def n_cl(self) -> int:
        """The current number of classes: trama.n_cl, then what accepted clusterings chose (--n-cl auto)."""
        return self.clusterer.n_cl

    # --- networks, losses, buffer ----------------------------------------------------------------------
    def to(self, device: torch.device) -> TramaMethod:
        # predictor, f_g and its target, VQ-VAE; f_psi (numpy training) and K-means (scikit-learn) stay on the host
        return super().to(device)

    def rl_modules(self) -> list[nn.Module]:
        return [self.predictor, self.class_repr]

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [(self.class_repr, self.target_class_repr)]  # f_g is part of the Q-network

    def buffer_fields(self) -> dict[str, BufferField]:
        a = self.spec.n_agents
        return {
            CLASS_FIELD: BufferField(shape=(a,), dtype=torch.int16, fill=-1, per_step=True),
            CODES_FIELD: BufferField(shape=(), dtype=torch.int16, fill=-1, per_step=True),
            LABEL_FIELD: BufferField(shape=(), dtype=torch.int16, fill=-1),
        }

    def learn_extra(self, batch: Episodes, inputs: torch.Tensor, target: bool) -> IndexedExtra:
        classes = recorded_classes(batch)  # [B, T+1, A]
        if self.tc.constant_class:
            classes = torch.zeros_like(classes)
        if target:
            with torch.no_grad():
                return IndexedExtra(self.target_class_repr.table(inputs.device), classes)
        return IndexedExtra(self.class_repr.table(inputs.device), classes)  # TD gradients reach f_g unless frozen

    def extra_loss(
        self, batch: Episodes, inputs: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor | None, dict[str, float]]:
        labels = batch.fields[LABEL_FIELD].long()
        if not bool((labels >= 0).any()):
            # No label yet (before the first clustering): the CE is zero, so skip pi_zeta's unroll.
            self._last_predictor_loss = 0.0
            return None, {}
        # [B, T, A, K]: one prediction per transition; only an episode's own transitions are needed.
        logits, _ = self.predictor(inputs[:, :-1], kernel=self.cfg.learner.gru_kernel, steps=batch.lengths)
        logits = mask_inactive_classes(logits, self.n_cl)
        ce = predictor_loss(logits, labels, mask, reduction=self.tc.predictor_loss_reduction)
        self._last_predictor_loss = float(ce.detach())
        # Reported as predictor/loss by after_update: learner metrics are prefixed with train/.
        return self.tc.predictor_loss_coef * ce, {}

    # --- rollouts ---------------------------------------------------------------------------------------
    def set_class_input(self, mode: str, generator: torch.Generator | None = None, *,
                        oracle_classes: torch.Tensor | None = None) -> None:
        """What the agents act on in later test rollouts (trama/config.py CLASS_INPUTS; `fixed-<k>` for one
        class). `random` and `matched-random` draw from `generator`; `oracle` takes `oracle_classes` [n_task_ids]
        long, the class per task id of the env (-1: none known, the agents then act on pi_zeta's class).
        An evaluation-time switch: training rollouts always use pi_zeta's class."""
        base, k = parse_class_input(mode)
        if base in ("random", "matched-random") and generator is None:
            raise ValueError(f"class input {base!r} needs a generator")
        if base == "fixed" and not 0 <= k < self.n_cl:
            raise UserError(f"class input {mode}: the run has classes 0..{self.n_cl - 1}")
        if base == "oracle" and oracle_classes is None:
            raise ValueError("class input 'oracle' needs oracle_classes")
        self._class_input, self._class_input_gen = mode, generator
        self._oracle_classes = oracle_classes

    def rollout_begin(self, n_envs: int, test: bool) -> Any:
        h = self.predictor.initial_hidden(n_envs, self.spec.n_agents, device=self.device)
        # f_g of every class once per rollout (its weights hold still within one): a step then only indexes it
        with torch.no_grad():
            table = self.class_repr.table(self.device)
        if not test:
            self._sampling = torch.zeros(3, dtype=torch.float64, device="cpu")
        base, k = parse_class_input(self._class_input) if test else ("predicted", None)
        shape = (n_envs, self.spec.n_agents)
        gen = self._class_input_gen
        if base == "random":
            return h, torch.randint(self.n_cl, shape, generator=gen, device=gen.device).to(self.device), table
        if base == "matched-random":
            # one draw each for the held class and the keep coin, in that order: -1 marks "act on pi_zeta's"
            drawn = torch.randint(self.n_cl, shape, generator=gen, device=gen.device)
            keep = torch.rand(shape, generator=gen, device=gen.device) < 1.0 / self.n_cl
            return h, torch.where(keep, -1, drawn).to(self.device), table
        if base == "fixed":
            return h, torch.full(shape, k, dtype=torch.long, device=self.device), table
        if base == "oracle":
            return h, "oracle", table  # the classes come with the first step's task ids
        return h, None, table

    def rollout_step(
        self, inputs: torch.Tensor, state: Any, ctx: RolloutContext
    ) -> tuple[torch.Tensor | None, dict[str, torch.Tensor], Any]:
        h, drawn, table = state
        logits, h = self.predictor.step(inputs, h)  # [B, A, K], [B, A, H]
        logits = mask_inactive_classes(logits, self.n_cl)
        if ctx.test:
            k = select_class(logits, greedy=True)
        else:
            probs = class_probabilities(logits)
            k = sample_class(probs, self.generator)
            self._count_sampling(probs, k, ctx.running)
        if isinstance(drawn, str):  # oracle: the class of each env's unit combination, held for the episode
            per_task = self._oracle_classes.to(self.device)
            drawn = per_task[ctx.task_ids.to(self.device).long()][:, None].expand_as(k).clone()
        acted_on = k if drawn is None else torch.where(drawn >= 0, drawn, k)
        if self.tc.constant_class:
            acted_on = torch.zeros_like(k)
        return table[acted_on], {CLASS_FIELD: k}, (h, drawn, table)

    def _count_sampling(self, probs: torch.Tensor, sampled: torch.Tensor, running: torch.Tensor) -> None:
        """Adds one step's agreement of the sampled class with the argmax, and the top probability, over the
        agents of running envs (no random draw: the rollout's stream is untouched)."""
        with torch.no_grad():
            top, argmax = probs.max(-1)  # [B, A]
            live = running.to(top.device)[:, None].expand_as(top).double()
            self._sampling += torch.stack([
                ((sampled == argmax).double() * live).sum(), (top.double() * live).sum(), live.sum()
            ]).cpu()

    # --- codes and labels -------------------------------------------------------------------------------
    def encode(self, batch: Episodes) -> torch.Tensor:
        """Code-index sequences [B, T+1] long of a batch with the current encoder (-1 past the end), on the
        method's device whatever the batch's."""
        batch = batch.to(self.device)
        return self.vqvae.encode_codes(batch.state, state_mask(batch))

    def embed(self, codes: torch.Tensor) -> torch.Tensor:
        """Trajectory embeddings [M, d] from code sequences [M, T+1] with the current codebook."""
        return trajectory_embedding(codes.long().to(self.device), self.vqvae.codebook.detach(), self.tc.embedding)

    def label_with_classifier(self, codes: torch.Tensor) -> torch.Tensor:
        """f_psi's class [B] for code sequences [B, T+1]; -1 before the first clustering."""
        return self.classifier.predict(self.embed(codes))

    # --- loop hooks -------------------------------------------------------------------------------------
    def on_episodes_stored(self, buffer: ReplayBuffer, slots: torch.Tensor, t_env: int, episode: int) -> dict[str, float]:
        buffer.set_field(CODES_FIELD, slots, self.encode(buffer.gather(slots)))
        return {}

    def cluster(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One clustering round over up to M stored sequences; returns its cluster/... rows."""
        m = min(len(buffer), self.tc.cluster_max_samples)
        slots = torch.randperm(len(buffer), generator=self.generator, device=self.generator.device)[:m]
        codes = buffer.fields[CODES_FIELD][slots]
        emb = self.embed(codes)
        previous = buffer.fields[LABEL_FIELD][slots].long()
        # Ground truth for ARI/NMI only: it goes to the clusterer's scoring, never to the buffer or agents.
        result = self.clusterer.fit(emb, task_ids=buffer.task_ids[slots].long(), previous_labels=previous)
        self.n_clusterings += 1
        self.last_cluster = result
        rows = {
            schema.CLUSTER_SILHOUETTE: result.silhouette,
            schema.CLUSTER_N_CL: float(result.n_cl),
            schema.CLUSTER_CODES_IN_USE: float(codes_in_use(codes.long())),
            schema.CLUSTER_ACCEPTED: float(result.accepted),
        }
        if result.preserved_ratio is not None:
            rows[schema.CLUSTER_PRESERVED] = result.preserved_ratio
        if result.ari is not None and result.nmi is not None:
            rows[schema.CLUSTER_ARI], rows[schema.CLUSTER_NMI] = result.ari, result.nmi
        if result.accepted:
            buffer.set_field(LABEL_FIELD, slots, result.labels)  # the clusterer moved to result.n_cl
            rows[schema.CLUSTER_CLASSIFIER_LOSS] = self.classifier.fit(emb, result.labels, result.n_cl)
        return rows

    def before_update(self, batch: Episodes, t_env: int, episode: int) -> None:
        codes = self.encode(batch)  # fresh sequences of the sampled episodes (written back in after_update)
        batch.fields[CODES_FIELD] = codes
        labels = batch.fields[LABEL_FIELD].long()
        # A label from an earlier, larger n_cl (adaptive) no longer names a class: relabel it.
        labels = torch.where(labels < self.n_cl, labels, torch.full_like(labels, -1))
        if self.classifier.trained:
            labels = self.classifier.label_batch(labels, codes, self.vqvae.codebook, embedding=self.tc.embedding)
        batch.fields[LABEL_FIELD] = labels

    def after_update(self, batch: Episodes, t_env: int, episode: int, buffer: ReplayBuffer) -> dict[str, float]:
        codes = batch.fields[CODES_FIELD]
        if batch.slots is not None:
            buffer.set_field(CODES_FIELD, batch.slots, codes)
        # Every update reports the losses of the latest VQ-VAE step, so the vqvae/... means stay those of the
        # trained model rather than being diluted by updates without a step.
        rows = dict(self._last_vq_losses)
        rows[schema.VQ_CODES_IN_USE] = float(codes_in_use(codes))
        rows[schema.PREDICTOR_LOSS] = self._last_predictor_loss
        agree, top, n = self._sampling.tolist()
        if n > 0:  # of the round these updates follow
            rows[schema.TRAIN_CLASS_SAMPLE_IS_ARGMAX] = agree / n
            rows[schema.TRAIN_CLASS_TOP_PROB] = top / n
        return rows

    def vqvae_step(self, batch: Episodes) -> None:
        """A VQ-VAE optimiser step; the loss is computed only here (it is the costliest TRAMA extra after
        pi_zeta), when the loop's schedule says a step is due."""
        t = self.tc
        labels = batch.fields[LABEL_FIELD].long()
        weights = batch_coverage_weights(
            labels, batch.state.shape[1], n_codes=t.n_codes, n_cl=self.n_cl, index=t.coverage_index,
            range_end=t.jtk_range, unlabelled=t.unlabelled_coverage, generator=self.generator,
        )  # [B, T+1, C]
        self._last_vq_losses = vqvae_step(
            self.vqvae, self.vq_optimiser, batch.state, state_mask(batch), weights, vq_coef=t.vq_coef,
            commit_coef=t.commit_coef, coverage_coef=t.coverage_coef, reduction=t.vqvae_loss_reduction,
            codebook_grad=t.codebook_vq_grad,
        )

    # --- test runs and evaluation -----------------------------------------------------------------------
    def test_metrics(self, episodes: Episodes) -> dict[str, float]:
        """Predictor accuracy at t_episode 0/10/20/30: share of acting agents whose (argmax) class is the
        class f_psi gives the whole test episode. Nothing before the first clustering."""
        if not self.classifier.trained:
            return {}
        episodes = episodes.to(self.device)
        labels = self.label_with_classifier(self.encode(episodes))  # [B]
        classes = episodes.fields[CLASS_FIELD][:, : episodes.max_t].long()  # [B, T, A]
        hit = (classes == labels[:, None, None]).float()
        valid = episodes.filled[..., None].expand_as(hit).float()
        out = {}
        for t_ep in schema.PRED_ACC_TIMESTEPS:
            if t_ep < episodes.max_t and float(valid[:, t_ep].sum()) > 0:
                out[schema.pred_acc_key(t_ep)] = float((hit[:, t_ep] * valid[:, t_ep]).sum() / valid[:, t_ep].sum())
        return out

    def eval_columns(self, episodes: Episodes) -> dict[str, torch.Tensor]:
        majority, confidence = majority_class(episodes.fields[CLASS_FIELD][:, : episodes.max_t], episodes.filled, self.k_max)
        # f_psi's class of the whole episode (-1 before the first clustering): which class the run's last
        # clustering gives each unit combination (the forced-class matrix and the oracle control read it)
        classifier = self.label_with_classifier(self.encode(episodes)).cpu()
        return {"pred_majority_class": majority.double(), "pred_confidence": confidence,
                "classifier_class": classifier.double()}

    # --- checkpoints ------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state.update(
            predictor=self.predictor.state_dict(),
            class_repr=self.class_repr.state_dict(),
            target_class_repr=self.target_class_repr.state_dict(),
            vqvae=self.vqvae.state_dict(),
            vq_optimiser=self.vq_optimiser.state_dict(),
            clusterer=self.clusterer.state_dict(),
            classifier=self.classifier.state_dict(),
            counters={
                "n_clusterings": self.n_clusterings,
                # what the next updates report until the next VQ-VAE step: part of an exact resume
                "last_vq_losses": dict(self._last_vq_losses),
            },
        )
        return state

    # What a model file keeps: pi_zeta and f_g act; the VQ-VAE and f_psi (with the clusterer's current n_cl)
    # name each evaluated episode's class (classifier_class, the oracle and the forced-class matrix).
    POLICY_MODULES = ("predictor", "class_repr", "vqvae")

    def policy_state_dict(self) -> dict[str, Any]:
        state = {name: getattr(self, name).state_dict() for name in self.POLICY_MODULES}
        state.update(clusterer=self.clusterer.state_dict(), classifier=self.classifier.state_dict())
        return state

    def load_policy_state_dict(self, state: dict[str, Any]) -> None:
        for name in self.POLICY_MODULES:
            getattr(self, name).load_state_dict(state[name])
        self.target_class_repr.load_state_dict(state["class_repr"])
        self.clusterer.load_state_dict(state["clusterer"])
        self.classifier.load_state_dict(state["classifier"])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.predictor.load_state_dict(state["predictor"])
        self.class_repr.load_state_dict(state["class_repr"])
        self.target_class_repr.load_state_dict(state["target_class_repr"])
        self.vqvae.load_state_dict(state["vqvae"])
        self.vq_optimiser.load_state_dict(state["vq_optimiser"])
        self.clusterer.load_state_dict(state["clusterer"])
        self.classifier.load_state_dict(state["classifier"])
        # Older checkpoints also hold n_cl here (the clusterer's state has it) and the schedule's counters
        # (the loop keeps them now; learn/loop.py saved_counters moves them there).
        c = state["counters"]
        self.n_clusterings = int(c["n_clusterings"])
        self._last_vq_losses = {str(k): float(v) for k, v in c["last_vq_losses"].items()}


def majority_class(classes: torch.Tensor, filled: torch.Tensor, n_classes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The agents' majority predicted class per episode and its share of valid (t, agent) predictions.

    classes [B, T, A] (class per agent and step, -1 = none), filled [B, T] -> (class [B] long, -1 for an
    empty episode; share [B] float, NaN for an empty episode). A tie goes to the lowest class index."""
    b = classes.shape[0]
    valid = filled[..., None].expand_as(classes) & (classes >= 0)  # [B, T, A]
    dev = classes.device
    counts = torch.zeros(b, n_classes, dtype=torch.float64, device=dev)
    counts.scatter_add_(1, classes.long().clamp(min=0).reshape(b, -1), valid.reshape(b, -1).double())
    total = counts.sum(1)
    majority = torch.where(total > 0, counts.argmax(1), torch.full((b,), -1, device=dev))
    share = torch.where(total > 0, counts.max(1).values / total.clamp(min=1),
                        torch.full((b,), math.nan, dtype=torch.float64, device=dev))
    return majority, share
