import math

import numpy as np
import pandas as pd
import pytest

from trama_cli.analysis import ood
from trama_cli.analysis.tables import Cell, Table, counted, write_table


def _table(best="max"):
    t = Table(title="Return", statistic="mean ± std across 2 models", rows=["a", "b"], columns=["x", "y", "z"],
              best=best, row_header="task")
    t.cells.update({("a", "x"): Cell(1.0, 0.1, 2), ("a", "y"): Cell(2.0, 0.2, 2), ("a", "z"): Cell(float("nan")),
                    ("b", "x"): Cell(3.0, 0.0, 2), ("b", "y"): Cell(3.0, 0.5, 2)})
    return t


def test_best_per_row_max_min_and_ties():
    assert _table().best_columns("a") == {"y"}
    assert _table().best_columns("b") == {"x", "y"}  # a tie marks both
    assert _table("min").best_columns("a") == {"x"}
    assert _table(None).best_columns("a") == set()


def test_means_tied_at_the_printed_precision_are_all_starred():
    t = Table(title="Win rate", statistic="s", rows=["r", "neg"], columns=["x", "y", "z"], digits=3)
    # 0.0334 and 0.0333 both print as 0.033; 0.0320 prints lower. -0.0001 prints as -0.000, the same as 0.000.
    t.cells.update({("r", "x"): Cell(0.0334), ("r", "y"): Cell(0.0333), ("r", "z"): Cell(0.032),
                    ("neg", "x"): Cell(-0.0001), ("neg", "y"): Cell(0.0), ("neg", "z"): Cell(-0.01)})
    assert t.best_columns("r") == {"x", "y"} and t.best_columns("neg") == {"x", "y"}
    assert "| r | **0.033**\\* | **0.033**\\* | 0.032 |" in t.to_markdown()
    assert Table(title="t", statistic="s", rows=["r"], columns=["x", "y"], digits=4,
                 cells={("r", "x"): Cell(0.0334), ("r", "y"): Cell(0.0333)}).best_columns("r") == {"x"}


def test_counts_take_the_noun_in_the_right_number():
    assert counted(1, 1, "model") == "1 model"
    assert counted(3, 3, "model") == "3 models"
    assert counted(1, 2, "model") == "1-2 models"


def test_writers_mark_best_and_state_statistic(tmp_path):
    t = _table()
    md = t.to_markdown()
    assert "mean ± std across 2 models" in md
    assert "| a | 1.000±0.100 | **2.000**\\*±0.200 | - |" in md
    tex = t.to_latex()
    assert "$\\boldsymbol{2.000}^*$$\\pm$0.200" in tex and "mean $\\pm$ std across 2 models" in tex
    paths = write_table(t, tmp_path, "ret")
    assert [p.name for p in paths] == ["ret.csv", "ret.md", "ret.tex"]
    df = pd.read_csv(paths[0])
    assert list(df.columns) == ["table", "statistic", "row", "column", "mean", "spread", "n", "best", "note"]
    assert df.loc[df["best"], ["row", "column"]].values.tolist() == [["a", "y"], ["b", "x"], ["b", "y"]]


def _episodes(rf):
    # qmix: model A wins 1 of 2 episodes on surcomb4 (returns 1, 3), model B 2 of 2 (returns 3, 5).
    # trama: model C returns 4, 4 with confidences 0.9 / 0.3 (one flagged at 0.5).
    frames = []
    for label, run, task, rets, wins, conf in [
        ("qmix", "A", "surcomb4", [1, 3], [0, 1], None), ("qmix", "B", "surcomb4", [3, 5], [1, 1], None),
        ("qmix", "A", "ood1", [0, 0], [0, 0], None), ("qmix", "B", "ood1", [1, 1], [0, 0], None),
        ("trama", "C", "surcomb4", [4, 4], [1, 1], [0.9, 0.3]), ("trama", "C", "ood1", [2, 2], [1, 0], [0.2, 0.4]),
    ]:
        frames.append(rf.eval_rows(task, rets, wins, conf).assign(label=label, run_id=run))
    return pd.concat(frames, ignore_index=True)


def test_per_model_means_and_flagged_share(rf):
    models = ood.per_model(_episodes(rf), threshold=0.5).set_index(["label", "run_id", "task"])
    assert models.loc[("qmix", "A", "surcomb4"), "return_mean"] == 2.0
    assert models.loc[("qmix", "B", "surcomb4"), "win_rate"] == 1.0
    assert math.isnan(models.loc[("qmix", "A", "surcomb4"), "pred_confidence"])
    assert models.loc[("trama", "C", "surcomb4"), "pred_confidence"] == pytest.approx(0.6)
    assert models.loc[("trama", "C", "surcomb4"), "flagged_ood_share"] == 0.5
    assert models.loc[("trama", "C", "ood1"), "flagged_ood_share"] == 1.0


