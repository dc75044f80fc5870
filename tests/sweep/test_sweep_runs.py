"""`trama sweep` end to end on real child processes: a 2 x 1 x 2 grid killed mid-way (SIGINT, then SIGKILL of the
sweep process) and rerun completes every run with metrics.csv equal, row for row, to uninterrupted `trama train`
runs; a run made to fail at runtime is marked failed while the others finish; the Ray engine gives the same rows."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from trama_cli.cli.app import app
from trama_cli.runs import RunFolder, read_metrics
from trama_cli.sweep.folder import SweepFolder

TINY = ["--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2", "--set", "buffer.capacity_episodes=16",
        "--set", "checkpoint.interval_steps=100000", "--set", "test.interval_steps=150", "--set", "log.interval_steps=50"]
T_MAX = 300
TASKS, SEEDS = ("surcomb3", "surcomb4"), (0, 1)
KEYS = [f"{task}/vdn/vdn_seed{seed}" for seed in SEEDS for task in TASKS]
GRID = ["--methods", "vdn", "--seeds", "0..1", "--batch-envs", "2", *TINY]


def comparable(path: Path) -> list[tuple[str, str, str, str]]:
    """metrics.csv rows without the wall-clock column and the throughput rows."""
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in read_metrics(path)
            if not r["key"].startswith("charts/")]


@pytest.fixture(scope="module")
def references(tmp_path_factory) -> dict[str, list]:
    """Each grid point as one uninterrupted plain `trama train` (one torch thread, as the sweep's children)."""
    runs = tmp_path_factory.mktemp("reference")
    for task in TASKS:
        for seed in SEEDS:
            result = CliRunner().invoke(app, ["train", task, "--method", "vdn", "--seed", str(seed), "--t-max",
                                              str(T_MAX), "--batch-envs", "2", "--runs-dir", str(runs), *TINY])
            assert result.exit_code == 0, result.output
    return {key: comparable(runs / key / "metrics.csv") for key in KEYS}


def sweep_command(runs: Path, tasks: str = ",".join(TASKS), t_max: int = T_MAX) -> list[str]:
    return [sys.executable, "-m", "trama_cli.cli.app", "sweep", "--tasks", tasks, "--t-max", str(t_max),
            "--runs-dir", str(runs), *GRID]


class Sweep:
    """A `trama sweep` child process whose output a thread collects line by line, so a test can wait on
    what the sweep said (an event), not on a guessed delay."""

    def __init__(self, command: list[str]) -> None:
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env={**os.environ, "OMP_NUM_THREADS": "1"}, preexec_fn=interactive_sigint)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def said(self, text: str) -> bool:
        return any(text in line for line in list(self.lines))

    def finish(self, timeout_s: float) -> str:
        self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=60)
        return "".join(self.lines)


def interactive_sigint() -> None:
    # The child as an interactive shell starts it: SIGINT at its default, whatever pytest itself inherited
    # (a background job of a non-interactive shell starts with SIGINT ignored, which the sweep then keeps).
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for(condition, sweep: Sweep, what: str, timeout_s: float = 600) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert sweep.proc.poll() is None, f"the sweep ended before {what}: {sweep.finish(60)}"
        assert time.monotonic() < deadline, f"no {what} in {timeout_s} s"
        time.sleep(0.05)


def status(sweep_dir: Path) -> dict[str, dict]:
    result = CliRunner().invoke(app, ["sweep", "status", str(sweep_dir), "--json"])
    assert result.exit_code == 0, result.output
    return {r["run"]: r for r in json.loads(result.output)["runs"]}


def logged_training(runs: Path, key: str) -> bool:
    metrics = runs / key / "metrics.csv"
    return metrics.is_file() and "train/" in metrics.read_text()


def resumable(runs: Path) -> set[str]:
    """Runs a rerun continues from a checkpoint (stopped ones); what train_args passes --resume for."""
    return {k for k in KEYS if (runs / k).is_dir() and 0 < max(RunFolder(runs / k).checkpoint_steps(), default=0) < T_MAX}


def interrupted_with_ctrl_c(runs: Path, attempts: int = 3) -> str:
    """The grid's first session, stopped with Ctrl-C once a run has trained: its output. A tiny run can finish
    between its first row and the signal on a loaded machine, leaving nothing to resume; the session is then
    made again from nothing (a set-up retry: every assertion below still runs on the session kept)."""
    for _ in range(attempts):
        shutil.rmtree(runs, ignore_errors=True)
        sweep = Sweep(sweep_command(runs))
        wait_for(lambda: any(logged_training(runs, k) for k in KEYS), sweep, "training rows")
        sweep.proc.send_signal(signal.SIGINT)
        first = sweep.finish(600)
        assert sweep.proc.returncode == 130, first
        if resumable(runs):
            return first
    raise AssertionError(f"no run was left to resume in {attempts} sessions stopped with Ctrl-C")


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory) -> tuple[Path, Path, str]:
    """The grid stopped with Ctrl-C, rerun and killed with SIGKILL, rerun to the end; (runs, sweep folder, output)."""
    runs = tmp_path_factory.mktemp("sweep") / "runs"
    first = interrupted_with_ctrl_c(runs)
    assert "stopped; every run is resumable" in first
    (sweep_dir,) = (runs / "sweeps").iterdir()
    states = status(sweep_dir)
    assert {s["state"] for s in states.values()} <= {"interrupted", "pending", "done"}
    assert "interrupted" in {s["state"] for s in states.values()}

    to_resume = resumable(runs)
    touched = {k for k in KEYS if (runs / k).exists()}
    sweep = Sweep(sweep_command(runs))
    # Kill the sweep process itself once every stopped run has been resumed and a run it started afresh (not
    # one of the first session's) has trained.
    wait_for(lambda: all(sweep.said(f"started {k} (resumed)") for k in to_resume)
             and any(logged_training(runs, k) for k in set(KEYS) - touched), sweep, "resumed runs and a new run's rows")
    sweep.proc.send_signal(signal.SIGKILL)
    second = sweep.finish(60)
    assert all(f"started {k} (resumed)" in second for k in to_resume)  # they continued from their checkpoints

    sweep = Sweep(sweep_command(runs))
    third = sweep.finish(900)
    assert sweep.proc.returncode == 0, third
    return runs, sweep_dir, first + second + third


