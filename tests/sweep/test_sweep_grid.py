"""The grid of `trama sweep`: expansion, naming, validation before anything starts, thread budget, status rows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from trama_cli.cli.app import app
from trama_cli.config import config_to_yaml
from trama_cli.errors import UserError
from trama_cli.learn.experiment import resolve_new_config
from trama_cli.sweep.engines import child_env, local_parallel, spawn_train, train_args
from trama_cli.sweep.folder import SweepFolder
from trama_cli.sweep.grid import check_existing, expand, load_grid_file, make_grid, parse_seeds
from trama_cli.sweep.status import status_rows


def test_seed_specs():
    assert parse_seeds("0..3") == (0, 1, 2, 3)
    assert parse_seeds("0..1,5,1") == (0, 1, 5)
    assert parse_seeds(7) == (7,) and parse_seeds([2, 0]) == (2, 0)
    for bad in ("a", "3..1", "0..x"):
        with pytest.raises(UserError):
            parse_seeds(bad)


def test_grid_file_with_flags_on_top(tmp_path):
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump({
        "tasks": "ood1..ood3", "methods": ["qmix", "vdn"], "seeds": "0..1", "t_max": 5000,
        "set": ["learner.lr=1e-4"], "variants": [[], {"mixer.embed_dim": 16, "label": "qmix-small"}],
    }, sort_keys=False))
    spec = make_grid(load_grid_file(grid), seeds="4", t_max=None, common=["test.episodes=4"])
    assert spec.tasks == ("ood1", "ood2", "ood3") and spec.methods == ("qmix", "vdn") and spec.seeds == (4,)
    assert spec.t_max == 5000
    assert spec.common == ("learner.lr=1e-4", "test.episodes=4")  # the file's, then the flags'
    assert spec.variants == ((), ("mixer.embed_dim=16", "label=qmix-small"))
    (tmp_path / "bad.yaml").write_text("tasks: surcomb4\nmethod: qmix\n")
    with pytest.raises(UserError, match="unknown key 'method'"):
        load_grid_file(tmp_path / "bad.yaml")


def test_expansion_names_runs_as_trama_train_does_seeds_outermost(tmp_path):
    spec = make_grid({}, tasks="surcomb3,surcomb4", methods="qmix,trama", seeds="0..1", t_max=2000,
                     variants=["trama.mixer=qmix"])
    runs = expand(spec, tmp_path)
    keys = [r.key for r in runs]
    assert keys == [
        "surcomb3/qmix/qmix_seed0", "surcomb3/trama/trama-qmix_seed0",
        "surcomb4/qmix/qmix_seed0", "surcomb4/trama/trama-qmix_seed0",
        "surcomb3/qmix/qmix_seed1", "surcomb3/trama/trama-qmix_seed1",
        "surcomb4/qmix/qmix_seed1", "surcomb4/trama/trama-qmix_seed1",
    ]
    for run in runs:
        assert run.cfg == resolve_new_config(run.task, run.method, run.seed, 2000, None, ["trama.mixer=qmix"])
        assert run.path == tmp_path / run.key
    # the child's arguments make exactly that run
    assert runs[1].new_run_args(tmp_path) == ["surcomb3", "--method", "trama", "--seed", "0", "--runs-dir",
                                             str(tmp_path), "--t-max", "2000", "--set", "trama.mixer=qmix"]
    (released,) = expand(make_grid({"preset": "released"}, tasks="surcomb4", methods="trama", seeds="0"), tmp_path)
    assert released.cfg == resolve_new_config("surcomb4", "trama", 0, None, None, [], preset="released")
    assert released.new_run_args(tmp_path)[-2:] == ["--preset", "released"]


def test_bad_grid_points_fail_before_anything_is_written(tmp_path):
    runs_dir = tmp_path / "runs"
    with pytest.raises(UserError, match=r"surcomb4 qmix seed 0: unknown config key 'learner.lrr'"):
        expand(make_grid({}, tasks="surcomb4", methods="qmix", seeds="0", common=["learner.lrr=1"]), runs_dir)
    with pytest.raises(UserError, match="label"):  # two variants, one folder
        expand(make_grid({}, tasks="surcomb4", methods="qmix", seeds="0", variants=["learner.lr=1e-4", ""]), runs_dir)
    result = CliRunner().invoke(app, ["sweep", "--tasks", "surcomb4", "--methods", "qmix,nope", "--seeds", "0",
                                      "--runs-dir", str(runs_dir)])
    assert result.exit_code == 2 and "nope" in result.output and len(result.output.strip().splitlines()) == 1
    result = CliRunner().invoke(app, ["sweep", "--tasks", "surcomb4", "--methods", "qmix", "--seeds", "0",
                                      "--runs-dir", str(runs_dir), "--parallel", "1000"])
    assert result.exit_code == 2 and "--parallel 1000" in result.output
    assert not runs_dir.exists()


def test_an_existing_run_folder_joins_only_with_the_same_config_apart_from_t_max(tmp_path):
    (run,) = expand(make_grid({}, tasks="surcomb4", methods="qmix", seeds="1", t_max=3000), tmp_path)
    run.path.mkdir(parents=True)
    on_disk = resolve_new_config("surcomb4", "qmix", 1, 1000, None, [])  # e.g. made by `trama train --t-max 1000`
    (run.path / "config.yaml").write_text(config_to_yaml(on_disk))
    check_existing(run)
    other = resolve_new_config("surcomb4", "qmix", 1, 1000, None, ["learner.lr=1e-4"])
    (run.path / "config.yaml").write_text(config_to_yaml(other))
    with pytest.raises(UserError, match=r"learner.lr: 0.0001 on disk, 0.0005 in the grid"):
        check_existing(run)


def test_threads_never_exceed_the_cores():
    assert local_parallel(1, None, cores=2) == 2
    assert local_parallel(2, None, cores=8) == 4
    assert local_parallel(3, None, cores=8) == 2
    assert local_parallel(1, 2, cores=2) == 2
    for threads, parallel in ((1, 3), (3, None), (2, 2), (0, None)):
        with pytest.raises(UserError):
            local_parallel(threads, parallel, cores=2)
    env = child_env(3)
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "3"


def test_child_arguments_resume_a_checkpointed_run_and_restart_one_without(tmp_path):
    (run,) = expand(make_grid({}, tasks="surcomb4", methods="vdn", seeds="0", t_max=900), tmp_path)
    assert train_args(run, tmp_path, 2, ["tensorboard"])[-4:] == ["--threads", "2", "--logger", "tensorboard"]
    (run.path / "checkpoints").mkdir(parents=True)
    (run.path / "metrics.csv").write_text("t_env\n")
    args = train_args(run, tmp_path, 1, [])
    assert args[0] == "surcomb4" and not run.path.exists()  # nothing to resume from: started again
    (run.path / "checkpoints" / "300").mkdir(parents=True)
    (run.path / "checkpoints" / "300" / "state.pt").write_bytes(b"")
    assert train_args(run, tmp_path, 1, []) == ["--resume", str(run.path), "--t-max", "900", "--threads", "1"]


def test_status_rows_from_the_status_file_and_the_run_folders(tmp_path):
    runs = expand(make_grid({}, tasks="surcomb4", methods="qmix,vdn", seeds="0", t_max=3000), tmp_path)
    folder = SweepFolder(tmp_path / "sweeps" / "s")
    folder.write_grid(tmp_path, runs, "local")
    metrics = ("t_env,episode,wall_s,key,value\n0,0,1.0,test/return_mean,0.5\n0,0,1.0,test/battle_won_mean,0.0\n"
               "1000,20,9.0,charts/env_steps_per_s,100.0\n1000,20,9.0,test/return_mean,2.5\n"
               "1000,20,9.0,test/battle_won_mean,0.25\n1200,24,11.0,train/epsilon,0.9\n")
    runs[0].path.mkdir(parents=True)
    (runs[0].path / "metrics.csv").write_text(metrics)
    folder.set(runs[0].key, "running", attempt=True)  # but no process holds the lock: it was killed
    folder.set(runs[1].key, "failed", error="Error: checkpoint x is corrupt")
    first, second = status_rows(folder)
    assert (first.state, first.t_env, first.t_max, first.test_return, first.test_won) == ("interrupted", 1200, 3000, 2.5, 0.25)
    assert first.env_steps_per_s == 100.0 and first.eta_s == pytest.approx((3000 - 1200) / 100.0)
    assert (second.state, second.t_env, second.error) == ("failed", 0, "Error: checkpoint x is corrupt")
    result = CliRunner().invoke(app, ["sweep", "status", "s", "--runs-dir", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert [r["state"] for r in data["runs"]] == ["interrupted", "failed"] and data["runs"][0]["eta_s"] == 18.0
    table = CliRunner().invoke(app, ["sweep", "status", str(folder.path)], env={"COLUMNS": "200"})
    assert table.exit_code == 0 and "1,200/3,000" in table.output and "corrupt" in table.output
    assert Path(data["sweep"]) == folder.path
    # Left: the interrupted run at its rate (18 s), the failed one (a rerun retries it) at the median rate.
    assert data["left"] == {"runs": 2, "run_s": pytest.approx(18.0 + 3000 / 100.0), "estimated": 1}
    assert "0 of 2 runs done; 2 left: 1 min of run time, 1 of them at the sweep's median rate" in table.output


def test_sweep_left_sums_run_times_and_estimates_runs_without_a_rate():
    from trama_cli.cli.sweep import left_line
    from trama_cli.sweep.status import StatusRow, sweep_left

    def row(state, t_env, sps):
        return StatusRow(run="r", state=state, t_env=t_env, t_max=1_000_000, test_return=None, test_won=None,
                         env_steps_per_s=sps, eta_s=None, attempts=0, error=None, path="")

    rows = [row("done", 1_000_000, 500.0), row("running", 400_000, 300.0), row("pending", 0, None)]
    left = sweep_left(rows)
    # 600k at 300/s, then 1M at the median of 500 and 300 = 400/s
    assert (left.runs, left.estimated) == (2, 1) and left.run_s == pytest.approx(2000 + 2500)
    assert left_line(3, left).startswith("1 of 3 runs done; 2 left: 75 min of run time, 1 of them")
    assert sweep_left([row("pending", 0, None)]).run_s is None
    assert left_line(1, sweep_left([row("done", 1_000_000, 500.0)])) == "every run is done (1)"


def test_the_status_table_keeps_each_run_on_one_line_of_an_80_column_terminal():
    from rich.console import Console

    from trama_cli.cli.sweep import status_table
    from trama_cli.sweep.status import StatusRow

    names = ["surcomb4/qplex/qplex_seed0", "resurcomb4/trama-released/trama-released_seed3"]
    rows = [StatusRow(run=name, state="running", t_env=628_431, t_max=1_000_000, test_return=1.6453, test_won=0.44,
                      env_steps_per_s=1436.2, eta_s=1260.0, attempts=1, error=None, path="") for name in names]
    console = Console(width=80, record=True)
    console.print(status_table("/root/trama-runs/surcomb4_1M/sweeps/baselines_seeds01-ce4d5578", rows))
    lines = console.export_text().splitlines()
    assert any(names[0] in line and "628k/1M" in line and "1.645" in line and "21 min" in line for line in lines)
    # A name too long for the width folds, but the numbers of its row stay whole on its first line.
    assert any("1,436" in line and "0.44" in line and "628k/1M" in line for line in lines if "resurcomb4" in line)
    assert max(len(line) for line in lines) <= 80


def test_a_run_trains_the_sweeps_own_code_whatever_the_working_directory(tmp_path, monkeypatch):
    # A sweep started from another checkout's root once trained that checkout's trama_cli (python -m puts the
    # working directory first on sys.path) while run.json named the sweep's own commit.
    impostor = tmp_path / "trama_cli" / "cli"
    impostor.mkdir(parents=True)
    (tmp_path / "trama_cli" / "__init__.py").write_text("")
    (impostor / "__init__.py").write_text("")
    (impostor / "app.py").write_text("print('IMPOSTOR')\n")
    monkeypatch.chdir(tmp_path)
    log = tmp_path / "log.txt"
    proc = spawn_train(["--help"], threads=1, log_path=log)
    assert proc.wait(timeout=120) == 0
    text = log.read_text()
    assert "IMPOSTOR" not in text
    assert "--t-max" in text


class _OneShotEngine:
    """Runs nothing: each started run 'ends' at once with the exit code the test names."""

    name = "fake"

    def __init__(self, codes: dict[str, int]) -> None:
        self.codes, self.started = codes, []

    def free_slots(self) -> int:
        return 1

    def start(self, key, args, log_path) -> None:  # noqa: ANN001
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log_path.write_text("")
        self.started.append(key)

    def wait(self, timeout_s):  # noqa: ANN001, ANN201
        ended, self.started = [(k, self.codes[k]) for k in self.started], []
        return ended

    def running(self) -> list[str]:
        return list(self.started)

    def stop(self, grace_s) -> None:  # noqa: ANN001
        pass


def test_a_run_stopped_from_outside_leaves_the_sweep_stopped_not_done(tmp_path):
    """A run whose own process was signalled (exit 130, checkpoint written) is resumable, not finished: the
    sweep exits 130 (what a lane script's `set -e` stops on) rather than 0, after which a script would go on to
    its next sweep and leave the run behind."""
    from trama_cli.sweep.engines import INTERRUPTED, run_sweep

    runs = expand(make_grid({}, tasks="surcomb4", methods="vdn", seeds="0,1", t_max=900), tmp_path)
    folder = SweepFolder(tmp_path / "sweeps" / "s")
    folder.path.mkdir(parents=True)
    folder.runs = folder.read_status()
    folder.write_grid(tmp_path, runs, "local")
    codes = {runs[0].key: INTERRUPTED, runs[1].key: INTERRUPTED}
    said = []
    assert run_sweep(runs, folder, _OneShotEngine(codes), tmp_path, threads=1, say=said.append) == INTERRUPTED
    assert folder.runs[runs[0].key].state == "interrupted"
    codes[runs[1].key] = 1  # a failure outranks it: exit 1 (retry, then failed)
    assert run_sweep(runs, folder, _OneShotEngine(codes), tmp_path, threads=1, say=said.append) == 1
