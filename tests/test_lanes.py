"""The background lanes (results/*_lane.sh) hand their PARALLEL setting to every sweep, and refuse a bad one."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LANES = ["results/evidence_lane.sh", "results/baselines_lane.sh"]


def fake_trama(tmp_path: Path) -> Path:
    log = tmp_path / "calls.log"
    script = tmp_path / "trama"
    script.write_text(f'#!/usr/bin/env bash\necho "$@" >> {log}\n')
    script.chmod(0o755)
    return script


def run_lane(lane: str, tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    full = {**os.environ, "TRAMA": str(fake_trama(tmp_path)), "HOME": str(tmp_path), "ALONGSIDE": "1",
            "RUNS": str(tmp_path / "runs"), "RUNS_1M": str(tmp_path / "r1"), "RUNS_3M": str(tmp_path / "r3"),
            "RESULTS": str(tmp_path / "results"), **env}
    return subprocess.run(["bash", str(ROOT / lane)], env=full, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("lane", LANES)
@pytest.mark.parametrize("parallel", ["1", "2"])
def test_every_sweep_of_a_lane_gets_its_parallel_setting(lane, parallel, tmp_path):
    done = run_lane(lane, tmp_path, PARALLEL=parallel)
    assert done.returncode == 0, done.stderr
    calls = (tmp_path / "calls.log").read_text().splitlines()
    assert len(calls) >= 2 and all(c.startswith("sweep ") for c in calls)
    assert all(f"--parallel {parallel} --threads-per-run 1" in c for c in calls)


@pytest.mark.parametrize("lane", LANES)
def test_a_lane_refuses_a_parallel_it_cannot_mean_before_training_anything(lane, tmp_path):
    done = run_lane(lane, tmp_path, PARALLEL="4")
    assert done.returncode == 2
    assert done.stderr.strip().endswith("PARALLEL must be 1 or 2, got 4")
    assert not (tmp_path / "calls.log").exists()


def test_the_evidence_lane_starts_its_queue_at_the_grid_from_names(tmp_path):
    done = run_lane(LANES[0], tmp_path, FROM="qplex_seeds01.yaml")
    assert done.returncode == 0, done.stderr
    grids = [c.split()[1].rsplit("/", 1)[-1] for c in (tmp_path / "calls.log").read_text().splitlines()]
    assert grids == ["qplex_seeds01.yaml", "trama_released_seeds23.yaml", "qplex_seeds23.yaml"]


def test_the_evidence_lane_skips_a_grid_whose_models_are_all_committed(tmp_path):
    runs_3m = tmp_path / "results/surcomb4_3000000/runs_3M/surcomb4"
    for name in ["qplex/qplex_seed0", "qplex/qplex_seed1", "qplex/qplex_seed2"]:  # seed 3 not yet committed
        (runs_3m / name).mkdir(parents=True)
        (runs_3m / name / "model.pt").write_bytes(b"")
    done = run_lane(LANES[0], tmp_path, FROM="qplex_seeds01.yaml")
    assert done.returncode == 0, done.stderr
    grids = [c.split()[1].rsplit("/", 1)[-1] for c in (tmp_path / "calls.log").read_text().splitlines()]
    assert grids == ["trama_released_seeds23.yaml", "qplex_seeds23.yaml"]
    assert "qplex_seeds01.yaml: committed in" in done.stdout


def test_the_evidence_lane_refuses_a_from_that_names_no_grid_before_training_anything(tmp_path):
    done = run_lane(LANES[0], tmp_path, FROM="qplex_seeds45.yaml")
    assert done.returncode == 2
    assert done.stderr.strip() == "evidence_lane.sh: FROM=qplex_seeds45.yaml names no grid of the queue"
    assert not (tmp_path / "calls.log").exists()


def slow_fake_trama(tmp_path: Path) -> Path:
    """A `trama` whose sweep runs until SIGTERM, logging its start and every SIGTERM it gets."""
    log = tmp_path / "sweeps.log"
    script = tmp_path / "slow_trama"
    script.write_text(f'#!/usr/bin/env bash\ntrap \'echo "term $$" >> {log}; exit 0\' TERM\n'
                      f'echo "start $$ $2" >> {log}\nwhile true; do sleep 0.1; done\n')
    script.chmod(0o755)
    return log


def lanes(cmd: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    # RESULTS empty: every grid is still to train, whatever this checkout has committed
    env = {**os.environ, "TRAMA": str(tmp_path / "slow_trama"), "HOME": str(tmp_path), "ALONGSIDE": "1",
           "LANES_DIR": str(tmp_path / "lanes"), "RESULTS": str(tmp_path / "results")}
    return subprocess.run(["bash", str(ROOT / "results/lanes.sh"), cmd], env=env, capture_output=True, text=True,
                          timeout=120)


def test_lanes_start_once_and_stop_each_sweep_with_one_sigterm(tmp_path):
    import time

    log = slow_fake_trama(tmp_path)
    started = lanes("start", tmp_path)
    assert started.returncode == 0, started.stderr
    deadline = time.time() + 30
    while time.time() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 2):
        time.sleep(0.1)
    starts = [line.split() for line in log.read_text().splitlines() if line.startswith("start")]
    assert len(starts) == 2  # one sweep per lane, each on its first grid
    again = lanes("start", tmp_path)
    assert again.stdout.count("already running") == 2
    status = lanes("status", tmp_path).stdout
    assert "evidence_lane: running" in status and "baselines_lane: running" in status
    stopped = lanes("stop", tmp_path)
    assert stopped.returncode == 0, stopped.stderr
    lines = log.read_text().splitlines()
    terms = sorted(line.split()[1] for line in lines if line.startswith("term"))
    assert terms == sorted(pid for _, pid, _ in starts)  # each sweep got exactly one SIGTERM
    assert len([line for line in lines if line.startswith("start")]) == 2  # and no lane went on to its next grid
    assert lanes("status", tmp_path).stdout.count("not running") == 2


def test_lanes_refuse_an_unknown_command(tmp_path):
    done = lanes("restart", tmp_path)
    assert done.returncode == 2 and done.stderr.strip().endswith("usage: bash results/lanes.sh start|stop|status")


def test_the_baselines_lane_skips_a_grid_whose_models_are_all_committed(tmp_path):
    committed = tmp_path / "results/surcomb4_1000000/runs/surcomb4"
    for name in ["rode/rode_seed0", "rode/rode_seed1", "ldsa/ldsa_seed0", "ldsa/ldsa_seed1", "riskq/riskq_seed0",
                 "riskq/riskq_seed1", "updet/updet_seed0"]:  # UPDeT's seed 1 missing: its grid still runs
        (committed / name).mkdir(parents=True)
        (committed / name / "model.pt").write_bytes(b"")
    done = run_lane(LANES[1], tmp_path)
    assert done.returncode == 0, done.stderr
    grids = [c.split()[1].rsplit("/", 1)[-1] for c in (tmp_path / "calls.log").read_text().splitlines()]
    assert grids == ["maser_seed1.yaml", "updet_seeds01.yaml"]
