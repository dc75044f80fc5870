"""Running a sweep: the scheduler (what to start, retry, mark) and the local engine.

Each run is a child process `python -m trama_cli.cli.app train ...` with its torch threads and the
OMP/MKL/OpenBLAS thread variables set, so N runs at a time use N x threads-per-run threads and never more
than the cores. Children live in their own session (a terminal's Ctrl-C reaches only the sweep, which
sends each child one SIGTERM: `trama train` then writes a checkpoint and exits 130) and get SIGTERM if the
sweep process dies (Linux PR_SET_PDEATHSIG), so a killed sweep never leaves runs training unseen.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

from trama_cli.errors import UserError
from trama_cli.learn.interrupt import handled_stop_signals
from trama_cli.runs import RunFolder
from trama_cli.sweep.folder import SweepFolder
from trama_cli.sweep.grid import PlannedRun

INTERRUPTED = 130  # `trama train`'s exit code after Ctrl-C / SIGTERM (checkpoint written)
MAX_ATTEMPTS = 2  # a crashed run is retried once from its checkpoint
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def local_parallel(threads: int, parallel: int | None, cores: int | None = None) -> int:
    """Runs at a time on this machine: cores // threads unless given; UserError where they would
    use more threads than cores."""
    cores = cores or available_cores()
    if threads < 1:
        raise UserError(f"--threads-per-run must be at least 1 (got {threads})")
    if threads > cores:
        raise UserError(f"--threads-per-run {threads} exceeds the {cores} cores here; use at most {cores}")
    if parallel is None:
        return max(1, cores // threads)
    if parallel < 1:
        raise UserError(f"--parallel must be at least 1 (got {parallel})")
    if parallel * threads > cores:
        raise UserError(
            f"--parallel {parallel} x --threads-per-run {threads} = {parallel * threads} threads on {cores} cores; "
            f"use --parallel {max(1, cores // threads)} or fewer"
        )
    return parallel


def child_env(threads: int) -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.update({name: str(threads) for name in THREAD_VARIABLES})
    return env


def train_command(args: Sequence[str]) -> list[str]:
    # -P: `python -m` would otherwise put the working directory first on sys.path, and a sweep started from
    # another checkout's root would train that checkout's code while naming this one in run.json.
    return [sys.executable, "-P", "-m", "trama_cli.cli.app", "train", *args]


def child_setup() -> None:
    """Runs in a run's process between fork and exec (after its new session starts)."""
    _keep_niceness()
    _die_with_parent()


def _keep_niceness() -> None:
    # Linux's autogroup scheduling weighs sessions before processes, and a new session's group starts at
    # nice 0 whatever the process's own nice: without this, the runs of `nice trama sweep` would compete
    # with the user's work as equals.
    niceness = os.nice(0)
    if niceness > 0:
        try:
            with open("/proc/self/autogroup", "w") as f:
                f.write(str(niceness))
        except OSError:
            pass  # no autogroup (other kernels, containers): the process's own nice is what counts


def _die_with_parent() -> None:
    parent = os.getppid()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        return
    if os.getppid() != parent:  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def spawn_train(args: Sequence[str], threads: int, log_path: Path, pass_fds: Sequence[int] = ()) -> subprocess.Popen:
    """Start `trama train ARGS` with bounded threads, its output appended to `log_path`."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", encoding="utf-8") as log:
        log.write(f"$ trama train {' '.join(args)}\n")
        log.flush()
        return subprocess.Popen(
            train_command(args), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=child_env(threads), start_new_session=True, pass_fds=tuple(pass_fds),
            preexec_fn=child_setup if sys.platform.startswith("linux") else None,
        )


def stop_process(proc: subprocess.Popen, grace_s: float) -> int:
    """SIGTERM (the run checkpoints and exits), then SIGKILL after `grace_s`."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return reap(proc, grace_s)


def reap(proc: subprocess.Popen, grace_s: float) -> int:
    """Wait for a run told to stop; SIGKILL after `grace_s`. Never a second SIGTERM: to `trama train` a
    second signal means "stop now, without the checkpoint", which would lose the steps since the last one."""
    try:
        return proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def last_line(path: Path, max_bytes: int = 8192) -> str | None:
    """The last non-empty line of a log (its error message when a run failed)."""
    try:
        with open(path, "rb") as f:
            f.seek(max(f.seek(0, os.SEEK_END) - max_bytes, 0))
            lines = f.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    return next((line.strip() for line in reversed(lines) if line.strip()), None)


class Engine(Protocol):
    """Where runs execute. `start` must not block; `wait` returns the runs that ended, with exit codes."""

    name: str

    def free_slots(self) -> int: ...

    def start(self, key: str, args: list[str], log_path: Path) -> None: ...

    def wait(self, timeout_s: float) -> list[tuple[str, int]]: ...

    def running(self) -> list[str]: ...

    def stop(self, grace_s: float) -> None: ...


