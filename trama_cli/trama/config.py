"""TRAMA's own configuration section (`trama:` in config.yaml); defaults are the paper's values.

Where the paper and the authors' released code (aailab-kaist/TRAMA) disagree, the default is the
paper's and the code's behaviour is a named value of the same field (see each docstring and
shared/spec/trama_reference_implementation.md §8). Where the paper is silent, the default is the
released code's value and says so.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from trama_cli.errors import UserError

# `--ablation` names -> the field values they set (paper's ablation study + appendix).
ABLATIONS: dict[str, dict[str, object]] = {
    "no-init": {"centroid_carry_over": False},
    "jt": {"coverage_index": "jt"},
    "one-hot": {"class_repr": "one_hot"},
    "constant-class": {"constant_class": True},
}

CLASS_INPUTS = ("predicted", "random", "matched-random", "fixed", "oracle")
"""At evaluation (`trama ood-eval --class-input`), what the agents get as class input; pi_zeta always runs and
its classes are recorded, so its confidence is reported as usual. Not a training setting.
- `predicted`: pi_zeta's class (the method).
- `random`: a class drawn uniformly per agent at the start of each episode and held (the same g vectors, no
  information about the trajectory).
- `matched-random`: per agent and episode, with probability 1/n_cl pi_zeta's class at every step (as trained),
  otherwise a uniform class drawn at the start and held: the agents follow their own prediction, with its
  timing, in about 1/n_cl of agent-episodes (plus the held class's chance agreements, as under `random`).
- `fixed`: every agent acts on one class k for the whole episode, once per k = 0..n_cl-1 (`fixed-<k>` rows):
  the forced-class matrix, return per (k, unit combination).
- `oracle`: every agent acts on the class its episode's unit combination maps to, the majority of f_psi's
  classes (trained on the run's last clustering) over that combination's greedy episodes with the predicted
  class; the control for "g unreliable" against "g unused"."""


def class_input_modes(text: str, n_cl: int) -> list[str]:
    """One mode of CLASS_INPUTS as the per-evaluation modes it stands for: `fixed` -> fixed-0..fixed-(n_cl-1)."""
    return [f"fixed-{k}" for k in range(n_cl)] if text == "fixed" else [text]


def parse_class_input(mode: str) -> tuple[str, int | None]:
    """"fixed-2" -> ("fixed", 2); other modes -> (mode, None). Unknown modes are UserErrors."""
    base, _, k = mode.partition("-") if mode.startswith("fixed-") else (mode, "", "")
    if base not in CLASS_INPUTS or (base == "fixed" and not k.isdigit()):
        raise UserError(f"unknown class input {mode!r}; valid: {', '.join(CLASS_INPUTS)} (fixed as fixed-<k> per class)")
    return base, int(k) if base == "fixed" else None


_CHOICES: dict[str, tuple[str, ...]] = {
    "mixer": ("qplex", "qmix"),
    "coverage_index": ("jtk", "jt"),
    "jtk_range": ("inclusive", "exclusive"),
    "vqvae_loss_reduction": ("paper", "code"),
    "codebook_vq_grad": ("paper", "code"),
    "embedding": ("sum", "mean"),
    "unlabelled_coverage": ("random_class", "jt"),
    "predictor_loss_reduction": ("episode_sum", "mean"),
    "class_repr": ("mlp", "one_hot"),
    "classifier_inputs": ("standardised", "raw"),
}


@dataclass(frozen=True)
class TramaConfig:
    """Settings used only when method == "trama". Every field below is one TRAMA knob."""

    # --- value factorisation -------------------------------------------------------------------------
    mixer: str = "qplex"
    """Value-factorization mixer under TRAMA: "qplex" (paper) or "qmix"."""

    # --- number of trajectory classes --------------------------------------------------------------
    n_cl: int | None = None
    """Number of trajectory classes; None = the task's value (`Task.n_cl`, the paper's hyperparameter table),
    filled in by trama_cli/task_defaults.py before a run starts. With adaptive_n_cl it is the starting value."""

    adaptive_n_cl: bool = False
    """`--n-cl auto`: at each clustering score n_cl-1, n_cl, n_cl+1 by silhouette and move to the best
    (paper appendix "adaptive clustering"; not in the released code)."""

    n_cl_min: int = 2
    """Smallest n_cl the adaptive search may move to."""

    n_cl_max: int = 16
    """Largest n_cl the adaptive search may move to."""

    # --- VQ-VAE on the global state ----------------------------------------------------------------
    n_codes: int = 256
    """Codebook size n_c (paper table; the released code adds one reserved zero-state code, not kept:
    padded timesteps are masked instead)."""

    latent_dim: int = 4
    """Latent / codebook vector dimension d (paper table)."""

    vqvae_hidden_dim: int = 64
    """Width of the encoder (state -> 64 -> 64 -> d) and decoder (d -> 64 -> 64 -> state)."""

    vqvae_lr: float = 5e-4
    """Adam learning rate of the VQ-VAE (encoder, decoder, codebook)."""

    vq_coef: float = 0.25
    """lambda_vq: weight of ||sg[x] - x_q||^2 (moves codebook vectors)."""

    commit_coef: float = 0.125
    """lambda_commit: weight of ||x - sg[x_q]||^2 (moves the encoder)."""

    coverage_coef: float = 0.125
    """lambda_cvr: weight of the coverage loss (moves only codebook vectors)."""

    coverage_index: str = "jtk"
    """Coverage index set: "jtk" = J(t,k), class and timestep (paper Algorithm 2); "jt" = J(t), timestep
    only, as in LAGMA (the `jt` ablation)."""

    jtk_range: str = "inclusive"
    """Upper end of the d >= 1 range of J(t,k): "inclusive" = Algorithm 2 read literally
    (i_s+floor(d t) : 1 : i_s+floor(d(t+1)), indices >= n_codes dropped); "exclusive" = released code."""

    unlabelled_coverage: str = "random_class"
    """Coverage for episodes without a class label (before the first clustering): "random_class" draws k
    uniformly per episode and timestep (released code; the paper is silent); "jt" uses J(t)."""

    vqvae_loss_reduction: str = "paper"
    """"paper": squared L2 norms per state, summed over valid timesteps, averaged over episodes;
    "code": per-element MSE reconstruction, every term averaged over episodes and all T (padding included)."""

    codebook_vq_grad: str = "paper"
    """Gradient of the vq term on the codebook: "paper" = the gradient of the loss as written (each code's is
    the sum over the states that chose it); "code" = that sum divided by the number of the batch's states at
    the same timestep that chose the code (the released code's custom backward)."""

    vqvae_update_interval_episodes: int = 10
    """n_freq^vq: episodes between VQ-VAE optimiser steps (paper)."""

    vqvae_every_update_until_t_env: int | None = None
    """If set, also step the VQ-VAE at every learner update while t_env <= this (released code: 50_000)."""

    # --- trajectory embedding and clustering ---------------------------------------------------------
    embedding: str = "sum"
    """Trajectory embedding from the code-index sequence: "sum" of codebook vectors over valid timesteps
    (paper Eq. 6) or "mean" (released code)."""

    cluster_interval_episodes: int = 500
    """n_psi: episodes between clusterings (and classifier trainings)."""

    cluster_interval_t_env: int | None = None
    """If set, also cluster once this many env steps have passed since the last clustering, whichever of the
    two intervals comes first (released code: 50_000; the paper names n_psi alone). While episodes average
    fewer than this / n_psi steps (100 at the released values), n_psi comes first."""

    cluster_start_t_env: int = 100_000
    """No clustering before this many environment steps (released code; the paper is silent)."""

    cluster_max_samples: int = 5000
    """M: at most this many stored index sequences are clustered (released code)."""

    cluster_min_samples: int = 1000
    """A clustering is attempted only once this many index sequences exist (released code)."""

    kmeans_n_init_first: int = 10
    """k-means++ restarts for the first clustering (paper appendix: 10 initial centroid sets)."""

    centroid_carry_over: bool = True
    """Initialise K-means from the previous centroids with one run (paper "centroid initialization");
    False = k-means++ every time (the `no-init` ablation)."""

    cluster_min_distinct: int | None = 3
    """Discard a clustering with fewer distinct labels than min(this, n_cl); None = accept all. 3 is the
    released code's value (the paper is silent). The released code compares with 3 alone, which rejects every
    clustering at n_cl = 2 (the paper's parametric study runs n_cl = 2), hence the min."""

    silhouette_sample_size: int | None = 2000
    """Silhouette scored on this many random embeddings (sklearn `sample_size`); None = all M (O(M^2))."""

    # --- classifier f_psi -------------------------------------------------------------------------
    classifier_lr: float = 1e-3
    """Adam learning rate of the trajectory classifier f_psi (released code; the paper is silent)."""

    classifier_epochs: int | None = None
    """Passes over the M (embedding, label) pairs per clustering; None = floor(M / batch) as the released
    code (156 passes of 157 minibatches of 32, about 24.5k Adam steps, at M = 5000). The paper gives no
    number of steps (Eq. 8 is the loss over M samples; Algorithm 1 says "update psi"), so the released
    schedule is the default. 300 with classifier_batch_size null = 300 full-batch steps (an earlier default
    of ours, from no source)."""

    classifier_batch_size: int | None = 32
    """Minibatch size for f_psi (released code: 32, the RL batch size; the paper is silent); None = all M
    samples in every step."""

    classifier_inputs: str = "standardised"
    """"standardised": f_psi sees each embedding dimension centred and scaled by the (mean, std) of the M
    embeddings it is fitted on (ours; sum embeddings grow with episode length and would saturate the ReLU
    MLP); "raw": the embeddings as they are (released code). The paper is silent. `--preset released`
    keeps "standardised" so that the 1M experiment's released runs, made before this option, pool with
    later ones; `--set trama.classifier_inputs=raw` is the code's."""

    # --- trajectory-class predictor pi_zeta and representation f_g ----------------------------------
    predictor_hidden_dim: int = 64
    """GRU width of the predictor pi_zeta (released code: rnn_hidden_dim 64)."""

    predictor_loss_coef: float = 0.1
    """lambda_zeta: weight of the predictor's cross-entropy in the RL loss (released code)."""

    predictor_loss_reduction: str = "mean"
    """"mean": mean over valid (episode, t, agent) entries (released code); "episode_sum": CE summed over valid
    (t, agent), averaged over episodes (paper Eq. 9). "mean" is the default because the paper gives no value
    for lambda_zeta: the weight 0.1 is the released code's and belongs to its mean reduction; pairing Eq. 9's
    sum (about T x A times larger) with 0.1 would be neither the paper's nor the code's objective."""

    class_repr: str = "mlp"
    """Class representation g: "mlp" = f_g (one-hot -> 32 -> ReLU -> 32); "one_hot" = the one-hot itself
    (the `one-hot` ablation)."""

    constant_class: bool = False
    """The agents' class input is f_g of class 0 in training and at test, whatever pi_zeta predicts (the
    `constant-class` ablation). pi_zeta, the VQ-VAE, the clustering and f_psi still run and are trained as
    usual, so the cost is TRAMA's; only the information the class carries to the Q-networks is removed."""

    class_repr_dim: int = 32
    """Width of f_g's hidden and output layers (dimension of g)."""

    class_repr_frozen: bool = False
    """Freeze f_g at its random initialisation (released code detaches it); False = trained through the
    TD loss as the paper says."""

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise UserError(f"trama.{name} must be one of {', '.join(allowed)} (got {value!r})")
        if self.n_cl is not None and self.n_cl < 2:
            raise UserError(f"trama.n_cl must be >= 2 (got {self.n_cl}); use --n-cl 2 or more, or auto")
        if not 2 <= self.n_cl_min <= self.n_cl_max:
            raise UserError(
                f"trama.n_cl_min ({self.n_cl_min}) and n_cl_max ({self.n_cl_max}) need 2 <= n_cl_min <= n_cl_max"
            )
        if self.adaptive_n_cl and self.n_cl is not None and not self.n_cl_min <= self.n_cl <= self.n_cl_max:
            raise UserError(
                f"trama.n_cl ({self.n_cl}) must lie in [n_cl_min, n_cl_max] = [{self.n_cl_min}, {self.n_cl_max}] "
                "when n_cl is adaptive"
            )
        if self.n_codes < 1 or self.latent_dim < 1:
            raise UserError(f"trama.n_codes ({self.n_codes}) and latent_dim ({self.latent_dim}) must be >= 1")
        for name in ("cluster_interval_t_env", "cluster_min_distinct"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise UserError(f"trama.{name} must be >= 1 or null (got {getattr(self, name)})")
        for name in ("vqvae_update_interval_episodes", "cluster_interval_episodes", "kmeans_n_init_first"):
            if getattr(self, name) < 1:
                raise UserError(f"trama.{name} must be >= 1 (got {getattr(self, name)})")
        if self.n_cl is not None and self.cluster_min_samples <= self.n_cl:
            # K-means needs more sequences than classes; caught here rather than at the first clustering.
            raise UserError(
                f"trama.cluster_min_samples ({self.cluster_min_samples}) must be greater than n_cl ({self.n_cl}): "
                "K-means needs more stored sequences than classes"
            )
        if self.cluster_min_samples > self.cluster_max_samples:
            raise UserError(
                f"trama.cluster_min_samples ({self.cluster_min_samples}) must be <= cluster_max_samples "
                f"({self.cluster_max_samples})"
            )
        for name in ("classifier_epochs", "classifier_batch_size", "silhouette_sample_size"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise UserError(f"trama.{name} must be >= 1 or null (got {value})")

    def with_ablations(self, names: list[str] | tuple[str, ...]) -> TramaConfig:
        """A copy with the named `--ablation` values applied (combinable)."""
        changes: dict[str, object] = {}
        for name in names:
            if name not in ABLATIONS:
                raise UserError(f"unknown ablation {name!r}; valid: {', '.join(ABLATIONS)}")
            changes.update(ABLATIONS[name])
        return replace(self, **changes)

    def ablation_names(self) -> tuple[str, ...]:
        """The ablations this config amounts to, in ABLATIONS order (for the run's name)."""
        return tuple(
            n for n, vals in ABLATIONS.items() if all(getattr(self, k) == v for k, v in vals.items())
        )


def trama_field_names() -> list[str]:
    """Every TramaConfig field, in declaration order."""
    return [f.name for f in fields(TramaConfig)]


def parse_n_cl(text: str) -> tuple[int | None, bool]:
    """`--n-cl K|auto` -> (n_cl, adaptive): "auto" starts from the task's value (None until resolved) and adapts."""
    value = text.strip().lower()
    if value == "auto":
        return None, True
    if not value.isdigit() or int(value) < 2:
        raise UserError(f"--n-cl must be an integer >= 2 or 'auto' (got {text!r})")
    return int(value), False


def parse_ablations(text: str) -> tuple[str, ...]:
    """`--ablation no-init,jt` -> ("no-init", "jt"); unknown names fail listing the valid ones."""
    names = tuple(dict.fromkeys(n.strip().lower() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in ABLATIONS]
    if not names or unknown:
        raise UserError(f"unknown ablation {(unknown or [text])[0]!r}; valid (comma-separated): {', '.join(ABLATIONS)}")
    return names


def with_cli_options(
    cfg: TramaConfig, *, mixer: str | None = None, n_cl: str | None = None, ablation: str | None = None
) -> TramaConfig:
    """The TRAMA section after `--mixer`, `--n-cl` and `--ablation` (each None = not given)."""
    changes: dict[str, object] = {}
    if mixer is not None:
        if mixer.lower() not in _CHOICES["mixer"]:
            raise UserError(f"--mixer must be one of {', '.join(_CHOICES['mixer'])} (got {mixer!r})")
        changes["mixer"] = mixer.lower()
    if n_cl is not None:
        changes["n_cl"], changes["adaptive_n_cl"] = parse_n_cl(n_cl)
    out = replace(cfg, **changes)
    return out.with_ablations(parse_ablations(ablation)) if ablation is not None else out


def run_label(cfg: TramaConfig, preset_suffix: str = "") -> str:
    """Display label of a TRAMA run: "trama", plus "-qmix" for the QMIX mixer, the preset suffix (e.g.
    "-released") and "+<ablation>" for each ablation the config amounts to (ABLATIONS order), e.g.
    "trama-released+no-init+jt"."""
    mixer = "" if cfg.mixer == "qplex" else f"-{cfg.mixer}"
    return "trama" + mixer + preset_suffix + "".join(f"+{name}" for name in cfg.ablation_names())
