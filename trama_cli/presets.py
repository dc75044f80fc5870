"""Named presets: sets of config values applied to a new run before its --set overrides (`trama train --preset`).

`paper` is the method as the paper writes it (the config defaults). `released` switches on, at once, every
behaviour of the authors' released code (aailab-kaist/TRAMA) that differs from the paper and that trama
implements as an option; the paper's figures came from that code. The values live here and nowhere else;
the README table "Faithful to the paper, with the released code as named options" lists the same rows.

Which methods a value applies to: `trama.*` values only to TRAMA (baselines do not read the section, and
leaving it at its defaults keeps a baseline's config the same under both presets); the QPLEX attention
regulariser to every method with the QPLEX mixer, i.e. `qplex` and `trama` (the released dmaq_qatten mixer
adds it to the loss, as does QPLEX's own code). Under TRAMA on the QMIX mixer the coefficient is recorded but
has no effect (QMIX has no attention). VDN and QMIX runs are the same under both presets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from trama_cli.errors import UserError


@dataclass(frozen=True)
class Preset:
    summary: str  # one line for --help and the README
    values: dict[str, object]  # config path -> value
    per_method: dict[str, dict[str, object]] = field(default_factory=dict)
    """method -> config path -> value, for that method only (e.g. EMC's own learner schedule)."""


PAPER = "paper"

PRESETS: dict[str, Preset] = {
    PAPER: Preset("the method as the paper writes it (the config defaults)", {}),
    "released": Preset(
        "every behaviour of the authors' released code at once (what produced the paper's figures)",
        {
            "trama.vqvae_every_update_until_t_env": 50_000,
            "trama.embedding": "mean",
            "trama.vqvae_loss_reduction": "code",
            "trama.codebook_vq_grad": "code",
            "trama.jtk_range": "exclusive",
            "trama.class_repr_frozen": True,
            "trama.cluster_interval_t_env": 50_000,
            # the paper is silent on these, so the defaults are already the released values; kept here so
            # the preset stays the released code if a default changes
            "trama.classifier_epochs": None,
            "trama.classifier_batch_size": 32,
            "trama.cluster_min_distinct": 3,
            "mixer.attention_reg_coef": 0.001,
            # Left at ours on purpose (README, "Presets"): trama.classifier_inputs (the code's is "raw"; the 1M
            # experiment's released runs predate the option and must pool with later ones) and batch_envs
            # (the code's is 1; 8 is 8x fewer simulator calls for the same updates per episode).
        },
        per_method={
            # kikojay/EMC, EMC_sc2.yaml: num_circle 2 update rounds per episode, and the episode counter advances
            # by 2 per real episode, so target_update_interval 200 copies the targets every 100 real episodes; the
            # predictor learns 10 x a soft (tau 0.005) copy of the extrinsic Q; the QPLEX mixer's regulariser
            "emc": {"learner.updates_per_episode": 2, "learner.target_update_interval_episodes": 100,
                    "emc.curiosity_target": "soft_target_x10", "mixer.attention_reg_coef": 0.001},
            # aailabkaist/LAGMA: each code's VQ gradient divided by how many states chose it
            "lagma": {"lagma.codebook_vq_grad": "code"},
        },
    ),
}

_QPLEX_MIXER_METHODS = ("qplex", "trama")


def _applies(path: str, method: str) -> bool:
    if path.startswith("trama."):
        return method == "trama"
    if path == "mixer.attention_reg_coef":
        return method in _QPLEX_MIXER_METHODS
    return True


def check_preset(name: str) -> str:
    """The preset's canonical name; an unknown one fails naming the valid ones."""
    key = name.strip().lower()
    if key not in PRESETS:
        raise UserError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)} (e.g. --preset released)")
    return key


def preset_values(name: str, method: str) -> dict[str, object]:
    """The config values preset `name` sets for `method` (path -> value), in PRESETS order."""
    preset = PRESETS[check_preset(name)]
    values = {p: v for p, v in preset.values.items() if _applies(p, method)}
    values.update(preset.per_method.get(method, {}))
    return values


def preset_help() -> str:
    """One sentence per preset, for `trama train --help`."""
    return " ".join(f"{name}: {p.summary}." for name, p in PRESETS.items())
