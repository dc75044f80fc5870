"""trama: an experiment suite for TRAMA (Trajectory-Class-Aware Multi-Agent RL, ICLR 2025).

The core API (trama_cli/api.py): `trama_cli.train(cfg, runs_dir=..., threads=1)`, `resume`, `evaluate`,
`ood_eval`, `cluster`. They load lazily, so importing the package (and `trama --help`) stays torch-free.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

API = ("train", "resume", "evaluate", "ood_eval", "cluster")


def __getattr__(name: str) -> Any:
    if name in API:
        from trama_cli import api

        return getattr(api, name)
    raise AttributeError(f"module 'trama_cli' has no attribute {name!r}")


__all__ = ["__version__", *API]
