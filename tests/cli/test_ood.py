"""`trama ood-eval` in-process, with evaluate_run replaced by a synthetic evaluator (schema.EVAL_COLUMNS rows)."""

import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import run_factory as rf
import yaml
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.cli.app import app

TASK_INDEX = {"surcomb4": 0, "ood1": 1, "ood2": 2, "ood3": 3}


def fake_evaluate_run(run_dir: Path, task: str | None = None, episodes: int = 32, seed: int = 0,
                      checkpoint: str = "latest") -> pd.DataFrame:
    """Return = model seed - task index + episode/10; TRAMA adds confidence 0.8 on surcomb4 and 0.3 elsewhere."""
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    task = task or cfg["task"]
    ep = np.arange(episodes)
    returns = cfg["seed"] - TASK_INDEX[task] + ep / 10 + (1.0 if cfg["method"] == "trama" else 0.0)
    conf = None
    if cfg["method"] == "trama":
        conf = np.full(episodes, 0.8 if task == "surcomb4" else 0.3)
    df = rf.eval_rows(task, returns.tolist(), (returns > 1).astype(int).tolist(), conf)
    if conf is None:
        df["pred_confidence"] = np.nan  # TRAMA_EVAL_COLUMNS are NaN for other methods
    return df.assign(seed=seed)


@pytest.fixture
def fake_eval(monkeypatch):
    calls = []

    def recorder(run_dir, task=None, episodes=32, seed=0, checkpoint="latest", **by_mode):
        calls.append((run_dir.name, task, episodes, seed, checkpoint, *by_mode.values()))
        rows = fake_evaluate_run(run_dir, task, episodes, seed, checkpoint)
        if by_mode:  # the ablated class input: half a point lower
            rows = rows.assign(**{"return": rows["return"] - 0.5, "class_input": by_mode["class_input"]})
        return rows

    module = types.ModuleType("trama_cli.learn.evaluate")
    module.evaluate_run = recorder
    monkeypatch.setitem(sys.modules, "trama_cli.learn.evaluate", module)
    return calls


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    for seed in (1, 2):
        rf.write_run(root, method="qmix", seed=seed)
        rf.write_run(root, method="trama", seed=seed, n_cl=4)
    return root


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_ood_eval_writes_rows_and_tables(runs, tmp_path, fake_eval):
    out = tmp_path / "ood"
    res = invoke("ood-eval", runs, "--tasks", "id,ood1..ood2", "--episodes", 4, "--out", out, "--reps", 200)
    assert res.exit_code == 0, res.output
    # 4 models x 3 tasks, each evaluated once with the requested episodes and seed.
    assert len(fake_eval) == 12 and {c[2] for c in fake_eval} == {4} and {c[1] for c in fake_eval} == {"surcomb4", "ood1", "ood2"}
    eps = pd.read_csv(out / "ood_episodes.csv")
    assert len(eps) == 4 * 3 * 4
    assert set(schema.EVAL_COLUMNS) <= set(eps.columns) and {"label", "run_id", "model_seed"} <= set(eps.columns)
    # Per-run rows land in each run's eval/ folder.
    per_run = sorted(p.name for p in runs.rglob("eval/*.csv"))
    assert per_run.count("ood_ood1.csv") == 4 and per_run.count("ood_surcomb4.csv") == 4
    ret = pd.read_csv(out / "ood_return.csv")
    assert list(ret.columns) == ["table", "statistic", "row", "column", "mean", "spread", "n", "best", "note"]
    cell = ret[(ret["row"] == "ood1") & (ret["column"] == "qmix")].iloc[0]
    # qmix models: seed - 1 + mean(0, .1, .2, .3) = 0.15 and 1.15 -> mean 0.65, std 0.5 (ddof 0).
    assert cell["mean"] == pytest.approx(0.65) and cell["spread"] == pytest.approx(0.5) and cell["n"] == 2
    assert ret[(ret["row"] == "ood1") & ret["best"]]["column"].tolist() == ["trama"]
    assert ret["row"].drop_duplicates().tolist() == ["ID (surcomb4)", "ood1", "ood2"]
    md = (out / "ood_win_rate.md").read_text()
    assert "mean ± std across 2 models per method, each the mean of 4 episodes" in md
    assert "\\boldsymbol" in (out / "ood_return.tex").read_text()
    conf = pd.read_csv(out / "ood_confidence.csv")
    flagged = conf[(conf["row"] == "ood1") & (conf["column"] == "trama share < 0.5")].iloc[0]
    assert flagged["mean"] == 1.0  # confidence 0.3 < 0.5 on every OOD episode
    assert conf[(conf["row"] == "ID (surcomb4)") & (conf["column"] == "trama share < 0.5")]["mean"].iloc[0] == 0.0
    assert _is_image(out / "ood_confidence.png")
    assert (out / "ood_iqm_return.md").exists() and (out / "ood_poi_return.csv").exists()


def _is_image(path: Path) -> bool:
    from matplotlib.image import imread

    img = imread(path)
    return path.stat().st_size > 1000 and img.ndim == 3 and float(img[..., :3].std()) > 0.01


def test_ood_eval_rerun_is_reproducible(runs, tmp_path, fake_eval):
    for name in ("a", "b"):
        assert invoke("ood-eval", runs, "--tasks", "ood1", "--episodes", 2, "--out", tmp_path / name,
                      "--reps", 200).exit_code == 0
    for f in ("ood_return.csv", "ood_intervals.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a" / f), pd.read_csv(tmp_path / "b" / f))


