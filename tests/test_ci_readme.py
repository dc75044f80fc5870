"""CI runs the README's set-up commands as the README prints them (.ci/readme_commands.py reads them)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / ".ci" / "readme_commands.py"


def _module():
    spec = importlib.util.spec_from_file_location("readme_commands", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_holds_the_main_and_the_test_command() -> None:
    main, test = (subprocess.run([sys.executable, str(SCRIPT), w], capture_output=True, text=True, check=True).stdout.strip()
                  for w in ("main", "test"))
    # The main job: a base install (no extras) under the lock, then a training run.
    assert "-c constraints.txt -e . " in main and "[" not in main and "trama train surcomb4" in main
    assert "-c constraints.txt -e '.[dev]'" in test and test.endswith("python -m pytest -n 2 --dist loadscope")
    # the workers come from pytest-xdist: a dev dependency, locked like the rest
    assert "pytest-xdist" in (ROOT / "pyproject.toml").read_text()
    assert any(line.startswith("pytest-xdist==") for line in (ROOT / "constraints.txt").read_text().splitlines())
    ci = (ROOT / ".ci" / "run").read_text()
    assert "readme_commands.py main" in ci and "readme_commands.py test" in ci


@pytest.mark.parametrize(
    "setup",
    [
        "```bash\none\n```\n",  # one command
        "```bash\none\n```\n```bash\ntwo\n```\n```bash\nthree\n```\n",  # three
        "```bash\none\nstill one\n```\n```bash\ntwo\n```\n",  # a block of two lines
    ],
)
def test_a_set_up_section_of_another_shape_fails(setup: str) -> None:
    text = f"# t\n\n## Set-up (x)\n\n{setup}\n## Next\n\n```bash\nlater\n```\n"
    with pytest.raises(ValueError, match="exactly two one-line bash commands"):
        _module().setup_commands(text)
    ok = "```bash\nfirst\n```\ntext\n```bash\nsecond\n```\n"
    assert _module().setup_commands(f"## Set-up\n{ok}## Next\n```bash\nlater\n```\n") == ["first", "second"]
