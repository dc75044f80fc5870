"""Fixtures every test shares."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import pytest
import torch

# The simulator's compiled step costs a build (~1 min) per env shape where its graph cache lacks it: tests use
# the eager step whatever the user's shell says (tests/envs/test_compiled_ticks.py holds the two equal).
# Children inherit this.
os.environ["TRAMA_SIM_COMPILE"] = "0"


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    # The tensors in tests are small: intra-op threads only add contention on a shared 2-core machine,
    # and one thread keeps results identical between runs. Restored after each test.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True)
def aten_matmuls() -> Iterator[None]:
    # nets/linear.py's backend is a setting of the process that building a run sets (learner.cpu_matmul):
    # each test starts from torch's own, whatever the tests before it in this worker built.
    from trama_cli.nets import linear

    before = linear.current()
    linear.use("aten")
    yield
    linear.use(before)


@pytest.fixture(autouse=True)
def empty_working_directory(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    # Commands default to ./runs, ./figures, ./tables: a test must see neither what the user's own runs left
    # in the directory pytest was started from, nor write there. Each test starts in an empty folder.
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.fixture(autouse=True)
def interactive_sigint() -> Iterator[None]:
    # Tests must not depend on how pytest was launched: a background job of a non-interactive shell (CI
    # scripts, `cmd > log &`) inherits SIGINT ignored, and then `_thread.interrupt_main()` and a SIGINT sent
    # to ourselves do nothing. Each test gets SIGINT as an interactive Python has it; restored after.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)