@pytest.mark.parametrize(
    ("args", "fragment"),
    [((), "no run folders given"), (("--tasks", "ood1,ood9"), "unknown task 'ood9'"),
     (("--tasks", "ood1", "--episodes", "0"), "--episodes must be at least 1"),
     (("--tasks", "ood1", "--threshold", "1.5"), "--threshold"), (("--episodes", "3"), "--tasks id,ood1..ood5"),
     (("--tasks", "ood1", "--class-input", "predicted,zero"), "--class-input: unknown mode 'zero'"),
     (("--tasks", "ood1", "--class-input", "random,random"), "names a mode twice")],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(runs, tmp_path, monkeypatch, fake_eval, args, fragment):
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")  # no ./runs to fall back on
    out = tmp_path / "ood"
    run_args = (runs,) if args else ("--tasks", "ood1")
    res = invoke("ood-eval", *run_args, *args, "--out", out)
    assert res.exit_code == 2
    assert fragment in res.output and res.output.strip().count("\n") == 0
    assert not out.exists() and not list(runs.rglob("eval"))
    assert fake_eval == []


def test_table_ood_from_ood_eval_rows_reproduces_its_tables(runs, tmp_path, fake_eval):
    assert invoke("ood-eval", runs, "--tasks", "id,ood1", "--episodes", 3, "--out", tmp_path / "a",
                  "--reps", 200).exit_code == 0
    res = invoke("table", "ood", runs, "--tasks", "id,ood1", "--out", tmp_path / "b", "--reps", 200)
    assert res.exit_code == 0, res.output
    for f in ("ood_return.csv", "ood_win_rate.csv", "ood_confidence.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a" / f), pd.read_csv(tmp_path / "b" / f))


def test_class_input_ablation_evaluates_trama_per_mode_into_its_own_files_and_columns(runs, tmp_path, fake_eval):
    out = tmp_path / "ood"
    res = invoke("ood-eval", runs, "--tasks", "id,ood1", "--episodes", 3, "--class-input", "predicted,random",
                 "--out", out, "--reps", 200)
    assert res.exit_code == 0, res.output
    # TRAMA models once per mode, QMIX once: 2 x 2 x 2 + 2 x 2 evaluations.
    modes = [c[5:] for c in fake_eval]
    assert len(fake_eval) == 12 and modes.count(("random",)) == 4
    assert all(c[0].startswith("trama") for c in fake_eval if c[5:])
    trama_eval = sorted(p.name for p in runs.glob("surcomb4/trama/*seed1/eval/*.csv"))
    assert trama_eval == ["class-random_ood_ood1.csv", "class-random_ood_surcomb4.csv", "ood_ood1.csv", "ood_surcomb4.csv"]
    ret = pd.read_csv(out / "ood_return.csv")
    assert list(dict.fromkeys(ret["column"])) == ["qmix", "trama", "trama (random class)"]
    cell = {c: ret[(ret["row"] == "ood1") & (ret["column"] == c)].iloc[0]["mean"] for c in ("trama", "trama (random class)")}
    assert cell["trama"] - cell["trama (random class)"] == pytest.approx(0.5)
    poi = pd.read_csv(out / "ood_intervals.csv")
    assert ((poi["a"] == "trama") & (poi["b"] == "trama (random class)")).any()
    # Per TRAMA model, the random class against pi_zeta's on the same episodes: -0.5 on ood1 (as above), and
    # pairs only where both modes played (3 episodes x 2 tasks); QMIX has no class input, so no row.
    paired = pd.read_csv(out / "class_input_paired_intervals.csv")
    assert len(paired) == 2 and paired["run_id"].str.startswith("surcomb4/trama/").all()  # the two TRAMA models
    assert (paired["pairs"] == 6).all() and (paired["control"] == "random").all()
    # `trama table ood` reads the ablated rows only when its --eval-glob takes them, labelled apart again.
    for glob, columns in (("ood_*.csv", ["qmix", "trama"]), ("*ood_*.csv", ["qmix", "trama", "trama (random class)"])):
        res = invoke("table", "ood", runs, "--eval-glob", glob, "--out", tmp_path / glob.replace("*", "x"), "--reps", 200)
        assert res.exit_code == 0, res.output
        again = pd.read_csv(tmp_path / glob.replace("*", "x") / "ood_return.csv")
        assert list(dict.fromkeys(again["column"])) == columns
    pd.testing.assert_frame_equal(ret, pd.read_csv(tmp_path / "xood_x.csv" / "ood_return.csv"))



def test_fixed_class_input_evaluates_each_class_into_the_forced_class_report_not_the_tables(runs, tmp_path, fake_eval):
    out = tmp_path / "ood"
    res = invoke("ood-eval", runs, "--tasks", "id", "--episodes", 3, "--class-input", "predicted,fixed,oracle",
                 "--out", out, "--reps", 200)
    assert res.exit_code == 0, res.output
    # n_cl = 4: each TRAMA model once predicted, once per class, once oracle; QMIX once.
    modes = sorted(c[5] for c in fake_eval if c[5:])
    assert modes == sorted(["fixed-0", "fixed-1", "fixed-2", "fixed-3", "oracle"] * 2)
    assert sorted(p.name for p in runs.glob("surcomb4/trama/*seed1/eval/class-fixed-*.csv")) == [
        f"class-fixed-{k}_ood_surcomb4.csv" for k in range(4)]
    ret = pd.read_csv(out / "ood_return.csv")
    assert list(dict.fromkeys(ret["column"])) == ["qmix", "trama", "trama (oracle class)"]
    matrix = pd.read_csv(out / "forced_class_matrix.csv")
    assert sorted(matrix["forced_class"].unique()) == [0, 1, 2, 3] and set(matrix["label"]) == {"trama"}
    assert (out / "forced_class.png").is_file()