def test_ood_tables_mean_std_across_models_best_marked(rf):
    models = ood.per_model(_episodes(rf))
    tables = ood.ood_tables(models, ["surcomb4", "ood1"], ["trama", "qmix"], {"surcomb4"})
    ret = tables["ood_return"]
    assert ret.rows == ["ID (surcomb4)", "ood1"]
    cell = ret.cells[("ID (surcomb4)", "qmix")]
    assert (cell.mean, cell.spread, cell.n) == (3.0, 1.0, 2)  # models 2 and 4
    assert ret.best_columns("ID (surcomb4)") == {"trama"}
    win = tables["ood_win_rate"]
    assert win.cells[("ID (surcomb4)", "qmix")].mean == 0.75
    assert "across 1-2 models" in ret.statistic and "2 episodes" in ret.statistic
    one = ood.ood_tables(models[models["label"] == "trama"], ["ood1"], ["trama"], {"surcomb4"})["ood_return"]
    assert "across 1 model per method, each the mean of 2 episodes" in one.statistic


def test_confidence_table_only_for_trama(rf):
    models = ood.per_model(_episodes(rf))
    conf = ood.confidence_table(models, ["surcomb4", "ood1"], {"surcomb4"}, 0.5)
    assert conf.columns == ["trama confidence", "trama share < 0.5"]
    assert conf.cells[("ood1", "trama confidence")].mean == pytest.approx(0.3)
    assert ood.confidence_table(models[models["label"] == "qmix"], ["ood1"], set(), 0.5) is None


def test_combination_table_splits_each_task_by_unit_combination(rf):
    episodes = _episodes(rf)
    # qmix model A on surcomb4: return 1 on 2c3s, 3 on 3s2z; model B: 3 and 5; trama C: 4 and 4.
    first = episodes.groupby(["run_id", "task"]).cumcount() == 0
    episodes["task_label"] = np.where(first, "2c3s|surrounded", "3s2z|surrounded")
    table = ood.combination_table(episodes, ["surcomb4", "ood1"], ["trama", "qmix"], {"surcomb4"})
    assert table.rows == ["ID (surcomb4): 2c3s|surrounded", "ID (surcomb4): 3s2z|surrounded",
                          "ood1: 2c3s|surrounded", "ood1: 3s2z|surrounded"]
    cell = table.cells[("ID (surcomb4): 3s2z|surrounded", "qmix")]
    assert (cell.mean, cell.spread, cell.n) == (4.0, 1.0, 2)  # models 3 and 5, std as in the OOD tables
    assert table.cells[("ID (surcomb4): 2c3s|surrounded", "trama")].mean == 4.0
    assert ood.combination_table(episodes.drop(columns="task_label"), ["ood1"], ["qmix"], set()) is None


def test_robust_summary_iqm_poi_and_p_values(rf):
    models = ood.per_model(_episodes(rf))
    iqm_t, poi_t, p_t, frame = ood.robust_summary(models, ["surcomb4", "ood1"], ["trama", "qmix"], reps=500)
    # qmix per-model returns: A (2, 0), B (4, 1) -> IQM of {0, 1, 2, 4} = mean(1, 2) = 1.5
    assert iqm_t.cells[("IQM", "qmix")].mean == pytest.approx(1.5)
    # trama C (4, 2) vs qmix A, B: surcomb4 4 > 2 and 4 = 4 (half) -> 0.75; ood1 beats both -> 1.
    assert poi_t.cells[("trama", "qmix")].mean == pytest.approx((0.75 + 1.0) / 2)
    assert poi_t.cells[("qmix", "trama")].mean == pytest.approx((0.25 + 0.0) / 2)
    # Splits of {A, B, C} into 1 vs 2: C alone gives 0.875, A alone 0, B (4, 1) alone vs A, C: surcomb4 0.75,
    # ood1 0.5 -> 0.625. So P(trama > qmix) reaches 0.875 in 1 of 3 splits; the 2-model side's observed 0.125
    # is the least of its three splits (0.125, 0.375, 1), so p = 1.
    assert p_t.cells[("trama", "qmix")].mean == pytest.approx(1 / 3)
    assert p_t.cells[("qmix", "trama")].mean == pytest.approx(1.0)
    assert set(frame["statistic"]) == {"iqm", "probability_of_improvement"} and (frame["unit"] == "model").all()
    assert np.all(frame["lower"].dropna() <= frame["upper"].dropna())
    # Fewer than 3 models: the IQM shows, its CI cells do not and say why (two models resample to at most three
    # means); each P(row > col) carries its p-value in its cell.
    assert iqm_t.text("IQM", "trama") != "-" and iqm_t.text("IQM 95% CI low", "trama") == "- (no CI: 1 model)"
    assert iqm_t.text("IQM 95% CI high", "qmix") == "- (no CI: 2 models)"
    assert poi_t.text("trama", "qmix") == "0.875 (p = 0.333)" and poi_t.text("qmix", "trama") == "0.125 (p = 1.000)"
    assert "- = fewer than 3 models, no CI (trama, qmix)" in iqm_t.statistic
    assert frame[["lower", "upper"]].isna().all().all()