def test_an_interrupted_and_killed_sweep_completes_every_run_with_no_row_lost_or_doubled(finished_sweep, references):
    runs, sweep_dir, output = finished_sweep
    states = status(sweep_dir)
    assert list(states) == KEYS
    for key in KEYS:
        assert states[key]["state"] == "done" and states[key]["t_env"] >= T_MAX, states[key]
        assert comparable(runs / key / "metrics.csv") == references[key], key
    assert not SweepFolder(sweep_dir).is_locked()  # no run of a killed sweep is left training
    # Rerunning a finished sweep starts nothing.
    again = subprocess.run(sweep_command(runs), capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert again.returncode == 0 and "4 of 4 runs already done" in again.stdout


def test_a_run_failing_at_runtime_is_retried_once_then_marked_failed_while_the_others_finish(finished_sweep, tmp_path):
    runs = tmp_path / "runs"
    shutil.copytree(finished_sweep[0], runs, ignore=shutil.ignore_patterns("sweeps"))
    broken = RunFolder(runs / "surcomb3" / "vdn" / "vdn_seed0")
    for step in broken.checkpoint_steps():  # every one: a corrupt latest alone falls back to the previous
        (broken.resolve_checkpoint(str(step)) / "state.pt").write_bytes(b"not a checkpoint")
    # Raising t_max extends the finished runs: the broken one fails when its child loads the checkpoint.
    result = subprocess.run(sweep_command(runs, tasks="surcomb3", t_max=T_MAX + 100), capture_output=True, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=900)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "retry   surcomb3/vdn/vdn_seed0" in result.stdout
    (sweep_dir,) = (runs / "sweeps").iterdir()
    states = status(sweep_dir)
    failed, other = states["surcomb3/vdn/vdn_seed0"], states["surcomb3/vdn/vdn_seed1"]
    assert failed["state"] == "failed" and failed["attempts"] == 2
    assert "is corrupt or unreadable" in failed["error"]
    assert other["state"] == "done" and other["t_env"] >= T_MAX + 100


def test_the_ray_engine_gives_the_local_engines_rows(finished_sweep, references, tmp_path):
    ray = pytest.importorskip("ray")
    runs = tmp_path / "runs"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = CliRunner().invoke(app, ["sweep", "--tasks", "surcomb4", "--t-max", str(T_MAX), "--runs-dir",
                                          str(runs), "--engine", "ray", *GRID])
    finally:
        ray.shutdown()
    assert result.exit_code == 0, result.output
    for key in ("surcomb4/vdn/vdn_seed0", "surcomb4/vdn/vdn_seed1"):
        assert comparable(runs / key / "metrics.csv") == comparable(finished_sweep[0] / key / "metrics.csv")
        assert comparable(runs / key / "metrics.csv") == references[key]


@pytest.mark.skipif(not Path("/proc/self/autogroup").exists(), reason="Linux autogroup scheduling only")
def test_a_niced_sweep_keeps_its_runs_niced_in_their_new_sessions():
    # Each run starts a session of its own (so a stop reaches its whole process group); under autogroup
    # scheduling that session's group would start at nice 0 and compete with the user's work as an equal.
    code = ("import os, subprocess, sys; from trama_cli.sweep.engines import child_setup; os.nice(5); "
            "setup = child_setup if sys.argv[1] == 'setup' else None; "
            "print(subprocess.run(['cat', '/proc/self/autogroup'], start_new_session=True, preexec_fn=setup, "
            "capture_output=True, text=True).stdout.strip())")

    def child_group(mode: str) -> str:
        done = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()
    assert child_group("setup").endswith("nice 5")
    assert child_group("plain").endswith("nice 0")  # what the runs got before


def test_stopping_runs_signals_each_once():
    # `trama train` takes a second SIGTERM as "stop now, without the checkpoint"; the engine must send one,
    # also while the run is still finishing its round (poll() None) when the engine waits for it.
    from trama_cli.sweep.engines import LocalEngine

    class Run:
        def __init__(self) -> None:
            self.signals: list[int] = []

        def poll(self) -> None:
            return None

        def send_signal(self, sig: int) -> None:
            self.signals.append(sig)

        def wait(self, timeout: float | None = None) -> int:
            return 0

    engine = LocalEngine(parallel=2, threads=1)
    engine.procs = {"a": Run(), "b": Run()}
    runs = list(engine.procs.values())
    engine.stop(grace_s=10)
    assert [r.signals for r in runs] == [[signal.SIGTERM], [signal.SIGTERM]]
