"""Ctrl-C and SIGTERM during `trama train` keep the work: a checkpoint at the round's end, exit 130, exact resume."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from trama_cli.cli import train as train_cli
from trama_cli.cli.app import app
from trama_cli.runs import RunFolder, read_metrics

# No periodic checkpoint before t_max: any checkpoint below it was written by the signal.
SMALL = [
    "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2", "--set", "buffer.capacity_episodes=16",
    "--set", "checkpoint.interval_steps=100000", "--set", "test.interval_steps=300", "--set", "log.interval_steps=50",
]
T_MAX = 1200
ARGS = ["train", "surcomb3", "--method", "vdn", "--t-max", str(T_MAX), "--batch-envs", "2", "--seed", "1",
        "--threads", "1", *SMALL]
RUN = Path("surcomb3") / "vdn" / "vdn_seed1"


def comparable(path: Path) -> list[tuple[str, str, str, str]]:
    """metrics.csv rows without the wall-clock column and throughput rows (machine timing)."""
    return [(r["t_env"], r["episode"], r["key"], r["value"]) for r in read_metrics(path)
            if not r["key"].startswith("charts/")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[tuple[str, str, str, str]]:
    """The same run, never interrupted."""
    runs = tmp_path_factory.mktemp("reference")
    result = CliRunner().invoke(app, [*ARGS, "--runs-dir", str(runs)])
    assert result.exit_code == 0, result.output
    return comparable(runs / RUN / "metrics.csv")


def resume_and_check(run_dir: Path, stopped_at: int, reference) -> None:
    run = RunFolder(run_dir)
    assert run.checkpoint_steps() == [stopped_at] and 0 <= stopped_at < T_MAX
    assert (run.checkpoints_dir / str(stopped_at) / "buffer.pt").is_file()  # the latest, with its buffer
    before = comparable(run.metrics_path)
    assert before == reference[: len(before)]  # nothing logged so far was lost
    resumed = CliRunner().invoke(app, ["train", "--resume", str(run_dir)])
    assert resumed.exit_code == 0, resumed.output
    assert comparable(run.metrics_path) == reference  # exact continuation: no row lost or written twice
    assert max(int(t) for t, *_ in reference) > stopped_at


def spawn(runs: Path, sigint: object, t_max: int = T_MAX) -> subprocess.Popen:
    """`trama train` as a child process with SIGINT set to `sigint` before it starts: SIG_DFL as from an
    interactive shell, SIG_IGN as a background job of a script inherits it."""
    args = [a if a != str(T_MAX) else str(t_max) for a in ARGS]
    return subprocess.Popen([sys.executable, "-m", "trama_cli.cli.app", *args, "--runs-dir", str(runs)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, sigint))


def train_rows_t_env(metrics: Path) -> list[int]:
    if not metrics.is_file():
        return []
    return [int(r["t_env"]) for r in read_metrics(metrics) if r["key"] == "train/epsilon"]


def wait_until(condition, proc: subprocess.Popen, what: str, timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, f"{what} not seen in {timeout_s} s"
        time.sleep(0.05)


def drive(proc: subprocess.Popen, act) -> str:
    """`act()` on the running child, then its whole output once it exits (killed if the test fails first)."""
    try:
        act()
        return proc.communicate(timeout=300)[0]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_ctrl_c_in_a_real_process_checkpoints_exits_130_and_resumes_exactly(tmp_path, reference):
    runs = tmp_path / "runs"
    proc = spawn(runs, signal.SIG_DFL)
    metrics = runs / RUN / "metrics.csv"

    def interrupt() -> None:
        # Interrupt once training has logged a row (the first round is done), well before t_max.
        wait_until(lambda: train_rows_t_env(metrics), proc, "a train/ row")
        proc.send_signal(signal.SIGINT)

    output = drive(proc, interrupt)
    assert proc.returncode == 130, output
    said = re.search(r"interrupted \(SIGINT\); checkpoint written at t_env (\d+); continue with: "
                     r"trama train --resume (\S+)", output)
    assert said, output
    assert Path(said.group(2)) == runs / RUN
    resume_and_check(runs / RUN, int(said.group(1)), reference)


def test_started_with_sigint_ignored_it_keeps_training_and_sigterm_still_checkpoints(tmp_path):
    # The shell's convention for a background job of a script: SIGINT stays ignored; `kill PID` stops it cleanly.
    runs = tmp_path / "runs"
    proc = spawn(runs, signal.SIG_IGN, t_max=10**7)
    metrics = runs / RUN / "metrics.csv"
    at_sigint: list[int] = []

    def ignored_then_terminated() -> None:
        wait_until(lambda: train_rows_t_env(metrics), proc, "a train/ row")
        at_sigint.append(train_rows_t_env(metrics)[-1])
        proc.send_signal(signal.SIGINT)
        wait_until(lambda: train_rows_t_env(metrics)[-1] > at_sigint[0], proc, "training after SIGINT")
        proc.send_signal(signal.SIGTERM)

    output = drive(proc, ignored_then_terminated)
    assert proc.returncode == 130, output
    said = re.search(r"interrupted \(SIGTERM\); checkpoint written at t_env (\d+)", output)
    assert said and int(said.group(1)) > at_sigint[0], output
    assert RunFolder(runs / RUN).checkpoint_steps() == [int(said.group(1))]


def test_stop_handlers_leave_an_inherited_ignored_sigint_alone():
    from trama_cli.learn.interrupt import stop_on_signals
    from trama_cli.sweep.engines import StopFlag

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # tests/conftest.py puts SIGINT back after the test
    with stop_on_signals() as request, StopFlag() as flag:
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)
        assert not request() and flag.signal is None
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with stop_on_signals() as request:
        os.kill(os.getpid(), signal.SIGINT)
        assert request.signal_name == "SIGINT"


def signal_on_progress(monkeypatch, signum: int, times: int) -> list[int]:
    """Send ourselves `signum` `times` times from the first progress report (after round one); the t_env it saw."""
    seen: list[int] = []
    report = train_cli.ProgressReporter.__call__

    def reporting(self, counters, info):
        report(self, counters, info)
        if not seen:
            seen.append(counters.t_env)
            for _ in range(times):
                os.kill(os.getpid(), signum)

    monkeypatch.setattr(train_cli.ProgressReporter, "__call__", reporting)
    return seen


def test_sigterm_checkpoints_at_the_round_boundary_and_resumes_exactly(tmp_path, monkeypatch, reference):
    before = signal.getsignal(signal.SIGTERM)  # not always SIG_DFL: e.g. ray.init in an earlier test installs one
    seen = signal_on_progress(monkeypatch, signal.SIGTERM, 1)
    result = CliRunner().invoke(app, [*ARGS, "--runs-dir", str(tmp_path)])
    assert result.exit_code == 130, result.output
    assert f"interrupted (SIGTERM); checkpoint written at t_env {seen[0]}; continue with" in result.output
    assert signal.getsignal(signal.SIGTERM) is before  # handlers are put back
    monkeypatch.undo()
    resume_and_check(tmp_path / RUN, seen[0], reference)


def test_a_second_signal_stops_at_once_and_says_what_is_kept(tmp_path, monkeypatch):
    signal_on_progress(monkeypatch, signal.SIGINT, 2)
    result = CliRunner().invoke(app, [*ARGS, "--runs-dir", str(tmp_path)])
    assert result.exit_code == 130, result.output
    assert RunFolder(tmp_path / RUN).checkpoint_steps() == []  # stopped before the round's end
    assert "no checkpoint was written yet" in result.output