class LocalEngine:
    """N child processes at a time on this machine."""

    name = "local"

    def __init__(self, parallel: int, threads: int, lock_fd: int | None = None) -> None:
        self.parallel, self.threads = parallel, threads
        self.pass_fds = () if lock_fd is None else (lock_fd,)
        self.procs: dict[str, subprocess.Popen] = {}

    def free_slots(self) -> int:
        return self.parallel - len(self.procs)

    def start(self, key: str, args: list[str], log_path: Path) -> None:
        self.procs[key] = spawn_train(args, self.threads, log_path, self.pass_fds)

    def wait(self, timeout_s: float) -> list[tuple[str, int]]:
        deadline = time.monotonic() + timeout_s
        while True:
            ended = [(k, p.returncode) for k, p in self.procs.items() if p.poll() is not None]
            if ended or time.monotonic() >= deadline:
                for key, _ in ended:
                    del self.procs[key]
                return ended
            time.sleep(0.1)

    def running(self) -> list[str]:
        return list(self.procs)

    def stop(self, grace_s: float) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            reap(proc, max(deadline - time.monotonic(), 0.0))
        self.procs.clear()


# --- the scheduler -----------------------------------------------------------------------------------------


def is_finished(run: PlannedRun) -> bool:
    steps = RunFolder(run.path).checkpoint_steps()
    return bool(steps) and steps[-1] >= run.cfg.t_max


def train_args(run: PlannedRun, runs_dir: Path, threads: int, loggers: Sequence[str],
               config_file: Path | None = None) -> list[str]:
    """Resume from the latest checkpoint, else start the run (a folder a killed run left before its first
    checkpoint holds nothing a resume could use, and is started again): from its resolved config written to
    `config_file` when given, else from its options."""
    if run.path.exists() and RunFolder(run.path).checkpoint_steps():
        args = run.resume_args()
    else:
        if run.path.exists():
            shutil.rmtree(run.path)
        args = run.new_run_args(runs_dir) if config_file is None else run.config_args(config_file, runs_dir)
    args += ["--threads", str(threads)]
    for logger in loggers:
        args += ["--logger", logger]
    return args


class StopFlag:
    """Set by SIGINT/SIGTERM while the sweep runs, so the loop stops its runs cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopFlag:
        for sig in handled_stop_signals():  # SIGINT stays ignored in a background job (learn/interrupt.py)
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, _frame: object) -> None:
        self.signal = signum

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]


def run_sweep(
    runs: list[PlannedRun], folder: SweepFolder, engine: Engine, runs_dir: Path, *, threads: int,
    loggers: Sequence[str] = (), say: Callable[[str], None] = print, stop_grace_s: float = 300.0,
) -> int:
    """Run every unfinished run of the grid; returns the exit code: 0 all done, 1 some failed, 130 stopped
    (this sweep, or one of its runs from outside)."""
    by_key = {r.key: r for r in runs}
    queue: deque[PlannedRun] = deque()
    for run in runs:
        if is_finished(run):
            folder.set(run.key, "done")
        else:
            folder.runs[run.key].attempts = 0  # a rerun gives every unfinished run its retry again
            folder.set(run.key, "pending")
            queue.append(run)
    say(f"{len(runs) - len(queue)} of {len(runs)} runs already done; {len(queue)} to run on the {engine.name} engine")
    with StopFlag() as stop:
        while (queue or engine.running()) and stop.signal is None:
            while queue and engine.free_slots() > 0 and stop.signal is None:
                run = queue.popleft()
                args = train_args(run, runs_dir, threads, loggers, folder.config_path(run.key))
                folder.set(run.key, "running", attempt=True)
                engine.start(run.key, args, folder.log_path(run.key))
                say(f"started {run.key}" + (" (resumed)" if "--resume" in args else ""))
            for key, code in engine.wait(timeout_s=0.5):
                run, status = by_key[key], folder.runs[key]
                if code == 0 and is_finished(run):
                    folder.set(key, "done")
                    say(f"done    {key}")
                elif code == INTERRUPTED:
                    folder.set(key, "interrupted")
                    say(f"stopped {key} (interrupted from outside the sweep)")
                elif status.attempts < MAX_ATTEMPTS and stop.signal is None:
                    folder.set(key, "pending", error=last_line(folder.log_path(key)))
                    queue.appendleft(run)
                    say(f"retry   {key} (exit code {code}; resumes from its latest checkpoint)")
                else:
                    error = last_line(folder.log_path(key)) if code != 0 else "exited before t_max"
                    folder.set(key, "failed", error=error)
                    say(f"failed  {key}: {error}")
        if stop.signal is not None:
            say(f"stopping {len(engine.running())} runs (each writes a checkpoint) ...")
            stopped = engine.running()
            engine.stop(stop_grace_s)
            for key in stopped:
                folder.set(key, "interrupted")
            return INTERRUPTED
    failed = [k for k, s in folder.runs.items() if s.state == "failed"]
    if failed:
        return 1
    # A run stopped from outside (its process signalled, not this sweep) is resumable, not done: a script that
    # goes on to its next sweep after this one must not take it for finished.
    return INTERRUPTED if any(s.state == "interrupted" for s in folder.runs.values()) else 0
