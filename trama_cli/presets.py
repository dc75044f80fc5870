"""Named presets: sets of config values applied to a new run before its --set overrides (`trama train --preset`).

`paper` is the method as the paper writes it (the config defaults). `released` switches on, at once, every
behaviour of each method's released code that differs from its paper and that trama implements as an option
(TRAMA's: aailab-kaist/TRAMA, which produced the paper's figures). The values are each method's `released`
in the one list of methods, trama_cli/methods/__init__.py; the README tables "Faithful to the paper, with the
released code as named options" and the EMC/LAGMA table list the same rows.

TRAMA's `trama.*` values apply to TRAMA only (baselines do not read the section); the QPLEX attention
regulariser to every method on the QPLEX mixer (qplex, trama, emc: the released dmaq_qatten mixer adds it to
the loss, as does QPLEX's own code). Under TRAMA on the QMIX mixer the coefficient is recorded but has no effect
(QMIX has no attention). VDN and QMIX runs are the same under both presets.
"""

from __future__ import annotations

from dataclasses import dataclass

from trama_cli.errors import UserError


@dataclass(frozen=True)
class Preset:
    summary: str  # one line for --help and the README
    from_registry: bool
    """True: each method's values are its registry entry's `released` (trama_cli/methods/__init__.py);
    False: none (the config defaults)."""


PAPER = "paper"

PRESETS: dict[str, Preset] = {
    PAPER: Preset("the method as the paper writes it (the config defaults)", False),
    "released": Preset("every behaviour of the authors' released code at once (what produced the paper's figures)", True),
}


def check_preset(name: str) -> str:
    """The preset's canonical name; an unknown one fails naming the valid ones."""
    key = name.strip().lower()
    if key not in PRESETS:
        raise UserError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)} (e.g. --preset released)")
    return key


def preset_values(name: str, method: str) -> dict[str, object]:
    """The config values preset `name` sets for `method` (path -> value)."""
    from trama_cli.methods import entries

    preset = PRESETS[check_preset(name)]
    entry = entries().get(method)
    return dict(entry.released) if preset.from_registry and entry is not None else {}


def preset_help() -> str:
    """One sentence per preset, for `trama train --help`."""
    return " ".join(f"{name}: {p.summary}." for name, p in PRESETS.items())
