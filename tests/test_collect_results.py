"""results/surcomb4_1000000/collect.sh: only finished runs are evaluated and copied, each evaluated once,
and the tables and figures are rebuilt from the copied summaries alone.

One real tiny sweep (qmix seeds 0-1, trama seed 0, surcomb4) is trained; qmix seed 1 is then marked pending
in the sweep's status file, as a run the sweep has not finished.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "results" / "surcomb4_1000000" / "collect.sh"
TINY = ["--batch-envs", "2", "--set", "test.episodes=2", "--set", "learner.batch_size_episodes=2",
        "--set", "buffer.capacity_episodes=32", "--set", "test.interval_steps=150", "--set", "log.interval_steps=50",
        "--set", "trama.n_codes=32", "--set", "trama.cluster_start_t_env=0", "--set", "trama.cluster_min_samples=6",
        "--set", "trama.cluster_interval_episodes=4", "--set", "trama.classifier_epochs=5"]
TASKS = ["surcomb4", "ood1", "ood2", "ood3", "ood4", "ood5"]

pytestmark = pytest.mark.skipif(shutil.which("bash") is None or not sys.platform.startswith("linux"),
                                reason="the script is bash for Linux")


def env(runs: Path, results: Path) -> dict[str, str]:
    return {**os.environ, "TRAMA": f"{sys.executable} -m trama_cli.cli.app", "PYTHON": sys.executable, "RUNS_DIR": str(runs),
            "RESULTS_DIR": str(results), "EPISODES": "2", "REPS": "200", "OMP_NUM_THREADS": "1",
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


def collect(runs: Path, results: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, env=env(runs, results))


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    runs, results = tmp_path_factory.mktemp("runs"), tmp_path_factory.mktemp("results")
    for methods, seeds in (("qmix", "0..1"), ("trama", "0")):
        done = subprocess.run([sys.executable, "-m", "trama_cli.cli.app", "sweep", "run", "--tasks", "surcomb4",
                               "--methods", methods, "--seeds", seeds, "--t-max", "300", "--runs-dir", str(runs),
                               "--parallel", "1", *TINY], capture_output=True, text=True, env=env(runs, results))
        assert done.returncode == 0, done.stdout + done.stderr
    (status_file,) = (p for p in (runs / "sweeps").glob("*/status.json") if "qmix_seed1" in p.read_text())
    status = json.loads(status_file.read_text())
    status["runs"]["surcomb4/qmix/qmix_seed1"]["state"] = "pending"
    status_file.write_text(json.dumps(status))
    first = collect(runs, results)
    assert first.returncode == 0, first.stdout + first.stderr
    return runs, results, first


def test_only_finished_runs_are_evaluated_and_copied(collected):
    runs, results, first = collected
    assert "2 finished runs" in first.stdout
    copied = sorted(str(p.parent.relative_to(results)) for p in results.glob("runs/*/*/*/config.yaml"))
    assert copied == ["runs/surcomb4/qmix/qmix_seed0", "runs/surcomb4/trama/trama_seed0"]
    for run in copied:
        files = {p.name for p in (results / run).rglob("*") if p.is_file()}
        ablated = {f"class-random_ood_{t}.csv" for t in TASKS} if "trama" in run else set()  # TRAMA only
        assert files == {"config.yaml", "run.json", "metrics.csv", "model.pt"} | {f"ood_{t}.csv" for t in TASKS} | ablated
        assert (results / run / "model.pt").stat().st_size < 1_000_000
        rows = pd.read_csv(results / run / "eval" / "ood_ood3.csv")
        assert len(rows) == 2  # EPISODES=2 greedy episodes
    assert not (runs / "surcomb4" / "qmix" / "qmix_seed1" / "eval").exists()  # the pending run: not evaluated


def test_tables_come_from_the_copied_summaries(collected):
    _, results, _ = collected
    table = pd.read_csv(results / "tables" / "ood_return.csv")
    assert list(dict.fromkeys(table["row"])) == ["ID (surcomb4)", *TASKS[1:]]
    assert set(table["column"]) == {"qmix", "trama"} and (table["n"] == 1).all()
    episodes = pd.read_csv(results / "runs" / "surcomb4" / "qmix" / "qmix_seed0" / "eval" / "ood_ood1.csv")
    cell = table[(table["row"] == "ood1") & (table["column"] == "qmix")]
    assert cell["mean"].iloc[0] == pytest.approx(episodes["return"].mean())
    assert (results / "tables" / "ood_confidence.md").is_file()  # TRAMA's predictor confidence, flagged share
    for name in ("learning_curves.png", "cumulative_return.csv", "clustering.csv", "prediction_accuracy.png"):
        assert (results / "figures" / name).is_file(), name
    assert (results / "tables" / "training_time.md").is_file()
    # the class-input ablation of the TRAMA run: its return gap per task and how many actions the class changes
    gaps = pd.read_csv(results / "class_input" / "return_gaps.csv")
    assert sorted(gaps["task"]) == sorted(TASKS) and set(gaps["run"]) == {"trama_seed0"}
    assert (table[table["column"] == "trama"]["n"] == 1).all()  # the ablated rows are not in the main tables
    changes = pd.read_csv(results / "class_input" / "action_changes.csv")
    assert len(changes) == 6 and changes["changed_mean"].between(0, 1).all()
    marl_eval = json.loads((results / "tables" / "marl_eval.json").read_text())
    assert set(marl_eval["trama-sim-eval"]) == set(TASKS) and set(marl_eval["trama-sim"]["surcomb4"]) == {"qmix", "trama"}
    beside = (results / "tables" / "beside_paper.md").read_text()
    ours = f"{cell['mean'].iloc[0]:.3f} (n=1)"
    assert f"| ood1 | {ours} | 2.077 ± 0.422 |" in beside  # qmix's cell, then the paper's QMIX on OOD #1
    assert "| t_episode=0 |" in beside and "0.766 ± 0.085" in beside


def test_a_rerun_evaluates_nothing_again(collected):
    runs, results, _ = collected
    evals = {p: p.stat().st_mtime_ns for p in runs.glob("surcomb4/*/*/eval/*.csv")}
    again = collect(runs, results)
    assert again.returncode == 0, again.stderr
    assert "ood-eval" not in again.stdout
    assert {p: p.stat().st_mtime_ns for p in runs.glob("surcomb4/*/*/eval/*.csv")} == evals


def test_a_clone_rebuilds_the_ood_tables_from_the_committed_models(collected, tmp_path):
    _, results, _ = collected
    clone = tmp_path / "clone"
    shutil.copytree(results, clone)
    for rows in clone.glob("runs/surcomb4/*/*/eval/*.csv"):
        rows.unlink()  # nothing but the summaries and their models
    res = collect(tmp_path / "no-runs", clone, "--from-models")
    assert res.returncode == 0, res.stdout + res.stderr
    for original in results.glob("runs/surcomb4/*/*/eval/*.csv"):
        again = pd.read_csv(clone / original.relative_to(results))
        pd.testing.assert_frame_equal(again.drop(columns="checkpoint"), pd.read_csv(original).drop(columns="checkpoint"))
    for table in ("ood_return.csv", "ood_win_rate.csv", "ood_intervals.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(clone / "tables" / table), pd.read_csv(results / "tables" / table))


def test_bad_arguments_exit_2(tmp_path):
    res = collect(tmp_path, tmp_path, "--bogus")
    assert res.returncode == 2 and "unknown argument '--bogus'" in res.stderr
    res = collect(tmp_path / "nowhere", tmp_path)
    assert res.returncode == 2 and "no sweeps under" in res.stderr


def test_beside_paper_sets_each_trama_label_beside_the_papers_accuracy(tmp_path):
    sys.path.insert(0, str(SCRIPT.parent))
    import beside_paper

    (tmp_path / "tables").mkdir()
    rows = [{"table": "Accuracy of trajectory class prediction (t_env=1M)", "statistic": "s", "row": f"surcomb4 ({label})",
             "column": f"t_episode={t}", "mean": mean, "spread": 0.01, "n": n, "best": False}
            for label, mean, n in (("trama-released", 0.78, 2), ("trama", 0.46, 1)) for t in (0, 10)]
    pd.DataFrame(rows).to_csv(tmp_path / "tables" / "prediction_accuracy_1M.csv", index=False)
    text = beside_paper.main(tmp_path).read_text()
    head = "| t_episode | trama-released t_env=1M (ours) | TRAMA (paper) | trama t_env=1M (ours) | TRAMA (paper) |"
    assert head in text
    assert "| t_episode=0 | 0.780 ± 0.010 (n=2) | 0.766 ± 0.085 | 0.460 (n=1) | 0.766 ± 0.085 |" in text
    assert beside_paper.accuracy_label("surcomb4") == "trama" and beside_paper.accuracy_label("ood1 (trama)") is None
    # One TRAMA label, trama-released: its accuracy row is plain "surcomb4" and its column keeps the label.
    pd.DataFrame([dict(r, row="surcomb4") for r in rows if "released" in r["row"]]).to_csv(
        tmp_path / "tables" / "prediction_accuracy_1M.csv", index=False)
    pd.DataFrame([{"table": "t", "statistic": "s", "row": "ood1", "column": label, "mean": 1.0, "spread": 0.0, "n": 2,
                   "best": False} for label in ("qmix", "trama-released")]).to_csv(tmp_path / "tables" / "ood_return.csv",
                                                                                  index=False)
    assert "| t_episode | trama-released t_env=1M (ours) | TRAMA (paper) |" in beside_paper.main(tmp_path).read_text()


EVIDENCE = REPO / "results" / "surcomb4_3000000" / "collect.sh"


def test_the_evidence_collect_script_needs_a_budget_and_finds_runs_by_checkpoint(collected, tmp_path):
    runs, _, _ = collected
    base = {**os.environ, "RUNS_1M": str(runs), "RUNS_3M": str(tmp_path / "none"), "TRAMA": f"{sys.executable} -m trama_cli.cli.app"}
    res = subprocess.run(["bash", str(EVIDENCE)], capture_output=True, text=True, env=base)
    assert res.returncode == 2 and "say the budget, 1M or 3M" in res.stderr
    res = subprocess.run(["bash", str(EVIDENCE), "1M", "--dry-run"], capture_output=True, text=True, env=base)
    assert res.returncode == 0 and "0 runs at 1M" in res.stdout  # the tiny runs stop at 300 steps


def test_the_evidence_collect_script_writes_curves_and_the_papers_row_at_its_budget(collected, tmp_path):
    """A finished run reaching 3M (here: a tiny qmix run whose checkpoint folder is named past 3M) is exported,
    evaluated from its model, and tabled; the tables folder gets the learning curves and beside_paper.md with
    the paper's numbers, all under RESULTS_DIR."""
    runs, _, _ = collected
    run = tmp_path / "3M" / "surcomb4" / "qmix" / "qmix_seed0"
    shutil.copytree(runs / "surcomb4" / "qmix" / "qmix_seed0", run)
    (checkpoint,) = (p for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    checkpoint.rename(checkpoint.with_name("3000100"))
    info = json.loads((run / "run.json").read_text())
    tokens = {(info["git_commit"] or "?")[:7], "dirty"} | {(s.get("git_commit") or "?")[:7] for s in info["commands"]}
    out = tmp_path / "results"
    base = {**env(runs, out), "RUNS_1M": str(tmp_path / "none"), "RUNS_3M": str(tmp_path / "3M"),
            "FROZEN": " ".join(sorted(tokens))}
    res = subprocess.run(["bash", str(EVIDENCE), "3M"], capture_output=True, text=True, env=base)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 runs at 3M" in res.stdout
    summary = out / "runs_3M" / "surcomb4" / "qmix" / "qmix_seed0"
    assert (summary / "model.pt").is_file() and len(list((summary / "eval").glob("ood_*.csv"))) == 6
    tables = out / "tables_3M"
    assert (tables / "learning_curves.png").is_file() and (tables / "ood_return.csv").is_file()
    beside = (tables / "beside_paper.md").read_text()
    assert beside.startswith("# Ours (simulator, 3M env steps)")
    assert "| ood1 | " in beside and "QMIX (paper)" in beside and "2.077 ± 0.422" in beside  # the paper's QMIX, OOD #1

    # a clone has the summaries and their models only: --from-models evaluates them again, the same rows
    clone = tmp_path / "clone"
    shutil.copytree(out, clone)
    for rows in clone.glob("runs_3M/surcomb4/*/*/eval/*.csv"):
        rows.unlink()
    shutil.rmtree(clone / "tables_3M")
    res = subprocess.run(["bash", str(EVIDENCE), "3M", "--from-models"], capture_output=True, text=True,
                         env={**base, "RUNS_3M": str(tmp_path / "none"), "RESULTS_DIR": str(clone)})
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 runs at 3M" in res.stdout
    for original in summary.glob("eval/ood_*.csv"):
        again = pd.read_csv(clone / original.relative_to(out))
        pd.testing.assert_frame_equal(again.drop(columns="checkpoint"), pd.read_csv(original).drop(columns="checkpoint"))
    for table in ("ood_return.csv", "ood_win_rate.csv", "ood_intervals.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(clone / "tables_3M" / table), pd.read_csv(tables / table))


def test_beside_paper_takes_the_papers_accuracy_row_at_the_budget(tmp_path):
    sys.path.insert(0, str(SCRIPT.parent))
    import beside_paper

    rows = [{"table": "Accuracy of trajectory class prediction (t_env=3M)", "statistic": "s", "row": "surcomb4 (trama)",
             "column": f"t_episode={t}", "mean": 0.9, "spread": 0.01, "n": 4, "best": False} for t in (0, 30)]
    pd.DataFrame(rows).to_csv(tmp_path / "prediction_accuracy_3M.csv", index=False)
    text = beside_paper.main(tmp_path, tables=tmp_path, budget="3M").read_text()
    assert "(paper: SurComb4 at t_env = 3M)" in text
    assert "| t_episode=0 | 0.900 ± 0.010 (n=4) | 0.908 ± 0.063 |" in text  # the paper's 3M row, not its 1M one
    assert "| t_episode=30 | 0.900 ± 0.010 (n=4) | 0.947 ± 0.022 |" in text
    with pytest.raises(ValueError, match="1M, 3M"):
        beside_paper.main(tmp_path, tables=tmp_path, budget="5M")
    bad = subprocess.run([sys.executable, str(SCRIPT.parent / "beside_paper.py"), str(tmp_path), "--budget", "5M"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--budget must be one of 1M, 3M" in bad.stderr
