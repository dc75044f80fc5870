"""keep_freed_memory: freed large blocks are reused instead of being faulted in afresh (glibc)."""

from __future__ import annotations

import subprocess
import sys

import pytest

# Allocates and frees a 64 MiB block 20 times, touching it each time; prints the page faults taken. Rounds of
# warm-up first: torch's aligned blocks settle into a reusable heap layout after a few rounds.
PROBE = """
import resource, sys, torch
from trama_cli.allocator import keep_freed_memory
applied = keep_freed_memory() if sys.argv[1] == "keep" else None
for _ in range(20):
    torch.empty(1 << 24).fill_(1.0)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    torch.empty(1 << 24).fill_(1.0)
print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def faults(mode: str, env: dict[str, str] | None = None) -> tuple[str, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True, env=env)
    applied, n = out.stdout.split()
    return applied, int(n)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc tuning")
def test_freed_blocks_are_reused_without_page_faults(monkeypatch):
    import os

    applied, kept = faults("keep")
    if applied != "True":
        pytest.skip("the C library is not glibc")
    _, default = faults("default")
    pages = 20 * (64 << 20) // 4096  # what faulting in every fresh block would cost
    assert default > pages // 2  # glibc's default: each 64 MiB block is a fresh mmap
    assert kept < pages // 50
    off, n_off = faults("keep", env={**os.environ, "TRAMA_KEEP_FREED_MEMORY": "0"})
    assert off == "False" and n_off > pages // 2
