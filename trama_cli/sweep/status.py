"""The rows of `trama sweep status`: each run's state from the status file, its progress from its folder.

A run the status file calls running while no process holds the sweep's lock was stopped without being
told (the sweep was killed): it is shown as interrupted, as a rerun would treat it.
"""

from __future__ import annotations

import csv
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from trama_cli import schema
from trama_cli.sweep.folder import SweepFolder

TAIL_BYTES = 1 << 20  # enough for the last test rows of a long run without reading all of metrics.csv


@dataclass
class StatusRow:
    run: str
    state: str
    t_env: int
    t_max: int
    test_return: float | None
    test_won: float | None
    env_steps_per_s: float | None
    eta_s: float | None
    attempts: int
    error: str | None
    path: str

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def tail_metrics(path: Path, max_bytes: int = TAIL_BYTES) -> list[list[str]]:
    """The last whole rows of a metrics.csv (t_env, episode, wall_s, key, value)."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(size - max_bytes, 0))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return []
    lines = text.splitlines()
    if size > max_bytes:
        lines = lines[1:]  # the first line read may be cut
    rows = [r for r in csv.reader(lines) if len(r) == len(schema.METRICS_COLUMNS) and r[0].isdigit()]
    return rows


def _last(rows: list[list[str]], key: str) -> float | None:
    return next((float(r[4]) for r in reversed(rows) if r[3] == key), None)


def status_rows(folder: SweepFolder) -> list[StatusRow]:
    grid = folder.read_grid()
    statuses = folder.read_status()
    live = folder.is_locked()
    out = []
    for entry in grid["runs"]:
        status = statuses.get(entry["key"])
        state = status.state if status else "pending"
        if state == "running" and not live:
            state = "interrupted"
        rows = tail_metrics(Path(entry["path"]) / "metrics.csv")
        t_env = int(rows[-1][0]) if rows else 0
        sps = _last(rows, schema.CHARTS_SPS)
        t_max = int(entry["t_max"])
        eta = (t_max - t_env) / sps if sps and state != "done" and t_env < t_max else None
        out.append(StatusRow(
            run=entry["key"], state=state, t_env=t_env, t_max=t_max,
            test_return=_last(rows, schema.TEST_RETURN_MEAN), test_won=_last(rows, schema.TEST_WON_MEAN),
            env_steps_per_s=sps, eta_s=eta, attempts=status.attempts if status else 0,
            error=status.error if status and state == "failed" else None, path=entry["path"],
        ))
    return out


@dataclass
class SweepLeft:
    """What is left of a sweep: runs not done and their summed run time (one run after another)."""

    runs: int
    run_s: float | None  # None: no run has a measured rate yet
    estimated: int  # of `runs`, how many have no rate of their own (the sweep's median rate is used)


def sweep_left(rows: list[StatusRow]) -> SweepLeft:
    """Sum of the runs' ETAs; a run without a rate yet (pending, or before its first log) is counted at the
    median rate of the runs that have one. Failed runs count as left: a rerun retries them."""
    import statistics

    left = [r for r in rows if r.state != "done"]
    rates = [r.env_steps_per_s for r in rows if r.env_steps_per_s]
    if not rates:
        return SweepLeft(len(left), None if left else 0.0, len(left))
    typical = statistics.median(rates)
    total, estimated = 0.0, 0
    for r in left:
        rate = r.env_steps_per_s or typical
        estimated += r.env_steps_per_s is None or r.env_steps_per_s == 0
        total += max(r.t_max - r.t_env, 0) / rate
    return SweepLeft(len(left), total, estimated)

