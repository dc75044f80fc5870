"""constraints.txt is the lock of the tested set, and run.json names it."""

from __future__ import annotations

import hashlib
import json
from importlib import metadata
from pathlib import Path

from trama_cli.lock import LOCK_FILE, lock_mismatches, lock_provenance, read_pins

ROOT = Path(__file__).resolve().parents[1]


def test_the_lock_pins_every_declared_dependency_and_torch_cpu() -> None:
    pins = read_pins(LOCK_FILE.read_text())
    assert LOCK_FILE == ROOT / "constraints.txt"
    assert pins["torch"] == "2.13.0"  # the CPU build; a newer release pulls a CUDA build of several GB
    for name in ("typer", "rich", "scikit-learn", "pandas", "matplotlib", "numpy", "scipy", "pyyaml", "pytest", "ray"):
        assert name in pins, f"{name} is not locked"
    # Every line is a pin or a comment: a range would let a package float again.
    body = [ln for ln in LOCK_FILE.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    assert all("==" in ln for ln in body) and len(body) == len(pins)


def test_this_environment_matches_the_lock() -> None:
    # The suite runs on what the README installs: a mismatch means the lock and the tested set differ.
    assert lock_mismatches(read_pins(LOCK_FILE.read_text())) == {}


def test_mismatches_name_the_installed_and_locked_versions() -> None:
    torch_version = metadata.version("torch")
    pins = {"torch": torch_version.split("+")[0], "numpy": "0.0.1", "not-installed-pkg": "1.0"}
    assert lock_mismatches(pins) == {"numpy": f"installed {metadata.version('numpy')}, locked 0.0.1"}
    assert read_pins("# c\nFoo_Bar==1.2 ; python_version>'3'\nbaz>=2\n") == {"foo-bar": "1.2"}


def test_run_json_records_the_lock_hash(tmp_path: Path) -> None:
    from trama_cli.config import Config
    from trama_cli.runs import RunFolder

    run = RunFolder.create(tmp_path / "r", Config(task="surcomb4", method="qmix", t_max=10))
    run.write_run_json(command=["trama"], t_env=0, wall_s=0.0, started=True)
    lock = json.loads((run.path / "run.json").read_text())["environment_lock"]
    assert lock["sha256"] == hashlib.sha256(LOCK_FILE.read_bytes()).hexdigest() and lock["mismatches"] == {}
    assert lock_provenance(tmp_path / "absent.txt") == {"file": "absent.txt", "sha256": None, "mismatches": None}
