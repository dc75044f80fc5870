"""TRAMA's own configuration section (`trama:` in config.yaml); defaults are the paper's values."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TramaConfig:
    """Settings used only when method == "trama". The TRAMA issue fills in every field."""

    mixer: str = "qplex"
    """Value-factorization mixer under TRAMA: "qplex" (paper) or "qmix"."""

    n_cl: int | None = None
    """Number of trajectory classes; None = the task's default from the paper's hyperparameter table."""