def test_robust_summary_shows_cis_from_three_models_and_normalises_per_task(rf):
    episodes = _episodes(rf)
    extra = episodes[episodes["run_id"] == "A"].assign(run_id="D", **{"return": lambda d: d["return"] + 1.0})
    models = ood.per_model(pd.concat([episodes, extra], ignore_index=True))
    iqm_t, _, _, frame = ood.robust_summary(models, ["surcomb4", "ood1"], ["qmix"], reps=500,
                                            aggregates=("iqm", "mean"))
    assert iqm_t.text("IQM 95% CI low", "qmix") != "-" and iqm_t.text("mean 95% CI high", "qmix") != "-"
    mean = frame[(frame["statistic"] == "mean")].iloc[0]
    # qmix A (2, 0), B (4, 1), D (3, 1): mean of the six = 11 / 6; whole-model draws stay within [1, 2.5].
    assert mean["estimate"] == pytest.approx(11 / 6) and 1.0 <= mean["lower"] < 11 / 6 < mean["upper"] <= 2.5
    # The normalised return divides each model's mean by the task's largest possible return.
    from trama_cli.analysis.max_return import task_max_return

    row = models[(models["run_id"] == "A") & (models["task"] == "ood1")].iloc[0]
    assert row["return_normalised"] == pytest.approx(row["return_mean"] / task_max_return("ood1"))


def test_a_cell_of_one_value_shows_no_spread():
    # The std across one model is no measure of spread: it prints as the mean alone, not "±0.000".
    t = Table(title="Return", statistic="s", rows=["r"], columns=["one", "two"], digits=3,
              cells={("r", "one"): Cell(1.86, 0.0, 1), ("r", "two"): Cell(1.5, 0.25, 2)})
    assert t.text("r", "one") == "**1.860**\\*"
    assert t.text("r", "two") == "1.500±0.250"
    assert t.text("r", "two", latex=True) == "1.500$\\pm$0.250"


def test_a_cell_note_follows_its_number_or_says_why_the_cell_is_empty():
    t = Table(title="t", statistic="s", rows=["r"], columns=["a", "b"], best=None,
              cells={("r", "a"): Cell(0.677, n=4, note="p = 0.186"), ("r", "b"): Cell(float("nan"), note="no CI: 2 models")})
    assert t.text("r", "a") == "0.677 (p = 0.186)" and t.text("r", "b") == "- (no CI: 2 models)"
    assert "| r | 0.677 (p = 0.186) | - (no CI: 2 models) |" in t.to_markdown()
    assert "0.677 (p = 0.186) & - (no CI: 2 models)" in t.to_latex()
    assert t.to_frame()["note"].tolist() == ["p = 0.186", "no CI: 2 models"]


def test_a_unit_combination_keeps_its_cell_in_markdown_and_latex():
    t = Table(title="Return per unit combination", statistic="s", rows=["ood2: 5c|surrounded"], columns=["qmix"],
              cells={("ood2: 5c|surrounded", "qmix"): Cell(1.5, 0.0, 1)})
    row = t.to_markdown().splitlines()[-1]
    assert row == "| ood2: 5c\\|surrounded | 1.500 |"  # one column: nothing to star
    assert row.replace("\\|", "").count("|") == 3  # two cells
    assert "ood2: 5c\\textbar{}surrounded & " in t.to_latex()


def test_class_input_controls_pair_the_same_episodes_per_model():
    from trama_cli.analysis import class_input

    rows = []
    # model M: on task a the random class returns 1 more on both episodes, on task b 0 and -2 (mean -1);
    # episode 2 of task b was played with pi_zeta's class only, so it has no pair.
    for task, base, rand in (("a", [1.0, 2.0], [2.0, 3.0]), ("b", [4.0, 4.0, 9.0], [4.0, 2.0])):
        for mode, values in (("predicted", base), ("random", rand)):
            rows += [{"run_id": "M", "task": task, "seed": 0, "episode": i, "return": v, "class_input": mode,
                      "label": "trama" if mode == "predicted" else "trama (random class)"}
                     for i, v in enumerate(values)]
    episodes = pd.DataFrame(rows)
    pairs = class_input.paired_differences(episodes, "random")
    assert len(pairs) == 4 and pairs["diff"].tolist() == [1.0, 1.0, 0.0, -2.0]
    est, lo, hi = class_input.paired_ci(pairs, reps=2000)
    assert est == pytest.approx(0.0)  # tasks weigh the same: (1 + (-1)) / 2
    assert lo == pytest.approx(-0.5) and hi == pytest.approx(0.5)  # a: always +1; b: -2, -1 or 0
    table, frame = class_input.paired_class_input(episodes, reps=2000)
    assert table.columns == ["random class"] and table.text("M", "random class") == "0.000 (CI -0.500, +0.500)"
    assert frame.iloc[0]["pairs"] == 4 and frame.iloc[0]["share_identical"] == pytest.approx(0.25)
    assert class_input.paired_class_input(episodes[episodes["class_input"] == "predicted"]) is None
