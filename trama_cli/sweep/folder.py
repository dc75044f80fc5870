"""The sweep folder, `<runs-dir>/sweeps/<name>/`:

    grid.yaml     the expanded grid: runs dir, and per run its key, task, method, seed, overrides, t_max
    status.json   per run: state (pending, running, done, failed, interrupted), attempts, last error line
    logs/<key>.log   each run's console output (every attempt appended)
    .lock         held (flock) by the sweep process and inherited by its child runs while any is alive
    stop          made by a stopping Ray sweep: its tasks then stop their runs (with a checkpoint)

Only the sweep process writes grid.yaml and status.json, each atomically. The lock is how a rerun
knows the previous sweep's children have all stopped (a killed sweep's children take a moment to
write their checkpoint), and how `trama sweep status` tells running from interrupted.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from trama_cli.config import config_to_yaml
from trama_cli.errors import UserError
from trama_cli.runs import atomic_write_text
from trama_cli.sweep.grid import PlannedRun

SWEEPS = "sweeps"
GRID_FILE = "grid.yaml"
STATUS_FILE = "status.json"
LOCK_FILE = ".lock"
STATES = ("pending", "running", "done", "failed", "interrupted")


def default_sweep_dir(runs_dir: Path, name: str) -> Path:
    return Path(runs_dir) / SWEEPS / name


@dataclass
class RunStatus:
    state: str = "pending"
    attempts: int = 0
    error: str | None = None
    """Last non-empty line of the log of a failed attempt."""


@dataclass
class SweepFolder:
    path: Path
    runs: dict[str, RunStatus] = field(default_factory=dict)

    @property
    def grid_path(self) -> Path:
        return self.path / GRID_FILE

    @property
    def status_path(self) -> Path:
        return self.path / STATUS_FILE

    def config_path(self, key: str) -> Path:
        """The resolved config a run of this sweep starts from (`trama train --config`)."""
        return self.path / "configs" / f"{key.replace('/', '__')}.yaml"

    def log_path(self, key: str) -> Path:
        return self.path / "logs" / f"{key.replace('/', '__')}.log"

    @classmethod
    def open(cls, path: Path) -> SweepFolder:
        """An existing sweep folder with its status (UserError if it is not one)."""
        folder = cls(Path(path))
        if not folder.grid_path.is_file():
            raise UserError(f"{path} is not a sweep folder (no {GRID_FILE}); pass one under <runs-dir>/{SWEEPS}/")
        folder.runs = folder.read_status()
        return folder

    def read_status(self) -> dict[str, RunStatus]:
        try:
            data = json.loads(self.status_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return {}
        return {key: RunStatus(**value) for key, value in data.get("runs", {}).items()}

    def read_grid(self) -> dict[str, Any]:
        return yaml.safe_load(self.grid_path.read_text(encoding="utf-8"))

    def write_grid(self, runs_dir: Path, runs: list[PlannedRun], engine: str) -> None:
        (self.path / "logs").mkdir(parents=True, exist_ok=True)
        grid = {
            "runs_dir": str(runs_dir),
            "engine": engine,
            "runs": [
                {"key": r.key, "task": r.task, "method": r.method, "seed": r.seed, "overrides": list(r.overrides),
                 "t_max": r.cfg.t_max, "path": str(r.path)}
                for r in runs
            ],
        }
        atomic_write_text(self.grid_path, yaml.safe_dump(grid, sort_keys=False))
        (self.path / "configs").mkdir(exist_ok=True)
        for r in runs:
            atomic_write_text(self.config_path(r.key), config_to_yaml(r.cfg))
        keys = [r.key for r in runs]
        self.runs = {k: self.runs.get(k, RunStatus()) for k in keys}
        self.save()

    def set(self, key: str, state: str, *, error: str | None = None, attempt: bool = False) -> None:
        status = self.runs.setdefault(key, RunStatus())
        status.state = state
        status.error = error
        if attempt:
            status.attempts += 1
        self.save()

    def save(self) -> None:
        data = {
            "updated_at": datetime.now(UTC).isoformat(timespec="seconds"),
            "runs": {k: vars(v) for k, v in self.runs.items()},
        }
        atomic_write_text(self.status_path, json.dumps(data, indent=2) + "\n")

    # --- the lock ------------------------------------------------------------------------------------------

    def is_locked(self) -> bool:
        """True while a sweep process (or a child run it started) holds the lock."""
        lock = self.path / LOCK_FILE
        if not lock.exists():
            return False
        with open(lock, "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
        return False

    @contextmanager
    def locked(self, wait_s: float, on_wait: Any = None) -> Iterator[int]:
        """Hold the sweep lock; yields its file descriptor (child runs inherit it).

        Waits up to `wait_s` for an earlier sweep's runs to stop, then UserError."""
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            deadline = time.monotonic() + wait_s
            told = False
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        raise UserError(
                            f"sweep {self.path} is running in another process (its runs hold {LOCK_FILE}); stop it "
                            "with Ctrl-C or wait for it, then rerun"
                        ) from None
                    if not told and on_wait is not None:
                        on_wait()
                        told = True
                    time.sleep(0.5)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            yield fd
        finally:
            os.close(fd)  # children that inherited it keep the lock until they exit


def find_sweep_dir(sweep: str | None, runs_dir: Path) -> Path:
    """A sweep folder from a path, a name under <runs-dir>/sweeps, or (None) the latest one there."""
    if sweep is not None:
        for candidate in (Path(sweep), default_sweep_dir(runs_dir, sweep)):
            if (candidate / GRID_FILE).is_file():
                return candidate
        raise UserError(f"no sweep folder {sweep!r} (nor {default_sweep_dir(runs_dir, sweep)}); pass the folder "
                        f"`trama sweep` printed")
    root = Path(runs_dir) / SWEEPS
    found = sorted((p for p in root.glob("*") if (p / GRID_FILE).is_file()),
                   key=lambda p: (p / STATUS_FILE).stat().st_mtime if (p / STATUS_FILE).exists() else 0.0)
    if not found:
        raise UserError(f"no sweep under {root}; start one with `trama sweep` or pass SWEEP")
    return found[-1]
