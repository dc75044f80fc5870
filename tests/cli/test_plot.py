"""`trama plot KIND` on small synthetic run folders: a non-empty image plus a CSV with the expected columns."""

from pathlib import Path

import pandas as pd
import pytest
import run_factory as rf
from matplotlib.image import imread
from typer.testing import CliRunner

from trama_cli import schema
from trama_cli.cli.app import app

CURVE_COLUMNS = ["task", "label", "key", "t_env", "mean", "lower", "upper", "n_runs", "band", "smooth"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def non_empty_image(path: Path) -> bool:
    img = imread(path)
    return path.stat().st_size > 1000 and float(img[..., :3].std()) > 0.01


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    for seed in (1, 2):
        qmix = rf.trama_metrics(level=0.2 * seed)
        rf.write_run(root, method="qmix", seed=seed, metrics={k: qmix[k] for k in (schema.TEST_RETURN_MEAN, schema.TEST_WON_MEAN)})
        rf.write_run(root, method="trama", seed=seed, n_cl=4, metrics=rf.trama_metrics(level=0.3 * seed))
        rf.write_run(root, method="trama", label="trama+no-init", seed=seed, n_cl=4,
                     metrics=rf.trama_metrics(level=0.25 * seed))
    return root


@pytest.mark.parametrize(
    ("kind", "stem", "columns"),
    [("learning-curves", "learning_curves", CURVE_COLUMNS), ("ablation", "ablation", CURVE_COLUMNS),
     ("clustering", "clustering", CURVE_COLUMNS),
     ("cumulative-return", "cumulative_return",
      ["task", "label", "n_cl", "group", "n_runs", "t_start", "t_end", "cumulative_return", "cumulative_return_norm",
       "max_return", "max_return_source"]),
     ("prediction-accuracy", "prediction_accuracy",
      ["task", "label", "t_env_target", "t_env_used", "t_episode", "mean", "std", "n_runs"])],
)
def test_each_kind_writes_image_and_csv(runs, tmp_path, kind, stem, columns):
    out = tmp_path / "fig"
    res = invoke("plot", kind, runs, "--out", out)
    assert res.exit_code == 0, res.output
    assert non_empty_image(out / f"{stem}.png")
    df = pd.read_csv(out / f"{stem}.csv")
    assert list(df.columns) == columns and len(df) > 0


def test_learning_curves_values_and_band_named(runs, tmp_path):
    assert invoke("plot", "learning-curves", runs, "--out", tmp_path, "--band", "sem").exit_code == 0
    df = pd.read_csv(tmp_path / "learning_curves.csv")
    last = df[(df["label"] == "qmix") & (df["key"] == schema.TEST_WON_MEAN)].iloc[-1]
    assert last["mean"] == pytest.approx((0.2 + 0.4) / 2)  # win-rate ramps end at level 0.2 and 0.4
    assert last["upper"] - last["mean"] == pytest.approx(0.1)  # sem of {0.2, 0.4}
    assert set(df["band"]) == {"mean ± standard error across seeds"} and set(df["n_runs"]) == {2}


def test_smoothed_curves_are_each_runs_centred_moving_average(runs, tmp_path):
    assert invoke("plot", "learning-curves", runs, "--out", tmp_path / "raw").exit_code == 0
    assert invoke("plot", "learning-curves", runs, "--out", tmp_path / "s3", "--smooth", 3).exit_code == 0
    raw, smooth = (pd.read_csv(tmp_path / d / "learning_curves.csv") for d in ("raw", "s3"))
    pick = (raw["label"] == "qmix") & (raw["key"] == schema.TEST_RETURN_MEAN)
    r, s = raw[pick]["mean"].to_numpy(), smooth[pick]["mean"].to_numpy()
    assert s[1] == pytest.approx(r[:3].mean()) and s[0] == pytest.approx(r[:2].mean())  # ends: fewer points
    assert set(raw["smooth"]) == {1} and set(smooth["smooth"]) == {3}
    for value in (0, 4):
        bad = invoke("plot", "learning-curves", runs, "--out", tmp_path / "bad", "--smooth", value)
        assert bad.exit_code == 2 and "--smooth must be an odd number of tests" in bad.output
    bad = invoke("plot", "cumulative-return", runs, "--out", tmp_path / "bad", "--smooth", 3)
    assert bad.exit_code == 2 and "--smooth applies to the curve kinds" in bad.output
    assert not (tmp_path / "bad").exists()


def test_cumulative_return_normaliser_default_and_override(runs, tmp_path):
    assert invoke("plot", "cumulative-return", runs, "--out", tmp_path / "a").exit_code == 0
    df = pd.read_csv(tmp_path / "a" / "cumulative_return.csv").set_index("group")
    assert df.loc["qmix", "max_return"] == pytest.approx(250 * 20 / 1030)  # surcomb4's derived maximum
    assert df.loc["trama n_cl=4", "n_cl"] == 4
    # qmix return ramps 0 -> 0.8 and 0 -> 1.6: mean ramp to 1.2, area = 0.6 x span.
    assert df.loc["qmix", "cumulative_return_norm"] == pytest.approx(0.6 / (250 * 20 / 1030))
    assert invoke("plot", "cumulative-return", runs, "--out", tmp_path / "b", "--max-return", 2.4, "--pdf").exit_code == 0
    b = pd.read_csv(tmp_path / "b" / "cumulative_return.csv").set_index("group")
    assert b.loc["qmix", "cumulative_return_norm"] == pytest.approx(0.25)
    assert set(b["max_return_source"]) == {"--max-return"}
    assert (tmp_path / "b" / "cumulative_return.pdf").read_bytes()[:4] == b"%PDF"


def test_prediction_accuracy_nearest_logged_t_env(runs, tmp_path):
    assert invoke("plot", "prediction-accuracy", runs, "--out", tmp_path, "--t-env", "40k,1M").exit_code == 0
    df = pd.read_csv(tmp_path / "prediction_accuracy.csv")
    assert sorted(set(df["t_env_target"])) == [40_000, 1_000_000]
    assert set(df[df["t_env_target"] == 1_000_000]["t_env_used"]) == {"100000;100000"}  # the last logged
    row = df[(df["label"] == "trama") & (df["t_env_target"] == 40_000) & (df["t_episode"] == 0)].iloc[0]
    assert row["mean"] == pytest.approx(((0.3 + 0.04) + (0.6 + 0.04)) / 2)
    assert (tmp_path / "prediction_accuracy_40k.md").exists()
    # The runs stop at 100k: the 1M table is named and titled by the t_env its values come from.
    assert not list(tmp_path.glob("prediction_accuracy_1M*"))
    table = (tmp_path / "prediction_accuracy_100k.md").read_text()
    assert "(t_env=100k)" in table and "nearest to 1M (used: 100k)" in table


def test_task_returns_one_panel_per_unit_combination(tmp_path):
    root = tmp_path / "runs"
    a, b = (schema.per_task_key(schema.TEST_RETURN_MEAN, c) for c in ("2c3s|surrounded", "3s2z|surrounded"))
    for seed in (1, 2):
        rf.write_run(root, method="qplex", seed=seed, metrics={schema.TEST_RETURN_MEAN: rf.ramp(hi=seed),
                                                               a: rf.ramp(hi=2.0 * seed), b: rf.ramp(hi=0.5)})
    # A run that never logged combination b (e.g. a task without it) is left out of b's panel only.
    rf.write_run(root, method="qmix", seed=1, metrics={schema.TEST_RETURN_MEAN: rf.ramp(), a: rf.ramp(hi=3.0)})
    res = invoke("plot", "task-returns", root, "--out", tmp_path / "fig")
    assert res.exit_code == 0, res.output
    assert non_empty_image(tmp_path / "fig" / "task_returns.png")
    df = pd.read_csv(tmp_path / "fig" / "task_returns.csv")
    assert list(df.columns) == CURVE_COLUMNS and set(df["key"]) == {a, b}
    last = df.groupby(["key", "label"]).last()
    assert last.loc[(a, "qplex"), "mean"] == pytest.approx((2.0 + 4.0) / 2)
    assert last.loc[(a, "qmix"), "mean"] == pytest.approx(3.0)
    assert set(df.loc[df["key"] == b, "label"]) == {"qplex"}

    only_total = rf.write_run(tmp_path / "single", method="qmix", metrics={schema.TEST_RETURN_MEAN: rf.ramp()})
    res = invoke("plot", "task-returns", only_total, "--out", tmp_path / "none")
    assert res.exit_code == 2 and "no run logged a per-task test return" in res.output
    assert not (tmp_path / "none").exists() or not list((tmp_path / "none").iterdir())


@pytest.mark.parametrize(
    ("args", "fragment"),
    [(("bogus",), "unknown plot kind 'bogus'"), ((), "trama plot KIND"), (("learning-curves",), "no run folders given"),
     (("learning-curves", "{missing}"), "does not exist"),
     (("clustering", "{qmix_only}"), "no TRAMA runs among the 1 given"),
     (("prediction-accuracy", "{trama_no_acc}"), "no 'test/pred_acc_t0'"),
     (("clustering", "{trama_no_acc}"), "never clustered (no 'cluster/classifier_loss'"),
     (("embedding", "{qmix_only}"), "no `trama cluster` output"),
     (("ablation", "{two_tasks}"), "one task"),
     (("learning-curves", "{runs}", "--band", "iqr"), "unknown --band")],
)
def test_bad_input_one_line_exit_2(runs, tmp_path, monkeypatch, args, fragment):
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")  # no ./runs to fall back on, wherever pytest was started
    qmix_only = rf.write_run(tmp_path / "other", method="qmix", metrics={schema.TEST_RETURN_MEAN: rf.ramp()})
    rf.write_run(tmp_path / "other", task="ood1", method="qmix", metrics={schema.TEST_RETURN_MEAN: rf.ramp()})
    trama_no_acc = rf.write_run(tmp_path / "third", method="trama", metrics={schema.TEST_RETURN_MEAN: rf.ramp()})
    names = {"missing": tmp_path / "nope", "qmix_only": qmix_only, "two_tasks": tmp_path / "other", "runs": runs,
             "trama_no_acc": trama_no_acc}
    out = tmp_path / "out"
    res = invoke("plot", *[a.format(**names) for a in args], "--out", out)
    assert res.exit_code == 2
    assert fragment in res.output and res.output.strip().count("\n") == 0
    assert not out.exists()


def test_out_that_is_a_file_is_refused_and_left_alone(runs, tmp_path):
    out = tmp_path / "taken"
    out.write_text("keep me")
    res = invoke("plot", "learning-curves", runs, "--out", out)
    assert res.exit_code == 2 and "is a file" in res.output
    assert out.read_text() == "keep me"


def test_without_run_folders_plot_reads_the_default_runs_folder(runs, tmp_path, monkeypatch):
    monkeypatch.chdir(runs.parent)  # holds runs/, as `trama train` leaves it
    res = invoke("plot", "cumulative-return")
    assert res.exit_code == 0, res.output
    table = pd.read_csv(runs.parent / "figures" / "cumulative_return.csv")
    assert {"qmix", "trama", "trama+no-init"} <= set(table["label"])
    monkeypatch.chdir(tmp_path / "runs" / "surcomb4")  # no runs/ below: one line, exit 2
    res = invoke("plot", "cumulative-return")
    assert res.exit_code == 2 and "no run folders given" in res.output
