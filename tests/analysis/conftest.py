"""Fixtures of the analysis tests; the synthetic run folders themselves are in tests/run_factory.py."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest
import run_factory


@pytest.fixture
def runs_root(tmp_path: Path) -> Path:
    return tmp_path / "runs"


@pytest.fixture
def rf() -> ModuleType:
    """The run-folder factory (write_run, eval_rows, ramp, ...)."""
    return run_factory
