"""How the analysis scripts of benchmarks/ leave their results: CSVs and a summary.md headed by the command
that made them, each file written atomically."""

from __future__ import annotations

import shlex
from pathlib import Path

from trama_cli.runs import atomic_write_text


def write_report(out: Path, script: str, argv: list[str], files: dict[str, str], summary: str, note: str = "") -> None:
    """`files` {name: text} and summary.md (the command line and `note`, then `summary`) under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    command = f"python benchmarks/{script} " + " ".join(shlex.quote(a) for a in argv)
    for name, text in files.items():
        atomic_write_text(out / name, text)
    atomic_write_text(out / "summary.md", f"`{command}`{note}\n\n" + summary)
